"""The contract's recording file (HDF5): ``/recordings/<name>`` groups.

Files are opened read-only. Every rule of contract section 1 is checked
before any computing: a failure is a :class:`RecordingError` naming the file,
the recording and the field.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.geomagnetic import field_magnitude_ut
from calibfit.core.recording import Recording, resolve_g_local
from calibfit.core.rules import (
    FIELD_UT_RANGE,
    NAME_PATTERN,
    RAW_DTYPES,
    ArraySpec,
    RecordingSpec,
    SampleStats,
    check_metadata,
    check_recording,
)
from calibfit.core.sensor import ACCELEROMETER, SENSORS, Sensor
from calibfit.io.hdf5_guard import check_dataset, member, open_file
from calibfit.io.hdf5_write import write_hdf5

if TYPE_CHECKING:  # pragma: no cover
    import h5py

#: ``fail(field, message)``: the error to raise, naming the file and the recording.
Fail = Callable[[str, str], RecordingError]

__all__ = [
    "MAX_REFERENCE_ROWS",
    "SAMPLE_DATASETS",
    "GroupMeta",
    "group_of",
    "iter_hdf5",
    "open_file",
    "read_dataset",
    "read_group_meta",
    "read_hdf5",
    "recording_names",
    "write_hdf5",
]

#: Samples reduced at a time when a broken file's samples are checked.
_REDUCE_STEP = 1 << 20
#: The most rows (poses) a ``reference`` dataset may have; it is read whole.
MAX_REFERENCE_ROWS = 100_000
#: The per-sample datasets the contract's rules concern, with the dtype kinds each may have.
SAMPLE_DATASETS = {"time": "fiu", "raw": "fiub", "temperature": "fiu", "pose": "iuf",
                   "attitude": "f"}


def _attr_str(value: Any) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "SUO":
        return _attr_str(value[()])
    return value if isinstance(value, str) else None


def _attr_float(value: Any, fail: Fail, key: str,
                allow_vector: bool = False) -> float | NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise fail(key, f"must be a number, got {value!r}") from None
    if arr.ndim == 1 and allow_vector and arr.shape == (3,):
        if not np.all(np.isfinite(arr)):
            raise fail(key, "has NaN or infinite values")
        return arr
    if arr.ndim == 1 and arr.shape == (1,):
        arr = arr.reshape(())
    if arr.ndim != 0:
        shape = "a number or 3 numbers" if allow_vector else "a number"
        raise fail(key, f"must be {shape}, got shape {list(arr.shape)}")
    f = float(arr)
    if not np.isfinite(f):
        raise fail(key, f"must be finite, got {f}")
    return f


def _checked_dataset(group: h5py.Group, key: str, fail: Fail, kinds: str) -> h5py.Dataset:
    """``group[key]`` if it is a dataset of one of the dtype ``kinds``; else ``fail``."""
    import h5py  # slow to import: only when a file is read (calibfit --help)

    obj = member(group, key, fail)
    if not isinstance(obj, h5py.Dataset):
        raise fail(key, "must be a dataset, found a group")
    if obj.shape is None:
        raise fail(key, "is an empty (null) dataset")
    if obj.dtype.kind not in kinds:
        what = "integer" if kinds == "iu" else "numeric"
        raise fail(key, f"must be {what}, found dtype {obj.dtype}")
    check_dataset(obj, fail, key)
    return obj


def read_dataset(ds: h5py.Dataset, fail: Fail, key: str, start: int | None = None,
                 stop: int | None = None) -> NDArray[Any]:
    """``ds[start:stop]`` (all of it by default; a scalar dataset whole), or ``fail``.

    Parameters
    ----------
    ds : h5py.Dataset
    fail : callable
        ``fail(field, message)`` returns the error to raise.
    key : str
        The dataset's name, for the message.
    start, stop : int, optional

    Returns
    -------
    ndarray
    """
    try:
        if ds.shape == () or (start is None and stop is None):
            return np.asarray(ds[()])
        return np.asarray(ds[start:stop])
    except (OSError, ValueError, TypeError) as exc:
        msg = str(exc).split("(")[0].strip() or exc.__class__.__name__
        raise fail(key, f"cannot be read ({msg})") from None


def _printable(name: str) -> str:
    """``name`` with control and non-ASCII characters escaped, for one-line messages."""
    return ascii(name)[1:-1]


@dataclass(frozen=True)
class GroupMeta:
    """A recording group after the HDF5 reader's own checks, before any sample is read.

    Attributes
    ----------
    path : Path
    name : str
    datasets : mapping of str to h5py.Dataset
        Those of :data:`SAMPLE_DATASETS` present, type-checked.
    temperature_c : float or None
        The constant ``temperature_c`` attribute (used without a temperature dataset).
    sensor_id, raw_units : str
    sample_rate_hz : float
    reference : ndarray or None
        Read whole (it is small).
    b_d, scale_sign : float or ndarray of 3
    g_local : float
        From the attribute, else the site, else standard gravity.
    full_scale : float or None
    raw_dtype : str or None
        The stored type of ``raw`` when it is one of the types a file may declare.
    attrs : mapping
        The other attributes (strings decoded, arrays as lists).
    """

    path: Path
    name: str
    datasets: Mapping[str, h5py.Dataset]
    temperature_c: float | None
    sensor_id: str
    sample_rate_hz: float
    raw_units: str
    reference: NDArray[Any] | None
    b_d: float | NDArray[np.float64]
    scale_sign: float | NDArray[np.float64]
    g_local: float
    full_scale: float | None
    raw_dtype: str | None
    attrs: Mapping[str, Any]
    sensor: str = "accelerometer"

    def fail(self, fld: str, msg: str) -> RecordingError:
        """An error naming the file, this recording and ``fld``."""
        return RecordingError(msg, file=self.path, recording=self.name, field=fld)

    def _metadata(self) -> dict[str, Any]:
        """The :class:`Recording` (and :class:`RecordingSpec`) arguments other than samples."""
        return {"name": self.name, "sensor_id": self.sensor_id,
                "sample_rate_hz": self.sample_rate_hz, "raw_units": self.raw_units,
                "reference": self.reference, "b_d": self.b_d, "g_local": self.g_local,
                "scale_sign": self.scale_sign, "full_scale": self.full_scale,
                "raw_dtype": self.raw_dtype, "attrs": self.attrs, "source": str(self.path),
                "sensor": self.sensor}

    def spec(self) -> RecordingSpec:
        """What the contract's rules check (:mod:`calibfit.core.rules`), from the datasets."""
        ds = self.datasets

        def spec_of(key: str) -> ArraySpec | None:
            return ArraySpec.of(ds[key]) if key in ds else None

        temp = spec_of("temperature")
        if temp is None and self.temperature_c is not None:
            temp = ArraySpec(np.dtype(np.float64), ())
        return RecordingSpec(time=ArraySpec.of(ds["time"]), raw=ArraySpec.of(ds["raw"]),
                             temperature=temp, pose=spec_of("pose"),
                             attitude=spec_of("attitude"), **self._metadata())

    def recording(self) -> Recording:
        """Every sample read at once: the in-memory :class:`Recording`.

        The metadata rules run first, so a dataset whose shape disagrees with
        ``time`` is refused before it is read; when a sample rule comes
        before the broken one, the samples are reduced in bounded chunks over
        ``time``'s length, and the first broken rule is reported as a whole
        read would.
        """
        spec = self.spec()
        _, error, samples_first = check_metadata(spec)
        if error is not None:
            if samples_first:
                stats = SampleStats(spec)
                n = spec.time.shape[0] if spec.time.shape else 0
                for a in range(0, n, _REDUCE_STEP):
                    stats.add(**{k: read_dataset(d, self.fail, k, a, min(a + _REDUCE_STEP, n))
                                 for k, d in self.datasets.items()})
                check_recording(spec, stats)
            raise error
        arrays = {k: read_dataset(d, self.fail, k) for k, d in self.datasets.items()}
        if "temperature" not in arrays and self.temperature_c is not None:
            arrays["temperature"] = np.asarray(self.temperature_c)
        return Recording(**arrays, **self._metadata())


def read_group_meta(path: Path, name: str, group: h5py.Group,
                    sensor: str | Sensor = ACCELEROMETER) -> GroupMeta:
    """The HDF5 reader's checks of a group's attributes and dataset types (no samples read).

    Parameters
    ----------
    path : Path
    name : str
    group : h5py.Group
    sensor : Sensor or str
        Which triad to read as ``raw`` (contract section 5): the accelerometer's
        ``raw`` (with ``raw_units``, ``B_D``, ``scale_sign``, ``reference``), the
        gyroscope's ``gyro`` (``gyro_units``, ``gyro_B_D``, ``gyro_scale_sign``,
        ``rate_reference``) or the magnetometer's ``mag`` (``mag_units``, …, and
        the field's magnitude from ``field_ut`` or the geomagnetic model).

    Returns
    -------
    GroupMeta

    Raises
    ------
    RecordingError
        A missing or malformed attribute or dataset.
    """
    kind = SENSORS[sensor] if isinstance(sensor, str) else sensor

    def fail(fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=path, recording=name, field=fld)

    if not NAME_PATTERN.match(name):
        raise RecordingError("must be letters, digits, '_', '-' or '.'", file=path,
                             recording=_printable(name), field="name")
    attrs = dict(group.attrs)
    if kind is not ACCELEROMETER and kind.dataset not in group:  # before its attributes
        raise fail(kind.dataset, f"dataset is missing: a {kind.name} fit reads the raw "
                   f"{kind.name} output from '{kind.dataset}' [N, 3] (contract section 5)")
    for key in ("sensor_id", "sample_rate_hz", kind.units_attr):
        if key not in attrs:
            raise fail(key, "required attribute is missing")
    for key in ("time", kind.dataset):
        if key not in group:
            raise fail(key, "required dataset is missing")
    sensor_id = _attr_str(attrs["sensor_id"])
    raw_units = _attr_str(attrs[kind.units_attr])
    if sensor_id is None:
        raise fail("sensor_id", "must be a string")
    if raw_units is None:
        raise fail(kind.units_attr, "must be a string")
    rate = float(_attr_float(attrs["sample_rate_hz"], fail, "sample_rate_hz"))
    datasets, temp_c, reference = _sensor_datasets(group, attrs, kind, fail)
    b_d, sign, g_local, full_scale = _offsets(attrs, fail, kind)
    raw = datasets["raw"]
    if raw.dtype.kind == "b":
        raise fail(kind.dataset, "must be numeric, found booleans")
    own = {"sensor_id", "sample_rate_hz", kind.units_attr, "temperature_c",
           *(kind.attr(k) for k in ("B_D", "scale_sign"))}
    extra = {
        k: (_attr_str(v) if _attr_str(v) is not None else np.asarray(v).tolist())
        for k, v in attrs.items() if k not in own
    }
    return GroupMeta(path, name, datasets, temp_c, sensor_id, rate, raw_units, reference, b_d,
                     sign, g_local, full_scale,
                     raw.dtype.name if raw.dtype.name in RAW_DTYPES else None, extra,
                     sensor=kind.name)


def _sensor_datasets(group: h5py.Group, attrs: Mapping[str, Any], kind: Sensor, fail: Fail
                     ) -> tuple[dict[str, h5py.Dataset], float | None, NDArray[Any] | None]:
    """The sample datasets (the sensor's as ``raw``), ``temperature_c`` and the reference rows.

    The accelerometer's rows are ``reference`` (directions, in g), the
    gyroscope's ``rate_reference`` (rad/s); a magnetometer has none.
    """
    datasets: dict[str, h5py.Dataset] = {}
    temp_c, reference = None, None
    ref_key = {"accelerometer": "reference", "gyroscope": "rate_reference"}.get(kind.name)
    if "temperature" not in group and "temperature_c" in attrs:
        temp_c = float(_attr_float(attrs["temperature_c"], fail, "temperature_c"))
    for key in ("time", "raw", "temperature", "pose", "reference", "attitude"):
        stored = {"raw": kind.dataset, "reference": ref_key}.get(key, key)
        if stored is None or stored not in group:
            continue
        if key != "reference":
            datasets[key] = _checked_dataset(group, stored, fail, SAMPLE_DATASETS[key])
            continue
        ref = _checked_dataset(group, stored, fail, "fiu")
        if ref.ndim and ref.shape[0] > MAX_REFERENCE_ROWS:
            raise fail(stored, f"must have shape [P, 3] with P ≤ {MAX_REFERENCE_ROWS}, got "
                       f"{list(ref.shape)}")
        reference = read_dataset(ref, fail, stored)
    return datasets, temp_c, reference


def _offsets(attrs: Mapping[str, Any], fail: Fail, kind: Sensor = ACCELEROMETER) -> tuple[
        float | NDArray[np.float64], float | NDArray[np.float64], float, float | None]:
    """B_D, scale_sign, the field's magnitude and full_scale of the sensor ``kind``.

    The field's magnitude is local gravity for the accelerometer (attribute,
    else the site), 1 for the gyroscope (its rates are in ``rate_reference``),
    and the local magnetic field in µT for the magnetometer (``field_ut``,
    else the geomagnetic model at the site and ``date``).
    """
    b_d = _attr_float(attrs.get(kind.attr("B_D"), 0.0), fail, kind.attr("B_D"),
                      allow_vector=True)
    sign = _attr_float(attrs.get(kind.attr("scale_sign"), -1.0), fail, kind.attr("scale_sign"),
                       allow_vector=True)
    opt: dict[str, float] = {}
    for key in ("g_local", "latitude_deg", "longitude_deg", "height_m", "field_ut"):
        if key in attrs:
            opt[key] = float(_attr_float(attrs[key], fail, key))
    fs_key = kind.attr("full_scale")
    full_scale = float(_attr_float(attrs[fs_key], fail, fs_key)) if fs_key in attrs else None
    if "latitude_deg" in opt and not -90 <= opt["latitude_deg"] <= 90:
        raise fail("latitude_deg", f"must lie in [-90, 90], got {opt['latitude_deg']}")
    if kind.name == "gyroscope":
        return b_d, sign, 1.0, full_scale
    if kind.name == "magnetometer":
        return b_d, sign, _field_ut(attrs, opt, fail), full_scale
    g_local = resolve_g_local(opt.get("g_local"), opt.get("latitude_deg"), opt.get("height_m"))
    return b_d, sign, g_local, full_scale


def _field_ut(attrs: Mapping[str, Any], opt: Mapping[str, float], fail: Fail) -> float:
    """The local field's magnitude: ``field_ut``, else the geomagnetic model at the site."""
    if "field_ut" in opt:
        return opt["field_ut"]
    missing = [k for k in ("latitude_deg", "longitude_deg") if k not in opt]
    date = _attr_str(attrs["date"]) if "date" in attrs else None
    if missing or date is None:
        raise fail("field_ut", "is missing: a magnetometer fit needs the local field's "
                   "magnitude in µT (field_ut), or latitude_deg, longitude_deg and date for "
                   "the geomagnetic model")
    if not -180 <= opt["longitude_deg"] <= 360:
        raise fail("longitude_deg", f"must lie in [-180, 360], got {opt['longitude_deg']}")
    try:
        value = field_magnitude_ut(opt["latitude_deg"], opt["longitude_deg"],
                                   opt.get("height_m", 0.0), date)
    except ValueError:
        raise fail("date", f"must be an ISO 8601 date (2026-12-16), got {date!r}") from None
    lo, hi = FIELD_UT_RANGE
    if not lo <= value <= hi:  # pragma: no cover - the model stays within Earth's range
        raise fail("field_ut", f"the geomagnetic model gives {value:.4g} µT")
    return value


def recording_names(fh: h5py.File, path: Path) -> list[str]:
    """The names under ``/recordings`` of an open file, or a RecordingError.

    Parameters
    ----------
    fh : h5py.File
    path : Path
        For the messages.

    Returns
    -------
    list of str
        In the file's (alphabetical) order.
    """
    import h5py  # slow to import: only when a file is read (calibfit --help)

    def fail(fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=path, field=fld)

    recs = member(fh, "recordings", fail) if "recordings" in fh else None
    if recs is None or not isinstance(recs, h5py.Group):
        raise RecordingError("has no /recordings group", file=path)
    names = list(recs.keys())
    for name in names:  # h5py hands a name that is not UTF-8 over as bytes
        if not _is_utf8(name):
            shown = ascii(name)[2:-1] if isinstance(name, bytes) else _printable(name)
            raise RecordingError("is not UTF-8 text (letters, digits, '_', '-' or '.')",
                                 file=path, recording=shown, field="name")
    if not names:
        raise RecordingError("has no recordings in /recordings", file=path)
    return names


def _is_utf8(name: str | bytes) -> bool:
    try:
        name.decode("utf-8") if isinstance(name, bytes) else name.encode("utf-8")
    except UnicodeError:
        return False
    return True


def group_of(fh: h5py.File, path: Path, name: str) -> h5py.Group:
    """``/recordings/<name>`` of an open file, which must be a group."""
    import h5py  # slow to import: only when a file is read (calibfit --help)

    def fail(fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=path, recording=_printable(name))

    group = member(member(fh, "recordings", fail), name, fail)
    if not isinstance(group, h5py.Group):
        raise RecordingError("must be a group", file=path, recording=_printable(name))
    return group


def iter_hdf5(path: str | os.PathLike[str],
              sensor: str | Sensor = ACCELEROMETER) -> Iterator[Recording]:
    """The recordings of a contract HDF5 file, read whole one at a time, read-only.

    Parameters
    ----------
    path
    sensor : Sensor or str
        Which triad to read as ``raw`` (:func:`read_group_meta`).

    Yields
    ------
    Recording
        In the file's (alphabetical) order.

    Raises
    ------
    RecordingError
        The file is missing, not HDF5, has no recordings, or a recording
        breaks a rule of the contract.
    """
    p = Path(path)
    with open_file(p) as fh:
        try:
            names = recording_names(fh, p)
        except (OSError, KeyError, RuntimeError) as exc:
            raise _damaged(p, exc) from None
        for name in names:
            try:
                rec = read_group_meta(p, name, group_of(fh, p, name), sensor).recording()
            except (OSError, KeyError, RuntimeError) as exc:  # truncated or corrupt internals
                raise _damaged(p, exc) from None
            yield rec


def _damaged(path: Path, exc: Exception) -> RecordingError:
    return RecordingError(f"is damaged or truncated ({exc.__class__.__name__})", file=path)


def read_hdf5(path: str | os.PathLike[str],
              sensor: str | Sensor = ACCELEROMETER) -> tuple[Recording, ...]:
    """Read every recording of a contract HDF5 file, read-only.

    Parameters
    ----------
    path
        The file.
    sensor : Sensor or str
        Which triad to read as ``raw`` (:func:`read_group_meta`).

    Returns
    -------
    tuple of Recording
        In the file's (alphabetical) order.

    Raises
    ------
    RecordingError
        The file is missing, not HDF5, has no recordings, or a recording
        breaks a rule of the contract.
    """
    return tuple(iter_hdf5(path, sensor))
