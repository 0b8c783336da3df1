"""The contract's recording file (HDF5): ``/recordings/<name>`` groups.

Files are opened read-only. Every rule of contract section 1 is checked
before any computing: a failure is a :class:`RecordingError` naming the file,
the recording and the field.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.recording import Recording, resolve_g_local
from calibfit.core.rules import (
    NAME_PATTERN,
    RAW_DTYPES,
    ArraySpec,
    RecordingSpec,
    SampleStats,
    check_metadata,
    check_recording,
)
from calibfit.io.atomic import atomic_hdf5
from calibfit.io.hdf5_guard import check_dataset, member, open_file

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
_REQUIRED_ATTRS = ("sensor_id", "sample_rate_hz", "raw_units")
_REQUIRED_DATA = ("time", "raw")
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

    def fail(self, fld: str, msg: str) -> RecordingError:
        """An error naming the file, this recording and ``fld``."""
        return RecordingError(msg, file=self.path, recording=self.name, field=fld)

    def _metadata(self) -> dict[str, Any]:
        """The :class:`Recording` (and :class:`RecordingSpec`) arguments other than samples."""
        return {"name": self.name, "sensor_id": self.sensor_id,
                "sample_rate_hz": self.sample_rate_hz, "raw_units": self.raw_units,
                "reference": self.reference, "b_d": self.b_d, "g_local": self.g_local,
                "scale_sign": self.scale_sign, "full_scale": self.full_scale,
                "raw_dtype": self.raw_dtype, "attrs": self.attrs, "source": str(self.path)}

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


def read_group_meta(path: Path, name: str, group: h5py.Group) -> GroupMeta:
    """The HDF5 reader's checks of a group's attributes and dataset types (no samples read).

    Parameters
    ----------
    path : Path
    name : str
    group : h5py.Group

    Returns
    -------
    GroupMeta

    Raises
    ------
    RecordingError
        A missing or malformed attribute or dataset.
    """
    def fail(fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=path, recording=name, field=fld)

    if not NAME_PATTERN.match(name):
        raise RecordingError("must be letters, digits, '_', '-' or '.'", file=path,
                             recording=_printable(name), field="name")
    attrs = dict(group.attrs)
    for key in _REQUIRED_ATTRS:
        if key not in attrs:
            raise fail(key, "required attribute is missing")
    for key in _REQUIRED_DATA:
        if key not in group:
            raise fail(key, "required dataset is missing")
    sensor_id = _attr_str(attrs["sensor_id"])
    raw_units = _attr_str(attrs["raw_units"])
    if sensor_id is None:
        raise fail("sensor_id", "must be a string")
    if raw_units is None:
        raise fail("raw_units", "must be a string")
    rate = float(_attr_float(attrs["sample_rate_hz"], fail, "sample_rate_hz"))
    datasets: dict[str, h5py.Dataset] = {}
    temp_c, reference = None, None
    for key in ("time", "raw", "temperature", "pose", "reference", "attitude"):
        if key == "temperature" and key not in group and "temperature_c" in attrs:
            temp_c = float(_attr_float(attrs["temperature_c"], fail, "temperature_c"))
        if key not in group:
            continue
        if key == "reference":
            ref = _checked_dataset(group, key, fail, "fiu")
            if ref.ndim and ref.shape[0] > MAX_REFERENCE_ROWS:
                raise fail(key, f"must have shape [P, 3] with P ≤ {MAX_REFERENCE_ROWS}, got "
                           f"{list(ref.shape)}")
            reference = read_dataset(ref, fail, key)
        else:
            datasets[key] = _checked_dataset(group, key, fail, SAMPLE_DATASETS[key])
    b_d, sign, g_local, full_scale = _offsets(attrs, fail)
    raw = datasets["raw"]
    if raw.dtype.kind == "b":
        raise fail("raw", "must be numeric, found booleans")
    extra = {
        k: (_attr_str(v) if _attr_str(v) is not None else np.asarray(v).tolist())
        for k, v in attrs.items()
        if k not in (*_REQUIRED_ATTRS, "B_D", "scale_sign", "temperature_c")
    }
    return GroupMeta(path, name, datasets, temp_c, sensor_id, rate, raw_units, reference, b_d,
                     sign, g_local, full_scale,
                     raw.dtype.name if raw.dtype.name in RAW_DTYPES else None, extra)


def _offsets(attrs: Mapping[str, Any], fail: Fail) -> tuple[
        float | NDArray[np.float64], float | NDArray[np.float64], float, float | None]:
    """B_D, scale_sign, local gravity (attribute, else the site) and full_scale."""
    b_d = _attr_float(attrs.get("B_D", 0.0), fail, "B_D", allow_vector=True)
    sign = _attr_float(attrs.get("scale_sign", -1.0), fail, "scale_sign", allow_vector=True)
    opt: dict[str, float] = {}
    for key in ("g_local", "latitude_deg", "height_m", "full_scale"):
        if key in attrs:
            opt[key] = float(_attr_float(attrs[key], fail, key))
    if "latitude_deg" in opt and not -90 <= opt["latitude_deg"] <= 90:
        raise fail("latitude_deg", f"must lie in [-90, 90], got {opt['latitude_deg']}")
    g_local = resolve_g_local(opt.get("g_local"), opt.get("latitude_deg"), opt.get("height_m"))
    return b_d, sign, g_local, opt.get("full_scale")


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


def iter_hdf5(path: str | os.PathLike[str]) -> Iterator[Recording]:
    """The recordings of a contract HDF5 file, read whole one at a time, read-only.

    Parameters
    ----------
    path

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
                rec = read_group_meta(p, name, group_of(fh, p, name)).recording()
            except (OSError, KeyError, RuntimeError) as exc:  # truncated or corrupt internals
                raise _damaged(p, exc) from None
            yield rec


def _damaged(path: Path, exc: Exception) -> RecordingError:
    return RecordingError(f"is damaged or truncated ({exc.__class__.__name__})", file=path)


def read_hdf5(path: str | os.PathLike[str]) -> tuple[Recording, ...]:
    """Read every recording of a contract HDF5 file, read-only.

    Parameters
    ----------
    path
        The file.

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
    return tuple(iter_hdf5(path))


def write_hdf5(
    path: str | os.PathLike[str],
    recordings: Iterable[Recording],
    *,
    datasets: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    file_attrs: Mapping[str, Any] | None = None,
    compression: str | None = "gzip",
) -> None:
    """Write recordings as a contract HDF5 file, atomically.

    Parameters
    ----------
    path
        Destination.
    recordings
        What to write. ``raw`` is stored as float64 unless every value is an
        integer that fits int32 (then int32, as a logger would write counts).
    datasets
        Extra datasets per recording name (for example ``accel`` from apply).
    file_attrs
        Attributes of the root group (provenance).
    compression
        h5py compression filter of the large datasets.
    """
    datasets = datasets or {}
    with atomic_hdf5(path) as fh:
        for k, v in (file_attrs or {}).items():
            fh.attrs[k] = v
        root = fh.create_group("recordings")
        for rec in recordings:
            g = root.create_group(rec.name)
            g.attrs["sensor_id"] = rec.sensor_id
            g.attrs["sample_rate_hz"] = rec.sample_rate_hz
            g.attrs["raw_units"] = rec.raw_units
            g.attrs["B_D"] = rec.b_d if np.ptp(rec.b_d) else float(rec.b_d[0])
            g.attrs["g_local"] = rec.g_local
            g.attrs["scale_sign"] = (
                rec.scale_sign if np.ptp(rec.scale_sign) else float(rec.scale_sign[0])
            )
            if rec.full_scale is not None:
                g.attrs["full_scale"] = rec.full_scale
            for k, v in rec.attrs.items():
                if k not in g.attrs and v is not None:
                    g.attrs[k] = v
            kw = {"compression": compression} if compression and rec.n_samples > 1000 else {}
            g.create_dataset("time", data=rec.time, **kw)
            raw = rec.raw
            if rec.raw_dtype is not None:
                raw = raw.astype(rec.raw_dtype)  # validated to fit when the Recording was built
            elif np.all(raw == np.round(raw)) and np.all(np.abs(raw) < 2**31 - 1):
                raw = raw.astype(np.int32)
            g.create_dataset("raw", data=raw, **kw)
            if rec.temperature is not None:
                g.create_dataset("temperature", data=rec.temperature, **kw)
            if rec.pose is not None:
                g.create_dataset("pose", data=rec.pose.astype(np.int32), **kw)
            if rec.reference is not None:
                g.create_dataset("reference", data=rec.reference)
            if rec.attitude is not None:
                g.create_dataset("attitude", data=rec.attitude, **kw)
            for k, v in datasets.get(rec.name, {}).items():
                g.create_dataset(k, data=v, **kw)
