"""Stage 2 of the two-stage thermal fit: a polynomial in ΔT per coefficient.

For each coefficient, the stage-1 values ``y_g`` (one per temperature group)
with their variances from the stage-1 covariance are fitted by a polynomial
of the coefficient's order: sampled with emcee (:func:`calibfit.fit.mcmc.sample_linear`,
``mcmc``) or by weighted least squares (``laplace``). The 48×48 covariance
keeps each term's standard deviation and takes its correlations (between the
terms of one coefficient and between coefficients, which share the stage-1
covariance of each temperature) from the linear propagation of the stage-1
covariances (:func:`cross_covariance`).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.options import ThermalOptions
from calibfit.fit.mcmc import sample_linear, wls
from calibfit.fit.polynomial import bic_order, powers
from calibfit.fit.thermal_check import PolyCheck, poly_check
from calibfit.fit.tumble import TumbleFit
from calibfit.io.samples import CoefficientPosterior

if TYPE_CHECKING:  # pragma: no cover
    from tqdm import tqdm

__all__ = [
    "Stage2",
    "coefficient_orders",
    "cross_covariance",
    "fit_stage2",
    "progress_bar",
]

_NC = len(model.COEFF_NAMES)
_NT = model.N_TERMS
_F = NDArray[np.float64]


@dataclass(frozen=True)
class Stage2:
    """The per-coefficient polynomials.

    Attributes
    ----------
    terms, std : ndarray, shape (12, 4)
    covariance : ndarray, shape (48, 48)
    posteriors : dict of str to CoefficientPosterior
        Empty without MCMC.
    draws : dict of str to ndarray
        Sampled curves C(T) on the band grid (empty without MCMC).
    notes : tuple of str
        The samplers' warnings.
    checks : dict of str to PolyCheck
        The χ² test of each polynomial about its stage-1 values and the
        extra-scatter decision (:func:`calibfit.fit.thermal_check.poly_check`).
    """

    terms: _F
    std: _F
    covariance: _F
    posteriors: dict[str, CoefficientPosterior]
    draws: dict[str, _F]
    notes: tuple[str, ...]
    checks: dict[str, PolyCheck] = field(default_factory=dict)


def progress_bar(total: int, enabled: bool) -> tqdm | None:
    """A tqdm bar over the sampled coefficients, on a terminal only."""
    if not enabled or not sys.stderr.isatty():
        return None
    from tqdm import tqdm  # heavy (~0.1 s): only a terminal's progress bar needs it

    return tqdm(total=total, desc="calibfit MCMC", unit="coef", file=sys.stderr, leave=False)


def coefficient_orders(dt: _F, stage1: Sequence[TumbleFit], order: int | str,
                       top: int) -> list[int]:
    """Polynomial order of each coefficient: −1 gauge-fixed, by BIC, or ``order``."""
    known = stage1[0].frame == "reference"
    vals = np.array([f.values for f in stage1])
    var = np.array([np.diag(f.covariance) for f in stage1])
    orders = []
    for c, name in enumerate(model.COEFF_NAMES):
        if not known and name in model.GAUGE_FIXED:
            orders.append(-1)
        elif order == "auto-bic":
            orders.append(bic_order(dt, vals[:, c], var[:, c], top))
        else:
            orders.append(int(order))
    return orders


def cross_covariance(dt: _F, stage1: Sequence[TumbleFit], orders: Sequence[int]) -> _F:
    """Sandwich covariance of the 48 stage-2 WLS terms (cross-coefficient terms included)."""
    G = len(stage1)
    covs = np.array([f.covariance for f in stage1])  # (G,12,12)
    A = np.zeros((_NC, _NT, G))  # term = A[c] @ y_c
    for c in range(_NC):
        k = orders[c]
        if k < 0:
            continue
        X = powers(dt, k)
        w = 1.0 / covs[:, c, c]
        Xs = X * np.sqrt(w)[:, None]
        A[c, : k + 1] = np.linalg.pinv(Xs) * np.sqrt(w)[None, :]
    # Cov(term_ck, term_dl) = Σ_g A[c,k,g] Σ_g[c,d] A[d,l,g]
    cov = np.einsum("ckg,gcd,dlg->ckdl", A, covs, A).reshape(_NC * _NT, _NC * _NT)
    return 0.5 * (cov + cov.T)


def _correlated(sand: _F, std: _F) -> _F:
    """The covariance with the stage-2 standard deviations and the sandwich's correlations."""
    d = np.sqrt(np.clip(np.diag(sand), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(np.outer(d, d) > 0, sand / np.outer(d, d), 0.0)
    s = std.reshape(-1)
    return corr * np.outer(s, s)


def fit_stage2(
    stage1: Sequence[TumbleFit], dt: _F, orders: Sequence[int], pg: _F, *,
    settings: ThermalOptions, mcmc: bool, rng: np.random.Generator, progress: bool,
    scatter: str = "auto", p_warn: float = 1e-3,
) -> Stage2:
    """Fit every coefficient's polynomial through its stage-1 values.

    Parameters
    ----------
    stage1 : sequence of TumbleFit
        One per temperature group.
    dt : ndarray, shape (G,)
        ΔT of each group.
    orders : sequence of 12 int
        :func:`coefficient_orders`.
    pg : ndarray, shape (T, 4)
        Powers of the band grid's ΔT.
    settings : ThermalOptions
    mcmc : bool
        Sample with emcee (else weighted least squares).
    rng : numpy.random.Generator
    progress : bool
        A progress bar on a terminal.
    scatter : {'auto', 'on', 'off'}
        ``TumbleOptions.extra_scatter``: an extra scatter per coefficient
        ('auto': when its polynomial fails the χ² test at ``p_warn``).
    p_warn : float

    Returns
    -------
    Stage2
    """
    vals = np.array([f.values for f in stage1])
    var = np.array([np.diag(f.covariance) for f in stage1])
    terms = np.zeros((_NC, _NT))
    std = np.zeros((_NC, _NT))
    posteriors: dict[str, CoefficientPosterior] = {}
    draws: dict[str, _F] = {}
    notes: list[str] = []
    checks: dict[str, PolyCheck] = {}
    bar = progress_bar(sum(o >= 0 for o in orders), progress and mcmc)
    for c, name in enumerate(model.COEFF_NAMES):
        k = orders[c]
        if k < 0:
            continue
        X = powers(dt, k)
        check = checks[name] = poly_check(X, vals[:, c], var[:, c], mode=scatter, p_warn=p_warn)
        if mcmc:
            post = sample_linear(X, vals[:, c], var[:, c], rng=rng,
                                 names=tuple(f"{name}.{j}" for j in range(k + 1)),
                                 extra_scatter=check.scatter,
                                 options=settings.mcmc_options(), label=name)  # fmt: skip
            posteriors[name] = post
            notes.extend(post.warnings)
            terms[c, : k + 1] = post.median[: k + 1]
            std[c, : k + 1] = post.std[: k + 1]
            curve = post.samples[:, : k + 1] @ pg[:, : k + 1].T
            if "scatter" in post.names:
                curve = curve + rng.standard_normal(curve.shape) * post.samples[:, -1:]
            draws[name] = curve
            if bar is not None:
                bar.update(1)
        else:
            beta, cov = wls(X, vals[:, c], var[:, c] + check.s2)
            terms[c, : k + 1] = beta
            std[c, : k + 1] = np.sqrt(np.diag(cov))
    if bar is not None:
        bar.close()
    covariance = _correlated(cross_covariance(dt, stage1, orders), std)
    return Stage2(terms, std, covariance, posteriors, draws, tuple(notes), checks)
