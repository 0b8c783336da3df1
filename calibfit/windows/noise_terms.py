"""The noise terms of one axis: a weighted fit of the Allan-variance model, and its uncertainty.

The fit (:func:`fit_avar`). Each overlapping Allan variance ``σ̂²(τᵢ)`` is,
to the approximation IEEE 1293 and NIST SP 1065 use, ``σ²(τᵢ)·χ²(νᵢ)/νᵢ``
with ``νᵢ`` the point's equivalent degrees of freedom
(:mod:`calibfit.windows.allan`): unbiased, with a relative standard
deviation ``√(2/νᵢ)``. To that a model error of :data:`MODEL_FLOOR` (2 % in
variance, 1 % in ADEV) is added in quadrature: at the shortest τ the ν run
to tens of thousands, and a real sensor's anti-alias filter (or a flicker
band's upper edge) departs from the ideal model by more than that. The five
squared coefficients ``c = [Q², N², B², K², R²] ≥ 0`` of the model
(:func:`calibfit.core.noise_model.avar_basis`) are fitted by weighted
non-negative least squares, each point weighted by ``1/(σ²_model(τᵢ)·sdᵢ)``
with the model of the previous pass (iteratively reweighted: weights from
the data themselves would pull the fit low). The ν assume, at each τ, the
noise type of the term that dominates the fitted model there; the fit is
repeated once with the types of the first fit.

The uncertainty (:func:`bootstrap`). Allan variances at neighbouring τ share
samples, so their errors are correlated and the fit's own covariance would
understate the terms' uncertainty. The standard deviation of each term is
instead that of a parametric bootstrap: series of the stretch's length and
rate drawn from the fitted model (:func:`calibfit.core.noise_model.simulate`),
each analysed exactly as the data were. A term is *resolved* when its value
exceeds twice that standard deviation (and is not 0); unresolved terms are
reported as ``None`` in the headline figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core.noise_model import TERMS, NoiseTerms, avar_basis, simulate
from calibfit.windows.allan import ALPHA, AllanCurve, confidence, overlapping_adev

__all__ = ["AxisNoise", "analyse_axis", "bootstrap", "fit_avar", "optimal_tau"]

#: Relative error of the model itself in each Allan variance (1 % in ADEV): a real
#: sensor's anti-alias filter or a band-limited flicker is not the ideal model to better.
MODEL_FLOOR = 0.02
#: Reweighting passes of the fit at most (it settles in a few).
_IRLS_PASSES = 30
#: A term is kept while removing it would raise the weighted sum of squares by this (≈ 2σ).
DROP_CHI2 = 4.0
#: The terms fitted by default: all but the ramp, which a random walk over one stretch
#: often imitates (fit it when the soak is known to drift: temperature not settled).
DEFAULT_TERMS = ("quantization", "white", "bias_instability", "random_walk")
#: A term is resolved when its value is at least this many bootstrap standard deviations.
RESOLVED_Z = 2.0
#: The optimal averaging time: where the fitted ADEV comes within this of its lowest.
OPTIMAL_WITHIN = 0.01


def _fit_active(a: NDArray[np.float64], y: NDArray[np.float64], sd: NDArray[np.float64],
                p0: NDArray[np.float64], active: NDArray[np.bool_]
                ) -> tuple[NDArray[np.float64], float]:
    """Weighted non-negative least squares over the active (scaled) columns; (p, SSR).

    Iteratively reweighted: each point's standard deviation is ``model_i·sd_i``
    with the model of the previous pass (the data's own values would weigh
    low points up and bias the fit low), until the coefficients settle.
    """
    from scipy.optimize import nnls  # heavy: only when noise is characterised

    cols = a[:, active]
    p = np.zeros(a.shape[1])
    model = np.maximum(cols @ p0[active], 1e-300) if np.any(p0[active] > 0) else y.copy()
    q = p0[active]
    for _ in range(_IRLS_PASSES):
        w = 1.0 / (np.maximum(model, 1e-300) * sd)
        q_new, _ = nnls(cols * w[:, None], y * w)
        model = cols @ q_new
        done = np.allclose(q_new, q, rtol=1e-6, atol=1e-9 * max(1.0, float(q_new.max())))
        q = q_new
        if done:
            break
    p[active] = q
    r = (y - cols @ q) / (np.maximum(cols @ q, 1e-300) * sd)
    return p, float(np.sum(r**2))


def fit_avar(tau: NDArray[np.float64], avar: NDArray[np.float64], edf: NDArray[np.float64],
             terms: tuple[str, ...] = DEFAULT_TERMS) -> NDArray[np.float64]:
    """``c = [Q², N², B², K², R²] ≥ 0`` fitted to the Allan variances (module docstring).

    Terms are then removed one at a time, the least useful first, while
    removing one raises the weighted sum of squares by less than
    :data:`DROP_CHI2` (a term pinned at 0 costs nothing): a term the data
    cannot see would otherwise sit at its bound and bias its neighbours
    (a spurious ``Q`` pulls ``N`` down, a ramp takes part of ``K``).

    Parameters
    ----------
    tau, avar, edf : ndarray, shape (m,)
    terms : tuple of str
        The terms fitted (:data:`TERMS` names); the others are 0.

    Returns
    -------
    ndarray, shape (5,)
        0 for a removed term.
    """
    from scipy.optimize import nnls  # heavy: only when noise is characterised

    basis = avar_basis(tau)
    ok = avar > 0
    if not ok.any():
        return np.zeros(len(TERMS))
    # each column scaled to the largest value the data allow it alone: a well-conditioned problem
    scale = np.min(avar[ok, None] / basis[ok], axis=0)
    a = basis[ok] * scale
    sd = np.sqrt(2.0 / edf[ok] + MODEL_FLOOR**2)  # relative σ of each σ̂²: χ²(ν)/ν, and the model's
    y = avar[ok]
    w = 1.0 / (y * sd)  # the start: weights from the data
    active = np.array([n in terms for n in TERMS])
    p0 = np.zeros(len(TERMS))
    p0[active], _ = nnls((a * w[:, None])[:, active], y * w)
    p, ssr = _fit_active(a, y, sd, p0, active)
    while active.sum() > 1:
        trials = []
        for j in np.flatnonzero(active):
            act = active.copy()
            act[j] = False
            trials.append((*_fit_active(a, y, sd, p, act), j))
        p_j, ssr_j, j = min(trials, key=lambda t: t[1])
        if ssr_j - ssr >= DROP_CHI2:
            break
        active[j] = False
        p, ssr = p_j, ssr_j
    return p * scale


def _alpha_of(tau: NDArray[np.float64], c: NDArray[np.float64]) -> NDArray[np.int64]:
    """The power-law exponent of the term that dominates the model at each τ (white if none)."""
    parts = avar_basis(tau) * c
    dom = np.argmax(parts, axis=1)
    alpha = np.array(ALPHA, dtype=np.int64)[dom]
    alpha[parts.max(axis=1) <= 0] = 0
    return alpha


def fit_curve(tau: NDArray[np.float64], adev: NDArray[np.float64], n: int, rate_hz: float,
              terms: tuple[str, ...] = DEFAULT_TERMS) -> tuple[NDArray[np.float64], AllanCurve]:
    """Fit with white-noise edf, then again with the edf of the noise the fit found."""
    alpha = np.zeros(tau.size, dtype=np.int64)
    for _ in range(2):
        curve = confidence(tau, adev, n, rate_hz, alpha)
        c = fit_avar(tau, adev**2, curve.edf, terms)
        alpha = _alpha_of(tau, c)
    return c, confidence(tau, adev, n, rate_hz, alpha)


def bootstrap(c: NDArray[np.float64], curve: AllanCurve, n_boot: int,
              rng: np.random.Generator, terms: tuple[str, ...] = DEFAULT_TERMS
              ) -> NDArray[np.float64]:
    """Standard deviation of each fitted term (``√c``) over ``n_boot`` simulated stretches.

    Parameters
    ----------
    c : ndarray, shape (5,)
        The fitted squared coefficients.
    curve : AllanCurve
        The data's curve (τ grid, length, rate, and the edf the fit used).
    n_boot : int
    rng : numpy.random.Generator
    terms : tuple of str
        As the data were fitted.

    Returns
    -------
    ndarray, shape (5,)
        NaN when ``n_boot < 2``.
    """
    if n_boot < 2:
        return np.full(len(TERMS), np.nan)
    model = NoiseTerms.from_array(np.sqrt(c))
    m = np.rint(curve.tau * curve.rate_hz).astype(np.int64)
    draws = np.empty((n_boot, len(TERMS)))
    for b in range(n_boot):
        x = simulate(model, curve.n_samples, curve.rate_hz, rng)
        _, dev = overlapping_adev(x, curve.rate_hz, m)
        draws[b] = np.sqrt(fit_avar(curve.tau, dev**2, curve.edf, terms))
    return draws.std(axis=0, ddof=1)


def optimal_tau(c: NDArray[np.float64], tau_range: tuple[float, float]
                ) -> tuple[float | None, float]:
    """Where more averaging stops helping, and τ of the fitted ADEV's minimum in the range.

    The optimal τ is the shortest at which the fitted ADEV comes within
    :data:`OPTIMAL_WITHIN` (1 %) of the lowest value it takes in the measured
    range; None when that is at the range's end (the curve still falls there).

    Returns
    -------
    optimal : float or None
    tau_min : float
        τ of the lowest fitted ADEV in the range.
    """
    grid = np.geomspace(tau_range[0], tau_range[1], 400)
    adev = np.sqrt(avar_basis(grid) @ c)
    i = int(np.argmin(adev))
    first = int(np.argmax(adev <= adev[i] * (1.0 + OPTIMAL_WITHIN)))
    opt = None if grid[first] >= tau_range[1] / 1.1 else float(grid[first])
    return opt, float(grid[i])


@dataclass(frozen=True)
class AxisNoise:
    """The noise characterisation of one axis.

    Attributes
    ----------
    curve : AllanCurve
    terms : NoiseTerms
        The fitted coefficients (0 for a term the fit set to zero).
    std : ndarray, shape (5,)
        Bootstrap standard deviation of each coefficient, :data:`TERMS` order.
    resolved : tuple of bool
        Per term: value ≥ :data:`RESOLVED_Z` × std and > 0.
    optimal_tau_s : float or None
    min_tau_s : float
        τ of the fitted ADEV's minimum in the measured range.
    """

    curve: AllanCurve
    terms: NoiseTerms
    std: NDArray[np.float64]
    resolved: tuple[bool, ...]
    optimal_tau_s: float | None
    min_tau_s: float

    def value(self, name: str) -> float | None:
        """The coefficient ``name`` (:data:`TERMS`) when resolved, else None."""
        i = TERMS.index(name)
        return float(self.terms.as_array()[i]) if self.resolved[i] else None

    def fitted_adev(self, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fitted model's ADEV at ``tau``."""
        return np.sqrt(avar_basis(tau) @ self.terms.as_array() ** 2)


def analyse_axis(x: NDArray[np.float64], rate_hz: float, n_boot: int,
                 rng: np.random.Generator, terms: tuple[str, ...] | None = None) -> AxisNoise:
    """ADEV, fitted terms, their bootstrap uncertainty and the optimal τ of one axis.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Uniformly spaced samples of a static stretch, raw units.
    rate_hz : float
    n_boot : int
        Bootstrap replicates (≥ 2 for an uncertainty; then every term is unresolved
        below 2).
    rng : numpy.random.Generator
    terms : tuple of str, optional
        The terms fitted (default :data:`DEFAULT_TERMS`).

    Returns
    -------
    AxisNoise
    """
    use = DEFAULT_TERMS if terms is None else tuple(terms)
    unknown = sorted(set(use) - set(TERMS))
    if unknown:
        raise ValueError(f"unknown noise term(s) {unknown}; known: {TERMS}")
    tau, adev = overlapping_adev(x, rate_hz)
    c, curve = fit_curve(tau, adev, x.size, rate_hz, use)
    std = bootstrap(c, curve, n_boot, rng, use)
    values = np.sqrt(c)
    resolved = tuple(bool(v > 0 and np.isfinite(s) and v >= RESOLVED_Z * s)
                     for v, s in zip(values, std, strict=True))
    opt, tmin = optimal_tau(c, (float(tau[0]), float(tau[-1])))
    return AxisNoise(curve, NoiseTerms.from_array(values), std, resolved, opt, tmin)
