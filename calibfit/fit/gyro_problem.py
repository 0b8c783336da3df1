"""The hand-tumble gyroscope fit's input: static means, motions, and start values.

:func:`build_problem` reduces a recording (time, raw gyroscope, the
accelerometer's static windows and gravity's directions) to a
:class:`~calibfit.fit.gyro_model.GyroProblem`; :func:`start_values` finds
where the fit starts; :func:`tau2` estimates the bias wander between windows.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from calibfit.fit import gyro_model as gm
from calibfit.fit.gravity_directions import GravityDirections

__all__ = ["STILL_SIGMA", "build_problem", "start_values", "tau2"]

#: A motion whose gyroscope samples all stay within this many noise σ of the
#: bias saw no rotation: if gravity turned, the recording was spliced.
STILL_SIGMA = 8.0


def build_problem(time: NDArray[np.float64], gyro: NDArray[np.float64],
                  windows: Sequence[tuple[int, int]], dirs: GravityDirections, *,
                  full_scale: float | None = None, b_d: NDArray[np.float64] | None = None,
                  max_gap_s: float | None = None) -> tuple[gm.GyroProblem, list[str]]:
    """Reduce a recording to static gyroscope means and the motions between windows.

    Parameters
    ----------
    time : ndarray, shape (N,)
    gyro : ndarray, shape (N, 3)
        Raw gyroscope output.
    windows : sequence of (int, int)
        Static sample ranges (half-open), in time order, one per row of ``dirs.u``.
    dirs : GravityDirections
    full_scale : float, optional
        Gyroscope saturation limit, raw units about ``b_d``: a motion that
        reaches it cannot be integrated and is left out.
    b_d : ndarray, shape (3,), optional
    max_gap_s : float, optional
        A motion with a time gap longer than this is left out (default: 5
        median sample intervals).

    Returns
    -------
    GyroProblem
    list of str
        Notes on motions left out.
    """
    t = np.asarray(time, dtype=float)
    g = np.asarray(gyro, dtype=float)
    bd = np.zeros(3) if b_d is None else np.broadcast_to(np.asarray(b_d, dtype=float), 3)
    gap = max_gap_s if max_gap_s is not None else 5.0 * float(np.median(np.diff(t)))
    means, covs, pooled, npool = [], [], np.zeros((3, 3)), 0
    for a, b in windows:
        seg = g[a:b]
        means.append(seg.mean(axis=0))
        c = np.cov(seg, rowvar=False)
        covs.append(c / len(seg))
        pooled += c * (len(seg) - 1)
        npool += len(seg) - 1
    means_a = np.array(means)
    covs_a = np.array(covs)
    motions, notes = [], []
    sigma = np.sqrt(np.diag(pooled / max(npool, 1)))
    bias = means_a.mean(axis=0)
    for w in range(len(windows) - 1):
        s, e = windows[w][1] - 1, windows[w + 1][0] + 1
        tt, vv = t[s:e], g[s:e]
        where = f"motion {w} (t = {t[s]:.2f}–{t[e - 1]:.2f} s)"
        if full_scale is not None and np.any(np.abs(vv - bd) >= full_scale):
            notes.append(f"{where}: the gyroscope saturates; left out")
            continue
        if len(tt) > 1 and np.max(np.diff(tt)) > gap:
            notes.append(f"{where}: a time gap of {np.max(np.diff(tt)):.3f} s; left out")
            continue
        tilt = np.degrees(np.arccos(np.clip(dirs.u[w] @ dirs.u[w + 1], -1.0, 1.0)))
        if tilt > 5.0 and np.max(np.abs(vv - bias) / np.maximum(sigma, 1e-12)) < STILL_SIGMA:
            notes.append(f"{where}: gravity turns by {tilt:.0f}° but the gyroscope reads only "
                         "noise (segments spliced together, or the gyroscope not sampled?); "
                         "left out")
            continue
        motions.append(gm.Motion(i=w, j=w + 1, time=tt, raw=vv))
    prob = gm.GyroProblem(motions=tuple(motions), static_mean=means_a, static_cov=covs_a,
                          sample_cov=pooled / max(npool, 1), tau2=np.zeros(3), dirs=dirs,
                          earth=np.zeros((len(windows), 3)))
    return prob, notes


def tau2(prob: gm.GyroProblem, p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bias wander between windows beyond white noise (method of moments), raw units²."""
    K, _ = gm.split(p)
    x = prob.static_mean + np.linalg.solve(K, prob.earth.T).T  # each an estimate of c
    within = np.mean(np.diagonal(prob.static_cov, axis1=1, axis2=2), axis=0)
    return np.clip(np.var(x, axis=0, ddof=1) - within, 0.0, None)


def _motion_cost(p: NDArray[np.float64], prob: gm.GyroProblem) -> float:
    u = prob.dirs.u
    return float(sum(np.sum((u[m.j] - gm.motion_rotation(p, m).T @ u[m.i]) ** 2)
                     for m in prob.motions))


def start_values(prob: gm.GyroProblem, scale_sign: NDArray[np.float64]) -> NDArray[np.float64]:
    """Start values of ``p = (K, c)``: bias from the static means, one scale, the signs of S.

    The scale is the best of a grid over the motions' angles (from the lower
    bound angle(u_i, u_j)/path), the 8 sign patterns are tried at it, and it
    is refined by a bounded 1-D search.

    Parameters
    ----------
    prob : GyroProblem
    scale_sign : ndarray, shape (3,)
        Signs tried first.

    Returns
    -------
    ndarray, shape (12,)
    """
    c0 = prob.static_mean.mean(axis=0)
    u = prob.dirs.u
    ratio = []
    for m in prob.motions:
        ang = np.arccos(np.clip(u[m.i] @ u[m.j], -1, 1))
        path = np.sum(np.linalg.norm(c0 - m.raw, axis=1)[:-1] * np.diff(m.time))
        if path > 0 and ang > np.radians(10):
            ratio.append(ang / path)
    k_low = float(np.median(ratio)) if ratio else 1.0

    def p_of(k: float, sign: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.concatenate([(np.diag(sign) * k).ravel(), c0])

    sign = np.asarray(scale_sign, dtype=float)
    ks = k_low * np.geomspace(0.5, 4.0, 28)
    costs = [_motion_cost(p_of(k, sign), prob) for k in ks]
    k = float(ks[int(np.argmin(costs))])
    signs = [np.array([sx, sy, sz], dtype=float) for sx in (1, -1) for sy in (1, -1)
             for sz in (1, -1)]
    sign = min(signs, key=lambda s: _motion_cost(p_of(k, s), prob))
    res = optimize.minimize_scalar(lambda lk: _motion_cost(p_of(np.exp(lk), sign), prob),
                                   bounds=(np.log(k) - 0.12, np.log(k) + 0.12), method="bounded")
    return p_of(float(np.exp(res.x)), sign)
