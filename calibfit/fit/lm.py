"""Levenberg–Marquardt on column-scaled normal equations (the joint thermal fit's solver)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

__all__ = ["lm_pass"]

_Evaluate = Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]]


def lm_pass(evaluate: _Evaluate, theta: NDArray[np.float64], free: NDArray[np.int64],
            max_iterations: int) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                          NDArray[np.float64], int, bool]:
    """Levenberg–Marquardt on column-scaled normal equations, from ``theta``.

    Returns the solution, its residuals and Jacobian (free columns), the
    iterations taken and whether the last step was negligible.
    """
    r, J = evaluate(theta)
    cost = float(r @ r)
    lam = 1e-3
    converged = False
    iterations = 0
    for _it in range(max_iterations):
        iterations += 1
        D = np.sqrt(np.sum(J**2, axis=0))
        D[D == 0] = 1.0
        Js = J / D
        A = Js.T @ Js
        gvec = Js.T @ r
        while True:
            step_s = -np.linalg.solve(A + lam * np.diag(np.diag(A)), gvec)
            trial = theta.copy()
            trial[free] += step_s / D
            r2, J2 = evaluate(trial)
            cost2 = float(r2 @ r2)
            if np.isfinite(cost2) and cost2 <= cost:
                break
            lam *= 10.0
            if lam > 1e12:
                break
        if not (np.isfinite(cost2) and cost2 <= cost):
            converged = float(np.max(np.abs(step_s))) < 1e-6
            break
        theta, r, J = trial, r2, J2
        small = float(np.max(np.abs(step_s))) < 1e-9 or cost - cost2 <= 1e-14 * max(cost, 1)
        cost = cost2
        lam = max(lam / 10.0, 1e-12)
        if small:
            converged = True
            break
    return theta, r, J, iterations, converged
