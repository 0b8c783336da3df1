"""The units of a batch: recordings grouped by ``sensor_id``, found from metadata only.

:func:`scan_inputs` reads HDF5 group attributes and CSV ``# key: value`` lines,
never the samples, and returns one :class:`UnitSpec` per sensor (its files,
its recordings and its output folder, :func:`safe_folder`).
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from calibfit.core.errors import CalibfitError, RecordingError
from calibfit.io.csv_text import stem_name
from calibfit.io.hdf5 import group_of, open_file, recording_names
from calibfit.io.readers import CSV_SUFFIXES, HDF5_SUFFIXES, is_hdf5
from calibfit.outputs.fleet import FLEET_NAMES

__all__ = ["UnitSpec", "hashed", "safe_folder", "scan_inputs"]

_MAX_FOLDER: Final = 96
_FLEET_FILES: Final = frozenset(n.casefold() for n in FLEET_NAMES)
_RESERVED: Final = frozenset(
    ["con", "prn", "aux", "nul"] + [f"com{i}" for i in range(1, 10)]
    + [f"lpt{i}" for i in range(1, 10)]
)  # fmt: skip


@dataclass(frozen=True)
class UnitSpec:
    """One unit to fit: its recordings, found by metadata only.

    Attributes
    ----------
    sensor_id : str
        The unit ('' for an input whose metadata could not be read).
    folder : str
        Its folder under OUTDIR (:func:`safe_folder`).
    inputs : tuple of str
        Absolute paths of the files holding its recordings, in input order.
    recordings : tuple of str
        Names of its recordings (``file: name``), for messages.
    error : str or None
        Why the metadata could not be read (the unit then fails at once).
    """

    sensor_id: str
    folder: str
    inputs: tuple[str, ...]
    recordings: tuple[str, ...] = ()
    error: str | None = None


def safe_folder(sensor_id: str) -> str:
    """The folder name of a unit: ``sensor_id`` itself when it is safe, else a sanitised form.

    Rule: characters other than ASCII letters, digits, ``.``, ``_`` and ``-``
    become ``_``; leading dots and dashes are dropped; the name is cut to 96
    characters. When any of that changed the id (or it is empty, or a
    reserved Windows device name such as ``CON``, or the name of a fleet file
    such as ``fleet.csv``), ``-`` and the first 8 hex
    digits of the id's SHA-256 are appended, so two ids never share a
    folder. (:func:`scan_inputs` also adds the hash when two ids differ only
    in letter case, for case-insensitive file systems.)

    Parameters
    ----------
    sensor_id : str

    Returns
    -------
    str
    """
    name = re.sub(r"[^A-Za-z0-9._-]", "_", sensor_id).lstrip(".-")[:_MAX_FOLDER]
    if name == sensor_id and name and name.split(".")[0].lower() not in _RESERVED \
            and name.casefold() not in _FLEET_FILES:
        return name
    return hashed(name or "unit", sensor_id)


def hashed(name: str, sensor_id: str) -> str:
    """``name`` with ``-`` and the first 8 hex digits of the id's SHA-256 appended."""
    return f"{name}-{hashlib.sha256(sensor_id.encode('utf-8')).hexdigest()[:8]}"


def _csv_sensor_id(path: Path) -> str:
    """``sensor_id`` from a CSV file's ``# key: value`` lines; else its stem, as the reader."""
    try:
        with open(path, encoding="utf-8-sig") as fh:
            for line in fh:
                line = line.strip()
                if line and not line.startswith("#"):
                    break
                body = line[1:].strip()
                if ":" in body:
                    key, value = (s.strip() for s in body.split(":", 1))
                    if key.lower() == "sensor_id" and value:
                        return value
    except UnicodeDecodeError:
        raise RecordingError("is not UTF-8 text; is it a CSV file?", file=path) from None
    except OSError as exc:
        raise RecordingError(f"cannot be read ({exc.strerror or exc})", file=path) from None
    return stem_name(path)  # the reader's own default, kept in step


def _hdf5_sensor_ids(path: Path) -> list[tuple[str, str]]:
    """``(recording, sensor_id)`` of every recording of an HDF5 file (attributes only)."""
    import h5py  # heavy (~0.2 s): only HDF5 inputs need it

    out = []
    with open_file(path) as fh:
        try:
            for name in recording_names(fh, path):
                g = group_of(fh, path, name)
                sid = g.attrs.get("sensor_id") if isinstance(g, h5py.Group) else None
                if isinstance(sid, bytes):
                    sid = sid.decode("utf-8", errors="replace")
                if not isinstance(sid, str) or not sid:
                    raise RecordingError("has no string attribute sensor_id", file=path,
                                         recording=name, field="sensor_id")  # fmt: skip
                out.append((name, sid))
        except (OSError, KeyError, RuntimeError) as exc:
            raise RecordingError(f"is damaged ({exc.__class__.__name__})", file=path) from None
    return out


def _expand(inputs: Sequence[str | os.PathLike[str]], exclude: Path | None) -> list[Path]:
    """Files of ``inputs`` (folders searched recursively for recording suffixes), deduplicated."""
    suffixes = (*HDF5_SUFFIXES, *CSV_SUFFIXES)
    out: list[Path] = []
    seen: set[Path] = set()
    for item in inputs:
        p = Path(os.path.abspath(item))
        if p.is_dir():
            found = sorted(
                f for f in p.rglob("*")
                if f.is_file() and f.suffix.lower() in suffixes and not f.name.startswith(".")
                and not (exclude is not None and f.is_relative_to(exclude))
            )  # fmt: skip
        elif p.exists():
            found = [p]
        else:
            raise CalibfitError("no such file or folder", file=item)
        for f in found:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                out.append(f)
    return out


def _folders(sensor_ids: Sequence[str]) -> dict[str, str]:
    """:func:`safe_folder` of each id, hashed too when two differ only in letter case."""
    folders = {sid: safe_folder(sid) for sid in sensor_ids}
    lower: dict[str, list[str]] = {}
    for sid, name in folders.items():
        lower.setdefault(name.casefold(), []).append(sid)
    for sids in lower.values():
        if len(sids) > 1:
            for sid in sids:
                if not folders[sid].endswith(hashed("", sid)):
                    folders[sid] = hashed(folders[sid], sid)
    return folders


def scan_inputs(
    inputs: Sequence[str | os.PathLike[str]], *, exclude: str | os.PathLike[str] | None = None
) -> tuple[UnitSpec, ...]:
    """Group the recordings of ``inputs`` by ``sensor_id``, reading metadata only.

    Parameters
    ----------
    inputs : sequence of path
        Recording files, or folders searched recursively for files with a
        recording suffix (``.h5``, ``.hdf5``, ``.hdf``, ``.he5``, ``.csv``,
        ``.txt``, ``.tsv``; hidden files skipped).
    exclude : path, optional
        A folder whose files are never inputs (the batch's OUTDIR).

    Returns
    -------
    tuple of UnitSpec
        One per sensor_id, sorted by it; then one per unreadable file
        (``sensor_id == ''``, ``error`` set).

    Raises
    ------
    CalibfitError
        An input does not exist, or no recording file was found.
    """
    excl = Path(os.path.abspath(exclude)) if exclude is not None else None
    files = _expand(inputs, excl)
    if not files:
        raise CalibfitError("no recording files found in the inputs",
                            file=", ".join(map(str, inputs)))
    units: dict[str, tuple[list[str], list[str]]] = {}
    bad: list[UnitSpec] = []
    for f in files:
        try:
            if f.suffix.lower() in CSV_SUFFIXES and not is_hdf5(f):
                pairs = [(f.stem, _csv_sensor_id(f))]
            else:
                pairs = _hdf5_sensor_ids(f)
        except RecordingError as exc:
            bad.append(UnitSpec("", "", (str(f),), error=str(exc)))
            continue
        for rec, sid in pairs:
            paths, recs = units.setdefault(sid, ([], []))
            if str(f) not in paths:
                paths.append(str(f))
            recs.append(f"{f.name}: {rec}")
    folders = _folders(list(units))
    specs = [UnitSpec(sid, folders[sid], tuple(p), tuple(r)) for sid, (p, r) in
             sorted(units.items())]  # fmt: skip
    return (*specs, *bad)
