"""Extra scatter: model error as a per-window random effect, estimated by REML.

When the residuals of a fit sit far above the window noise (the χ² test
rejects), the windows scatter about the model by more than their noise: a
hand-placed pose trusted as exact, a hold that moved a little, thermal
hysteresis. Weighting the windows by their noise alone then lets the
quietest (longest) windows dominate, and the covariance is too small.

calibfit models that error as a random effect on every window mean,
isotropic in the calibrated specific force:

    Cov(v_w) = Σ_w + τ²·K⁻¹·K⁻ᵀ      (raw units; K = M·diag(1/S))

so that the calibrated window mean ``A_w = K·(B_D + B − v_w)`` has covariance
``K·Σ_w·Kᵀ + τ²·I`` and the norm residual of an unknown-orientation fit the
variance ``uᵀ·K·Σ_w·Kᵀ·u + τ²``. One τ per fit (not per axis): with six to
forty windows a per-axis τ would be three noisy variances instead of one,
and the model errors seen in practice (orientation errors, bumps, hysteresis
of a bias that is not along one axis) are not tied to the sensor's axes.
τ is in the field's unit (m/s² for gravity) and reported in mg.

τ² is estimated by restricted maximum likelihood (REML) jointly with the
coefficients: at the current solution the model is linearised (residuals
``e``, Jacobian ``J``), and

    −2·ℓ_R(τ²) = Σ_w [r_wᵀ·V_w⁻¹·r_w + log det V_w] + log det(Jᵀ·V⁻¹·J)

with ``V_w = Σ_w + τ²·D_w`` and ``r`` the generalised-least-squares residual
of the linearised model at that τ² is minimised over τ² ≥ 0 (a grid in
log τ² refined by Brent's method, compared with τ² = 0). REML rather than
ML: ML divides the residual sum of squares by the number of equations, not
by the degrees of freedom, and with six faces (18 equations, 12
coefficients) would underestimate τ² by two thirds. The fit is then solved
again with ``V_w`` as the window covariance, and the two steps repeat until
τ settles (twice or three times). The coefficients' covariance is the
Laplace covariance of that weighted fit; it is not scaled by χ²/dof.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model

__all__ = ["ScatterEstimate", "reml_tau2", "shape_raw"]

_F = NDArray[np.float64]
#: The grid of τ² relative to the typical window noise (log-spaced), before Brent's method.
_GRID = np.logspace(-6.0, 6.0, 49)


@dataclass(frozen=True)
class ScatterEstimate:
    """The REML estimate of the extra scatter.

    Attributes
    ----------
    tau2 : float
        τ², field units squared (0 when the residuals do not ask for any).
    tau2_std : float
        Its standard error from the curvature of the REML criterion (NaN at 0).
    lr : float
        ``−2·ℓ_R(0) + 2·ℓ_R(τ̂²)`` (≥ 0): how much better the fit is with τ.
    """

    tau2: float
    tau2_std: float
    lr: float

    @property
    def tau(self) -> float:
        """τ, field units."""
        return math.sqrt(self.tau2)

    @property
    def tau_std(self) -> float:
        """Standard error of τ (delta method; NaN at τ = 0)."""
        return self.tau2_std / (2.0 * self.tau) if self.tau2 > 0 else float("nan")


def shape_raw(values: _F) -> _F:
    """``K⁻¹·K⁻ᵀ``: the raw-unit covariance of a unit isotropic specific-force scatter.

    Parameters
    ----------
    values : ndarray, shape (12,) or (W, 12)
        Coefficient values (one set, or one per window).

    Returns
    -------
    ndarray, shape (3, 3) or (W, 3, 3)
    """
    M, S, _ = model.unpack(values)
    Kinv = np.linalg.inv(model.k_from_ms(M, S))
    return Kinv @ np.swapaxes(Kinv, -1, -2)


def _criterion(e: _F, J: _F, V: _F, D: _F, t2: float) -> float:
    """``−2·ℓ_R(τ²)`` of the linearised model (module docstring), up to a constant."""
    Vt = V + t2 * D
    Vi = np.linalg.inv(Vt)
    _, logdet_v = np.linalg.slogdet(Vt)
    A = np.einsum("wip,wij,wjq->pq", J, Vi, J)
    b = np.einsum("wip,wij,wj->p", J, Vi, e)
    d = np.sqrt(np.diag(A))
    d[d == 0] = 1.0
    As = A / np.outer(d, d)
    sign, logdet_a = np.linalg.slogdet(As)
    if sign <= 0:
        return float("inf")
    step = np.linalg.solve(As, b / d) / d
    r = e - np.einsum("wip,p->wi", J, step)
    chi2 = float(np.einsum("wi,wij,wj->", r, Vi, r))
    return chi2 + float(logdet_v.sum()) + float(logdet_a) + 2.0 * float(np.log(d).sum())


def reml_tau2(e: _F, J: _F, V: _F, D: _F) -> ScatterEstimate:
    """REML estimate of τ² in ``Cov(e_w) = V_w + τ²·D_w`` for a (linearised) model ``e ≈ J·δ``.

    Parameters
    ----------
    e : ndarray, shape (W, q)
        Residuals of each window at the current solution (q = 3 window-mean
        components, or 1 norm).
    J : ndarray, shape (W, q, P)
        Jacobian of the prediction with respect to the P fitted parameters.
    V : ndarray, shape (W, q, q)
        Noise covariance of each window's residual.
    D : ndarray, shape (W, q, q)
        Covariance of each window's residual per unit τ² (field units²).

    Returns
    -------
    ScatterEstimate
    """
    from scipy.optimize import minimize_scalar  # heavy (~0.3 s): only an estimate of τ needs it

    e, J, V, D = (np.asarray(a, float) for a in (e, J, V, D))
    tr_d = np.trace(D, axis1=1, axis2=2)
    unit = float(np.median(np.trace(V, axis1=1, axis2=2) / np.where(tr_d > 0, tr_d, np.inf)))
    unit = unit if unit > 0 and math.isfinite(unit) else 1.0
    f0 = _criterion(e, J, V, D, 0.0)
    grid = unit * _GRID
    vals = np.array([_criterion(e, J, V, D, float(t)) for t in grid])
    i = int(np.argmin(vals))
    if not vals[i] < f0:
        return ScatterEstimate(0.0, float("nan"), 0.0)
    lo = math.log(grid[max(i - 1, 0)])
    hi = math.log(grid[min(i + 1, grid.size - 1)])
    res = minimize_scalar(lambda u: _criterion(e, J, V, D, math.exp(u)), bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-6})
    t2, fmin = (math.exp(float(res.x)), float(res.fun)) if res.fun < vals[i] else (
        float(grid[i]), float(vals[i]))
    # curvature in τ² (central difference, relative step): var(τ̂²) ≈ 2 / f''
    h = 1e-3 * t2
    f2 = (_criterion(e, J, V, D, t2 + h) - 2.0 * fmin + _criterion(e, J, V, D, max(t2 - h, 0.0)))
    std = math.sqrt(2.0 * h * h / f2) if f2 > 0 else float("nan")
    return ScatterEstimate(t2, std, max(f0 - fmin, 0.0))
