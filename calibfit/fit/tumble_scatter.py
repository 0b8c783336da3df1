"""The extra-scatter step of a tumble fit: decide, estimate τ (REML), re-solve.

``TumbleOptions.extra_scatter``:

- ``'auto'`` (default): only when the χ² test of the fit against the window
  noise rejects at the warning level (p below ``chi2_p_warn``, 10⁻³: on white
  noise one fit in a thousand);
- ``'on'``: always estimated (τ may come out 0);
- ``'off'``: never; a failed χ² test then scales the covariance by χ²/dof.

See :mod:`calibfit.fit.scatter` for the model and the estimator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import stats
from calibfit.core.options import TumbleOptions
from calibfit.fit.design import Design, field_vectors
from calibfit.fit.scatter import ScatterEstimate, components, reml_tau2, shape_raw, shape_tilt
from calibfit.fit.solve import Solution, solve
from calibfit.fit.window_model import evaluate, norm_model

__all__ = ["ScatterFit", "directions", "fit_scatter", "linearised"]

_F = NDArray[np.float64]


@dataclass(frozen=True)
class ScatterFit:
    """The extra-scatter decision of one fit and, when on, the re-solved fit.

    Attributes
    ----------
    mode : str
        The option: 'auto', 'on' or 'off'.
    on : bool
        Whether τ was estimated and used.
    reason : str
        Why (one phrase, recorded in ``fit.extra_scatter``).
    estimate : ScatterEstimate or None
    solution : Solution
        The fit with the window covariances ``Σ_w + τ²·K⁻¹K⁻ᵀ`` (the plain
        fit when off).
    p_value : float
        The χ² test against the noise alone (NaN without a degree of freedom).
    """

    mode: str
    on: bool
    reason: str
    estimate: ScatterEstimate | None
    solution: Solution
    p_value: float

    def diagnostics(self, residual_scale: float, unit: str = "mg") -> dict[str, Any]:
        """JSON-ready ``extra_scatter`` of one stage: mode, whether on and why, τ and τ_t."""
        return {"mode": self.mode, "on": self.on, "reason": self.reason,
                **components(self.estimate, residual_scale, unit),
                "chi2_p_value": None if not np.isfinite(self.p_value) else float(self.p_value)}


def directions(design: Design) -> _F | None:
    """The windows' field directions with known orientation, else None."""
    return field_vectors(design.windows) if design.known else None


def linearised(design: Design, values: _F, drift: _F
               ) -> tuple[_F, _F, _F, _F, tuple[_F, _F] | None]:
    """Residuals, Jacobian (free parameters), noise covariance and scatter shapes per window.

    Evaluated on ``design``'s own window covariances (the noise: call it on a
    design without :attr:`~calibfit.fit.design.Design.extra`).

    Returns
    -------
    e : ndarray, shape (W, q)
    J : ndarray, shape (W, q, P)
    V, D : ndarray, shape (W, q, q)
        Noise, and the shape of τ².
    tilt : (ndarray, ndarray) or None
        The shapes of τ_t² and τ_t⁴ (known orientation; :func:`~calibfit.fit.scatter.shape_tilt`).
    """
    free = design.free
    if design.known:
        _, Jw, e = evaluate(design, values, drift)
        covs = design.arrays[1]
        C = np.linalg.cholesky(covs)
        J = np.einsum("wij,wjp->wip", C, Jw)[:, :, free]
        D = np.broadcast_to(shape_raw(values), covs.shape)
        return e, J, covs, D, shape_tilt(values, field_vectors(design.windows))
    e, Jn, sd = norm_model(design, values, drift)
    W = e.shape[0]
    return e[:, None], Jn[:, None, free], (sd**2)[:, None, None], np.ones((W, 1, 1)), None


def _chi2(design: Design, sol: Solution) -> float:
    ew, _, _ = evaluate(design, sol.values, sol.drift)
    return float(np.sum(ew**2))


def fit_scatter(sol: Solution, opts: TumbleOptions, *, iterations: int = 4) -> ScatterFit:
    """Decide on the extra scatter of a solved tumble fit, estimate τ and re-solve.

    Parameters
    ----------
    sol : Solution
        The fit against the noise alone (outliers already dropped).
    opts : TumbleOptions
        ``extra_scatter`` and ``chi2_p_warn``.
    iterations : int
        Most REML / re-solve rounds (it settles in two or three).

    Returns
    -------
    ScatterFit
    """
    mode = opts.extra_scatter
    design = sol.design
    dof = design.dof
    p = float(stats.chi2_sf(_chi2(design, sol), dof)) if dof > 0 else float("nan")
    if mode == "off":
        return ScatterFit(mode, False, "off (--extra-scatter off)", None, sol, p)
    if dof <= 0:
        return ScatterFit(mode, False, "no degree of freedom to estimate it", None, sol, p)
    if mode == "auto" and not p < opts.chi2_p_warn:
        return ScatterFit(mode, False, f"the χ² test passes (p = {p:.2g} ≥ {opts.chi2_p_warn:g})",
                          None, sol, p)
    why = (f"the χ² test rejects (p = {p:.2g} < {opts.chi2_p_warn:g})" if mode == "auto"
           else "on (--extra-scatter on)")
    cur, est, last = sol, None, -1.0
    for _ in range(iterations):
        e, J, V, D, tilt = linearised(design, cur.values, cur.drift)
        est = reml_tau2(e, J, V, D, *(tilt or ()))
        extra = est.shape(cur.values, directions(design)) if est.on else None
        cur = solve(design.with_extra(extra), x0=cur.values, d0=cur.drift)
        now = est.tau2 + est.tilt2
        if abs(now - last) <= 1e-4 * max(now, 1e-300):
            break
        last = now
    assert est is not None
    return ScatterFit(mode, True, why, est, cur, p)
