"""The numbers of a report, apart from their layout: coefficient rows, correlations, bands.

Everything here is a pure function of a :class:`~calibfit.core.calibration.Calibration`
(and, for residuals, of static windows), so the text, HTML and PDF reports
print the same numbers. No plotting, no formatting beyond the status words.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.gravity import MG

__all__ = [
    "MG",
    "Z95",
    "CoefficientRow",
    "Correlation",
    "WindowResidual",
    "band_from_covariance",
    "band_from_samples",
    "coefficient_rows",
    "correlations",
    "stage1_points",
    "term_unit",
    "window_residuals",
]

#: Two-sided 95 % quantile of the standard normal distribution.
Z95: Final = 1.959963984540054

#: Status of a term in the coefficient table.
FREE, GAUGE, NOT_FITTED, NO_STD = "free", "gauge", "not-fitted", "no-std"


@dataclass(frozen=True)
class CoefficientRow:
    """One polynomial term of one coefficient, as every report shows it.

    Attributes
    ----------
    name : str
        Coefficient, e.g. ``'S_X'``.
    k : int
        Power of ΔT (0 … 3).
    value, std : float
        Term and its standard deviation, from the coefficient file.
    low, high : float
        95 % interval: ``value ± 1.96·std`` (the normal approximation of
        the Laplace or MCMC posterior), or the MCMC credible interval when
        the fit stores one (``fit['mcmc'][NAME]['q025'|'q975']``).
    relative_pct : float
        ``100·std/|value|``; NaN when the value is 0.
    status : str
        ``'free'``; ``'gauge'`` (fixed to 0 by the ``sensor-x-xy`` frame);
        ``'not-fitted'`` (a thermal term above the fitted order: value and
        std are exactly 0); ``'no-std'`` (free, but its uncertainty could not
        be estimated: std is 0).
    unit : str
        Unit of the term.
    """

    name: str
    k: int
    value: float
    std: float
    low: float
    high: float
    relative_pct: float
    status: str
    unit: str

    @property
    def term_name(self) -> str:
        """``NAME.k``, as in the contract's covariance."""
        return f"{self.name}.{self.k}"


@dataclass(frozen=True)
class Correlation:
    """A correlation between two terms, from the covariance."""

    a: str
    b: str
    rho: float


def term_unit(name: str, k: int, raw_units: str, units_out: str = "m/s^2") -> str:
    """Unit of term ``k`` of coefficient ``name``.

    Parameters
    ----------
    name : str
        Coefficient name.
    k : int
        Power of ΔT.
    raw_units : str
        The calibration's raw units.
    units_out : str
        Its output units (``S`` is in raw units per output unit).

    Returns
    -------
    str
        For example ``'counts/(m/s^2)/°C'``; ``''`` for a dimensionless C0.
    """
    base = {"M": "", "S": f"{raw_units}/({units_out})", "B": raw_units}[name[0]]
    per = "" if k == 0 else ("/°C" if k == 1 else f"/°C^{k}")
    if not base:
        return "1" + per if per else ""
    return base + per


def _mcmc_intervals(fit: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """Credible 95 % intervals stored by the MCMC fit, by ``NAME.k`` (may be empty).

    Reads ``fit['mcmc'][NAME]`` with ``parameters`` (``NAME.k``), ``q025`` and
    ``q975`` (:meth:`calibfit.io.samples.CoefficientPosterior.diagnostics`).
    """
    out: dict[str, tuple[float, float]] = {}
    mc = fit.get("mcmc")
    if not isinstance(mc, Mapping):
        return out
    for name in model.COEFF_NAMES:
        d = mc.get(name)
        if not isinstance(d, Mapping):
            continue
        params, lo, hi = d.get("parameters"), d.get("q025"), d.get("q975")
        if not (isinstance(params, list) and isinstance(lo, list) and isinstance(hi, list)):
            continue
        for p, a, b in zip(params, lo, hi, strict=False):
            if p in model.TERM_NAMES and isinstance(a, int | float) and isinstance(b, int | float):
                out[p] = (float(a), float(b))
    return out


def coefficient_rows(cal: Calibration) -> tuple[CoefficientRow, ...]:
    """One row per term (48), in :data:`calibfit.core.model.TERM_NAMES` order.

    Parameters
    ----------
    cal : Calibration

    Returns
    -------
    tuple of CoefficientRow
    """
    stored = _mcmc_intervals(cal.fit)
    rows = []
    for i, name in enumerate(model.COEFF_NAMES):
        for k in range(model.N_TERMS):
            v, s = float(cal.terms[i, k]), float(cal.std[i, k])
            if cal.frame == "sensor-x-xy" and name in model.GAUGE_FIXED:
                status = GAUGE
            elif k > 0 and v == 0.0 and s == 0.0:
                status = NOT_FITTED
            elif s == 0.0:
                status = NO_STD
            else:
                status = FREE
            low, high = stored.get(f"{name}.{k}", (v - Z95 * s, v + Z95 * s))
            rel = 100.0 * s / abs(v) if v != 0 else float("nan")
            rows.append(
                CoefficientRow(name, k, v, s, low, high, rel, status,
                               term_unit(name, k, cal.raw_units, cal.units_out))
            )  # fmt: skip
    return tuple(rows)


def correlations(cal: Calibration, threshold: float = 0.5) -> tuple[Correlation, ...]:
    """Pairs of terms whose correlation exceeds ``threshold`` in magnitude.

    Parameters
    ----------
    cal : Calibration
    threshold : float
        Minimum ``|ρ|``.

    Returns
    -------
    tuple of Correlation
        Strongest first; empty without a covariance. Terms with zero
        variance (fixed, not fitted) have no correlation.
    """
    if cal.covariance is None:
        return ()
    cov = np.asarray(cal.covariance)
    var = np.diag(cov)
    ok = np.flatnonzero(var > 0)
    sd = np.sqrt(var[ok])
    rho = cov[np.ix_(ok, ok)] / np.outer(sd, sd)
    out = []
    for a in range(ok.size):
        for b in range(a + 1, ok.size):
            r = float(np.clip(rho[a, b], -1.0, 1.0))
            if abs(r) > threshold:
                out.append(Correlation(model.TERM_NAMES[ok[a]], model.TERM_NAMES[ok[b]], r))
    out.sort(key=lambda c: -abs(c.rho))
    return tuple(out)


def _powers(temperature_c: ArrayLike) -> NDArray[np.float64]:
    dt = np.asarray(temperature_c, dtype=float) - model.REFERENCE_TEMPERATURE_C
    return np.stack([np.ones_like(dt), dt, dt**2, dt**3], axis=-1)


def band_from_covariance(
    cal: Calibration, name: str, temperature_c: ArrayLike, z: float = Z95
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """A coefficient's cubic and its band ``± z·σ(T)`` from the term covariance.

    ``σ(T)² = jᵀ·Σ·j`` with ``j = [1, ΔT, ΔT², ΔT³]`` and ``Σ`` the 4×4 block
    of the coefficient (from ``std`` alone when there is no covariance).

    Parameters
    ----------
    cal : Calibration
    name : str
    temperature_c : array_like, shape (N,)
    z : float
        Half-width in standard deviations (1.96 for 95 %).

    Returns
    -------
    centre, low, high : ndarray, shape (N,)
    """
    i = model.COEFF_NAMES.index(name)
    J = _powers(temperature_c)
    if cal.covariance is not None:
        sl = slice(i * model.N_TERMS, (i + 1) * model.N_TERMS)
        block = np.asarray(cal.covariance)[sl, sl]
    else:
        block = np.diag(np.asarray(cal.std[i]) ** 2)
    centre = J @ cal.terms[i]
    sd = np.sqrt(np.clip(np.einsum("nk,kl,nl->n", J, block, J), 0.0, None))
    return centre, centre - z * sd, centre + z * sd


def band_from_samples(
    samples: ArrayLike, temperature_c: ArrayLike, level: float = 0.95
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Median and central credible band of a cubic from posterior samples of its terms.

    Parameters
    ----------
    samples : array_like, shape (n, 4)
        Draws of ``[C0, C1, C2, C3]``.
    temperature_c : array_like, shape (N,)
    level : float
        Probability inside the band.

    Returns
    -------
    median, low, high : ndarray, shape (N,)
    """
    s = np.asarray(samples, dtype=float)
    curves = s @ _powers(temperature_c).T  # (n, N)
    q = (1.0 - level) / 2
    lo, med, hi = np.quantile(curves, [q, 0.5, 1.0 - q], axis=0)
    return med, lo, hi


def stage1_points(fit: Mapping[str, Any]) -> dict[str, tuple[NDArray, NDArray, NDArray]]:
    """Per-temperature (stage-1) coefficient values stored by the thermal fit.

    Reads ``fit['stage1']`` (or ``fit['groups']``): a list with one entry per
    temperature group holding ``temperature_c``, ``values`` and ``std`` (each
    a list of 12 in :data:`calibfit.core.model.COEFF_NAMES` order or a mapping by
    name). Entries without those keys are skipped, so an older or newer
    ``fit`` layout gives an empty result rather than an error.

    Parameters
    ----------
    fit : mapping
        The coefficient file's ``fit`` diagnostics.

    Returns
    -------
    dict
        ``name -> (temperature_c, value, std)``, arrays over the groups; empty
        when the fit stored no stage-1 values.
    """
    groups = None
    for key in ("stage1", "groups", "stage_1"):
        cand = fit.get(key)
        if isinstance(cand, Mapping):
            cand = cand.get("groups")
        if isinstance(cand, Sequence) and not isinstance(cand, str) and cand:
            groups = cand
            break
    if groups is None:
        return {}
    temps: list[float] = []
    vals: list[NDArray] = []
    stds: list[NDArray] = []
    for g in groups:
        if not isinstance(g, Mapping):
            continue
        t = g.get("temperature_c")
        v, s = _twelve(g.get("values")), _twelve(g.get("std"))
        if t is None or v is None:
            continue
        temps.append(float(t))
        vals.append(v)
        stds.append(s if s is not None else np.full(12, np.nan))
    if not temps:
        return {}
    T, V, S = np.array(temps), np.array(vals), np.array(stds)
    order = np.argsort(T)
    return {n: (T[order], V[order, i], S[order, i]) for i, n in enumerate(model.COEFF_NAMES)}


def _twelve(obj: Any) -> NDArray[np.float64] | None:
    if obj is None:
        return None
    try:
        if isinstance(obj, Mapping):
            arr = np.array([obj.get(n, np.nan) for n in model.COEFF_NAMES], dtype=float)
        else:
            arr = np.asarray(obj, dtype=float)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == (12,) else None


@dataclass(frozen=True)
class WindowResidual:
    """The calibration checked on one static window.

    Attributes
    ----------
    recording, key : str
        Recording name and ``recording[start:stop]``.
    label : int
    temperature_c : float
        NaN when unknown.
    t_start, t_stop : float
    norm_mg : float
        ``|A| − g_local`` of the window mean, mg.
    norm_sigma_mg : float
        Standard deviation of ``norm_mg`` from the window's noise alone.
    reference_mg : float
        ``|A − g_local·r|``, mg; NaN without a reference.
    unit : str
        The unit of the three residuals: mg for an accelerometer, °/s for a
        gyroscope, µT for a magnetometer (:data:`RESIDUAL_UNITS`).
    """

    recording: str
    key: str
    label: int
    temperature_c: float
    t_start: float
    t_stop: float
    norm_mg: float
    norm_sigma_mg: float
    reference_mg: float
    unit: str = "mg"


#: The unit residuals are shown in, and its size in the sensor's output units.
RESIDUAL_UNITS = {"accelerometer": ("mg", MG), "gyroscope": ("°/s", math.pi / 180.0),
                  "magnetometer": ("µT", 1.0)}


def window_residuals(cal: Calibration, windows: Sequence[Any]) -> tuple[WindowResidual, ...]:
    """Norm and reference residuals of ``cal`` on each static window.

    Parameters
    ----------
    cal : Calibration
    windows : sequence of StaticWindow

    Returns
    -------
    tuple of WindowResidual
    """
    out = []
    unit, scale = RESIDUAL_UNITS[cal.sensor_type]
    for w in windows:
        t = None if np.isnan(w.temperature_c) else w.temperature_c
        M, S, B = model.unpack(cal.values_at(t))
        K = model.k_from_ms(M, S)
        A = K @ (cal.b_d + B - w.mean)
        nA = float(np.linalg.norm(A))
        u = A / nA if nA > 0 else np.zeros(3)
        d = -(u @ K)  # derivative of |A| with respect to the raw mean
        sigma = float(np.sqrt(max(d @ w.cov_mean @ d, 0.0)))
        ref = (
            float(np.linalg.norm(A - w.g_local * w.reference)) / scale
            if w.reference is not None
            else float("nan")
        )
        out.append(
            WindowResidual(w.recording, w.key, int(w.label), float(w.temperature_c),
                           float(w.t_start), float(w.t_stop), (nA - w.g_local) / scale,
                           sigma / scale, ref, unit)
        )  # fmt: skip
    return tuple(out)
