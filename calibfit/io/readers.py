"""Read recording files of any supported format, chosen by suffix."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from calibfit.core.errors import RecordingError
from calibfit.core.recording import Recording

__all__ = ["CSV_SUFFIXES", "HDF5_SUFFIXES", "read_recordings"]

HDF5_SUFFIXES = (".h5", ".hdf5", ".hdf", ".he5")
CSV_SUFFIXES = (".csv", ".txt", ".tsv")


_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


def _is_hdf5(path: Path) -> bool:
    """True when ``path`` is a readable file starting with the HDF5 signature."""
    try:
        with open(path, "rb") as fh:
            return fh.read(8) == _HDF5_MAGIC
    except OSError:
        return False


def read_recordings(paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]]) -> tuple[
    Recording, ...
]:
    """Read all recordings of one or more files (HDF5 or CSV, by suffix).

    Parameters
    ----------
    paths
        One path or several. A file that starts with the HDF5 signature is
        read as HDF5 whatever its name; otherwise a suffix in
        :data:`CSV_SUFFIXES` is read as CSV (:func:`calibfit.io.csv.read_csv`,
        dialect detected) and anything else as HDF5.

    Returns
    -------
    tuple of Recording
        In the order of the files, then of the recordings in each.

    Raises
    ------
    RecordingError
        A file is unreadable or breaks the contract; two recordings of
        different files share a name and a sensor (ambiguous).
    """
    from calibfit.io.hdf5 import read_hdf5

    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    out: list[Recording] = []
    seen: dict[tuple[str, str], str] = {}
    for p in paths:
        path = Path(p)
        if path.suffix.lower() in CSV_SUFFIXES and not _is_hdf5(path):
            from calibfit.io.csv import read_csv

            recs = read_csv(path)
        else:
            recs = read_hdf5(path)
        for r in recs:
            key = (r.sensor_id, r.name)
            if key in seen and seen[key] != str(path):
                raise RecordingError(
                    f"has the same name and sensor as a recording of {seen[key]}; rename one",
                    file=path,
                    recording=r.name,
                )
            seen[key] = str(path)
        out.extend(recs)
    return tuple(out)
