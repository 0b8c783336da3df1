"""The contract's rules for one recording (section 1), written once, in one order.

A recording is checked in two kinds of steps, interleaved in a fixed order:
rules on its metadata (attributes, and the type and shape of each sample
array) and rules on its samples (NaN, time order, pose labels, integer
range). The sample rules look only at :class:`SampleStats`, a reduction
that is fed the samples chunk by chunk, so a recording held in memory (one
chunk) and one read from a file in chunks meet the same rules in the same
order and fail with the same message: :func:`check_recording` walks the
rules and raises the first one broken.

:class:`~calibfit.core.recording.Recording` calls it on its arrays; the
chunked reader (:mod:`calibfit.io.chunks`) calls it on the file's metadata
first (the sample rules then wait, see :func:`check_metadata`) and again
after each chunk.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.gravity import STANDARD_GRAVITY
from calibfit.core.sample_stats import MAX_POSE_LABEL, MAX_TEMPERATURE_C, SampleStats
from calibfit.core.sensor import SENSORS, Sensor

__all__ = [
    "FIELD_UT_RANGE",
    "NAME_PATTERN",
    "RAW_DTYPES",
    "UNIT_TOLERANCE",
    "ArraySpec",
    "RecordingHeader",
    "RecordingIdentity",
    "RecordingSpec",
    "SampleStats",
    "check_metadata",
    "check_recording",
]

#: Allowed recording names (contract section 1).
NAME_PATTERN = re.compile(r"\A[A-Za-z0-9_.\-]+\Z")  # \Z: no trailing newline
#: How far a reference row may be from unit length (relative).
UNIT_TOLERANCE = 1e-3
#: Magnetic-field magnitudes (µT) a magnetometer recording may give: Earth's field is
#: 22–67 µT; a coil or a shielded room may give more or less, but not outside this.
FIELD_UT_RANGE = (0.1, 1000.0)
#: Storage types of ``raw`` that a file may declare (``raw_dtype``).
RAW_DTYPES = ("int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
              "float16", "float32", "float64")  # fmt: skip


@dataclass(frozen=True)
class ArraySpec:
    """What the metadata rules see of a sample array: its type and shape.

    Attributes
    ----------
    dtype : numpy.dtype
    shape : tuple of int
    """

    dtype: np.dtype[Any]
    shape: tuple[int, ...]

    @classmethod
    def of(cls, a: Any) -> ArraySpec:
        """The spec of an array or of an h5py dataset (anything with dtype and shape)."""
        return cls(np.dtype(a.dtype), tuple(int(k) for k in a.shape))


@dataclass(frozen=True)
class RecordingSpec:
    """A recording as declared, before any check.

    The metadata values are as given (a file's attributes, a constructor's
    arguments); the sample arrays are described by their :class:`ArraySpec`.
    ``reference`` is small and read whole.
    """

    name: object
    sensor_id: object
    sample_rate_hz: object
    raw_units: object
    time: ArraySpec
    raw: ArraySpec
    temperature: ArraySpec | None = None
    pose: ArraySpec | None = None
    reference: object = None
    b_d: object = 0.0
    g_local: object = STANDARD_GRAVITY
    scale_sign: object = -1.0
    attitude: ArraySpec | None = None
    full_scale: object = None
    raw_dtype: object = None
    attrs: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""
    sensor: str = "accelerometer"

    def integer_raw_dtype(self) -> np.dtype[Any] | None:
        """The declared ``raw_dtype`` when it is a known integer type (its range is a rule)."""
        if self.raw_dtype is None or str(self.raw_dtype) not in RAW_DTYPES:
            return None
        dt = np.dtype(str(self.raw_dtype))
        return dt if dt.kind in "iu" else None


class RecordingIdentity:
    """What a recording and its header both say of themselves: the name in messages.

    Needs ``name``, ``source``, ``reference`` and ``sensor`` attributes.
    """

    name: str
    source: str
    reference: NDArray[np.float64] | None
    sensor: str

    @property
    def kind(self) -> Sensor:
        """The :class:`~calibfit.core.sensor.Sensor` of ``sensor``."""
        return SENSORS[self.sensor]

    @property
    def has_reference(self) -> bool:
        """True when orientation is known (``pose`` with ``reference``)."""
        return self.reference is not None

    @property
    def label(self) -> str:
        """``file: recording 'name'``, for messages."""
        rec = f"recording '{self.name}'"
        return f"{self.source}: {rec}" if self.source else rec


@dataclass(frozen=True)
class RecordingHeader(RecordingIdentity):
    """A recording's checked metadata, without its samples.

    Attributes
    ----------
    name, sensor_id, raw_units, source : str
    sample_rate_hz : float
    n_samples : int
    reference : ndarray, shape (P, 3), or None
    b_d, scale_sign : ndarray, shape (3,)
    g_local : float
    full_scale : float or None
    raw_dtype : str or None
    attrs : mapping
    has_temperature, has_pose, has_attitude : bool
        Which optional sample arrays the recording has.
    sensor : str
        Which triad ``raw`` holds (``'accelerometer'``, ``'gyroscope'``,
        ``'magnetometer'``: the recording's ``raw``, ``gyro`` or ``mag``).
        For a gyroscope ``reference`` holds the table rates (rad/s) and
        ``g_local`` is 1; for a magnetometer ``g_local`` is the field's
        magnitude in µT (see :mod:`calibfit.core.sensor`).
    """

    name: str
    sensor_id: str
    sample_rate_hz: float
    raw_units: str
    n_samples: int
    reference: NDArray[np.float64] | None
    b_d: NDArray[np.float64]
    g_local: float
    scale_sign: NDArray[np.float64]
    full_scale: float | None
    raw_dtype: str | None
    attrs: Mapping[str, Any]
    source: str
    has_temperature: bool
    has_pose: bool
    has_attitude: bool
    sensor: str = "accelerometer"



# ----------------------------------------------------------------------------- the walk
def _float_array(value: Any, fail: Callable[[str, str], RecordingError],
                 fld: str) -> NDArray[np.float64]:
    arr = np.asarray(value)
    _numeric(ArraySpec.of(arr), fail, fld)
    return np.array(arr, dtype=np.float64)


def _numeric(spec: ArraySpec, fail: Callable[[str, str], RecordingError], fld: str) -> None:
    if spec.dtype.kind not in "biuf":
        raise fail(fld, f"must be numeric, found dtype {spec.dtype}")
    if spec.dtype.kind == "b":
        raise fail(fld, "must be numeric, found booleans")


def _scalar(value: Any, fail: Callable[[str, str], RecordingError], fld: str) -> float:
    """``value`` as one float (NaN and inf pass through for the caller to judge)."""
    if isinstance(value, str | bytes):
        raise fail(fld, f"must be a number, got {value!r}")
    arr = _float_array(value, fail, fld)
    if arr.size != 1:
        raise fail(fld, f"must be one number, got shape {list(arr.shape)}")
    return float(arr.reshape(()))


def _ro(a: NDArray[Any]) -> NDArray[Any]:
    a.setflags(write=False)
    return a


class _Walk:
    """One pass over the rules in their order; ``stats`` None passes over the sample rules."""

    def __init__(self, spec: RecordingSpec, stats: SampleStats | None) -> None:
        self.spec, self.stats = spec, stats
        self.skipped = False  # a sample rule was passed over (stats None)
        self.n = 0
        self.ref: NDArray[np.float64] | None = None
        self.rate = 0.0
        self.b_d = self.sign = np.zeros(3)
        self.g_local = STANDARD_GRAVITY
        self.full_scale: float | None = None
        self.raw_dtype: str | None = None
        self.kind = SENSORS.get(str(spec.sensor), SENSORS["accelerometer"])
        self.raw_name = self.kind.dataset  # 'raw', 'gyro' or 'mag', for messages

    def fail(self, fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=self.spec.source or None, recording=str(self.spec.name),
                              field=fld)

    def samples(self) -> SampleStats | None:
        if self.stats is None:
            self.skipped = True
        return self.stats

    def run(self) -> RecordingHeader:
        for step in (self._identity, self._time, self._raw, self._temperature, self._reference,
                     self._pose, self._offsets, self._attitude, self._limits):
            step()
        s = self.spec
        return RecordingHeader(
            name=str(s.name), sensor_id=str(s.sensor_id), sample_rate_hz=self.rate,
            raw_units=str(s.raw_units), n_samples=self.n, reference=self.ref, b_d=self.b_d,
            g_local=self.g_local, scale_sign=self.sign, full_scale=self.full_scale,
            raw_dtype=self.raw_dtype, attrs=MappingProxyType(dict(s.attrs)), source=s.source,
            has_temperature=s.temperature is not None, has_pose=s.pose is not None,
            has_attitude=s.attitude is not None, sensor=self.kind.name)

    def _identity(self) -> None:
        s = self.spec
        if not isinstance(s.name, str) or not NAME_PATTERN.match(s.name):
            raise RecordingError("must be letters, digits, '_', '-' or '.'",
                                 file=s.source or None, recording=ascii(s.name)[1:-1]
                                 if isinstance(s.name, str) else repr(s.name), field="name")
        if str(s.sensor) not in SENSORS:
            raise self.fail("sensor", f"must be one of {', '.join(SENSORS)}, got {s.sensor!r}")
        for key, shown in (("sensor_id", "sensor_id"), ("raw_units", self.kind.units_attr)):
            if not isinstance(getattr(s, key), str) or not getattr(s, key):
                raise self.fail(shown, "must be a non-empty string")
        rate = _scalar(s.sample_rate_hz, self.fail, "sample_rate_hz")
        if not np.isfinite(rate) or rate <= 0:
            raise self.fail("sample_rate_hz", f"must be a positive number, got {s.sample_rate_hz}")
        self.rate = rate

    def _time(self) -> None:
        spec = self.spec.time
        _numeric(spec, self.fail, "time")
        if len(spec.shape) != 1:
            raise self.fail("time", f"must have shape [N], got {list(spec.shape)}")
        self.n = spec.shape[0]
        if self.n == 0:
            raise self.fail("time", "is empty: the recording has no samples")
        st = self.samples()
        if st is not None and st.time_nonfinite:
            raise self.fail("time", f"has {st.time_nonfinite} NaN or infinite value(s)")
        if st is not None and st.time_back is not None:
            i, a, b = st.time_back
            raise self.fail("time", f"is not strictly increasing (sample {i + 1}: {b!r} after "
                            f"{a!r})")

    def _raw(self) -> None:
        spec, n, raw = self.spec.raw, self.n, self.raw_name
        _numeric(spec, self.fail, raw)
        if spec.shape != (n, 3):
            raise self.fail(raw, f"must have shape [{n}, 3], got {list(spec.shape)}")
        st = self.samples()
        if st is not None and st.raw_nonfinite:
            raise self.fail(raw, f"has {st.raw_nonfinite} NaN or infinite value(s)")
        if st is not None and st.raw_inexact:
            raise self.fail(raw, "has integers beyond ±2^53, which float64 (the fit's "
                            "arithmetic) cannot hold exactly; B_D is subtracted in float64 "
                            "too, so it does not help: store V − B_D (with B_D = 0) or a "
                            "narrower type")

    def _temperature(self) -> None:
        spec, n = self.spec.temperature, self.n
        if spec is None:
            return
        _numeric(spec, self.fail, "temperature")
        if spec.shape not in ((), (n,)):
            raise self.fail("temperature", f"must have shape [{n}], got {list(spec.shape)}")
        st = self.samples()
        if st is not None and st.temperature_nonfinite:
            raise self.fail("temperature", "has NaN or infinite values")
        if st is not None and st.temperature_cold:
            raise self.fail("temperature", "is below absolute zero: is it in °C?")
        if st is not None and st.temperature_hot:
            raise self.fail("temperature", f"is above {MAX_TEMPERATURE_C:g} °C: not a "
                            "temperature a sensor is calibrated at (is it in °C?)")

    @property
    def ref_name(self) -> str:
        """The reference dataset's name: ``rate_reference`` for a gyroscope."""
        return "rate_reference" if self.kind.name == "gyroscope" else "reference"

    def _reference(self) -> None:
        if self.spec.reference is None:
            return
        name = self.ref_name
        ref = _float_array(self.spec.reference, self.fail, name)
        if ref.ndim != 2 or ref.shape[1] != 3 or ref.shape[0] == 0:
            raise self.fail(name, f"must have shape [P, 3], got {list(ref.shape)}")
        if not np.all(np.isfinite(ref)):
            raise self.fail(name, "has NaN or infinite values")
        if self.kind.name == "gyroscope":  # table rates in rad/s, any magnitude (0 included)
            if np.any(np.abs(ref) > 1e3):
                raise self.fail(name, "has rates above 1000 rad/s: is it in rad/s?")
            self.ref = _ro(ref)
            return
        norms = np.linalg.norm(ref, axis=1)
        bad = np.flatnonzero(np.abs(norms - 1.0) > UNIT_TOLERANCE)
        if bad.size:
            raise self.fail("reference", f"row {int(bad[0])} has length {norms[bad[0]]:.6g}, "
                            "not a unit vector (reference is in units of g)")
        self.ref = _ro(ref)

    def _pose(self) -> None:
        spec, n, ref = self.spec.pose, self.n, self.ref
        if spec is None:
            if ref is not None:
                raise self.fail(self.ref_name,
                                "needs a pose dataset to say which samples belong to which row")
            return
        if spec.shape != (n,):
            raise self.fail("pose", f"must have shape [{n}], got {list(spec.shape)}")
        if spec.dtype.kind not in "iuf":
            raise self.fail("pose", f"must hold integer labels, found dtype {spec.dtype}")
        st = self.samples()
        if st is None:
            return
        if st.pose_not_integer:
            raise self.fail("pose", "must hold integer labels")
        if st.pose_too_large:
            raise self.fail("pose", f"has labels above {MAX_POSE_LABEL} (2^31 − 1): labels "
                            "number the poses (0, 1, …), −1 while moving")
        if st.pose_below:
            raise self.fail("pose", "labels must be ≥ 0, or −1 while moving")
        if ref is not None and st.pose_max >= ref.shape[0]:
            raise self.fail("pose", f"label {st.pose_max} has no {self.ref_name} row "
                            f"({self.ref_name} has {ref.shape[0]} rows)")

    def _field(self) -> float:
        """The field's magnitude (``g_local``), checked for the sensor."""
        kind = self.kind.name
        name = {"accelerometer": "g_local", "magnetometer": "field_ut"}.get(kind, "g_local")
        g = _scalar(self.spec.g_local, self.fail, name)
        if kind == "accelerometer" and (not np.isfinite(g) or not 9.7 < g < 9.9):
            raise self.fail(name, f"must be local gravity in m/s² (9.7 … 9.9), got {g}")
        lo, hi = FIELD_UT_RANGE
        if kind == "magnetometer" and (not np.isfinite(g) or not lo <= g <= hi):
            raise self.fail(name, f"must be the local field's magnitude in µT ({lo:g} … {hi:g}; "
                            f"Earth's is 22 … 67), got {g}")
        if kind == "gyroscope" and g != 1.0:
            raise self.fail(name, f"must be 1 for a gyroscope (the rates are in "
                            f"rate_reference), got {g}")
        return g

    def _offsets(self) -> None:
        k = self.kind
        bd = _float_array(self.spec.b_d, self.fail, k.attr("B_D"))
        if bd.ndim == 0:
            bd = np.full(3, float(bd))
        if bd.shape != (3,) or not np.all(np.isfinite(bd)):
            raise self.fail(k.attr("B_D"), "must be a finite number or 3 finite numbers")
        g = self._field()
        sign = _float_array(self.spec.scale_sign, self.fail, k.attr("scale_sign"))
        if sign.ndim == 0:
            sign = np.full(3, float(sign))
        if sign.shape != (3,) or not np.all(np.isin(sign, (-1.0, 1.0))):
            raise self.fail(k.attr("scale_sign"), "must be ±1, one value or three")
        self.b_d, self.g_local, self.sign = _ro(bd), g, _ro(sign)

    def _attitude(self) -> None:
        spec, n = self.spec.attitude, self.n
        if spec is None:
            return
        _numeric(spec, self.fail, "attitude")
        st = self.samples()
        if spec.shape != (n, 3, 3) or (st is not None and st.attitude_nonfinite):
            raise self.fail("attitude", f"must be finite with shape [{n}, 3, 3]")

    def _limits(self) -> None:
        s = self.spec
        if s.full_scale is not None:
            name = self.kind.attr("full_scale")
            fs = _scalar(s.full_scale, self.fail, name)
            if not np.isfinite(fs) or fs <= 0:
                raise self.fail(name, f"must be a positive number, got {s.full_scale!r}")
            self.full_scale = fs
        if s.raw_dtype is not None:
            if str(s.raw_dtype) not in RAW_DTYPES:
                raise self.fail("raw_dtype", f"must be one of {', '.join(RAW_DTYPES)}, "
                                f"got {s.raw_dtype!r}")
            dt = np.dtype(str(s.raw_dtype))
            st = self.samples() if dt.kind in "iu" else None
            if st is not None and st.raw_out_of_range():
                info = np.iinfo(dt)
                raise self.fail(self.raw_name, f"has values that are not {dt} integers "
                                f"({info.min} … {info.max})")
            self.raw_dtype = str(s.raw_dtype)


def check_recording(spec: RecordingSpec, stats: SampleStats) -> RecordingHeader:
    """Every rule, in order, over the metadata and the reduced samples.

    Parameters
    ----------
    spec : RecordingSpec
    stats : SampleStats
        Fed every sample of the recording (or those read so far: a problem
        found then is a problem of the whole recording, but its message,
        which may count, is only final once every chunk has been fed).

    Returns
    -------
    RecordingHeader

    Raises
    ------
    RecordingError
        The first rule broken, naming the file, the recording and the field.
    """
    with np.errstate(all="ignore"):
        return _Walk(spec, stats).run()


def check_metadata(spec: RecordingSpec) -> tuple[RecordingHeader | None, RecordingError | None,
                                                 bool]:
    """The rules that need no samples, in order, before any sample is read.

    Parameters
    ----------
    spec : RecordingSpec

    Returns
    -------
    header : RecordingHeader or None
        When no metadata rule is broken.
    error : RecordingError or None
        The first metadata rule broken.
    samples_first : bool
        A sample rule comes before that broken rule: the samples must be
        reduced (:class:`SampleStats`) and :func:`check_recording` asked,
        since one of them may be the first problem.
    """
    walk = _Walk(spec, None)
    try:
        with np.errstate(all="ignore"):
            return walk.run(), None, False
    except RecordingError as exc:
        return None, exc, walk.skipped
