"""Extra scatter: model error as a per-window random effect, estimated by REML.

When the residuals of a fit sit far above the window noise (the χ² test
rejects), the windows scatter about the model by more than their noise: a
hand-placed pose trusted as exact, a hold that moved a little, thermal
hysteresis. Weighting the windows by their noise alone then lets the
quietest (longest) windows dominate, and the covariance is too small.

calibfit models that error as a random effect on every window mean, in the
calibrated specific force ``A_w = K·(B_D + B − v_w)`` (``K = M·diag(1/S)``):

    Cov(A_w) = K·Σ_w·Kᵀ + τ²·I + τ_t²·(I − r_w·r_wᵀ)

- ``τ`` (isotropic): anything that moves a window mean in every direction —
  a bias that is not the same in every hold (hysteresis, a bump's offset),
  a sensor outside the linear model;
- ``τ_t`` (tilt, known orientation only): the reference direction ``r_w`` is
  off by a small random angle (hand-placed faces trusted as exact, pose
  jitter on a rig): that moves ``A_w`` perpendicular to ``r_w`` only, by
  ``g·δθ``, so ``τ_t`` is ``g`` times the RMS tilt error per axis across the
  field. A norm residual does not see it (unknown orientation fits only τ).

In raw units ``Cov(v_w) = Σ_w + K⁻¹·(τ²·I + τ_t²·(I − r_w·r_wᵀ))·K⁻ᵀ``, and
the norm residual of an unknown-orientation fit has variance
``uᵀ·K·Σ_w·Kᵀ·u + τ²``. One τ (and one τ_t) per fit, not per axis: with six
to forty windows per-axis variances would be three noisy numbers instead of
one, and the model errors seen in practice are not tied to the sensor's
axes; separating the tilt is what the physics of a misplaced pose says
(an isotropic τ alone under-covers a tilted pose's residual, which lies in a
plane: 88 % instead of 95 % in ``benchmarks/bench_model_error.py``).
τ is in the field's unit (m/s² for gravity) and reported in mg.

τ² is estimated by restricted maximum likelihood (REML) jointly with the
coefficients: at the current solution the model is linearised (residuals
``e``, Jacobian ``J``), and

    −2·ℓ_R(τ², τ_t²) = Σ_w [r_wᵀ·V_w⁻¹·r_w + log det V_w] + log det(Jᵀ·V⁻¹·J)

with ``V_w = Σ_w + τ²·D_w + τ_t²·D_t,w`` and ``r`` the generalised-least-squares
residual of the linearised model at those variances is minimised over
τ², τ_t² ≥ 0 (a grid in log τ² that includes 0, refined by Brent's method
or Nelder–Mead). REML rather than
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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model

__all__ = ["ScatterEstimate", "components", "reml_tau2", "shape_raw", "shape_tilt"]

_F = NDArray[np.float64]
#: The grid of τ² relative to the typical window noise (log-spaced), before Brent's method.
_GRID = np.logspace(-6.0, 6.0, 49)


@dataclass(frozen=True)
class ScatterEstimate:
    """The REML estimate of the extra scatter.

    Attributes
    ----------
    tau2 : float
        τ² (isotropic), field units squared (0 when the residuals do not ask for any).
    tau2_std : float
        Its standard error from the curvature of the REML criterion (NaN at 0).
    lr : float
        ``−2·ℓ_R(0) + 2·ℓ_R(τ̂²)`` (≥ 0): how much better the fit is with the scatter.
    tilt2, tilt2_std : float
        τ_t² (orientation), and its standard error (0 and NaN when not fitted).
    """

    tau2: float
    tau2_std: float
    lr: float
    tilt2: float = 0.0
    tilt2_std: float = float("nan")

    @property
    def tau(self) -> float:
        """τ, field units."""
        return math.sqrt(self.tau2)

    @property
    def tau_std(self) -> float:
        """Standard error of τ (delta method; NaN at τ = 0)."""
        return self.tau2_std / (2.0 * self.tau) if self.tau2 > 0 else float("nan")

    @property
    def tilt(self) -> float:
        """τ_t, field units."""
        return math.sqrt(self.tilt2)

    @property
    def tilt_std(self) -> float:
        """Standard error of τ_t (NaN at 0)."""
        return self.tilt2_std / (2.0 * self.tilt) if self.tilt2 > 0 else float("nan")

    @property
    def on(self) -> bool:
        """Whether any scatter component is above 0."""
        return self.tau2 > 0 or self.tilt2 > 0

    def shape(self, values: _F, directions: _F | None) -> _F:
        """The raw-unit covariance it adds to a window: (3, 3), or (W, 3, 3) with directions.

        Parameters
        ----------
        values : ndarray, shape (12,) or (W, 12)
        directions : ndarray, shape (W, 3) or None
            The windows' field directions (known orientation); None: τ only.
        """
        iso = self.tau2 * shape_raw(values)
        if directions is None or self.tilt2 == 0:
            return iso
        perp, along = shape_tilt(values, directions)
        return iso + self.tilt2 * perp + self.tilt2**2 * along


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


def shape_tilt(values: _F, field: _F) -> tuple[_F, _F]:
    """The raw-unit covariance of a random tilt of the field ``f = g·r``, to second order.

    A tilt by a small angle with per-axis variance ``σ²`` moves ``f`` by
    ``g·δθ`` across ``r`` (variance ``τ_t² = g²σ²`` in each of the two
    directions) and shortens it along ``r`` by ``g·δθ²/2`` (variance
    ``g²σ⁴ = τ_t⁴/g²``): six faces trusted as exact determine S and B from
    the along-axis components alone, where only this second-order term shows.

    Parameters
    ----------
    values : ndarray, shape (12,) or (W, 12)
    field : ndarray, shape (W, 3)
        ``g·r`` of every window (field units).

    Returns
    -------
    perp : ndarray, shape (W, 3, 3)
        ``K⁻¹·(I − r·rᵀ)·K⁻ᵀ``, per unit τ_t².
    along : ndarray, shape (W, 3, 3)
        ``K⁻¹·r·rᵀ·K⁻ᵀ / g²``, per unit τ_t⁴.
    """
    M, S, _ = model.unpack(values)
    Kinv = np.linalg.inv(model.k_from_ms(M, S))
    f = np.asarray(field, float)
    g = np.linalg.norm(f, axis=1)
    r = f / g[:, None]
    rr = r[:, :, None] * r[:, None, :]
    KT = np.swapaxes(Kinv, -1, -2)
    return Kinv @ (np.eye(3)[None] - rr) @ KT, Kinv @ (rr / (g**2)[:, None, None]) @ KT


def _criterion(e: _F, J: _F, V: _F, Ds: tuple[_F, ...], t2: tuple[float, ...],
               along: _F | None = None) -> float:
    """``−2·ℓ_R`` of the linearised model (module docstring), up to a constant."""
    Vt = V + sum(t * D for t, D in zip(t2, Ds, strict=True))
    if along is not None:
        Vt = Vt + t2[1] ** 2 * along
    Vi = np.linalg.inv(Vt)
    _, logdet_v = np.linalg.slogdet(Vt)
    ViJ = Vi @ J  # (W, q, P)
    A = np.tensordot(J, ViJ, axes=([0, 1], [0, 1]))
    b = np.tensordot(ViJ, e, axes=([0, 1], [0, 1]))
    d = np.sqrt(np.diag(A))
    d[d == 0] = 1.0
    As = A / np.outer(d, d)
    sign, logdet_a = np.linalg.slogdet(As)
    if sign <= 0:
        return float("inf")
    step = np.linalg.solve(As, b / d) / d
    r = e - J @ step
    chi2 = float(np.sum(r * (Vi @ r[..., None])[..., 0]))
    return chi2 + float(logdet_v.sum()) + float(logdet_a) + 2.0 * float(np.log(d).sum())


def _curvature_std(f, x: tuple[float, ...], i: int, fmin: float) -> float:
    """Standard error of component ``i`` from the REML curvature (the others held)."""
    t = x[i]
    if t <= 0:
        return float("nan")
    h = 1e-3 * t
    up = tuple(v + h if j == i else v for j, v in enumerate(x))
    dn = tuple(v - h if j == i else v for j, v in enumerate(x))
    f2 = f(up) - 2.0 * fmin + f(dn)
    return math.sqrt(2.0 * h * h / f2) if f2 > 0 else float("nan")


def _refine_1d(f, x: tuple[float, ...], i: int, grid: _F) -> tuple[tuple[float, ...], float]:
    """Brent's method on log τ² of component ``i`` around its grid value."""
    from scipy.optimize import minimize_scalar  # heavy (~0.3 s): only an estimate of τ needs it

    j = int(np.argmin(np.abs(grid - x[i])))
    lo, hi = math.log(grid[max(j - 1, 0)]), math.log(grid[min(j + 1, grid.size - 1)])

    def at(u: float) -> tuple[float, ...]:
        return tuple(math.exp(u) if k == i else v for k, v in enumerate(x))

    res = minimize_scalar(lambda u: f(at(u)), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-6})
    return at(float(res.x)), float(res.fun)


def reml_tau2(e: _F, J: _F, V: _F, D: _F, D_tilt: _F | None = None,
              D_along: _F | None = None) -> ScatterEstimate:
    """REML estimate of τ² (and τ_t²) in ``Cov(e_w) = V_w + τ²·D_w (+ τ_t²·D_t,w)``.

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
    D_tilt : ndarray, shape (W, q, q), optional
        The same per unit τ_t² (known orientation); None fits τ alone.
    D_along : ndarray, shape (W, q, q), optional
        The second-order term of a tilt, per unit τ_t⁴ (:func:`shape_tilt`).

    Returns
    -------
    ScatterEstimate
    """
    e, J, V, D = (np.asarray(a, float) for a in (e, J, V, D))
    Ds = (D,) if D_tilt is None else (D, np.asarray(D_tilt, float))
    tr_d = np.trace(D, axis1=1, axis2=2)
    unit = float(np.median(np.trace(V, axis1=1, axis2=2) / np.where(tr_d > 0, tr_d, np.inf)))
    unit = unit if unit > 0 and math.isfinite(unit) else 1.0

    def f(x: tuple[float, ...]) -> float:
        return _criterion(e, J, V, Ds, x, D_along if D_tilt is not None else None)

    m = len(Ds)
    zero = (0.0,) * m
    f0 = f(zero)
    grid = unit * _GRID
    coarse = grid if m == 1 else grid[::6]  # two components: a 9 × 9 grid and 0, refined below
    axis = np.concatenate([[0.0], coarse])
    cands = [(float(a),) for a in axis] if m == 1 else [
        (float(a), float(b)) for a in axis for b in axis]
    vals = np.array([f(c) for c in cands])
    best = cands[int(np.argmin(vals))]
    fbest = float(vals.min())
    if not fbest < f0:
        return ScatterEstimate(0.0, float("nan"), 0.0)
    for _ in range(2):  # coordinate refinement: each component by Brent, the other held
        for i in range(m):
            if best[i] > 0:
                x, fx = _refine_1d(f, best, i, coarse)
                if fx < fbest:
                    best, fbest = x, fx
    std = [_curvature_std(f, best, i, fbest) for i in range(m)]
    lr = max(f0 - fbest, 0.0)
    if m == 1:
        return ScatterEstimate(best[0], std[0], lr)
    return ScatterEstimate(best[0], std[0], lr, best[1], std[1])


def components(est: ScatterEstimate | None, residual_scale: float,
               unit: str = "mg") -> dict[str, Any]:
    """τ and τ_t with their standard errors in the residual unit (JSON-ready)."""
    def num(x: float) -> float | None:
        return float(x) / residual_scale if np.isfinite(x) else None

    if est is None:
        return {f"tau_{unit}": 0.0, f"tau_{unit}_std": None,
                f"tilt_{unit}": 0.0, f"tilt_{unit}_std": None}
    return {f"tau_{unit}": est.tau / residual_scale, f"tau_{unit}_std": num(est.tau_std),
            f"tilt_{unit}": est.tilt / residual_scale, f"tilt_{unit}_std": num(est.tilt_std)}
