"""The reduction of a recording's samples that the contract's sample rules read.

Counts of non-finite values, the first time that does not increase, the
extremes of labels and raw values: exact reductions, fed chunk by chunk, so
one chunk or many give the same numbers (:mod:`calibfit.core.rules`).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = ["EXACT_INTEGER", "MAX_POSE_LABEL", "MAX_TEMPERATURE_C", "SampleStats"]

#: The largest integer magnitude below which float64 holds every integer exactly (2⁵³).
EXACT_INTEGER = 2**53
#: The largest pose label (int32, as ``apply`` and the HDF5 writer store labels).
MAX_POSE_LABEL = 2**31 - 1
#: The hottest temperature a recording may carry, °C (a calibration never sees more).
MAX_TEMPERATURE_C = 1000.0


class _DeclaresRawType(Protocol):
    def integer_raw_dtype(self) -> np.dtype[Any] | None: ...


class SampleStats:
    """What the sample rules need, reduced over a recording's chunks in order.

    Counts of non-finite values, the first time that does not increase
    (across chunk boundaries too), the extremes of pose labels and of raw
    values: everything is exact, so one chunk or many give the same numbers.

    Parameters
    ----------
    spec : RecordingSpec
        For the declared integer type of ``raw`` (whose range is checked):
        anything with ``integer_raw_dtype()``.

    Attributes
    ----------
    n : int
        Samples of ``time`` seen.
    time_nonfinite, raw_nonfinite : int
        NaN or infinite values.
    time_back : (int, float, float) or None
        The first sample ``i`` with ``time[i + 1] ≤ time[i]``, and the two times.
    temperature_nonfinite, temperature_cold, temperature_hot : bool
        A NaN or infinite temperature; one below absolute zero; one above
        :data:`MAX_TEMPERATURE_C`.
    raw_inexact : bool
        A stored integer beyond ±:data:`EXACT_INTEGER`, which float64 cannot hold exactly.
    pose_not_integer, pose_below, pose_too_large : bool
        A label that is not an integer; one below −1; one above :data:`MAX_POSE_LABEL`.
    pose_max : int
        The largest label (−1 when none).
    attitude_nonfinite : bool
    raw_not_integer : bool
        A raw value that is not an integer (when an integer type is declared).
    raw_min, raw_max : numpy.float64 or None
        Their extremes (when the stored type does not fit in the declared one).
    """

    def __init__(self, spec: _DeclaresRawType) -> None:
        self.int_dtype = spec.integer_raw_dtype()
        self.n = 0
        self.time_nonfinite = 0
        self.time_back: tuple[int, float, float] | None = None  # (i, time[i], time[i + 1])
        self._last_t: float | None = None
        self.raw_nonfinite = 0
        self.raw_not_integer = False
        self.raw_min: np.float64 | None = None
        self.raw_max: np.float64 | None = None
        self.temperature_nonfinite = False
        self.temperature_cold = False
        self.temperature_hot = False
        self.raw_inexact = False
        self.pose_not_integer = False
        self.pose_below = False
        self.pose_too_large = False
        self.pose_max = -1
        self.attitude_nonfinite = False

    def add(self, time: NDArray[Any] | None = None, raw: NDArray[Any] | None = None,
            temperature: NDArray[Any] | None = None, pose: NDArray[Any] | None = None,
            attitude: NDArray[Any] | None = None) -> None:
        """Reduce the next chunk (arrays as stored; arrays that break a type rule are skipped)."""
        with np.errstate(all="ignore"):
            if time is not None and time.dtype.kind in "biuf" and time.ndim == 1:
                self._time(time.astype(np.float64, copy=False))
            if raw is not None and raw.dtype.kind in "biuf":
                self._raw(raw)
            if temperature is not None and temperature.dtype.kind in "biuf":
                t = temperature.astype(np.float64, copy=False)
                self.temperature_nonfinite |= not bool(np.all(np.isfinite(t)))
                self.temperature_cold |= bool(np.any(t < -273.15))
                self.temperature_hot |= bool(np.any(t > MAX_TEMPERATURE_C))
            if pose is not None and pose.dtype.kind in "iuf":
                self._pose(pose)
            if attitude is not None and attitude.dtype.kind in "biuf":
                self.attitude_nonfinite |= not bool(np.all(np.isfinite(attitude)))

    def _time(self, t: NDArray[np.float64]) -> None:
        self.time_nonfinite += int(np.sum(~np.isfinite(t)))
        if self.time_back is None and t.size:
            if self._last_t is not None and t[0] - self._last_t <= 0:  # np.diff's arithmetic
                self.time_back = (self.n - 1, self._last_t, float(t[0]))
            else:
                bad = np.diff(t) <= 0
                if bad.any():
                    k = int(np.argmax(bad))
                    self.time_back = (self.n + k, float(t[k]), float(t[k + 1]))
        if t.size:
            self._last_t = float(t[-1])
        self.n += int(t.size)

    def _raw(self, raw: NDArray[Any]) -> None:
        if raw.dtype.kind == "f":
            self.raw_nonfinite += int(np.sum(~np.isfinite(raw)))
        elif raw.dtype.kind in "iu" and raw.dtype.itemsize >= 8 and raw.size:  # exact compare
            self.raw_inexact |= bool(np.any(raw > EXACT_INTEGER)) or (
                raw.dtype.kind == "i" and bool(np.any(raw < -EXACT_INTEGER)))
        dt = self.int_dtype
        if dt is None or raw.size == 0:
            return
        if raw.dtype.kind in "iu" and np.can_cast(raw.dtype, dt, "safe"):
            return  # integers of the declared type or a narrower one: in range by construction
        r = raw.astype(np.float64, copy=False)
        if raw.dtype.kind not in "iu":
            self.raw_not_integer |= bool(np.any(r != np.round(r)))
        lo, hi = r.min(), r.max()
        self.raw_min = lo if self.raw_min is None else min(self.raw_min, lo)
        self.raw_max = hi if self.raw_max is None else max(self.raw_max, hi)

    def _pose(self, p: NDArray[Any]) -> None:
        if p.dtype.kind == "f" and (not np.all(np.isfinite(p)) or np.any(p != np.round(p))):
            self.pose_not_integer = True
            return
        if p.size and bool(p.max() > MAX_POSE_LABEL):  # compared as stored: 2^64 − 1 is not −1
            self.pose_too_large = True
            return
        labels = p.astype(np.int64)
        self.pose_below |= bool(np.any(labels < -1))
        if labels.size:
            self.pose_max = max(self.pose_max, int(labels.max()))

    def raw_out_of_range(self) -> bool:
        """Raw values that are not integers of the declared integer type."""
        dt = self.int_dtype
        if dt is None:
            return False
        info = np.iinfo(dt)
        return self.raw_not_integer or (
            self.raw_min is not None and bool(self.raw_min < info.min or self.raw_max > info.max))
