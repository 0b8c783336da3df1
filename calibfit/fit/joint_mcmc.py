"""emcee sampling of the joint thermal fit's posterior (the default uncertainty for ramps).

The joint fit (:mod:`calibfit.fit.joint`) gives the maximum-likelihood 48
terms ``θ̂`` and their Laplace covariance ``C``. The posterior of the free
terms (flat prior) is sampled in whitened coordinates ``z``, ``θ = θ̂ + L·z``
with ``L·Lᵀ = C``, where it is close to a unit sphere; with the extra
scatter on (:mod:`calibfit.fit.scatter`) ``u = log τ`` is sampled too, with a
half-Cauchy prior on τ whose scale is the median window noise (in specific
force, as in :mod:`calibfit.fit.mcmc`). The likelihood is the exact window
model of every window at its own temperature,

    known:    v_w ~ N(B_D + B(T_w) − S(T_w)∘(M(T_w)⁻¹·g·r_w),  Σ_w + τ²·D_w + τ_t²·D_t,w)
    unknown:  |K(T_w)·(B_D + B(T_w) − v_w)| ~ N(g, σ_w² + τ²)

(the scatter shapes ``D_w = K_w⁻¹K_w⁻ᵀ`` and ``D_t,w`` of
:mod:`calibfit.fit.scatter`, and ``σ_w``, at ``θ̂``: they move by parts in
10⁻⁴ over the posterior; τ and τ_t are sampled when the fit switched them
on), evaluated for all walkers and windows at once with numpy.

Moves, convergence rules, burn-in, thinning and the report are those of
:mod:`calibfit.fit.mcmc` (:func:`~calibfit.fit.mcmc.run_chain`,
:func:`~calibfit.fit.mcmc.quality_notes`). The chain of the free terms is
split into one :class:`~calibfit.io.samples.CoefficientPosterior` per
coefficient (sharing the chain's statistics), so the samples file and the
report read it like a stage-2 posterior; τ's draws are summarised in
``fit.joint.mcmc_scatter``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.gravity import MG
from calibfit.core.options import MCMCOptions
from calibfit.fit.joint import JointFit, free_terms
from calibfit.fit.mcmc import quality_notes, run_chain
from calibfit.fit.scatter import shape_raw, shape_tilt
from calibfit.io.samples import CoefficientPosterior

__all__ = ["JointPosterior", "sample_joint"]

_F = NDArray[np.float64]
_NC = len(model.COEFF_NAMES)
_NT = model.N_TERMS
#: Steps before the first convergence check of the joint chain.
_FIRST_CHECK = 200


@dataclass(frozen=True)
class JointPosterior:
    """The sampled joint posterior.

    Attributes
    ----------
    terms, std : ndarray, shape (12, 4)
        Posterior median and standard deviation of every term (0 for fixed ones).
    covariance : ndarray, shape (48, 48)
        Sample covariance (zero rows for fixed terms).
    posteriors : dict of str to CoefficientPosterior
        Per coefficient, the columns of its terms.
    scatter : dict
        τ's posterior in mg (median, 2.5 % and 97.5 % quantiles), or empty.
    notes : tuple of str
        The sampler's warnings.
    seconds : float
        Wall time of the sampling.
    """

    terms: _F
    std: _F
    covariance: _F
    posteriors: dict[str, CoefficientPosterior]
    scatter: dict[str, Any]
    notes: tuple[str, ...]
    seconds: float


def _shapes(fit: JointFit, vals0: _F) -> list[tuple[str, _F]]:
    """The scatter components the fit switched on, with their per-window shapes."""
    d = fit.noise
    assert d is not None  # set by fit_joint
    out = []
    if float(fit.scatter.get("tau_mg") or 0.0) > 0:
        out.append(("tau", shape_raw(vals0) if fit.known else np.ones((d.v.shape[0], 1, 1))))
    if fit.known and float(fit.scatter.get("tilt_mg") or 0.0) > 0:
        assert d.gr is not None  # known orientation: every window has a reference
        perp, along = shape_tilt(vals0, d.gr)
        hat2 = (float(fit.scatter["tilt_mg"]) * MG) ** 2
        out.append(("tilt", perp + hat2 * along))  # the second-order term at τ_t's estimate
    return out


def _log_like_factory(fit: JointFit, theta0: _F, free: NDArray[np.int64], L: _F,
                      scatter_scale: float | None):
    """The vectorised log-posterior over walkers ``(n, k + number of scatter components)``."""
    d = fit.noise
    assert d is not None  # set by fit_joint
    P = np.vander(d.dt, _NT, increasing=True)  # (W, 4)
    k = free.size
    vals0 = P @ theta0.reshape(_NC, _NT).T  # (W, 12)
    shapes = [D for _n, D in _shapes(fit, vals0)] if scatter_scale is not None else []
    if fit.known:
        logdet0 = float(np.linalg.slogdet(d.cov)[1].sum())  # (the noise alone)
    else:
        M0, S0, B0 = model.unpack(vals0)
        K0 = model.k_from_ms(M0, S0)
        a0 = np.einsum("wij,wj->wi", K0, d.bd + B0 - d.v)
        u0 = a0 / np.linalg.norm(a0, axis=1, keepdims=True)
        dv = -np.einsum("wi,wij->wj", u0, K0)
        var0 = np.einsum("wi,wij,wj->w", dv, d.cov, dv)

    if fit.known:
        wh0 = np.linalg.inv(np.linalg.cholesky(d.cov))  # whitening of the noise alone

    def residuals(z: _F) -> _F:
        th = np.broadcast_to(theta0, (z.shape[0], theta0.size)).copy()
        th[:, free] += z[:, :k] @ L.T
        vals = np.swapaxes(th.reshape(-1, _NC, _NT) @ P.T, 1, 2)  # (n, W, 12)
        M, S, B = model.unpack(vals)
        if fit.known:
            assert d.gr is not None  # known orientation: every window has a reference
            return d.v - (d.bd + B - S * _solve3(M, d.gr))  # (n, W, 3)
        a = (model.k_from_ms(M, S) @ (d.bd + B - d.v)[..., None])[..., 0]
        return np.linalg.norm(a, axis=-1) - d.g  # (n, W)

    def log_prob(z: _F) -> _F:
        e = residuals(z)
        if scatter_scale is None:
            if fit.known:
                ew = (wh0 @ e[..., None])[..., 0]
                return -0.5 * np.sum(ew**2, axis=(1, 2)) - 0.5 * logdet0
            return -0.5 * np.sum(e**2 / var0, axis=1)
        uu = z[:, k:]
        t2 = np.exp(2.0 * uu)  # (n, m)
        if fit.known:
            V = d.cov[None] + sum(t2[:, i, None, None, None] * D[None]
                                  for i, D in enumerate(shapes))
            quad, logdet = _quad_logdet3(V, e)
            lp = -0.5 * np.sum(quad + logdet, axis=1)
        else:
            var = var0[None, :] + t2[:, 0:1]
            lp = -0.5 * np.sum(e**2 / var + np.log(var), axis=1)
        # half-Cauchy(τ; scale) on each component, in log τ
        lp += np.sum(uu - np.log1p(t2 / scatter_scale**2), axis=1)
        inside = np.all(np.abs(uu - math.log(scatter_scale)) < 30.0, axis=1)
        return np.where(inside, lp, -np.inf)

    return log_prob


def _solve3(M: _F, b: _F) -> _F:
    """``M⁻¹·b`` for stacks of 3 × 3 matrices by cofactors (``np.linalg.solve`` is 5× slower)."""
    r0, r1, r2 = M[..., 0, :], M[..., 1, :], M[..., 2, :]
    c0, c1, c2 = np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)
    det = np.sum(r0 * c0, axis=-1)
    return (c0 * b[..., 0:1] + c1 * b[..., 1:2] + c2 * b[..., 2:3]) / det[..., None]


def _quad_logdet3(V: _F, e: _F) -> tuple[_F, _F]:
    """``eᵀ·V⁻¹·e`` and ``log det V`` for stacks of 3 × 3 covariances, by cofactors."""
    r0, r1, r2 = V[..., 0, :], V[..., 1, :], V[..., 2, :]
    c0, c1, c2 = np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)  # adj(V) rows (V = Vᵀ)
    det = np.sum(r0 * c0, axis=-1)
    adj_e = c0 * e[..., 0:1] + c1 * e[..., 1:2] + c2 * e[..., 2:3]
    return np.sum(e * adj_e, axis=-1) / det, np.log(det)


def _log_q(y: _F, centre: _F, scale: _F) -> _F:
    return -0.5 * np.sum(((y - centre) / scale) ** 2, axis=1)


def _independence(centre: _F, scale: _F):
    """An independence Metropolis–Hastings proposal ``N(centre, diag(scale²))``.

    In the whitened coordinates the posterior is within a few per cent of
    ``N(0, I)`` (the Laplace approximation at the maximum likelihood), so
    draws from it are accepted nearly always and successive states are
    nearly independent: an autocorrelation time of about one step instead of
    the ≈ 4·ndim of a differential-evolution ensemble in 48 dimensions.
    """

    def propose(x0: _F, random: np.random.RandomState) -> tuple[_F, _F]:
        x = centre + scale * random.standard_normal(x0.shape)
        return x, _log_q(x0, centre, scale) - _log_q(x, centre, scale)

    return propose


def _noise_scale(fit: JointFit, theta0: _F) -> float:
    """Median window noise in specific force (field units): the scale of τ's prior."""
    d = fit.noise
    assert d is not None  # set by fit_joint
    vals = np.vander(d.dt, _NT, increasing=True) @ theta0.reshape(_NC, _NT).T
    M, S, _ = model.unpack(vals)
    K = model.k_from_ms(M, S)
    c = np.einsum("wij,wjk,wlk->wil", K, d.cov, K)
    return float(np.median(np.sqrt(np.trace(c, axis1=1, axis2=2) / 3.0)))


def sample_joint(fit: JointFit, *, rng: np.random.Generator, options: MCMCOptions | None = None,
                 label: str = "joint thermal fit") -> JointPosterior:
    """Sample the joint posterior of the free terms (and τ when the fit used one).

    Parameters
    ----------
    fit : JointFit
        The maximum-likelihood fit (its Laplace covariance whitens the sampler).
    rng : numpy.random.Generator
        Source of every draw.
    options : MCMCOptions, optional
    label : str
        Named in warnings.

    Returns
    -------
    JointPosterior
    """
    import emcee  # heavy (~0.3 s): only sampling needs it

    t_start = time.perf_counter()
    opts = options or MCMCOptions()
    # the rules are those of calibfit.fit.mcmc; only the first convergence check comes sooner
    # (the independence proposals give τ ≈ 1–2 steps: 800 steps would be 400 τ)
    opts = replace(opts, initial_steps=min(opts.initial_steps, _FIRST_CHECK))
    free = free_terms(fit.orders, fit.known)
    theta0 = fit.terms.reshape(-1).copy()
    C = fit.covariance[np.ix_(free, free)]
    L = np.linalg.cholesky(0.5 * (C + C.T) + 1e-300 * np.eye(free.size))
    d = fit.noise
    assert d is not None  # set by fit_joint
    vals0 = np.vander(d.dt, _NT, increasing=True) @ theta0.reshape(_NC, _NT).T
    comps = [n for n, _D in _shapes(fit, vals0)] if fit.scatter.get("on") else []
    scale = _noise_scale(fit, theta0) if comps else None
    k = free.size
    ndim = k + len(comps)
    nw = max(opts.n_walkers, 2 * ndim + 2)
    nw += nw % 2
    log_prob = _log_like_factory(fit, theta0, free, L, scale)
    centre, spread = np.zeros(ndim), np.ones(ndim)
    for i, name in enumerate(comps):  # start and propose τ about its REML estimate
        hat = float(fit.scatter[f"{name}_mg"]) * MG
        rel = float(fit.scatter.get(f"{name}_mg_std") or 0.0) * MG / hat
        centre[k + i] = math.log(hat)
        spread[k + i] = min(max(1.5 * rel, 0.02), 1.0)
    # mostly independence proposals from the Laplace approximation, and the ensemble moves
    # of calibfit.fit.mcmc for the rest (they explore whatever the Gaussian misses)
    moves = [(emcee.moves.MHMove(_independence(centre, spread)), 0.8),
             (emcee.moves.DEMove(), 0.15), (emcee.moves.StretchMove(), 0.05)]
    sampler = emcee.EnsembleSampler(nw, ndim, log_prob, vectorize=True, moves=moves)
    sampler.random_state = np.random.RandomState(int(rng.integers(2**32 - 1))).get_state()
    p0 = centre + spread * rng.standard_normal((nw, ndim))
    tau = run_chain(sampler, p0, opts)
    n_steps = sampler.iteration
    acceptance = float(np.mean(sampler.acceptance_fraction))
    notes = quality_notes(label, n_steps, tau, acceptance, opts)
    burn = min(math.ceil(2.0 * tau.max()), n_steps // 2)
    thin = max(1, int(0.5 * tau.min()))
    z = sampler.get_chain(discard=burn, thin=thin, flat=True)
    draws = theta0[free][None, :] + z[:, :k] @ L.T
    full = np.zeros((draws.shape[0], _NC * _NT))
    full[:, free] = draws
    full[:, np.setdiff1d(np.arange(_NC * _NT), free)] = theta0[
        np.setdiff1d(np.arange(_NC * _NT), free)]
    cov = np.zeros((_NC * _NT, _NC * _NT))
    cov[np.ix_(free, free)] = np.cov(draws, rowvar=False).reshape(k, k)
    terms = np.median(full, axis=0).reshape(_NC, _NT)
    std = np.sqrt(np.clip(np.diag(cov), 0, None)).reshape(_NC, _NT)
    converged = bool(n_steps >= opts.tau_factor * float(tau.max()))
    n_eff = float(nw * (n_steps - burn) / tau.max())
    posteriors = {}
    for c, name in enumerate(model.COEFF_NAMES):
        order = fit.orders[c]
        if order < 0 or (not fit.known and name in model.GAUGE_FIXED):
            continue
        cols = np.arange(c * _NT, c * _NT + order + 1)
        posteriors[name] = CoefficientPosterior(
            names=tuple(f"{name}.{j}" for j in range(order + 1)), samples=full[:, cols],
            mean_wls=theta0[cols], cov_wls=fit.covariance[np.ix_(cols, cols)],
            tau=np.asarray(tau[[int(np.flatnonzero(free == i)[0]) for i in cols]], float),
            acceptance=acceptance, n_walkers=nw, n_steps=int(n_steps), burn_in=int(burn),
            thin=int(thin), n_effective=n_eff, converged=converged, warnings=tuple(notes))
    scatter: dict[str, Any] = {}
    for i, name in enumerate(comps):
        lo, med, hi = np.quantile(np.exp(z[:, k + i]) / MG, [0.025, 0.5, 0.975])
        scatter.update({f"{name}_mg_median": float(med), f"{name}_mg_q025": float(lo),
                        f"{name}_mg_q975": float(hi), f"{name}_autocorrelation": float(tau[k + i])})
    return JointPosterior(terms, std, cov, posteriors, scatter, tuple(notes),
                          time.perf_counter() - t_start)
