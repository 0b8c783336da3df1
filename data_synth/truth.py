"""True coefficients of a simulated VN-100-class MEMS accelerometer.

A unit is drawn from a :class:`numpy.random.Generator` in relative terms
(scale error, bias in mg, misalignment in degrees, tempcos in ppm/°C and
mg/°C) and only then converted to raw units, so the same generator state gives
the same physical unit whatever the raw units, ``B_D``, sign or frame. Every
draw is made whatever the options (thermal off, gauge frame), so switching an
option never shifts the other coefficients.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.gravity import MG, STANDARD_GRAVITY

__all__ = [
    "COUNTS_PER_G",
    "MG",
    "RANGES",
    "draw_noise_factors",
    "draw_truth",
    "nominal_scale",
]

#: Nominal sensitivity of the simulated ±16 g, 16-bit part: counts per g.
COUNTS_PER_G: Final = 2048.0
#: ΔT at which the quadratic and cubic terms are sized against the linear one, °C.
_DT_REF: Final = 60.0

#: Ranges of the drawn unit (documented in docs/synthetic-data.md).
RANGES: Final = {
    "scale_error": 0.03,  # |S/S_nominal − 1| ≤ 3 %
    "scale_tempco_ppm": (50.0, 300.0),  # |dS/dT|/|S| in ppm/°C
    "bias_mg": (2.0, 50.0),  # |B| in mg
    "bias_tempco_mg": (0.05, 1.0),  # |dB/dT| in mg/°C
    "misalignment_deg": 1.0,  # |M_ij| ≤ 1°
    "misalignment_tempco_urad": 5.0,  # |dM/dT| ≤ 5 µrad/°C
    "quadratic_fraction": 0.2,  # quadratic term at ΔT = 60 °C ≤ 20 % of the linear one
    "cubic_fraction": 0.1,  # cubic term at ΔT = 60 °C ≤ 10 % of the linear one
    "noise_factor": (0.9, 1.1),  # per-axis noise density / nominal
}


def nominal_scale(raw_units: str, scale_nominal: float | None = None) -> float:
    """The magnitude of the nominal scale factor ``|S|`` in raw units per m/s².

    Parameters
    ----------
    raw_units : str
        ``'counts'`` (2048 counts/g) or ``'m/s^2'`` (an already-scaled
        sensor, 1); any other unit needs ``scale_nominal``.
    scale_nominal : float, optional
        Overrides the nominal magnitude.

    Returns
    -------
    float
    """
    if scale_nominal is not None:
        if not np.isfinite(scale_nominal) or scale_nominal <= 0:
            raise ValueError(f"scale_nominal must be a positive number, got {scale_nominal}")
        return float(scale_nominal)
    if raw_units == "counts":
        return COUNTS_PER_G / STANDARD_GRAVITY
    if raw_units == "m/s^2":
        return 1.0
    raise ValueError(f"raw_units {raw_units!r} needs scale_nominal (raw units per m/s²)")


def _sign(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    return np.where(rng.random(n) < 0.5, -1.0, 1.0)


def _poly(rng: np.random.Generator, linear: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quadratic and cubic terms sized against the linear term at ΔT = 60 °C."""
    n = linear.shape[0]
    mag = np.abs(linear) * _DT_REF
    c2 = rng.uniform(-1, 1, n) * RANGES["quadratic_fraction"] * mag / _DT_REF**2
    c3 = rng.uniform(-1, 1, n) * RANGES["cubic_fraction"] * mag / _DT_REF**3
    return np.stack([c2, c3], axis=-1)


def draw_truth(
    rng: np.random.Generator,
    *,
    frame: str = "reference",
    thermal: bool = True,
    raw_units: str = "counts",
    b_d: ArrayLike = 0.0,
    scale_sign: ArrayLike = -1.0,
    scale_nominal: float | None = None,
    sensor_id: str = "SYN-0",
    valid_temperature_c: tuple[float, float] | None = None,
    fit: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> Calibration:
    """Draw the true coefficients of one unit.

    Parameters
    ----------
    rng : numpy.random.Generator
        The unit's generator (a fixed number of draws is made).
    frame : {'reference', 'sensor-x-xy'}
        ``'sensor-x-xy'`` (hand placement) sets ``M_XY``, ``M_XZ``, ``M_YZ``
        to exactly 0 in all four terms, the contract's gauge.
    thermal : bool
        False zeroes every temperature term (``C1 = C2 = C3 = 0``).
    raw_units : str
        Units of the raw output; fixes the nominal ``|S|`` (see
        :func:`nominal_scale`).
    b_d : float or array_like of 3
        Fixed device offset ``B_D`` in raw units (not fitted).
    scale_sign : float or array_like of 3
        Sign of ``S``: −1 (default) for a sensor whose raw output rises with
        specific force, the contract's convention.
    scale_nominal : float, optional
        Nominal ``|S|`` in raw units per m/s².
    sensor_id : str
    valid_temperature_c : (float, float), optional
        The range the scenario simulates.
    fit, provenance : mapping, optional
        Recorded in the truth file.

    Returns
    -------
    Calibration
        ``uncertainty_method='truth'``, ``std`` all zeros.
    """
    if frame not in ("reference", "sensor-x-xy"):
        raise ValueError(f"frame must be 'reference' or 'sensor-x-xy', got {frame!r}")
    sign = np.broadcast_to(np.asarray(scale_sign, dtype=float), 3)
    if not np.all(np.isin(sign, (-1.0, 1.0))):
        raise ValueError(f"scale_sign must be ±1, got {scale_sign!r}")
    s_nom = nominal_scale(raw_units, scale_nominal)
    terms = np.zeros((len(model.COEFF_NAMES), model.N_TERMS))

    # scale factors: relative error, tempco in ppm/°C of |S|
    s0 = sign * s_nom * (1.0 + rng.uniform(-1, 1, 3) * RANGES["scale_error"])
    tc = _sign(rng, 3) * rng.uniform(*RANGES["scale_tempco_ppm"], 3) * 1e-6
    terms[6:9, 0] = s0
    terms[6:9, 1] = s0 * tc
    terms[6:9, 2:] = s0[:, None] * _poly(rng, tc)
    # biases: mg and mg/°C of specific force, in raw units through |S|
    per_mg = np.abs(s0) * MG
    b0 = _sign(rng, 3) * rng.uniform(*RANGES["bias_mg"], 3)
    b1 = _sign(rng, 3) * rng.uniform(*RANGES["bias_tempco_mg"], 3)
    terms[9:12, 0] = b0 * per_mg
    terms[9:12, 1] = b1 * per_mg
    terms[9:12, 2:] = _poly(rng, b1) * per_mg[:, None]
    # misalignment: up to 1°, a few µrad/°C
    m0 = np.sin(np.deg2rad(rng.uniform(-1, 1, 6) * RANGES["misalignment_deg"]))
    m1 = rng.uniform(-1, 1, 6) * RANGES["misalignment_tempco_urad"] * 1e-6
    terms[0:6, 0] = m0
    terms[0:6, 1] = m1
    terms[0:6, 2:] = _poly(rng, m1)

    if not thermal:
        terms[:, 1:] = 0.0
    if frame == "sensor-x-xy":
        for name in model.GAUGE_FIXED:
            terms[model.COEFF_NAMES.index(name)] = 0.0
    return Calibration(
        sensor_id=sensor_id,
        raw_units=raw_units,
        frame=frame,  # type: ignore[arg-type]
        b_d=np.broadcast_to(np.asarray(b_d, dtype=float), 3),
        terms=terms,
        std=np.zeros_like(terms),
        uncertainty_method="truth",
        covariance=None,
        valid_temperature_c=valid_temperature_c,
        fit=dict(fit or {}),
        provenance=dict(provenance or {}),
    )


def draw_noise_factors(rng: np.random.Generator) -> NDArray[np.float64]:
    """Per-axis noise density of the unit relative to the nominal, in [0.9, 1.1].

    Parameters
    ----------
    rng : numpy.random.Generator
        The unit's generator, after :func:`draw_truth`.

    Returns
    -------
    ndarray, shape (3,)
    """
    return rng.uniform(*RANGES["noise_factor"], 3)
