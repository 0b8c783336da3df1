"""The calibration result: what a contract coefficient file holds.

:class:`Calibration` is frozen and complete: it is built in one step by a fit
(or read from a file) and never half-filled. Its arrays are read-only.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar, Final, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.core import model
from calibfit.core.errors import ExtrapolationWarning
from calibfit.core.sensor import SENSORS

__all__ = ["FRAMES", "Calibration"]

Frame = Literal["reference", "sensor-x-xy", "accelerometer"]
#: The orientation frames of the contract: ``accelerometer`` (section 5) only for a
#: gyroscope or a magnetometer aligned to an accelerometer calibration.
FRAMES: Final = ("reference", "sensor-x-xy", "accelerometer")


def _frozen(a: ArrayLike, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    arr = np.array(a, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Calibration:
    """Calibration coefficients of one triad (accelerometer, gyroscope, magnetometer).

    Parameters
    ----------
    sensor_id : str
        The unit.
    raw_units : str
        Units of the raw output ``V``.
    frame : {'reference', 'sensor-x-xy', 'accelerometer'}
        Where the orientation came from (see the contract); ``'accelerometer'``:
        the platform frame of the accelerometer calibration named in ``fit``.
    b_d : array_like, shape (3,)
        The fixed device offset ``B_D``.
    terms : array_like, shape (12, 4)
        Thermal polynomial terms ``[C0, C1, C2, C3]`` of each coefficient in
        :data:`calibfit.core.model.COEFF_NAMES` order.
    std : array_like, shape (12, 4)
        One standard deviation per term.
    uncertainty_method : str
        ``'mcmc'``, ``'laplace'`` or ``'truth'`` (synthetic truth files).
    covariance : array_like, shape (48, 48), optional
        Covariance over :data:`calibfit.core.model.TERM_NAMES`.
    valid_temperature_c : tuple of float, optional
        Temperature range the fit saw; None when the data had no temperature.
    fit : mapping
        Diagnostics (JSON-serialisable).
    provenance : mapping
        calibfit version, inputs and their hashes, options, seed.
    sensor_type : str
        ``'accelerometer'`` (output m/s²), ``'gyroscope'`` (rad/s) or
        ``'magnetometer'`` (µT).
    """

    sensor_id: str
    raw_units: str
    frame: Frame
    b_d: NDArray[np.float64]
    terms: NDArray[np.float64]
    std: NDArray[np.float64]
    uncertainty_method: str
    covariance: NDArray[np.float64] | None = None
    valid_temperature_c: tuple[float, float] | None = None
    fit: Mapping[str, Any] = field(default_factory=dict)
    provenance: Mapping[str, Any] = field(default_factory=dict)
    sensor_type: str = "accelerometer"

    model_name: ClassVar[str] = "linear-misalignment-scale-bias"
    reference_temperature_c: ClassVar[float] = model.REFERENCE_TEMPERATURE_C

    def __post_init__(self) -> None:
        n = len(model.COEFF_NAMES)
        set_ = object.__setattr__
        bd = np.asarray(self.b_d, dtype=float)
        set_(self, "b_d", _frozen(np.broadcast_to(bd, 3) if bd.ndim == 0 else bd, (3,), "b_d"))
        set_(self, "terms", _frozen(self.terms, (n, model.N_TERMS), "terms"))
        set_(self, "std", _frozen(self.std, (n, model.N_TERMS), "std"))
        if self.covariance is not None:
            k = n * model.N_TERMS
            set_(self, "covariance", _frozen(self.covariance, (k, k), "covariance"))
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if self.sensor_type not in SENSORS:
            raise ValueError(f"sensor_type must be one of {tuple(SENSORS)}, got "
                             f"{self.sensor_type!r}")
        if self.frame == "accelerometer" and self.sensor_type == "accelerometer":
            raise ValueError("frame 'accelerometer' is for a gyroscope or a magnetometer")
        if self.valid_temperature_c is not None:
            lo, hi = (float(x) for x in self.valid_temperature_c)
            if not lo <= hi:
                raise ValueError(f"valid_temperature_c must be [low, high], got {[lo, hi]}")
            set_(self, "valid_temperature_c", (lo, hi))
        if not np.all(np.isfinite(self.terms)) or not np.all(np.isfinite(self.std)):
            raise ValueError("terms and std must be finite")
        if np.any(self.terms[6:9, 0] == 0):
            raise ValueError("scale factors S_X, S_Y, S_Z must not be zero")
        set_(self, "fit", MappingProxyType(dict(self.fit)))
        set_(self, "provenance", MappingProxyType(dict(self.provenance)))

    # ------------------------------------------------------------------ queries
    @property
    def units_out(self) -> str:
        """Units of the calibrated output: ``'m/s^2'``, ``'rad/s'`` or ``'uT'``."""
        return SENSORS[self.sensor_type].field.units

    @property
    def is_thermal(self) -> bool:
        """True when any coefficient has a non-zero temperature term."""
        return bool(np.any(self.terms[:, 1:] != 0))

    def term(self, name: str) -> NDArray[np.float64]:
        """The 4 polynomial terms of coefficient ``name`` (e.g. ``'S_X'``)."""
        return self.terms[model.COEFF_NAMES.index(name)]

    def values_at(self, temperature_c: ArrayLike | None = None) -> NDArray[np.float64]:
        """The 12 coefficient values at the given temperature(s).

        Parameters
        ----------
        temperature_c : float, array_like or None
            None evaluates at the reference temperature (25 °C).

        Returns
        -------
        ndarray, shape (12,) or (N, 12)
        """
        return model.coefficients_at(self.terms, temperature_c)

    def extrapolated(self, temperature_c: ArrayLike | None, tolerance_c: float = 0.5) -> bool:
        """Whether any temperature lies outside :attr:`valid_temperature_c`.

        Parameters
        ----------
        temperature_c : array_like or None
            Temperatures to check; None (no temperature known) is never
            called an extrapolation. A constant-coefficient fit is
            extrapolated too outside the temperatures it saw: it cannot
            follow the sensor's temperature dependence.
        tolerance_c : float
            Slack on each side, °C (sensor readings jitter by a few tenths).

        Returns
        -------
        bool
        """
        if temperature_c is None or self.valid_temperature_c is None:
            return False
        t = np.asarray(temperature_c, dtype=float)
        lo, hi = self.valid_temperature_c
        return bool(np.any(t < lo - tolerance_c) or np.any(t > hi + tolerance_c))

    def extrapolation_message(self, low_c: float, high_c: float, context: str = "") -> str:
        """The warning for temperatures ``low_c … high_c`` outside :attr:`valid_temperature_c`.

        Parameters
        ----------
        low_c, high_c : float
            The temperatures met, °C.
        context : str
            Prefix (for example the recording's name).

        Returns
        -------
        str
        """
        lo, hi = self.valid_temperature_c or (float("nan"), float("nan"))
        why = (
            "the thermal polynomials are extrapolated"
            if self.is_thermal
            else "a constant calibration does not follow the sensor's temperature dependence"
        )
        return (
            f"{context + ': ' if context else ''}temperature {low_c:.1f} to {high_c:.1f} °C "
            f"lies outside the fitted range {lo:.1f} to {hi:.1f} °C; {why}"
        )

    def correct(
        self, raw: ArrayLike, temperature_c: ArrayLike | None = None, *, context: str = ""
    ) -> NDArray[np.float64]:
        """Apply the model: raw output to specific force in m/s².

        Warns with :class:`ExtrapolationWarning` when a temperature lies
        outside the fitted range.

        Parameters
        ----------
        raw : array_like, shape (N, 3) or (3,)
        temperature_c : float, array_like or None
            Per-sample or constant temperature; None evaluates at 25 °C.
        context : str
            Prefix of the warning (for example the recording's name).

        Returns
        -------
        ndarray, same shape as ``raw``
        """
        if self.extrapolated(temperature_c):
            t = np.asarray(temperature_c, dtype=float)
            warnings.warn(
                self.extrapolation_message(float(np.min(t)), float(np.max(t)), context),
                ExtrapolationWarning,
                stacklevel=2,
            )
        return model.forward(raw, self.terms, temperature_c, self.b_d)
