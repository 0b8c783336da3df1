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

from calibfit.core import model
from calibfit.core.errors import FitQualityWarning, IdentifiabilityError
from calibfit.core.options import TumbleOptions
from calibfit.fit.fisher import (
    FREE_KNOWN,
    FREE_UNKNOWN,
    check_covariances,
    fisher,
    jacobian_known,
    jacobian_norm,
)
from calibfit.fit.fisher import undetermined as _undetermined
from calibfit.windows.static import StaticWindow

__all__ = ["MG", "TumbleFit", "TumbleOptions", "check_identifiable", "fit_tumble"]

#: One milli-g in m/s².
MG = 9.80665e-3


@dataclass(frozen=True)
class TumbleFit:
    """Result of one tumble fit.

    Attributes
    ----------
    values : ndarray, shape (12,)
        Coefficient values in :data:`calibfit.core.model.COEFF_NAMES` order.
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
        The solver converged: every pass of the re-weighted norm fit ended
        with the estimate settled (always True for the linear known fit).
    warnings : tuple of str
    bias_drift : str
        'none' or 'linear' (the option the fit used).
    drift : ndarray, shape (R, 3) or None
        Fitted bias drift of each recording in ``drift_recordings``, raw
        units per second (None without drift terms).
    drift_std : ndarray, shape (R, 3) or None
        Its standard deviation (scaled with the covariance).
    drift_recordings : tuple of str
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
    bias_drift: str = "none"
    drift: NDArray[np.float64] | None = None
    drift_std: NDArray[np.float64] | None = None
    drift_recordings: tuple[str, ...] = ()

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
            "bias_drift": self._drift_diagnostics(),
        }

    def _drift_diagnostics(self) -> dict[str, Any]:
        out: dict[str, Any] = {"model": self.bias_drift, "recordings": {}}
        if self.drift is None or self.drift_std is None:
            return out
        mg = np.abs(self.values[6:9]) * MG  # raw units per mg
        for name, d, sd in zip(self.drift_recordings, self.drift, self.drift_std, strict=True):
            out["recordings"][name] = {
                "raw_per_s": [float(x) for x in d],
                "raw_per_s_std": [float(x) for x in sd],
                "mg_per_s": [float(x) for x in d / mg],
                "mg_per_s_std": [float(x) for x in sd / mg],
            }
        return out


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
    check_covariances(windows)  # also when called on its own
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
    if np.all(np.isfinite(F)):
        names = _undetermined(F, free, _magnitudes(values), rtol=1e-8)
    else:  # e.g. every window the same raw mean: no direction at all to normalise
        names = [model.COEFF_NAMES[i] for i in free]
    if names:
        raise IdentifiabilityError(
            f"degenerate design: the {len(windows)} poses cannot determine "
            f"{', '.join(names)} (directions all in one plane, or an axis never loaded; "
            "add poses that tilt every axis up and down)",
            file=src,
            recording=rec,
            field="pose",
        )


@dataclass(frozen=True)
class _Drift:
    """Linear bias-drift nuisance terms: one 3-vector per recording with ≥ 2 windows."""

    keys: tuple[tuple[str, str], ...]  # (source, recording) of each drift term
    centres: tuple[float, ...]  # reference time of each (its first window's start), s

    @property
    def n(self) -> int:
        return 3 * len(self.keys)

    @staticmethod
    def of(windows: Sequence[StaticWindow], mode: str) -> _Drift:
        if mode == "none":
            return _Drift((), ())
        if mode != "linear":
            raise ValueError(f"bias_drift must be 'none' or 'linear', not {mode!r}")
        groups: dict[tuple[str, str], list[float]] = {}
        for w in windows:
            groups.setdefault((w.source, w.recording), []).append(0.5 * (w.t_start + w.t_stop))
        keys = tuple(k for k, t in groups.items() if len(t) >= 2 and np.ptp(t) > 0)
        # reference time: the first window's first sample, so B is the bias at the start of
        # the recording (a walk's truth is where it started; see docs/fitting.md)
        starts: dict[tuple[str, str], float] = {}
        for w in windows:
            k = (w.source, w.recording)
            starts[k] = min(starts.get(k, np.inf), w.t_start)
        return _Drift(keys, tuple(starts[k] for k in keys))

    def design(self, windows: Sequence[StaticWindow]) -> tuple[NDArray[np.int64], NDArray]:
        """Drift term index (−1: none) and time from its centre, s, of each window."""
        pos = {k: i for i, k in enumerate(self.keys)}
        idx = np.array([pos.get((w.source, w.recording), -1) for w in windows], dtype=np.int64)
        dt = np.array([0.5 * (w.t_start + w.t_stop) - self.centres[i] if i >= 0 else 0.0
                       for w, i in zip(windows, idx, strict=True)])  # fmt: skip
        return idx, dt

    def offsets(self, windows: Sequence[StaticWindow], drift: NDArray) -> NDArray[np.float64]:
        """``δ·(t − t̄)`` of each window, raw units, shape (W, 3)."""
        idx, dt = self.design(windows)
        d = np.asarray(drift, dtype=float).reshape(-1, 3)
        out = np.zeros((len(windows), 3))
        has = idx >= 0
        out[has] = d[idx[has]] * dt[has, None]
        return out


def _solve_known(
    windows: Sequence[StaticWindow], drift: _Drift
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact GLS in (L, d, δ), converted to coefficient values; and the drift (raw/s)."""
    means, covs, bd, g = _stack(windows)
    r = np.array([w.reference for w in windows]) * g[:, None]
    W = r.shape[0]
    idx, dt = drift.design(windows)
    X = np.zeros((W, 3, 12 + drift.n))
    for j in range(3):
        X[:, j, 3 * j : 3 * j + 3] = -r
        X[:, j, 9 + j] = 1.0
        has = idx >= 0
        X[np.flatnonzero(has), j, 12 + 3 * idx[has] + j] = dt[has]
    winv = np.linalg.inv(covs)
    A = np.einsum("wip,wij,wjq->pq", X, winv, X)
    b = np.einsum("wip,wij,wj->p", X, winv, means - bd)
    theta = np.linalg.solve(A, b)
    L = theta[:9].reshape(3, 3)
    M, S = model.ms_from_k(np.linalg.inv(L))
    return model.pack(M, S, theta[9:12]), theta[12:]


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


def _model(
    values: NDArray[np.float64], dvec: NDArray[np.float64], windows: Sequence[StaticWindow],
    known: bool, drift: _Drift,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Whitened residuals and Jacobian over (12 coefficients, drift terms).

    Returns
    -------
    e : ndarray, shape (W, q)
        Residuals in units of the window noise (q = 3 known, 1 unknown).
    J : ndarray, shape (W, q, 12 + drift.n)
        Derivative of the (whitened) prediction.
    raw : ndarray, shape (W, q)
        Unwhitened residual (raw units known; m/s² of the norm unknown).
    """
    means, covs, bd, _g = _stack(windows)
    idx, dt = drift.design(windows)
    off = drift.offsets(windows, dvec)
    P = 12 + drift.n
    has = np.flatnonzero(idx >= 0)
    if known:
        gr = np.array([w.g_local * w.reference for w in windows])
        pred, jac = jacobian_known(values, gr)
        e = means - bd - off - pred
        J = np.zeros((len(windows), 3, P))
        J[:, :, :12] = jac
        for j in range(3):
            J[has, j, 12 + 3 * idx[has] + j] = dt[has]
        C = np.linalg.cholesky(covs)
        ew = np.linalg.solve(C, e[:, :, None])[:, :, 0]
        Jw = np.linalg.solve(C, J)
        return ew, Jw, e
    e, J, sd = _norm_model(values, dvec, windows, drift)
    return (e / sd)[:, None], (J / sd[:, None])[:, None, :], e[:, None]


def _norm_model(values, dvec, windows, drift):
    """Unknown orientation: ``|A| − g``, its Jacobian (W, 12 + drift.n) and its std (W,)."""
    means, covs, bd, g = _stack(windows)
    idx, dt = drift.design(windows)
    norm, jac, dv = jacobian_norm(values, means, bd + drift.offsets(windows, dvec))
    sd = np.sqrt(np.einsum("wi,wij,wj->w", dv, covs, dv))
    J = np.zeros((len(windows), 12 + drift.n))
    J[:, :12] = jac
    has = np.flatnonzero(idx >= 0)
    for k in range(3):  # ∂|K·(w + δ·dt)|/∂δ = (uᵀK)·dt: the bias column times dt
        J[has, 12 + 3 * idx[has] + k] = jac[has, 9 + k] * dt[has]
    return norm - g, J, sd


def _free(known: bool, drift: _Drift) -> list[int]:
    return [*(FREE_KNOWN if known else FREE_UNKNOWN), *range(12, 12 + drift.n)]


def _scales(values: NDArray[np.float64], drift: _Drift) -> NDArray[np.float64]:
    """Typical magnitude of every parameter: coefficients, and 1 mg/s for a drift."""
    return np.concatenate([_magnitudes(values), np.full(drift.n, np.abs(values[6:9]).mean() * MG)])


def _solve_unknown(
    windows: Sequence[StaticWindow], x0: NDArray[np.float64], drift: _Drift,
    d0: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """ML on the gravity norm, re-weighted until the estimate stops moving.

    ``converged`` holds when the last least-squares pass succeeded *and* the
    re-weighting settled (a step below 1e-10 of every coefficient's magnitude).
    """
    from scipy.optimize import least_squares

    free = _free(False, drift)
    p = np.concatenate([x0, np.zeros(drift.n) if d0 is None else d0])
    settled = success = False
    for _ in range(6):  # re-weight: the residual variance depends weakly on K
        _, _, sd = _norm_model(p[:12], p[12:], windows, drift)
        scale = _scales(p[:12], drift)[free]

        def fun(z, sd=sd, scale=scale, base=p):
            q = base.copy()
            q[free] = z * scale
            return _norm_model(q[:12], q[12:], windows, drift)[0] / sd

        def jac(z, sd=sd, scale=scale, base=p):
            q = base.copy()
            q[free] = z * scale
            return _norm_model(q[:12], q[12:], windows, drift)[1][:, free] * scale / sd[:, None]

        res = least_squares(fun, p[free] / scale, jac=jac, method="lm", xtol=1e-12,
                            ftol=1e-12, gtol=1e-12, max_nfev=200)  # fmt: skip
        new = p.copy()
        new[free] = res.x * scale
        step = np.max(np.abs(new - p) / _scales(p[:12], drift))
        p = new
        success = bool(res.success)
        if step < 1e-10:
            settled = True
            break
    return p[:12], p[12:], success and settled


def _solve(windows, known, drift, x0=None, d0=None):
    if known:
        v, d = _solve_known(windows, drift)
        return v, d, True
    return _solve_unknown(windows, _ellipsoid_init(windows) if x0 is None else x0, drift, d0)


def _residuals(values, dvec, windows, known, drift):
    """Norm and reference residuals (mg) and each window's χ² contribution."""
    means, _covs, bd, g = _stack(windows)
    M, S, B = model.unpack(values)
    K = model.k_from_ms(M, S)
    A = (bd + drift.offsets(windows, dvec) + B - means) @ K.T
    norm_mg = (np.linalg.norm(A, axis=1) - g) / MG
    ref_mg = None
    if known:
        gr = np.array([w.g_local * w.reference for w in windows])
        ref_mg = np.linalg.norm(A - gr, axis=1) / MG
    e, _, _ = _model(values, dvec, windows, known, drift)
    return norm_mg, ref_mg, np.sum(e**2, axis=1)


def _information(values, dvec, windows, known, drift):
    """Fisher information over the free parameters, scaled to unit magnitudes.

    Returns (Fs, free, mag, J) with J the whitened Jacobian (W, q, P).
    """
    _, J, _ = _model(values, dvec, windows, known, drift)
    free = _free(known, drift)
    Jf = J[:, :, free].reshape(-1, len(free))
    mag = _scales(values, drift)[free]
    Fs = (Jf * mag).T @ (Jf * mag)
    return Fs, free, mag, J


def _invertible(Fs: NDArray[np.float64]) -> bool:
    ev = np.linalg.eigvalsh(Fs)
    return bool(np.all(np.isfinite(Fs)) and ev.max() > 0 and ev.min() > 1e-13 * ev.max())


def _studentized(values, dvec, windows, known, drift) -> tuple[NDArray, NDArray]:
    """Studentized residual of every window at the full fit (one-step deletion).

    With whitened residual ``e_w`` and leverage block ``H_w = J_w·F⁻¹·J_wᵀ``,
    ``t_w = e_wᵀ·(I − H_w)⁺·e_w`` equals the deleted residual's
    ``dᵀ·(Σ_w + J_w·Cov₍₋w₎·J_wᵀ)⁻¹·d`` of the linearised model: χ²(rank) for a
    window that fits. Returns (t, rank); rank 0: the window is not testable
    (the others cannot predict it).
    """
    e, J, _ = _model(values, dvec, windows, known, drift)
    free = _free(known, drift)
    Jf = J[:, :, free]
    mag = _scales(values, drift)[free]
    Fs = np.einsum("wqp,wqr->pr", Jf * mag, Jf * mag)
    Finv = np.linalg.pinv(Fs, rcond=1e-13)
    t = np.zeros(len(windows))
    rank = np.zeros(len(windows), dtype=int)
    for w in range(len(windows)):
        Jw = Jf[w] * mag
        R = np.eye(Jw.shape[0]) - Jw @ Finv @ Jw.T
        ev, V = np.linalg.eigh(0.5 * (R + R.T))
        ok = ev > 1e-8
        rank[w] = int(ok.sum())
        z = V[:, ok].T @ e[w]
        t[w] = float(np.sum(z**2 / ev[ok]))
    return t, rank


def _rivals(values, dvec, windows, known, drift, opts, worst, z, rank, t) -> list[int]:
    """Other windows whose deletion also leaves a rest that passes the χ² test.

    A bump can be indistinguishable from one on another pose (six faces: the
    ±x faces alone share S_X and B_X); then no window can be blamed. Only
    windows that are themselves significant are tried (the ten largest).
    """
    from calibfit.core import stats as st

    W = len(windows)
    q = 3 if known else 1
    lim = st.chi2_isf(opts.outlier_alpha / W, np.maximum(rank, 1))
    order = [int(i) for i in np.argsort(-z) if i != worst and rank[i] > 0 and t[i] > lim[i]]
    out = []
    for i in order[:10]:
        rest = [w for j, w in enumerate(windows) if j != i]
        drift2 = _Drift.of(rest, opts.bias_drift)
        dof = q * len(rest) - (12 if known else 9) - drift2.n
        if dof < 1:
            continue
        try:
            check_identifiable(rest, known)
        except IdentifiabilityError:
            continue
        d0 = np.zeros(drift2.n) if drift2.n else None
        v2, d2, _c = _solve(rest, known, drift2, values, d0)
        _, _, chi = _residuals(v2, d2, rest, known, drift2)
        if st.chi2_sf(float(chi.sum()), dof) >= opts.chi2_p_warn:
            out.append(i)
    return out


def _deleted_test(values, dvec, windows, known, drift, opts, worst):
    """Refit without ``windows[worst]`` and test it against the others' prediction.

    Returns None when the rest cannot be fitted (not identifiable, no degree
    of freedom), else (v2, d2, converged, drift2, stat, q, p_value, drop).
    """
    from calibfit.core import stats as st

    rest = [w for i, w in enumerate(windows) if i != worst]
    drift2 = _Drift.of(rest, opts.bias_drift)
    q = 3 if known else 1
    n_par = (12 if known else 9) + drift2.n
    dof_rest = q * len(rest) - n_par
    if dof_rest < 1:
        return None
    try:
        check_identifiable(rest, known)
    except IdentifiabilityError:
        return None
    d0 = None if not drift2.n else np.zeros(drift2.n)
    v2, d2, c2 = _solve(rest, known, drift2, values, d0)
    Fs, free, mag, _ = _information(v2, d2, rest, known, drift2)
    if not _invertible(Fs):
        return None
    cov = np.linalg.inv(Fs) * np.outer(mag, mag)
    # the deleted window, predicted by the fit of the others (its drift term from them)
    e, J, _ = _model(v2, d2, [windows[worst]], known, drift2)
    Jw = J[0][:, free]
    Pw = np.eye(q) + Jw @ cov @ Jw.T  # Σ_w + J_w·Cov₍₋w₎·J_wᵀ, whitened
    stat = float(e[0] @ np.linalg.solve(Pw, e[0]))
    _, _, chi_rest = _residuals(v2, d2, rest, known, drift2)
    s2 = float(chi_rest.sum()) / dof_rest  # the others' own scatter (1 when they fit)
    W = len(windows)
    p_chi = float(st.chi2_sf(stat, q))
    p_f = float(st.f_sf(stat / q / max(s2, 1e-300), q, dof_rest))
    drop = p_chi < opts.outlier_alpha / W and p_f < opts.outlier_alpha / W
    return v2, d2, c2, drift2, stat, q, max(p_chi, p_f), drop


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
        Too few or degenerate poses (also for the bias-drift terms, when asked).
    """
    from calibfit.core import stats as stats

    opts = options or TumbleOptions()
    windows = tuple(windows)
    if not windows:
        raise IdentifiabilityError("no static windows found: nothing to fit")
    known = _is_known(windows, opts.orientation)
    check_covariances(windows)  # every weight below needs an invertible window covariance
    check_identifiable(windows, known)
    q = 3 if known else 1
    n_coef = 12 if known else 9
    notes: list[str] = []
    src0, rec0 = windows[0].source, windows[0].recording
    where = f"{src0 + ': ' if src0 else ''}recording '{rec0}'"

    drift = _Drift.of(windows, opts.bias_drift)
    if q * len(windows) <= n_coef + drift.n:
        raise IdentifiabilityError(
            f"too few poses for the linear bias drift: {len(windows)} windows give "
            f"{q * len(windows)} equations for {n_coef} coefficients and {drift.n} drift terms "
            "(add poses, or fit without bias drift)",
            file=src0 or None, recording=rec0, field="pose")
    values, dvec, converged = _solve(windows, known, drift)
    norm_mg, ref_mg, stat = _residuals(values, dvec, windows, known, drift)
    used = list(windows)
    dropped: list[StaticWindow] = []
    max_drop = max(1, int(np.floor(opts.max_outlier_fraction * len(windows))))

    def chi2_fails(stat_: NDArray[np.float64], n_win: int, drift_: _Drift) -> bool:
        dof_ = q * n_win - n_coef - drift_.n
        return dof_ > 0 and stats.chi2_sf(float(stat_.sum()), dof_) < opts.chi2_p_warn

    while opts.drop_outliers and len(dropped) < max_drop and chi2_fails(stat, len(used), drift):
        t, rank = _studentized(values, dvec, used, known, drift)
        k = np.maximum(rank, 1)  # Wilson–Hilferty: χ²(k) as a normal deviate, no underflow
        z = ((t / k) ** (1 / 3) - (1 - 2 / (9 * k))) / np.sqrt(2 / (9 * k))
        worst = int(np.argmax(np.where(rank > 0, z, -np.inf)))
        if rank[worst] == 0:
            break
        test = _deleted_test(values, dvec, used, known, drift, opts, worst)
        if test is None or not test[-1]:
            break
        v2, d2, c2, drift2, stat_w, q_w, p_w, _ = test
        rivals = _rivals(values, dvec, used, known, drift, opts, worst, z, rank, t)
        w = used[worst]
        if rivals:
            names = ", ".join(f"label {used[i].label} (samples {used[i].start}–{used[i].stop})"
                              for i in [worst, *rivals])
            msg = (f"{where}: one static window does not fit, but the design cannot tell "
                   f"which: leaving out any of {names} makes the rest fit; none dropped "
                   "(a pose's own axis is shared with its opposite face: add poses)")
            warnings.warn(msg, FitQualityWarning, stacklevel=2)
            notes.append(msg)
            break
        msg = (
            f"{w.source + ': ' if w.source else ''}recording '{w.recording}': window "
            f"samples {w.start}–{w.stop} (label {w.label}) dropped as an outlier: its studentized "
            f"deleted residual is {np.sqrt(stat_w):.0f}σ (χ²({q_w}) = {stat_w:.3g} against the "
            f"fit of the other windows, p = {p_w:.1e}; bumped or moved during the hold?)"
        )
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
        dropped.append(w)
        used = used[:worst] + used[worst + 1 :]
        values, dvec, converged, drift = v2, d2, c2, drift2
        norm_mg, ref_mg, stat = _residuals(values, dvec, used, known, drift)

    _means, covs, _bd, _g = _stack(used)
    Fs, free, mag, _ = _information(values, dvec, used, known, drift)
    if not _invertible(Fs):
        ev = np.linalg.eigvalsh(Fs)
        # inverting it would give negative or meaningless variances: refuse instead
        raise IdentifiabilityError(
            "the fit's Fisher information is numerically singular at the solution "
            f"(eigenvalue ratio {ev.min() / ev.max() if ev.max() > 0 else 0.0:.1e}): the "
            f"{len(used)} poses and their noise cannot determine the coefficients"
            + (" and the bias drift" if drift.n else "")
            + " (noise far above the signal, or poses that barely differ)",
            file=used[0].source or None, recording=used[0].recording, field="pose")
    inv = np.linalg.inv(Fs)
    full = 0.5 * (inv + inv.T) * np.outer(mag, mag)  # coefficients and drift terms
    P = 12 + drift.n
    cov_all = np.zeros((P, P))
    cov_all[np.ix_(free, free)] = full
    cov = cov_all[:12, :12].copy()  # the drift's share of the uncertainty is in it
    nc = len(free) - drift.n
    # the coefficients' own information, the drift terms profiled out (Schur complement)
    ev, evec = np.linalg.eigh(Fs if not drift.n else np.linalg.inv(inv[:nc, :nc]))
    condition = float(np.sqrt(ev.max() / ev.min())) if ev.min() > 0 else float("inf")
    if condition > opts.condition_warn:
        coef_free = free[:nc]
        weak = [model.COEFF_NAMES[coef_free[i]] for i in np.flatnonzero(np.abs(evec[:, 0]) > 0.3)]
        msg = (
            f"{where}: poorly conditioned "
            f"design (condition number {condition:.3g}): "
            + (f"{weak[0]} is" if len(weak) == 1 else f"the combination of {', '.join(weak)} is")
            + f" determined {condition:.3g}× worse than the best-determined one; "
            "add poses that tilt the axes involved up and down"
        )
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)

    dof = q * len(used) - n_coef - drift.n
    chi2 = float(stat.sum())
    cov_scale = 1.0
    if dof > 0 and stats.chi2_sf(chi2, dof) < opts.chi2_p_warn:
        noise_mg = float(np.sqrt(np.mean([np.trace(c) / 3 for c in covs]))) * np.mean(
            1 / np.abs(values[6:9])) / MG  # fmt: skip
        msg = (
            f"{where}: residuals sit far above the noise: χ²/dof = {chi2 / dof:.3g} "
            f"(RMS norm residual {np.sqrt(np.mean(norm_mg**2)):.3g} mg against window noise "
            f"≈ {noise_mg:.2g} mg); poses placed by hand but trusted as exact orientations, "
            "a moving rig, a drifting bias, or a sensor outside the linear model?"
        )
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
        if opts.scale_covariance:
            cov_scale = chi2 / dof
            cov = cov * cov_scale
            cov_all = cov_all * cov_scale
    if not converged:
        msg = f"{where}: the tumble fit did not converge"
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
    temps = np.array([w.temperature_c for w in used])
    t_mean = float(np.mean(temps)) if np.all(np.isfinite(temps)) else float("nan")
    drift_rate = drift_std = None
    if opts.bias_drift != "none":
        drift_rate = np.asarray(dvec, dtype=float).reshape(-1, 3)
        drift_std = np.sqrt(np.clip(np.diag(cov_all)[12:], 0.0, None)).reshape(-1, 3)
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
        bias_drift=opts.bias_drift,
        drift=drift_rate,
        drift_std=drift_std,
        drift_recordings=tuple(r for _s, r in drift.keys),
    )
