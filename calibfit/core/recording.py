"""One continuous capture of an accelerometer: the in-memory form of a recording.

A :class:`Recording` is what the readers return (HDF5 or CSV) and what
``data_synth`` produces. It is validated when built, by the rules of
:mod:`calibfit.core.rules` over its arrays as one chunk (the chunked reader
applies the same rules chunk by chunk), so every later step can trust its
shapes and values.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.gravity import STANDARD_GRAVITY, normal_gravity
from calibfit.core.rules import (
    NAME_PATTERN,
    RAW_DTYPES,
    UNIT_TOLERANCE,
    ArraySpec,
    RecordingHeader,
    RecordingIdentity,
    RecordingSpec,
    SampleStats,
    check_recording,
)

__all__ = [
    "NAME_PATTERN",
    "RAW_DTYPES",
    "UNIT_TOLERANCE",
    "Recording",
    "RecordingHeader",
    "resolve_g_local",
    "saturated_mask",
    "saturated_samples",
]


_SAMPLE_ARRAYS = ("time", "raw", "temperature", "pose", "attitude")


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


@dataclass(frozen=True)
class Recording(RecordingIdentity):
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
    sensor : str
        Which triad ``raw`` holds: ``'accelerometer'`` (the file's ``raw``),
        ``'gyroscope'`` (``gyro``; ``reference`` then holds the table rates
        in rad/s and ``g_local`` is 1) or ``'magnetometer'`` (``mag``;
        ``g_local`` is the field's magnitude in µT). See
        :mod:`calibfit.core.sensor`.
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
    sensor: str = "accelerometer"

    def __post_init__(self) -> None:
        arrays = {k: None if getattr(self, k) is None else np.asarray(getattr(self, k))
                  for k in _SAMPLE_ARRAYS}
        spec = self._spec(arrays)
        stats = SampleStats(spec)
        stats.add(**arrays)  # the whole recording as one chunk
        header = check_recording(spec, stats)  # the contract's rules, in their one order
        self._keep(header, arrays)

    def _spec(self, arrays: Mapping[str, NDArray[Any] | None]) -> RecordingSpec:
        """What the rules of :mod:`calibfit.core.rules` check, from this recording's fields."""

        def spec_of(key: str) -> ArraySpec | None:
            a = arrays[key]
            return None if a is None else ArraySpec.of(a)

        return RecordingSpec(
            name=self.name, sensor_id=self.sensor_id, sample_rate_hz=self.sample_rate_hz,
            raw_units=self.raw_units, time=ArraySpec.of(arrays["time"]),
            raw=ArraySpec.of(arrays["raw"]), temperature=spec_of("temperature"),
            pose=spec_of("pose"), reference=self.reference, b_d=self.b_d, g_local=self.g_local,
            scale_sign=self.scale_sign, attitude=spec_of("attitude"), full_scale=self.full_scale,
            raw_dtype=self.raw_dtype, attrs=self.attrs, source=self.source, sensor=self.sensor)

    def _keep(self, header: RecordingHeader, arrays: Mapping[str, NDArray[Any] | None]) -> None:
        """Store the checked values: float64 (int64 labels) read-only copies."""
        set_ = object.__setattr__
        n = header.n_samples
        set_(self, "time", _ro(np.array(arrays["time"], dtype=np.float64)))
        set_(self, "raw", _ro(np.array(arrays["raw"], dtype=np.float64)))
        temp = arrays["temperature"]
        if temp is not None:
            temp = np.full(n, float(temp)) if temp.ndim == 0 else np.array(temp, np.float64)
            set_(self, "temperature", _ro(temp))
        if arrays["pose"] is not None:
            set_(self, "pose", _ro(arrays["pose"].astype(np.int64)))
        if arrays["attitude"] is not None:
            set_(self, "attitude", _ro(np.array(arrays["attitude"], dtype=np.float64)))
        for key in ("sample_rate_hz", "reference", "b_d", "g_local", "scale_sign", "full_scale",
                    "raw_dtype", "attrs"):
            set_(self, key, getattr(header, key))

    @property
    def header(self) -> RecordingHeader:
        """The checked metadata, without the samples (what a streamed recording also has)."""
        return RecordingHeader(
            name=self.name, sensor_id=self.sensor_id, sample_rate_hz=self.sample_rate_hz,
            raw_units=self.raw_units, n_samples=self.n_samples, reference=self.reference,
            b_d=self.b_d, g_local=self.g_local, scale_sign=self.scale_sign,
            full_scale=self.full_scale, raw_dtype=self.raw_dtype, attrs=self.attrs,
            source=self.source, has_temperature=self.temperature is not None,
            has_pose=self.pose is not None, has_attitude=self.attitude is not None,
            sensor=self.sensor)

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.time.shape[0])

    @property
    def saturated(self) -> NDArray[np.bool_]:
        """Per-sample mask, True where any axis is saturated (:func:`saturated_mask`)."""
        return saturated_mask(self)


def saturated_samples(raw: NDArray[np.float64], header: RecordingHeader, *,
                      per_axis: bool = False) -> NDArray[np.bool_]:
    """Which of these samples sit at the sensor's limits (one chunk or a whole recording).

    An axis value counts as saturated when

    - ``full_scale`` is given and ``|V − B_D| ≥ full_scale``, or
    - ``raw_dtype`` is an integer type and ``V`` equals its minimum or
      maximum (a clipped register: −32768 or 32767 for int16, 0 or 65535
      for uint16, …).

    Without either, nothing is saturated. Fits leave these samples out, with
    a warning.

    Parameters
    ----------
    raw : ndarray, shape (n, 3)
        Raw samples of the recording described by ``header``.
    header : RecordingHeader
    per_axis : bool
        Return the (n, 3) mask per axis instead of the (n,) mask "any axis".

    Returns
    -------
    ndarray of bool, shape (n,) or (n, 3)
    """
    integer = header.raw_dtype is not None and np.dtype(header.raw_dtype).kind in "iu"
    shape = raw.shape if per_axis else raw.shape[:1]
    if header.full_scale is None and not integer:
        return np.zeros(shape, dtype=bool)
    if raw.size:  # most chunks hold no saturated sample: rule that out from the extremes
        lo, hi = float(raw.min()), float(raw.max())
        bd = np.asarray(header.b_d, dtype=float)
        clear = header.full_scale is None or (hi - float(bd.min()) < header.full_scale
                                              and float(bd.max()) - lo < header.full_scale)
        if integer:
            info = np.iinfo(np.dtype(header.raw_dtype))
            clear = clear and info.min < lo and hi < info.max
        if clear:
            return np.zeros(shape, dtype=bool)
    mask = np.zeros(raw.shape, dtype=bool)
    if header.full_scale is not None:
        mask |= np.abs(raw - header.b_d) >= header.full_scale
    if integer:
        info = np.iinfo(np.dtype(header.raw_dtype))
        mask |= (raw <= info.min) | (raw >= info.max)
    return mask if per_axis else mask.any(axis=1)


def saturated_mask(rec: Recording, *, per_axis: bool = False) -> NDArray[np.bool_]:
    """Which samples of ``rec`` sit at the sensor's limits (:func:`saturated_samples`).

    Parameters
    ----------
    rec : Recording
    per_axis : bool
        Return the (N, 3) mask per axis instead of the (N,) mask "any axis".

    Returns
    -------
    ndarray of bool, shape (N,) or (N, 3)
    """
    return saturated_samples(rec.raw, rec.header, per_axis=per_axis)
