"""One continuous capture of an accelerometer: the in-memory form of a recording.

A :class:`Recording` is what the readers return (HDF5 or CSV) and what
``data_synth`` produces. It is validated when built, so every later step can
trust its shapes and values.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.gravity import STANDARD_GRAVITY, normal_gravity

__all__ = [
    "NAME_PATTERN",
    "RAW_DTYPES",
    "UNIT_TOLERANCE",
    "Recording",
    "resolve_g_local",
    "saturated_mask",
]

#: Allowed recording names (contract section 1).
NAME_PATTERN = re.compile(r"\A[A-Za-z0-9_.\-]+\Z")  # \Z: no trailing newline
#: How far a reference row may be from unit length (relative).
UNIT_TOLERANCE = 1e-3
#: Storage types of ``raw`` that a file may declare (``raw_dtype``).
RAW_DTYPES = ("int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
              "float16", "float32", "float64")  # fmt: skip


def resolve_g_local(
    g_local: float | None, latitude_deg: float | None, height_m: float | None
) -> float:
    """Local gravity by the contract's rule: attribute, else site, else standard.

    Parameters
    ----------
    g_local, latitude_deg, height_m
        Recording attributes, None when absent.

    Returns
    -------
    float
        m/s².
    """
    if g_local is not None:
        return float(g_local)
    if latitude_deg is not None:
        return normal_gravity(float(latitude_deg), float(height_m or 0.0))
    return STANDARD_GRAVITY


def _ro(a: NDArray[Any]) -> NDArray[Any]:
    a.setflags(write=False)
    return a


def _float_array(value: Any, fail: Any, fld: str) -> NDArray[np.float64]:
    """``value`` as a float64 array, or a RecordingError naming ``fld``."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        raise fail(fld, f"must be numeric, found dtype {arr.dtype}")
    if arr.dtype.kind == "b":
        raise fail(fld, "must be numeric, found booleans")
    return np.array(arr, dtype=np.float64)


def _scalar(value: Any, fail: Any, fld: str) -> float:
    """``value`` as one float (NaN and inf pass through for the caller to judge)."""
    if isinstance(value, str | bytes):
        raise fail(fld, f"must be a number, got {value!r}")
    arr = _float_array(value, fail, fld)
    if arr.size != 1:
        raise fail(fld, f"must be one number, got shape {list(arr.shape)}")
    return float(arr.reshape(()))


@dataclass(frozen=True)
class Recording:
    """One recording: raw samples with their time, temperature and poses.

    Parameters
    ----------
    name : str
        Letters, digits, ``_``, ``-``, ``.``.
    sensor_id : str
    sample_rate_hz : float
        Nominal rate.
    raw_units : str
    time : ndarray, shape (N,)
        Seconds, strictly increasing.
    raw : ndarray, shape (N, 3)
        Raw output ``V`` (stored as float64).
    temperature : ndarray, shape (N,), optional
        Sensor temperature per sample, °C (a constant ``temperature_c``
        attribute is broadcast to this).
    pose : ndarray of int, shape (N,), optional
        Pose label per sample, −1 while moving.
    reference : ndarray, shape (P, 3), optional
        Specific force of pose p in the platform frame, in g (unit vectors).
    b_d : ndarray, shape (3,)
        Fixed device offset.
    g_local : float
        Local gravity, m/s².
    scale_sign : ndarray, shape (3,)
        ±1: the sign of ``S`` when orientation is unknown.
    source : str
        The file it came from ('' for in-memory recordings).
    attitude : ndarray, shape (N, 3, 3), optional
        Orientation matrix per sample in the seed's sense: ``C`` takes a
        North-East-Down vector into the platform frame (``A = C·f_NED``), so
        ``f_NED = Cᵀ·A``. A contract extension used by the navigation check.
    full_scale : float, optional
        Saturation limit in raw units (a contract extension): an axis is
        saturated where ``|V − B_D| ≥ full_scale``. See :func:`saturated_mask`.
    raw_dtype : str, optional
        The type the file stored ``raw`` in (one of :data:`RAW_DTYPES`), so
        that values at an integer type's extremes count as saturated.
    attrs : mapping
        Any other attributes, kept for provenance.
    """

    name: str
    sensor_id: str
    sample_rate_hz: float
    raw_units: str
    time: NDArray[np.float64]
    raw: NDArray[np.float64]
    temperature: NDArray[np.float64] | None = None
    pose: NDArray[np.int64] | None = None
    reference: NDArray[np.float64] | None = None
    b_d: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    g_local: float = STANDARD_GRAVITY
    scale_sign: NDArray[np.float64] = field(default_factory=lambda: -np.ones(3))
    source: str = ""
    attitude: NDArray[np.float64] | None = None
    full_scale: float | None = None
    attrs: Mapping[str, Any] = field(default_factory=dict)
    raw_dtype: str | None = None

    def __post_init__(self) -> None:
        with np.errstate(all="ignore"):  # huge values are judged below, not warned about
            self._check()

    def _check(self) -> None:  # one check per contract rule
        def fail(fld: str, msg: str) -> RecordingError:
            return RecordingError(msg, file=self.source or None, recording=self.name, field=fld)

        set_ = object.__setattr__
        if not isinstance(self.name, str) or not NAME_PATTERN.match(self.name):
            raise RecordingError("must be letters, digits, '_', '-' or '.'",
                                 file=self.source or None, recording=ascii(self.name)[1:-1]
                                 if isinstance(self.name, str) else repr(self.name),
                                 field="name")
        for key in ("sensor_id", "raw_units"):
            if not isinstance(getattr(self, key), str) or not getattr(self, key):
                raise fail(key, "must be a non-empty string")
        rate = _scalar(self.sample_rate_hz, fail, "sample_rate_hz")
        if not np.isfinite(rate) or rate <= 0:
            raise fail("sample_rate_hz", f"must be a positive number, got {self.sample_rate_hz}")
        set_(self, "sample_rate_hz", rate)

        time = _float_array(self.time, fail, "time")
        if time.ndim != 1:
            raise fail("time", f"must have shape [N], got {list(time.shape)}")
        n = time.shape[0]
        if n == 0:
            raise fail("time", "is empty: the recording has no samples")
        if not np.all(np.isfinite(time)):
            raise fail("time", f"has {int(np.sum(~np.isfinite(time)))} NaN or infinite value(s)")
        dt = np.diff(time)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0))
            raise fail("time", f"is not strictly increasing (sample {i + 1}: "
                       f"{float(time[i + 1])!r} after {float(time[i])!r})")
        set_(self, "time", _ro(time))

        raw = _float_array(self.raw, fail, "raw")
        if raw.shape != (n, 3):
            raise fail("raw", f"must have shape [{n}, 3], got {list(raw.shape)}")
        if not np.all(np.isfinite(raw)):
            raise fail("raw", f"has {int(np.sum(~np.isfinite(raw)))} NaN or infinite value(s)")
        set_(self, "raw", _ro(raw))

        if self.temperature is not None:
            temp = _float_array(self.temperature, fail, "temperature")
            if temp.ndim == 0:
                temp = np.full(n, float(temp))
            if temp.shape != (n,):
                raise fail("temperature", f"must have shape [{n}], got {list(temp.shape)}")
            if not np.all(np.isfinite(temp)):
                raise fail("temperature", "has NaN or infinite values")
            if np.any(temp < -273.15):
                raise fail("temperature", "is below absolute zero: is it in °C?")
            set_(self, "temperature", _ro(temp))

        ref = None
        if self.reference is not None:
            ref = _float_array(self.reference, fail, "reference")
            if ref.ndim != 2 or ref.shape[1] != 3 or ref.shape[0] == 0:
                raise fail("reference", f"must have shape [P, 3], got {list(ref.shape)}")
            if not np.all(np.isfinite(ref)):
                raise fail("reference", "has NaN or infinite values")
            norms = np.linalg.norm(ref, axis=1)
            bad = np.flatnonzero(np.abs(norms - 1.0) > UNIT_TOLERANCE)
            if bad.size:
                raise fail(
                    "reference",
                    f"row {int(bad[0])} has length {norms[bad[0]]:.6g}, not a unit vector "
                    "(reference is in units of g)",
                )
            set_(self, "reference", _ro(ref))

        if self.pose is not None:
            pose_f = np.asarray(self.pose)
            if pose_f.shape != (n,):
                raise fail("pose", f"must have shape [{n}], got {list(pose_f.shape)}")
            if pose_f.dtype.kind not in "iuf":
                raise fail("pose", f"must hold integer labels, found dtype {pose_f.dtype}")
            if pose_f.dtype.kind == "f":
                if not np.all(np.isfinite(pose_f)) or np.any(pose_f != np.round(pose_f)):
                    raise fail("pose", "must hold integer labels")
            pose = pose_f.astype(np.int64)
            if np.any(pose < -1):
                raise fail("pose", "labels must be ≥ 0, or −1 while moving")
            if ref is not None and pose.max(initial=-1) >= ref.shape[0]:
                raise fail(
                    "pose",
                    f"label {int(pose.max())} has no reference row (reference has "
                    f"{ref.shape[0]} rows)",
                )
            set_(self, "pose", _ro(pose))
        elif ref is not None:
            raise fail("reference", "needs a pose dataset to say which samples belong to which row")

        bd = _float_array(self.b_d, fail, "B_D")
        if bd.ndim == 0:
            bd = np.full(3, float(bd))
        if bd.shape != (3,) or not np.all(np.isfinite(bd)):
            raise fail("B_D", "must be a finite number or 3 finite numbers")
        set_(self, "b_d", _ro(bd))

        g = _scalar(self.g_local, fail, "g_local")
        if not np.isfinite(g) or not 9.7 < g < 9.9:
            raise fail("g_local", f"must be local gravity in m/s² (9.7 … 9.9), got {g}")
        set_(self, "g_local", g)

        sign = _float_array(self.scale_sign, fail, "scale_sign")
        if sign.ndim == 0:
            sign = np.full(3, float(sign))
        if sign.shape != (3,) or not np.all(np.isin(sign, (-1.0, 1.0))):
            raise fail("scale_sign", "must be ±1, one value or three")
        set_(self, "scale_sign", _ro(sign))

        if self.attitude is not None:
            att = _float_array(self.attitude, fail, "attitude")
            if att.shape != (n, 3, 3) or not np.all(np.isfinite(att)):
                raise fail("attitude", f"must be finite with shape [{n}, 3, 3]")
            set_(self, "attitude", _ro(att))

        if self.full_scale is not None:
            fs = _scalar(self.full_scale, fail, "full_scale")
            if not np.isfinite(fs) or fs <= 0:
                raise fail("full_scale", f"must be a positive number, got {self.full_scale!r}")
            set_(self, "full_scale", fs)
        if self.raw_dtype is not None:
            if str(self.raw_dtype) not in RAW_DTYPES:
                raise fail("raw_dtype", f"must be one of {', '.join(RAW_DTYPES)}, "
                           f"got {self.raw_dtype!r}")
            set_(self, "raw_dtype", str(self.raw_dtype))
            dt = np.dtype(self.raw_dtype)
            if dt.kind in "iu":
                info = np.iinfo(dt)
                if np.any(raw != np.round(raw)) or raw.min() < info.min or raw.max() > info.max:
                    raise fail("raw", f"has values that are not {dt} integers "
                               f"({info.min} … {info.max})")
        set_(self, "attrs", MappingProxyType(dict(self.attrs)))

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.time.shape[0])

    @property
    def saturated(self) -> NDArray[np.bool_]:
        """Per-sample mask, True where any axis is saturated (:func:`saturated_mask`)."""
        return saturated_mask(self)

    @property
    def has_reference(self) -> bool:
        """True when orientation is known (``pose`` with ``reference``)."""
        return self.reference is not None

    @property
    def label(self) -> str:
        """``file: recording 'name'``, for messages."""
        rec = f"recording '{self.name}'"
        return f"{self.source}: {rec}" if self.source else rec


def saturated_mask(rec: Recording, *, per_axis: bool = False) -> NDArray[np.bool_]:
    """Which samples of ``rec`` sit at the sensor's limits.

    An axis value counts as saturated when

    - ``full_scale`` is given and ``|V − B_D| ≥ full_scale``, or
    - ``raw_dtype`` is an integer type and ``V`` equals its minimum or
      maximum (a clipped register: −32768 or 32767 for int16, 0 or 65535
      for uint16, …).

    Without either, nothing is saturated. Fits leave these samples out, with
    a warning.

    Parameters
    ----------
    rec : Recording
    per_axis : bool
        Return the (N, 3) mask per axis instead of the (N,) mask "any axis".

    Returns
    -------
    ndarray of bool, shape (N,) or (N, 3)
    """
    mask = np.zeros(rec.raw.shape, dtype=bool)
    if rec.full_scale is not None:
        mask |= np.abs(rec.raw - rec.b_d) >= rec.full_scale
    if rec.raw_dtype is not None and np.dtype(rec.raw_dtype).kind in "iu":
        info = np.iinfo(np.dtype(rec.raw_dtype))
        mask |= (rec.raw <= info.min) | (rec.raw >= info.max)
    return mask if per_axis else mask.any(axis=1)
