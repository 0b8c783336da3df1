"""Tumble fit at one temperature: M, S and B from static windows.

Known orientation (windows with ``reference``): the inverse model
``v = d − g·L·r`` with ``L = diag(S)·M⁻¹`` and ``d = B_D + B`` is linear in
``(L, d)`` and its noise is additive on the window mean, so generalised least
squares weighted by each window's covariance is the exact maximum-likelihood
estimate; ``(M, S, B)`` follow by the exact conversion, and by invariance
they are the ML estimate too.

Unknown orientation: maximum likelihood on the gravity norm
``|K·(B_D + B − v)| = g`` in the ``sensor-x-xy`` gauge (``K`` lower
triangular), each residual weighted by its variance ``uᵀ·K·Σ·Kᵀ·u``;
started from an algebraic ellipsoid fit and refined by Gauss–Newton
(Levenberg–Marquardt, :func:`scipy.optimize.least_squares`).

Before solving, :func:`check_identifiable` refuses designs that cannot
determine the coefficients, naming the ones left open. After solving,
residuals are compared with the noise (χ² per degree of freedom); a clear
outlier window is dropped with a warning.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from calibfit import model
from calibfit.errors import FitQualityWarning, IdentifiabilityError
from calibfit.fisher import FREE_KNOWN, FREE_UNKNOWN, fisher, jacobian_known, jacobian_norm
from calibfit.fisher import undetermined as _undetermined
from calibfit.windows import StaticWindow

__all__ = ["MG", "TumbleFit", "TumbleOptions", "check_identifiable", "fit_tumble"]

#: One milli-g in m/s².
MG = 9.80665e-3


@dataclass(frozen=True)
class TumbleOptions:
    """Options of the tumble fit.

    Parameters
    ----------
    orientation : {'auto', 'known', 'unknown'}
        'auto': known when every window has a reference.
    drop_outliers : bool
        Drop clear outlier windows (at most ``max_outlier_fraction``).
    max_outlier_fraction : float
    outlier_factor : float
        A window is an outlier when its deleted residual statistic exceeds
        this many times the median of the others and the χ² test fails.
    chi2_p_warn : float
        Warn when the χ² test's p-value is below this.
    condition_warn : float
        Warn when the condition number of the Fisher information, in
        relative units (misalignment in rad, scale relative, bias in g), is
        above this: some combination of coefficients is that many times
        less well determined than the best one (1.7 for a 26-pose rig).
    scale_covariance : bool
        Inflate the covariance by χ²/dof when the χ² test fails.
    """

    orientation: str = "auto"
    drop_outliers: bool = True
    max_outlier_fraction: float = 0.1
    outlier_factor: float = 25.0
    chi2_p_warn: float = 1e-3
    condition_warn: float = 100.0
    scale_covariance: bool = True


@dataclass(frozen=True)
class TumbleFit:
    """Result of one tumble fit.

    Attributes
    ----------
    values : ndarray, shape (12,)
        Coefficient values in :data:`calibfit.model.COEFF_NAMES` order.
    covariance : ndarray, shape (12, 12)
        Laplace covariance (zero rows for gauge-fixed terms).
    frame : str
        'reference' or 'sensor-x-xy'.
    windows : tuple of StaticWindow
        Windows used.
    dropped : tuple of StaticWindow
        Windows dropped as outliers.
    temperature_c : float
        Mean window temperature (NaN when unknown).
    norm_residual_mg : ndarray, shape (W,)
        ``|A| − g`` per used window, mg.
    reference_residual_mg : ndarray, shape (W,) or None
        ``|A − g·r|`` per used window, mg (known orientation).
    chi2, dof : float, int
        Goodness of fit in units of the window noise.
    covariance_scale : float
        Factor applied to the covariance (1 unless the χ² test failed).
    condition : float
        Condition number of the scaled Fisher information.
    converged : bool
    warnings : tuple of str
    """

    values: NDArray[np.float64]
    covariance: NDArray[np.float64]
    frame: str
    windows: tuple[StaticWindow, ...]
    dropped: tuple[StaticWindow, ...]
    temperature_c: float
    norm_residual_mg: NDArray[np.float64]
    reference_residual_mg: NDArray[np.float64] | None
    chi2: float
    dof: int
    covariance_scale: float
    condition: float
    converged: bool
    warnings: tuple[str, ...] = field(default=())

    @property
    def std(self) -> NDArray[np.float64]:
        """Standard deviation of each value."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def chi2_per_dof(self) -> float:
        """χ²/dof (NaN with no degree of freedom)."""
        return self.chi2 / self.dof if self.dof > 0 else float("nan")

    def diagnostics(self) -> dict[str, Any]:
        """JSON-ready diagnostics for the coefficient file's ``fit``."""
        return {
            "frame": self.frame,
            "windows_used": len(self.windows),
            "windows_dropped": [w.key for w in self.dropped],
            "temperature_c": None if np.isnan(self.temperature_c) else self.temperature_c,
            "norm_residual_mg_rms": float(np.sqrt(np.mean(self.norm_residual_mg**2))),
            "reference_residual_mg_rms": (
                None
                if self.reference_residual_mg is None
                else float(np.sqrt(np.mean(self.reference_residual_mg**2)))
            ),
            "chi2": self.chi2,
            "dof": self.dof,
            "chi2_per_dof": self.chi2_per_dof,
            "covariance_scale": self.covariance_scale,
            "condition_number": self.condition,
            "converged": self.converged,
            "warnings": list(self.warnings),
        }


def _stack(windows: Sequence[StaticWindow]) -> tuple[NDArray[np.float64], ...]:
    means = np.array([w.mean for w in windows])
    covs = np.array([w.cov_mean for w in windows])
    bd = np.array([w.b_d for w in windows])
    g = np.array([w.g_local for w in windows])
    return means, covs, bd, g


def _is_known(windows: Sequence[StaticWindow], orientation: str) -> bool:
    have = [w.reference is not None for w in windows]
    if orientation == "known":
        if not all(have):
            raise IdentifiabilityError(
                "orientation 'known' asked, but some windows have no reference row",
                file=windows[0].source or None,
                recording=windows[0].recording,
                field="reference",
            )
        return True
    if orientation == "unknown":
        return False
    return bool(have) and all(have)


def _nominal(windows: Sequence[StaticWindow], known: bool) -> NDArray[np.float64]:
    """A rough coefficient guess from the raw spread, for design checks."""
    means, _, bd, g = _stack(windows)
    lo, hi = means.min(axis=0), means.max(axis=0)
    half = (hi - lo) / 2
    scale = np.median(half) / np.mean(g) if np.any(half > 0) else 1.0
    sign = np.array(windows[0].scale_sign)
    values = np.zeros(12)
    values[6:9] = sign * max(scale, 1e-12)
    values[9:12] = (hi + lo) / 2 - bd[0]
    return values


def _magnitudes(values: NDArray[np.float64]) -> NDArray[np.float64]:
    s = np.abs(values[6:9]).mean()
    mag = np.ones(12)
    mag[0:6] = 1.0
    mag[6:9] = s
    mag[9:12] = s * 9.80665
    return mag


def check_identifiable(windows: Sequence[StaticWindow], known: bool) -> None:
    """Refuse a design that cannot determine the coefficients.

    Parameters
    ----------
    windows : sequence of StaticWindow
    known : bool
        Known orientation (12 unknowns, 3 equations per window) or unknown
        (9 unknowns, one equation per window).

    Raises
    ------
    IdentifiabilityError
        Too few windows, or directions that leave coefficients undetermined
        (all in one plane, an axis never loaded); names them.
    """
    src = (windows[0].source or None) if windows else None
    rec = windows[0].recording if windows else None
    n_unknown = 12 if known else 9
    need = 4 if known else 9
    if known:
        labels = {w.label for w in windows}
        n_dir = len({tuple(np.round(w.reference, 6)) for w in windows})
    else:
        labels = set()
        n_dir = len(windows)
    count = n_dir if known else len(windows)
    if count < need:
        what = "distinct orientations" if known else "static windows"
        raise IdentifiabilityError(
            f"too few poses: {count} {what} for {n_unknown} unknowns "
            f"({'known' if known else 'unknown'} orientation needs at least {need}; "
            f"{'12–26' if known else '12–40'} well spread are better)",
            file=src,
            recording=rec,
            field="pose" if labels else None,
        )
    values = _nominal(windows, known)
    means, covs, bd, _g = _stack(windows)
    if known:
        g_ref = np.array([w.g_local * w.reference for w in windows])
        F = fisher(values, means, covs, g_ref=g_ref)
        free = FREE_KNOWN
    else:
        # normalised directions from the rough centre stand in for the unknown ones
        F = fisher(values, means, covs, b_d=bd)
        free = FREE_UNKNOWN
    names = _undetermined(F, free, _magnitudes(values), rtol=1e-8)
    if names:
        raise IdentifiabilityError(
            f"degenerate design: the {len(windows)} poses cannot determine "
            f"{', '.join(names)} (directions all in one plane, or an axis never loaded; "
            "add poses that tilt every axis up and down)",
            file=src,
            recording=rec,
            field="pose",
        )


def _solve_known(windows: Sequence[StaticWindow]) -> NDArray[np.float64]:
    """Exact GLS in (L, d), converted to coefficient values."""
    means, covs, bd, g = _stack(windows)
    r = np.array([w.reference for w in windows]) * g[:, None]
    W = r.shape[0]
    X = np.zeros((W, 3, 12))
    for j in range(3):
        X[:, j, 3 * j : 3 * j + 3] = -r
        X[:, j, 9 + j] = 1.0
    winv = np.linalg.inv(covs)
    A = np.einsum("wip,wij,wjq->pq", X, winv, X)
    b = np.einsum("wip,wij,wj->p", X, winv, means - bd)
    theta = np.linalg.solve(A, b)
    L = theta[:9].reshape(3, 3)
    M, S = model.ms_from_k(np.linalg.inv(L))
    return model.pack(M, S, theta[9:12])


def _ellipsoid_init(windows: Sequence[StaticWindow]) -> NDArray[np.float64]:
    """Algebraic ellipsoid fit, then a lower-triangular K with the recording's signs."""
    means, _, bd, g = _stack(windows)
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
    sign = np.sign(np.diag(K)) * windows[0].scale_sign
    K = sign[:, None] * K  # flip rows so that sign(S_j) = scale_sign_j
    M, S = model.ms_from_k(K)
    M = np.tril(M)
    return model.pack(M, S, centre - bd[0])


def _solve_unknown(
    windows: Sequence[StaticWindow], x0: NDArray[np.float64]
) -> tuple[NDArray[np.float64], bool]:
    from scipy.optimize import least_squares

    means, covs, bd, g = _stack(windows)
    free = np.array(FREE_UNKNOWN)
    values = x0.copy()
    converged = False
    for _ in range(4):  # re-weight: the residual variance depends weakly on K
        _, _, dv = jacobian_norm(values, means, bd)
        sd = np.sqrt(np.einsum("wi,wij,wj->w", dv, covs, dv))
        scale = _magnitudes(values)[free]

        def fun(z, sd=sd, scale=scale, base=values):
            v = base.copy()
            v[free] = z * scale
            n, _, _ = jacobian_norm(v, means, bd)
            return (n - g) / sd

        def jac(z, sd=sd, scale=scale, base=values):
            v = base.copy()
            v[free] = z * scale
            _, J, _ = jacobian_norm(v, means, bd)
            return J[:, free] * scale / sd[:, None]

        res = least_squares(fun, values[free] / scale, jac=jac, method="lm", xtol=1e-12,
                            ftol=1e-12, gtol=1e-12, max_nfev=200)  # fmt: skip
        new = values.copy()
        new[free] = res.x * scale
        step = np.max(np.abs(new - values) / _magnitudes(values))
        values = new
        converged = bool(res.success)
        if step < 1e-10:
            break
    return values, converged


def _residuals(values, windows, known):
    means, covs, bd, g = _stack(windows)
    M, S, B = model.unpack(values)
    K = model.k_from_ms(M, S)
    A = (bd + B - means) @ K.T
    norm_mg = (np.linalg.norm(A, axis=1) - g) / MG
    ref_mg = None
    if known:
        gr = np.array([w.g_local * w.reference for w in windows])
        ref_mg = np.linalg.norm(A - gr, axis=1) / MG
        pred, _ = jacobian_known(values, gr)
        e = means - bd - pred
        stat = np.einsum("wi,wij,wj->w", e, np.linalg.inv(covs), e)
    else:
        _, _, dv = jacobian_norm(values, means, bd)
        var = np.einsum("wi,wij,wj->w", dv, covs, dv)
        stat = (norm_mg * MG) ** 2 / var
    return norm_mg, ref_mg, stat


def _solve(windows, known, x0=None):
    if known:
        return _solve_known(windows), True
    return _solve_unknown(windows, _ellipsoid_init(windows) if x0 is None else x0)


def fit_tumble(windows: Sequence[StaticWindow], options: TumbleOptions | None = None) -> TumbleFit:
    """Fit M, S and B to the static windows of one temperature.

    Parameters
    ----------
    windows : sequence of StaticWindow
        All at (about) one temperature; with ``reference`` for a rig.
    options : TumbleOptions, optional

    Returns
    -------
    TumbleFit

    Raises
    ------
    IdentifiabilityError
        Too few or degenerate poses.
    """
    opts = options or TumbleOptions()
    windows = tuple(windows)
    if not windows:
        raise IdentifiabilityError("no static windows found: nothing to fit")
    known = _is_known(windows, opts.orientation)
    check_identifiable(windows, known)
    per_window = 3 if known else 1
    n_par = 12 if known else 9
    notes: list[str] = []

    values, converged = _solve(windows, known)
    norm_mg, ref_mg, stat = _residuals(values, windows, known)
    used = list(windows)
    dropped: list[StaticWindow] = []
    max_drop = int(np.floor(opts.max_outlier_fraction * len(windows)))

    def chi2_fails(stat_: NDArray[np.float64], n_win: int) -> bool:
        dof_ = per_window * n_win - n_par
        return dof_ > 0 and stats.chi2.sf(float(stat_.sum()), dof_) < opts.chi2_p_warn

    while opts.drop_outliers and len(dropped) < max_drop and chi2_fails(stat, len(used)):
        worst = int(np.argmax(stat))
        rest = used[:worst] + used[worst + 1 :]
        if len(rest) * per_window <= n_par:
            break
        try:
            check_identifiable(rest, known)
        except IdentifiabilityError:
            break
        v2, c2 = _solve(rest, known, values)
        # deleted residual of the worst window against the fit without it
        _, _, stat_all = _residuals(v2, used, known)
        others = np.delete(stat_all, worst)
        if stat_all[worst] < opts.outlier_factor * max(np.median(others), per_window):
            break
        w = used[worst]
        msg = (
            f"{w.source + ': ' if w.source else ''}recording '{w.recording}': window "
            f"samples {w.start}–{w.stop} (label {w.label}) dropped as an outlier: its residual "
            f"is {np.sqrt(stat_all[worst] / per_window):.0f}σ (bumped or moved during the hold?)"
        )
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
        dropped.append(w)
        used = rest
        values, converged = v2, c2
        norm_mg, ref_mg, stat = _residuals(values, used, known)

    means, covs, bd, _g = _stack(used)
    if known:
        F = fisher(values, means, covs, g_ref=np.array([w.g_local * w.reference for w in used]))
        free = list(FREE_KNOWN)
    else:
        F = fisher(values, means, covs, b_d=bd)
        free = list(FREE_UNKNOWN)
    mag = _magnitudes(values)[free]
    Fs = F[np.ix_(free, free)] * np.outer(mag, mag)
    cov = np.zeros((12, 12))
    cov[np.ix_(free, free)] = np.linalg.inv(Fs) * np.outer(mag, mag)
    ev, evec = np.linalg.eigh(Fs)
    condition = float(np.sqrt(ev.max() / ev.min())) if ev.min() > 0 else float("inf")
    if condition > opts.condition_warn:
        weak = [model.COEFF_NAMES[free[i]] for i in np.flatnonzero(np.abs(evec[:, 0]) > 0.3)]
        src = used[0].source
        msg = (
            f"{src + ': ' if src else ''}recording '{used[0].recording}': poorly conditioned "
            f"design (condition number {condition:.3g}): "
            + (f"{weak[0]} is" if len(weak) == 1 else f"the combination of {', '.join(weak)} is")
            + f" determined {condition:.3g}× worse than the best-determined one; "
            "add poses that tilt the axes involved up and down"
        )
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)

    dof = per_window * len(used) - n_par
    chi2 = float(stat.sum())
    cov_scale = 1.0
    if dof > 0 and stats.chi2.sf(chi2, dof) < opts.chi2_p_warn:
        noise_mg = float(np.sqrt(np.mean([np.trace(c) / 3 for c in covs]))) * np.mean(
            1 / np.abs(values[6:9])) / MG  # fmt: skip
        msg = (
            f"residuals sit far above the noise: χ²/dof = {chi2 / dof:.3g} "
            f"(RMS norm residual {np.sqrt(np.mean(norm_mg**2)):.3g} mg against window noise "
            f"≈ {noise_mg:.2g} mg); poses placed by hand but trusted as exact orientations, "
            "a moving rig, or a sensor outside the linear model?"
        )
        src = used[0].source
        msg = f"{src + ': ' if src else ''}recording '{used[0].recording}': {msg}"
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
        if opts.scale_covariance:
            cov_scale = chi2 / dof
            cov = cov * cov_scale
    if not converged:
        msg = "the tumble fit did not converge"
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
    temps = np.array([w.temperature_c for w in used])
    t_mean = float(np.mean(temps)) if np.all(np.isfinite(temps)) else float("nan")
    return TumbleFit(
        values=values,
        covariance=cov,
        frame="reference" if known else "sensor-x-xy",
        windows=tuple(used),
        dropped=tuple(dropped),
        temperature_c=t_mean,
        norm_residual_mg=norm_mg,
        reference_residual_mg=ref_mg,
        chi2=chi2,
        dof=dof,
        covariance_scale=cov_scale,
        condition=condition,
        converged=converged,
        warnings=tuple(notes),
    )
