"""Gyroscope from a hand tumble: Tedaldi et al. (ICRA 2014), done as maximum likelihood.

Given the static windows the accelerometer found and gravity's direction in
each (:mod:`calibfit.fit.gravity_directions`), the gyroscope's ``M``, ``S`` and
``B`` (frame ``accelerometer``) are the values for which

- the corrected rate is the Earth's rate (or zero) in every static window, and
- the corrected rate, integrated over each motion on SO(3) with the sample
  times of ``time`` (:mod:`calibfit.fit.so3`), carries gravity's direction of
  one window onto the next,

weighted by the full covariance of those residuals (:mod:`calibfit.fit.gyro_model`).
Steps: start values (bias from the static means, one scale by a grid over the
motions' angles, the signs of ``S`` tried), damped Gauss–Newton with exact
Jacobians, covariance from the curvature ``(JᵀΣ⁻¹J)⁻¹`` (widened by χ²/dof
when the χ² test fails), and outlier motions (a bump, a slipped hold) found by
their leverage-corrected χ²(2) and dropped one at a time with a warning.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, stats

from calibfit.core import model
from calibfit.core.errors import FitQualityWarning, IdentifiabilityError
from calibfit.fit import gyro_model as gm
from calibfit.fit.gravity_directions import GravityDirections
from calibfit.fit.gyro_earth import EARTH_RATE, fit_heading, with_earth
from calibfit.fit.gyro_problem import build_problem, start_values, tau2

#: A motion must tilt gravity's direction by more than this to count towards the minimum.
MIN_TILT_DEG = 10.0

__all__ = ["MIN_TILT_DEG", "GyroFitOptions", "GyroMotionFit", "build_problem", "crlb",
           "fit_gyro_motion", "held_out_residuals", "start_values"]


@dataclass(frozen=True)
class GyroFitOptions:
    """Options of the hand-tumble gyroscope fit.

    Attributes
    ----------
    drop_outliers : bool
        Drop outlier motions (leverage-corrected χ²(2) p-value below
        ``outlier_alpha / M``, only while the global χ² test fails).
    outlier_alpha : float
    max_outlier_fraction : float
        At most this fraction of the motions is dropped.
    chi2_p_warn : float
        Warn (and widen the covariance by χ²/dof) when the χ² test's p-value is below this.
    min_motions : int
        Fewer usable motions than this is refused.
    """

    drop_outliers: bool = True
    outlier_alpha: float = 0.01
    max_outlier_fraction: float = 0.25
    chi2_p_warn: float = 1e-3
    min_motions: int = 6


@dataclass(frozen=True)
class GyroMotionFit:
    """Result of a hand-tumble gyroscope fit.

    Attributes
    ----------
    values : ndarray, shape (12,)
        ``M`` (6), ``S`` (raw units per rad/s), ``B`` (raw units).
    covariance : ndarray, shape (12, 12)
    p : ndarray, shape (12,)
        ``(K, c)`` at the solution.
    used, dropped : tuple of int
        Motion indices.
    motion_residual_deg : ndarray, shape (M,)
        Angle between ``Rᵀu_i`` and ``u_j`` of every motion (dropped ones too).
    motion_duration_s, motion_peak_dps : ndarray, shape (M,)
    motion_windows : tuple of (int, int)
        The windows ``(i, j)`` of each motion (a motion left out for saturation
        or a time gap is absent).
    chi2, dof : float, int
    covariance_scale : float
    converged : bool
    earth_rate : str
        ``'none'``, or how the Earth's rate was removed.
    heading_deg : float or None
        Fitted heading of the first window (with the site).
    bias_std_deg_h : ndarray, shape (3,)
        The bias's standard deviation in °/h (what decides whether the Earth's rate is seen).
    warnings : tuple of str
    """

    values: NDArray[np.float64]
    covariance: NDArray[np.float64]
    p: NDArray[np.float64]
    used: tuple[int, ...]
    dropped: tuple[int, ...]
    motion_residual_deg: NDArray[np.float64]
    motion_duration_s: NDArray[np.float64]
    motion_peak_dps: NDArray[np.float64]
    motion_windows: tuple[tuple[int, int], ...]
    chi2: float
    dof: int
    covariance_scale: float
    converged: bool
    earth_rate: str = "none"
    heading_deg: float | None = None
    bias_std_deg_h: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    warnings: tuple[str, ...] = ()

    @property
    def std(self) -> NDArray[np.float64]:
        """Standard deviation of each value."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))


def _whitened(p: NDArray[np.float64], prob: gm.GyroProblem, active: NDArray[np.bool_]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                         NDArray[np.float64]]:
    r, J, extra = gm.residuals(p, prob, active)
    assert J is not None
    L = linalg.cholesky(gm.residual_covariance(p, prob, active, extra), lower=True)
    return r, J, L, linalg.solve_triangular(L, J, lower=True)


def _cost(p: NDArray[np.float64], prob: gm.GyroProblem, active: NDArray[np.bool_],
          L: NDArray[np.float64]) -> float:
    """Whitened cost at ``p`` (infinite where ``K`` is singular: a step there is refused)."""
    K, _ = gm.split(p)
    if not np.all(np.isfinite(p)) or np.linalg.cond(K) > 1e8:
        return np.inf
    r, _, _ = gm.residuals(p, prob, active, jac=False)
    rw = linalg.solve_triangular(L, r, lower=True)
    return float(rw @ rw)


def _solve(p0: NDArray[np.float64], prob: gm.GyroProblem, active: NDArray[np.bool_],
           max_iter: int = 40, max_outer: int = 6) -> tuple[NDArray[np.float64], bool]:
    """Levenberg–Marquardt with the residual covariance held fixed, re-evaluated between solves.

    Within a solve the weights ``chol(Σ)`` are those of the solve's start, so a
    step cannot lower the cost by inflating ``Σ`` (the gyroscope noise
    integrated over a motion grows with ``K``); ``Σ`` is re-evaluated at each
    solve's result until the parameters settle.
    """
    p, converged = p0.copy(), False
    for _ in range(max_outer):
        _, _, L, _ = _whitened(p, prob, active)
        p_new, inner_ok = _lm(p, prob, active, L, max_iter)
        d = np.linalg.norm(_whitened(p_new, prob, active)[3], axis=0)
        moved = np.max(np.abs((p_new - p) * d))
        p = p_new
        if inner_ok and moved < 1e-6:
            converged = True
            break
    return p, converged


def _lm(p0: NDArray[np.float64], prob: gm.GyroProblem, active: NDArray[np.bool_],
        L: NDArray[np.float64], max_iter: int) -> tuple[NDArray[np.float64], bool]:
    p, lam = p0.copy(), 1e-3
    for _ in range(max_iter):
        r, J, _ = gm.residuals(p, prob, active)
        assert J is not None
        rw = linalg.solve_triangular(L, r, lower=True)
        Jw = linalg.solve_triangular(L, J, lower=True)
        cost = rw @ rw
        d = np.linalg.norm(Jw, axis=0)
        d[d == 0] = 1.0
        A = (Jw / d).T @ (Jw / d)
        g = (Jw / d).T @ rw
        while True:
            step = -np.linalg.solve(A + lam * np.eye(12), g) / d
            new = _cost(p + step, prob, active, L)
            if new <= cost or lam > 1e8:
                break
            lam *= 10.0
        if lam > 1e8:
            return p, True  # no step lowers the cost: at the minimum (to rounding)
        p = p + step
        lam = max(lam / 10.0, 1e-9)
        if np.max(np.abs(step * d)) < 1e-9 or cost - new < 1e-12 * (1 + cost):
            return p, True
    return p, False


def _angles(p: NDArray[np.float64], prob: gm.GyroProblem) -> NDArray[np.float64]:
    u = prob.dirs.u
    return np.array([np.degrees(np.arccos(np.clip(
        (gm.motion_rotation(p, m, prob.earth).T @ u[m.i]) @ u[m.j],
                                                  -1.0, 1.0))) for m in prob.motions])


def _motion_pvalues(r: NDArray[np.float64], J: NDArray[np.float64], L: NDArray[np.float64],
                    W: int) -> NDArray[np.float64]:
    """Leverage-corrected χ²(2) p-value of each active motion's residual."""
    S = L @ L.T
    Jw = linalg.solve_triangular(L, J, lower=True)
    cov_p = np.linalg.inv(Jw.T @ Jw)
    V = S - J @ cov_p @ J.T
    out = []
    for k in range((len(r) - 3 * W) // 2):
        s = slice(3 * W + 2 * k, 3 * W + 2 * k + 2)
        out.append(stats.chi2.sf(float(r[s] @ np.linalg.solve(V[s, s], r[s])), 2))
    return np.array(out)


def crlb(p_true: NDArray[np.float64], prob: gm.GyroProblem, b_d: NDArray[np.float64]
         ) -> NDArray[np.float64]:
    """Cramér–Rao bound of ``(M, S, B)``: ``Jv·(JᵀΣ⁻¹J)⁻¹·Jvᵀ`` at ``p_true``, all motions.

    Parameters
    ----------
    p_true : ndarray, shape (12,)
    prob : GyroProblem
    b_d : ndarray, shape (3,)

    Returns
    -------
    ndarray, shape (12, 12)
    """
    active = np.ones(len(prob.motions), dtype=bool)
    _, _, _, Jw = _whitened(p_true, prob, active)
    Jv = gm.jacobian_values(p_true)
    return Jv @ np.linalg.inv(Jw.T @ Jw) @ Jv.T


def _check_identifiable(p: NDArray[np.float64], prob: gm.GyroProblem, where: str) -> None:
    active = np.ones(len(prob.motions), dtype=bool)
    _, _, _, Jw = _whitened(p, prob, active)
    d = np.linalg.norm(Jw, axis=0)
    ev, vec = np.linalg.eigh((Jw / d).T @ (Jw / d))
    if ev[0] < 1e-10 * ev[-1]:
        names = [f"K_{'XYZ'[i // 3]}{'XYZ'[i % 3]}" for i in range(9)] + ["B_X", "B_Y", "B_Z"]
        weak = [names[i] for i in np.argsort(-np.abs(vec[:, 0]))[:3]]
        raise IdentifiabilityError(
            f"{where}: the motions do not determine {', '.join(weak)} (rotations about "
            "too few axes; turn the board about all three axes between holds)")


def fit_gyro_motion(time: NDArray[np.float64], gyro: NDArray[np.float64],
                    windows: Sequence[tuple[int, int]], dirs: GravityDirections, *,
                    b_d: NDArray[np.float64] | None = None,
                    scale_sign: NDArray[np.float64] | None = None,
                    latitude_deg: float | None = None, full_scale: float | None = None,
                    options: GyroFitOptions | None = None, where: str = "gyroscope"
                    ) -> GyroMotionFit:
    """Fit the gyroscope's M, S and B from the holds and motions of a hand tumble.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s (the integrator uses them, not the nominal rate).
    gyro : ndarray, shape (N, 3)
        Raw gyroscope output.
    windows : sequence of (int, int)
        The accelerometer's static windows, in time order.
    dirs : GravityDirections
        Gravity's direction in each window and the joint covariance.
    b_d : ndarray, shape (3,), optional
        The gyroscope's fixed offset.
    scale_sign : ndarray, shape (3,), optional
        Start signs of ``S`` (the motions determine them; default −1).
    latitude_deg : float, optional
        Site latitude: the Earth's rate is removed.
    full_scale : float, optional
        Saturation limit (raw units about ``b_d``).
    options : GyroFitOptions, optional
    where : str
        Names the recording in messages.

    Returns
    -------
    GyroMotionFit

    Raises
    ------
    IdentifiabilityError
        Too few usable motions, or motions about too few axes.
    """
    opts = options or GyroFitOptions()
    bd = np.zeros(3) if b_d is None else np.broadcast_to(np.asarray(b_d, dtype=float), 3)
    sign = -np.ones(3) if scale_sign is None else np.broadcast_to(np.asarray(scale_sign), 3)
    prob, notes = build_problem(time, gyro, windows, dirs, full_scale=full_scale, b_d=bd)
    notes = [f"{where}: {n}" for n in notes]
    u = dirs.u
    tilting = sum(u[m.i] @ u[m.j] < np.cos(np.radians(MIN_TILT_DEG)) for m in prob.motions)
    if tilting < opts.min_motions:
        raise IdentifiabilityError(
            f"{where}: {tilting} of {len(prob.motions)} usable motions between static windows "
            f"turn gravity's direction by more than {MIN_TILT_DEG:g}°; at least "
            f"{opts.min_motions} are needed (a turn about the vertical carries gravity onto "
            "itself and determines nothing; turn the board from face to face)"
            + (f"; {len(notes)} left out, e.g. {notes[0][len(where) + 2:]}" if notes else ""))
    lat = None if latitude_deg is None else np.radians(latitude_deg)
    if lat is not None:
        prob = with_earth(prob, lat, None)
    p = start_values(prob, sign)
    prob = replace(prob, tau2=tau2(prob, p))
    _check_identifiable(p, prob, where)
    active = np.ones(len(prob.motions), dtype=bool)
    p, converged = _solve(p, prob, active)
    heading = None
    if lat is not None:
        heading = fit_heading(prob, lat, p)
        prob = with_earth(prob, lat, p, heading)
    prob = replace(prob, tau2=tau2(prob, p))
    p, converged = _solve(p, prob, active)
    while opts.drop_outliers:
        r, J, L, _ = _whitened(p, prob, active)
        rw = linalg.solve_triangular(L, r, lower=True)
        dof = len(r) - 12
        if stats.chi2.sf(rw @ rw, dof) >= opts.chi2_p_warn:
            break
        n_active = int(active.sum())
        if (len(active) - n_active + 1 > opts.max_outlier_fraction * len(active)
                or n_active - 1 < opts.min_motions):
            break
        pv = _motion_pvalues(r, J, L, prob.n_windows)
        k = int(np.argmin(pv))
        if pv[k] >= opts.outlier_alpha / n_active:
            break
        idx = np.flatnonzero(active)[k]
        m = prob.motions[idx]
        ang = _angles(p, prob)[idx]
        notes.append(f"{where}: motion from window {m.i} to {m.j} (t = {m.time[0]:.2f} s) "
                     f"dropped as an outlier: rotation residual {ang:.2f}° (p = {pv[k]:.1e}); "
                     "a bump or a hold that slipped")
        active[idx] = False
        p, converged = _solve(p, prob, active)
    return _result(p, prob, active, converged, notes, opts, bd, lat, heading, where)


def _result(p: NDArray[np.float64], prob: gm.GyroProblem, active: NDArray[np.bool_],
            converged: bool, notes: list[str], opts: GyroFitOptions, bd: NDArray[np.float64],
            lat: float | None, heading: float | None, where: str) -> GyroMotionFit:
    r, _, L, Jw = _whitened(p, prob, active)
    rw = linalg.solve_triangular(L, r, lower=True)
    chi2, dof = float(rw @ rw), len(r) - 12
    Jv = gm.jacobian_values(p)
    cov = Jv @ np.linalg.inv(Jw.T @ Jw) @ Jv.T
    scale = 1.0
    msgs = list(notes)
    if stats.chi2.sf(chi2, dof) < opts.chi2_p_warn:
        scale = chi2 / dof
        msgs.append(f"{where}: χ²/dof = {chi2 / dof:.2f} of the gyroscope fit is far above 1 "
                    "(motions or holds the model does not explain); covariance widened by it")
    cov = cov * scale
    K, _ = gm.split(p)
    bias_std = np.sqrt(np.diag(cov)[9:12]) * np.abs(np.diag(K)) * 180 / np.pi * 3600
    earth_dh = EARTH_RATE * 180 / np.pi * 3600
    if lat is None and np.min(bias_std) < earth_dh / 3:
        msgs.append(f"{where}: the gyroscope's bias is determined to {np.min(bias_std):.1f} °/h, "
                    f"finer than the Earth's rate ({earth_dh:.1f} °/h): give the site's "
                    "latitude_deg so that it is removed")
    if not converged:
        msgs.append(f"{where}: the gyroscope fit did not converge")
    for msg in msgs:
        warnings.warn(msg, FitQualityWarning, stacklevel=3)
    peak = np.array([np.degrees(np.max(np.linalg.norm((gm.split(p)[1] - m.raw) @ K.T, axis=1)))
                     for m in prob.motions])
    earth = "none" if lat is None else (
        "vertical from gravity, horizontal with a fitted heading" if heading is not None
        else "vertical from gravity")
    return GyroMotionFit(
        values=gm.values_from_p(p, bd), covariance=cov, p=p,
        used=tuple(int(i) for i in np.flatnonzero(active)),
        dropped=tuple(int(i) for i in np.flatnonzero(~active)),
        motion_residual_deg=_angles(p, prob),
        motion_duration_s=np.array([m.duration_s for m in prob.motions]),
        motion_peak_dps=peak, motion_windows=tuple((m.i, m.j) for m in prob.motions),
        chi2=chi2, dof=dof, covariance_scale=scale, converged=converged,
        earth_rate=earth, heading_deg=None if heading is None else float(np.degrees(heading)),
        bias_std_deg_h=bias_std, warnings=tuple(msgs))



def held_out_residuals(time: NDArray[np.float64], gyro: NDArray[np.float64],
                       windows: Sequence[tuple[int, int]], dirs: GravityDirections,
                       values: NDArray[np.float64], b_d: NDArray[np.float64], *,
                       latitude_deg: float | None = None, full_scale: float | None = None
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A calibration's residuals on a tumble it did not see.

    Parameters
    ----------
    time, gyro : ndarray
        The held-out recording's time and raw gyroscope output.
    windows : sequence of (int, int)
        Its static windows (from its accelerometer), in time order.
    dirs : GravityDirections
        Gravity's direction in each (through the accelerometer calibration
        the gyroscope was referred to).
    values : ndarray, shape (12,)
        The gyroscope's coefficients (M, S, B).
    b_d : ndarray, shape (3,)
    latitude_deg : float, optional
        The site: the Earth's rate is removed (heading fitted, as in the fit).
    full_scale : float, optional

    Returns
    -------
    rotation_deg : ndarray, shape (M,)
        Angle between ``Rᵀ·u_i`` and ``u_j`` of each motion.
    rate_dps : ndarray, shape (W,)
        ``|ω̄_w − e_w|`` of each static window, °/s.
    """
    bd = np.broadcast_to(np.asarray(b_d, dtype=float), 3)
    M, S, B = model.unpack(values)
    p = np.concatenate([model.k_from_ms(M, S).ravel(), bd + B])
    prob, _ = build_problem(time, gyro, windows, dirs, full_scale=full_scale, b_d=bd)
    if latitude_deg is not None:
        lat = np.radians(latitude_deg)
        prob = with_earth(prob, lat, None)
        prob = with_earth(prob, lat, p, fit_heading(prob, lat, p))
    K, c = gm.split(p)
    rate = np.linalg.norm((c - prob.static_mean) @ K.T - prob.earth, axis=1)
    return _angles(p, prob), np.degrees(rate)
