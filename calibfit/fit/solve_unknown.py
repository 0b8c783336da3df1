"""Unknown orientation: maximum likelihood on the reference field's magnitude.

Each window gives one equation ``|K·(B_D + B − v)| = g`` in the
``sensor-x-xy`` gauge (``K`` lower triangular), its residual weighted by its
variance ``uᵀ·K·Σ·Kᵀ·u``. The fit starts from an algebraic ellipsoid fit
(:func:`ellipsoid_start`) and is refined by Levenberg–Marquardt
(:func:`scipy.optimize.least_squares`), re-weighted until the estimate stops
moving (the residual variance depends weakly on ``K``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.fit.design import Design
from calibfit.fit.window_model import norm_model

__all__ = ["ellipsoid_start", "solve_unknown"]

_F = NDArray[np.float64]


def ellipsoid_start(design: Design) -> _F:
    """Algebraic ellipsoid fit, then a lower-triangular K with the recording's signs."""
    means, _, bd, g = design.arrays
    c0 = means.mean(axis=0)
    s0 = np.abs(means - c0).max()
    x = (means - c0) / s0
    D = np.column_stack(
        [x[:, 0] ** 2, x[:, 1] ** 2, x[:, 2] ** 2, 2 * x[:, 0] * x[:, 1], 2 * x[:, 0] * x[:, 2],
         2 * x[:, 1] * x[:, 2], 2 * x[:, 0], 2 * x[:, 1], 2 * x[:, 2]]
    )  # fmt: skip
    p, *_ = np.linalg.lstsq(D, np.ones(len(x)), rcond=None)
    Q = np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])
    lin = p[6:9]
    centre = -np.linalg.solve(Q, lin)
    k = 1.0 + centre @ Q @ centre
    Qn = Q / k
    gm = float(np.mean(g))
    try:
        # K lower triangular with KᵀK = g²·Qn (in scaled raw units)
        P = np.eye(3)[::-1]
        Lc = np.linalg.cholesky(P @ (gm**2 * Qn) @ P)
        K = P @ Lc.T @ P
    except np.linalg.LinAlgError:
        K = np.diag(np.full(3, gm))
    K = K / s0  # back to raw units
    centre = c0 + s0 * centre
    sign = np.sign(np.diag(K)) * design.windows[0].scale_sign
    K = sign[:, None] * K  # flip rows so that sign(S_j) = scale_sign_j
    M, S = model.ms_from_k(K)
    M = np.tril(M)
    return model.pack(M, S, centre - bd[0])


def solve_unknown(design: Design, x0: _F, d0: _F | None = None) -> tuple[_F, _F, bool]:
    """ML on the field's magnitude, re-weighted until the estimate stops moving.

    Parameters
    ----------
    design : Design
        With unknown orientation.
    x0 : ndarray, shape (12,)
        Start (:func:`ellipsoid_start`, or a previous fit's values).
    d0 : ndarray, optional
        Start of the drift terms (zero when None).

    Returns
    -------
    values : ndarray, shape (12,)
    drift : ndarray, shape (drift.n,)
    converged : bool
        The last least-squares pass succeeded *and* the re-weighting settled
        (a step below 1e-10 of every coefficient's magnitude).
    """
    from scipy.optimize import least_squares  # heavy (~0.3 s): only this solver needs it

    free = design.free
    p = np.concatenate([x0, np.zeros(design.drift.n) if d0 is None else d0])
    settled = success = False
    for _ in range(6):  # re-weight: the residual variance depends weakly on K
        _, _, sd = norm_model(design, p[:12], p[12:])
        scale = design.scales(p[:12])[free]

        def fun(z, sd=sd, scale=scale, base=p):
            q = base.copy()
            q[free] = z * scale
            return norm_model(design, q[:12], q[12:])[0] / sd

        def jac(z, sd=sd, scale=scale, base=p):
            q = base.copy()
            q[free] = z * scale
            return norm_model(design, q[:12], q[12:])[1][:, free] * scale / sd[:, None]

        res = least_squares(fun, p[free] / scale, jac=jac, method="lm", xtol=1e-12,
                            ftol=1e-12, gtol=1e-12, max_nfev=200)  # fmt: skip
        new = p.copy()
        new[free] = res.x * scale
        step = np.max(np.abs(new - p) / design.scales(p[:12]))
        p = new
        success = bool(res.success)
        if step < 1e-10:
            settled = True
            break
    return p[:12], p[12:], success and settled
