"""The triad a noise characterisation reads: the accelerometer's ``raw``, or ``gyro``/``mag``.

``calibfit noise --sensor`` characterises any triad of the contract (§5).
The accelerometer is read as every verb reads it (:func:`calibfit.io.readers.read_recordings`,
HDF5 or CSV). A gyroscope or magnetometer is read from a contract HDF5 file:
its dataset (``gyro``, ``mag``) on the recording's ``time`` base, its units
(``gyro_units``, ``mag_units``) and the ``pose`` labels when present, as a
:class:`~calibfit.core.recording.Recording` whose ``raw`` is that triad, so
that every rule of the contract (finite values, increasing time, shapes)
and the static-window machinery apply unchanged. A recording without the
dataset is skipped; a file without any is refused. CSV files carry no
gyroscope or magnetometer columns in this calibfit.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from calibfit.core.errors import RecordingError
from calibfit.core.recording import Recording
from calibfit.io.hdf5 import _checked_dataset, group_of, read_dataset, recording_names
from calibfit.io.hdf5_guard import open_file
from calibfit.io.readers import CSV_SUFFIXES, is_hdf5, read_recordings

__all__ = ["DATASETS", "read_triads"]

#: The dataset and units attribute of each sensor.
DATASETS = {"accelerometer": ("raw", "raw_units"), "gyroscope": ("gyro", "gyro_units"),
            "magnetometer": ("mag", "mag_units")}


def _attr(group, key: str, default: object = None) -> object:
    v = group.attrs.get(key, default)
    return v.decode() if isinstance(v, bytes) else v


def _read_file(path: Path, sensor: str) -> list[Recording]:
    dset, units_key = DATASETS[sensor]
    out = []
    with open_file(path) as fh:
        for name in recording_names(fh, path):
            g = group_of(fh, path, name)
            if dset not in g:
                continue

            def fail(fld: str, msg: str, name: str = name) -> RecordingError:
                return RecordingError(msg, file=path, recording=name, field=fld)

            data = {k: read_dataset(_checked_dataset(g, k, fail, kinds), fail, k)
                    for k, kinds in (("time", "fiu"), (dset, "fiu"))}
            pose = (read_dataset(_checked_dataset(g, "pose", fail, "iu"), fail, "pose")
                    if "pose" in g else None)
            rate = _attr(g, "sample_rate_hz")
            units = _attr(g, units_key)
            if rate is None:
                raise fail("sample_rate_hz", "missing attribute")
            if units is None:
                raise fail(units_key, f"missing attribute (the units of {dset})")
            try:
                rate = float(rate)
            except (TypeError, ValueError):
                raise fail("sample_rate_hz", f"must be a number, got {rate!r}") from None
            try:
                out.append(Recording(name=name, sensor_id=str(_attr(g, "sensor_id", "")),
                                     sample_rate_hz=rate, raw_units=str(units),
                                     time=data["time"], raw=data[dset], pose=pose,
                                     source=str(path)))
            except RecordingError as exc:  # the rules speak of 'raw': name the dataset
                fld = dset if exc.field in (None, "raw") else exc.field
                raise fail(str(fld), exc.reason) from None
    if not out:
        raise RecordingError(f"no recording has a {dset!r} dataset (--sensor {sensor})",
                             file=path)
    return out


def read_triads(paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
                sensor: str = "accelerometer") -> tuple[Recording, ...]:
    """Every recording of ``paths`` with ``raw`` holding the ``sensor``'s triad.

    Parameters
    ----------
    paths : path or iterable of paths
    sensor : {'accelerometer', 'gyroscope', 'magnetometer'}

    Returns
    -------
    tuple of Recording

    Raises
    ------
    RecordingError
        Unreadable files, broken rules, a CSV file for a gyroscope or
        magnetometer, a file without the dataset.
    """
    if sensor not in DATASETS:
        raise ValueError(f"sensor must be one of {tuple(DATASETS)}, got {sensor!r}")
    if sensor == "accelerometer":
        return read_recordings(paths)
    items = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    out: list[Recording] = []
    for p in map(Path, items):
        if p.suffix.lower() in CSV_SUFFIXES and not is_hdf5(p):
            raise RecordingError(f"--sensor {sensor}: CSV recordings carry only the "
                                 "accelerometer here; give an HDF5 file with a "
                                 f"{DATASETS[sensor][0]!r} dataset", file=p)
        out.extend(_read_file(p, sensor))
    return tuple(out)
