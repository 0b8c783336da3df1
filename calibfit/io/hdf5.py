"""The contract's recording file (HDF5): ``/recordings/<name>`` groups.

Files are opened read-only. Every rule of contract section 1 is checked
before any computing: a failure is a :class:`RecordingError` naming the file,
the recording and the field.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from calibfit.core.errors import RecordingError
from calibfit.core.recording import NAME_PATTERN, RAW_DTYPES, Recording, resolve_g_local
from calibfit.io.atomic import atomic_hdf5

__all__ = ["read_hdf5", "write_hdf5"]

_REQUIRED_ATTRS = ("sensor_id", "sample_rate_hz", "raw_units")
_REQUIRED_DATA = ("time", "raw")
_KNOWN_DATA = ("time", "raw", "temperature", "pose", "reference", "attitude")


def _attr_str(value: Any) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "SUO":
        return _attr_str(value[()])
    return value if isinstance(value, str) else None


def _attr_float(value: Any, fail: Any, key: str, allow_vector: bool = False) -> Any:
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


def _checked_dataset(group: Any, key: str, fail: Any, kinds: str) -> Any:
    """``group[key]`` if it is a dataset of one of the dtype ``kinds``; else ``fail``."""
    import h5py

    obj = group[key]
    if not isinstance(obj, h5py.Dataset):
        raise fail(key, "must be a dataset, found a group")
    if obj.shape is None:
        raise fail(key, "is an empty (null) dataset")
    if obj.dtype.kind not in kinds:
        what = "integer" if kinds == "iu" else "numeric"
        raise fail(key, f"must be {what}, found dtype {obj.dtype}")
    return obj


def _dataset(group: Any, key: str, fail: Any, kinds: str) -> np.ndarray:
    obj = _checked_dataset(group, key, fail, kinds)
    try:
        return np.asarray(obj[()])
    except (OSError, ValueError, TypeError) as exc:
        msg = str(exc).split("(")[0].strip() or exc.__class__.__name__
        raise fail(key, f"cannot be read ({msg})") from None


def _printable(name: str) -> str:
    """``name`` with control and non-ASCII characters escaped, for one-line messages."""
    return ascii(name)[1:-1]


def _read_group(path: Path, name: str, group: Any) -> Recording:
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
    rate = _attr_float(attrs["sample_rate_hz"], fail, "sample_rate_hz")

    time = _dataset(group, "time", fail, "fiu")
    raw = _dataset(group, "raw", fail, "fiub")
    temperature = _dataset(group, "temperature", fail, "fiu") if "temperature" in group else None
    if temperature is None and "temperature_c" in attrs:
        temperature = np.asarray(_attr_float(attrs["temperature_c"], fail, "temperature_c"))
    pose = _dataset(group, "pose", fail, "iuf") if "pose" in group else None
    reference = _dataset(group, "reference", fail, "fiu") if "reference" in group else None
    attitude = _dataset(group, "attitude", fail, "f") if "attitude" in group else None

    b_d = _attr_float(attrs.get("B_D", 0.0), fail, "B_D", allow_vector=True)
    sign = _attr_float(attrs.get("scale_sign", -1.0), fail, "scale_sign", allow_vector=True)
    opt = {}
    for key in ("g_local", "latitude_deg", "height_m", "full_scale"):
        if key in attrs:
            opt[key] = _attr_float(attrs[key], fail, key)
    if "latitude_deg" in opt and not -90 <= opt["latitude_deg"] <= 90:
        raise fail("latitude_deg", f"must lie in [-90, 90], got {opt['latitude_deg']}")
    g_local = resolve_g_local(opt.get("g_local"), opt.get("latitude_deg"), opt.get("height_m"))
    if raw.dtype.kind == "b":
        raise fail("raw", "must be numeric, found booleans")
    raw_dtype = raw.dtype.name if raw.dtype.name in RAW_DTYPES else None
    extra = {
        k: (_attr_str(v) if _attr_str(v) is not None else np.asarray(v).tolist())
        for k, v in attrs.items()
        if k not in (*_REQUIRED_ATTRS, "B_D", "scale_sign", "temperature_c")
    }
    return Recording(
        name=name,
        sensor_id=sensor_id,
        sample_rate_hz=rate,
        raw_units=raw_units,
        time=time,
        raw=raw,
        temperature=temperature,
        pose=pose,
        reference=reference,
        b_d=b_d,
        g_local=g_local,
        scale_sign=sign,
        source=str(path),
        attitude=attitude,
        full_scale=opt.get("full_scale"),
        attrs=extra,
        raw_dtype=raw_dtype,
    )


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
    import h5py

    p = Path(path)
    if not p.exists():
        raise RecordingError("no such file", file=p)
    if p.is_dir():
        raise RecordingError("is a folder, not a recording file", file=p)
    try:
        fh = h5py.File(p, "r")
    except (OSError, ValueError) as exc:
        text = str(exc)
        if p.is_file() and p.stat().st_size == 0:
            msg = "is empty (0 bytes), not a readable HDF5 file"
        elif "truncated" in text:
            msg = "is truncated: not a readable HDF5 file (an interrupted copy or write?)"
        elif "signature" in text:
            msg = "is not a readable HDF5 file (no HDF5 signature; a CSV file needs a .csv suffix)"
        else:
            msg = f"is not a readable HDF5 file ({text.split('(')[0].strip() or 'OSError'})"
        raise RecordingError(msg, file=p) from None
    with fh:
        try:
            recs = fh.get("recordings")
            if recs is None or not isinstance(recs, h5py.Group):
                raise RecordingError("has no /recordings group", file=p)
            names = list(recs.keys())
            if not names:
                raise RecordingError("has no recordings in /recordings", file=p)
            out = []
            for name in names:
                group = recs[name]
                if not isinstance(group, h5py.Group):
                    raise RecordingError("must be a group", file=p, recording=_printable(name))
                out.append(_read_group(p, name, group))
        except (OSError, KeyError, RuntimeError) as exc:  # truncated or corrupt internals
            raise RecordingError(
                f"is damaged or truncated ({exc.__class__.__name__})", file=p
            ) from None
    return tuple(out)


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
