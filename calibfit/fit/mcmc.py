"""emcee sampling of a linear-Gaussian model, with convergence rules and summaries.

The thermal stage 2 fits, for each coefficient, a polynomial in ΔT through
the stage-1 values ``y_g`` whose variances ``σ_g²`` come from the stage-1
covariance:

    y_g = X_g · β + e_g,    e_g ~ N(0, σ_g² + s²)

``s`` is an optional extra scatter (variation from temperature to temperature
that the stage-1 covariance does not explain: hysteresis, a sensor that has
not settled). Priors: flat on every polynomial term ``β``; with the scatter
term a half-Cauchy prior on ``s`` whose scale is the median stage-1 standard
deviation (weakly informative: it says "of the order of the noise", and its
heavy tail lets the data ask for much more). Without the scatter term the
posterior is exactly Gaussian and equals the weighted least-squares solution
with its covariance; the sampler then only confirms it.

Sampling is done in whitened coordinates ``z`` with ``β = β̂ + L·z`` (``β̂``
and ``L·Lᵀ`` the weighted least-squares solution and covariance), where the
posterior is close to a unit sphere; emcee's differential-evolution move
(80 %, with the stretch move for the rest) then has an autocorrelation time of
about a dozen steps. The scatter is sampled as ``log s``.

Convergence: the integrated autocorrelation time ``τ`` of every parameter
(:func:`emcee.autocorr.integrated_time`); the chain is extended until it is
at least ``tau_factor · max τ`` steps long, up to ``max_steps``, after which
the result is kept with ``converged=False`` and a :class:`FitQualityWarning`.
Burn-in is ``2·max τ`` steps and the chain is thinned by ``max(1, min τ / 2)``.

Every random draw comes from the caller's :class:`numpy.random.Generator`:
the sampler's own ``RandomState`` is seeded from it, never from numpy's
global state.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import warnings
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import FitQualityWarning
from calibfit.core.options import MCMCOptions
from calibfit.io.samples import CoefficientPosterior

if TYPE_CHECKING:  # pragma: no cover
    import emcee

__all__ = ["MCMCOptions", "quality_notes", "run_chain", "sample_linear", "wls"]


def wls(
    X: NDArray[np.float64], y: NDArray[np.float64], var: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weighted least squares ``β̂ = (XᵀWX)⁻¹XᵀWy`` with ``W = diag(1/var)``.

    Parameters
    ----------
    X : ndarray, shape (G, k)
    y, var : ndarray, shape (G,)

    Returns
    -------
    beta : ndarray, shape (k,)
    cov : ndarray, shape (k, k)
    """
    w = 1.0 / var
    # column scaling keeps the normal equations well conditioned (ΔT³ ~ 1e5)
    d = np.sqrt(np.sum(X**2 * w[:, None], axis=0))
    d[d == 0] = 1.0
    Xs = X / d
    A = Xs.T @ (Xs * w[:, None])
    cov_s = np.linalg.inv(A)
    beta = (cov_s @ (Xs.T @ (w * y))) / d
    cov = cov_s / np.outer(d, d)
    return beta, 0.5 * (cov + cov.T)


def _log_prob_factory(X, y, var, beta0, L, scatter_scale):
    k = beta0.shape[0]
    pred0 = X @ beta0
    XL = X @ L  # (G, k)

    def log_prob(z: NDArray[np.float64]) -> NDArray[np.float64]:
        r = (y - pred0)[None, :] - z[:, :k] @ XL.T  # (nw, G)
        if scatter_scale is None:
            return -0.5 * np.sum(r**2 / var, axis=1)
        u = z[:, k]
        s2 = np.exp(2.0 * u)
        v = var[None, :] + s2[:, None]
        lp = -0.5 * np.sum(r**2 / v + np.log(v), axis=1)
        # half-Cauchy(s; scale) in log s: p(u) ∝ s / (1 + (s/scale)²)
        lp += u - np.log1p(s2 / scatter_scale**2)
        return np.where(np.abs(u - math.log(scatter_scale)) < 30.0, lp, -np.inf)

    return log_prob


@contextlib.contextmanager
def _signals_between_steps() -> Iterator[list[int]]:
    """Deliver SIGINT and SIGTERM between sampler steps, not inside emcee.

    emcee wraps the log-probability in a handler that prints a traceback for
    any exception, KeyboardInterrupt included; a Ctrl-C would then print a
    dozen lines. Here the signal is only recorded; the sampling loop breaks
    at the end of the step and the signal's own handler runs once emcee is
    out of the way (raising KeyboardInterrupt, or calibfit's SIGTERM
    exception), so the command line reports one line and cleans up.
    """
    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    pending: list[int] = []
    sigs = (signal.SIGINT, signal.SIGTERM)
    old = {sig: signal.getsignal(sig) for sig in sigs}
    for sig in sigs:
        signal.signal(sig, lambda signum, frame: pending.append(signum))
    try:
        yield pending
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if pending:
        handler = old[pending[0]]
        if callable(handler):
            handler(pending[0], None)
        raise KeyboardInterrupt


def _checked(X: NDArray[np.float64], y: NDArray[np.float64], var: NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    X = np.asarray(X, float)
    y = np.asarray(y, float)
    var = np.asarray(var, float)
    G, _k = X.shape
    if y.shape != (G,) or var.shape != (G,):
        raise ValueError(f"y and var must have shape ({G},), got {y.shape} and {var.shape}")
    if not np.all(var > 0) or not np.all(np.isfinite(var)):
        raise ValueError("var must be finite and positive")
    return X, y, var


def run_chain(sampler: emcee.EnsembleSampler, state: NDArray[np.float64],
              opts: MCMCOptions) -> NDArray[np.float64]:
    """Extend the chain until it is ``tau_factor · max τ`` long (or ``max_steps``); τ.

    The convergence rule of every calibfit sampler (stage 2, bias-only, joint).
    Signals are delivered between steps.
    """
    import emcee  # heavy (~0.3 s): only sampling needs it

    target = opts.initial_steps
    while True:
        n_more = target - sampler.iteration
        if n_more > 0:
            with _signals_between_steps() as pending:
                for step in sampler.sample(state, iterations=n_more):
                    state = step
                    if pending:
                        break
        chain = sampler.get_chain()
        tau = emcee.autocorr.integrated_time(chain, c=5, tol=0, quiet=True)
        tau = np.where(np.isfinite(tau), tau, float(sampler.iteration))
        need = math.ceil(opts.tau_factor * float(tau.max()))
        if sampler.iteration >= need or sampler.iteration >= opts.max_steps:
            return tau
        target = min(opts.max_steps, math.ceil(1.2 * need))


def quality_notes(label: str, n_steps: int, tau: NDArray[np.float64], acceptance: float,
                  opts: MCMCOptions) -> list[str]:
    """The warnings of a chain that is too short or accepts too little."""
    notes = []
    if not n_steps >= opts.tau_factor * float(tau.max()):
        notes.append(f"{label}: MCMC chain of {n_steps} steps is only {n_steps / tau.max():.0f} "
                     f"autocorrelation times long (τ = {tau.max():.0f}; {opts.tau_factor:.0f} "
                     "asked): poorly converged, intervals are approximate")
    if acceptance < opts.min_acceptance:
        notes.append(f"{label}: MCMC acceptance fraction {acceptance:.2f} is low")
    return notes


def sample_linear(
    X: NDArray[np.float64],
    y: NDArray[np.float64],
    var: NDArray[np.float64],
    *,
    rng: np.random.Generator,
    names: tuple[str, ...],
    extra_scatter: bool = False,
    options: MCMCOptions | None = None,
    label: str = "",
) -> CoefficientPosterior:
    """Sample the posterior of ``y = X·β + e``, ``e ~ N(0, var + s²)``, with emcee.

    Parameters
    ----------
    X : ndarray, shape (G, k)
        Design matrix (powers of ΔT).
    y, var : ndarray, shape (G,)
        Observations and their variances (all > 0).
    rng : numpy.random.Generator
        Source of every random draw (walker starts and the sampler's state).
    names : tuple of str
        Names of the k terms.
    extra_scatter : bool
        Sample the extra scatter ``s`` too (needs ``G − k ≥ 2``).
    options : MCMCOptions, optional
    label : str
        Named in warnings (for example ``'S_X'``).

    Returns
    -------
    CoefficientPosterior
        Its ``warnings`` are also issued as :class:`FitQualityWarning`.
    """
    import emcee  # heavy (~0.3 s): only sampling needs it

    opts = options or MCMCOptions()
    X, y, var = _checked(X, y, var)
    G, k = X.shape
    notes: list[str] = []
    if extra_scatter and G - k < 2:
        msg = (f"{label}: extra scatter not sampled: {G} temperatures leave {G - k} degree(s) "
               "of freedom for a polynomial of that order (need 2)")
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
        extra_scatter = False
    beta0, cov0 = wls(X, y, var)
    L = np.linalg.cholesky(cov0 + 1e-300 * np.eye(k)) if k else np.zeros((0, 0))
    scatter_scale = float(np.median(np.sqrt(var))) if extra_scatter else None
    ndim = k + (1 if extra_scatter else 0)
    nw = max(opts.n_walkers, 2 * ndim + 2)
    nw += nw % 2
    log_prob = _log_prob_factory(X, y, var, beta0, L, scatter_scale)
    moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.StretchMove(), 0.2)]
    sampler = emcee.EnsembleSampler(nw, ndim, log_prob, vectorize=True, moves=moves)
    sampler.random_state = np.random.RandomState(int(rng.integers(2**32 - 1))).get_state()
    p0 = rng.standard_normal((nw, ndim))
    if extra_scatter:
        # start the scatter well inside the data's range: a tenth of the noise ± a factor e
        p0[:, k] = math.log(0.1 * scatter_scale) + p0[:, k]
    tau = run_chain(sampler, p0, opts)
    n_steps = sampler.iteration
    acceptance = float(np.mean(sampler.acceptance_fraction))
    for msg in quality_notes(label, n_steps, tau, acceptance, opts):
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
    burn = min(math.ceil(2.0 * tau.max()), n_steps // 2)
    thin = max(1, int(0.5 * tau.min()))
    z = sampler.get_chain(discard=burn, thin=thin, flat=True)
    samples = beta0[None, :] + z[:, :k] @ L.T
    all_names = tuple(names)
    if extra_scatter:
        samples = np.column_stack([samples, np.exp(z[:, k])])
        all_names = (*all_names, "scatter")
    return CoefficientPosterior(
        names=all_names, samples=samples, mean_wls=beta0, cov_wls=cov0,
        tau=np.asarray(tau, float), acceptance=acceptance, n_walkers=nw, n_steps=int(n_steps),
        burn_in=int(burn), thin=int(thin), n_effective=float(nw * (n_steps - burn) / tau.max()),
        converged=bool(n_steps >= opts.tau_factor * float(tau.max())), warnings=tuple(notes),
    )
