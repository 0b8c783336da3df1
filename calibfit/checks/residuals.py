"""The residuals of a static window under a calibration, with the spread a perfect one gives.

For a window the mean calibrated specific force ``Ā`` is compared with
gravity (:func:`window_accel`, :func:`window_residual`); windows are grouped
into temperature plateaus and recordings (:func:`summarise`). ``Ā`` is the
model applied to the window's mean raw output at its mean temperature, or,
when the temperature varies in the window and its samples are at hand, the
mean over the samples of ``A(V_i, T_i)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from calibfit.checks.branches import branch_offset
from calibfit.checks.results import (
    RecordingSummary,
    TemperatureSummary,
    WindowResidual,
    rms,
)
from calibfit.core import model, stats
from calibfit.core.calibration import Calibration
from calibfit.core.gravity import MG
from calibfit.core.options import AcceptanceLimits
from calibfit.core.recording import Recording, saturated_samples
from calibfit.io.chunks import MemorySource, RecordingSource
from calibfit.windows.static import StaticWindow
from calibfit.windows.summary import BUFFER_SAMPLES, LONG_BLOCK

__all__ = [
    "RAMP_BIN_C",
    "align_to_reference",
    "distinct_poses",
    "group_temperatures",
    "model_error",
    "predictive_limit",
    "relative_to_level",
    "summarise",
    "t_factor",
    "temperature_groups",
    "window_accel",
    "window_residual",
]


#: A plateau wider than this is a ramp: its rows are split into bins of :data:`RAMP_BIN_C`.
RAMP_SPAN_C = 5.0
#: Width of the temperature bins of a ramp's rows, °C (the fit's default ``--temperature-bin``).
RAMP_BIN_C = 10.0
#: Unit directions closer than this are one pose (a quarter of 1 g, about 14°).
_SAME_POSE = 0.25


def _jacobian_terms(
    cal: Calibration, raw_mean: NDArray[np.float64], temperature_c: float | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``K`` at the temperature and ``∂A/∂terms`` (3, 48) at ``raw_mean``.

    ``A = M·u`` with ``u = (B_D + B − V)/S``: ``∂A/∂M_ij = e_i·u_j``,
    ``∂A/∂S_j = −M[:, j]·u_j/S_j``, ``∂A/∂B_j = M[:, j]/S_j``; each term
    ``C_k`` of a coefficient enters with ``ΔT^k``.
    """
    M, S, B = model.unpack(model.coefficients_at(cal.terms, temperature_c))
    u = (cal.b_d + B - raw_mean) / S
    jac = np.zeros((3, len(model.COEFF_NAMES)))
    for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))):
        jac[i, k] = u[j]
    for j in range(3):
        jac[:, 6 + j] = -M[:, j] * u[j] / S[j]
        jac[:, 9 + j] = M[:, j] / S[j]
    dt = 0.0 if temperature_c is None else temperature_c - model.REFERENCE_TEMPERATURE_C
    powers = dt ** np.arange(model.N_TERMS)
    return model.k_from_ms(M, S), (jac[:, :, None] * powers).reshape(3, -1)


def _term_covariance(cal: Calibration) -> NDArray[np.float64] | None:
    if cal.covariance is not None:
        cov = np.array(cal.covariance)
    else:
        cov = np.diag(np.asarray(cal.std).ravel() ** 2)
    return cov if np.any(cov) else None


def model_error(cal: Calibration) -> tuple[float, float, NDArray[np.float64]]:
    """The fit's extra scatter: per window τ and τ_t (m/s²), per coefficient (variances, 12).

    From ``fit.extra_scatter`` (:mod:`calibfit.fit.scatter`): ``window_tau_mg``
    and ``window_tilt_mg`` (thermal fits) or ``tau_mg`` and ``tilt_mg`` (a
    tumble), and the stage-2 scatter of each coefficient about its polynomial
    (``coefficient_scatter``). Zero when the fit did not use one (or the file
    predates it), both scaled by the Student-t factor the fit used (``t_factor``).
    """
    info = _scatter_info(cal)
    var_c = np.zeros(len(model.COEFF_NAMES))
    if info is None:
        return 0.0, 0.0, var_c
    tau_mg = info.get("window_tau_mg", info.get("tau_mg")) or 0.0
    tilt_mg = info.get("window_tilt_mg", info.get("tilt_mg")) or 0.0
    for name, s in (info.get("coefficient_scatter") or {}).items():
        if name in model.COEFF_NAMES:
            var_c[model.COEFF_NAMES.index(name)] = float(s) ** 2
    # a scatter estimated from few degrees of freedom predicts with Student-t tails
    f = math.sqrt(t_factor(cal))
    return float(tau_mg) * MG * f, float(tilt_mg) * MG * f, var_c


def _scatter_info(cal: Calibration) -> Mapping | None:
    info = cal.fit.get("extra_scatter") if isinstance(cal.fit, Mapping) else None
    return info if isinstance(info, Mapping) else None


def t_factor(cal: Calibration) -> float:
    """The predictive factor on the extra scatter's variances: ``fit.extra_scatter.t_factor``.

    ``(t₀.₉₇₅(dof)/1.96)²`` when the fit estimated τ from ``dof`` degrees of
    freedom (1.56 with six faces), the factor its intervals carry; 1 when no
    scatter was estimated (or the file predates it).
    """
    info = _scatter_info(cal)
    return float((info or {}).get("t_factor") or 1.0)


def _mean_accel(cal: Calibration, source: RecordingSource, w: StaticWindow
                ) -> NDArray[np.float64]:
    """Mean over the window's samples of ``A(V_i, T_i)``, saturated ones left out as in the fit.

    A window up to :data:`calibfit.windows.summary.BUFFER_SAMPLES` long is read
    at once; a longer one in blocks of :data:`calibfit.windows.summary.LONG_BLOCK`
    from its first sample, whatever the source.
    """
    total, count = np.zeros(3), 0
    step = w.stop - w.start if w.stop - w.start <= BUFFER_SAMPLES else LONG_BLOCK
    for a in range(w.start, w.stop, step):
        c = source.read(a, min(a + step, w.stop))
        raw, temp = c.raw, c.temperature
        if w.stop - w.start != w.n:
            keep = ~saturated_samples(raw, source.header)
            raw, temp = raw[keep], None if temp is None else temp[keep]
        acc = model.forward(raw, cal.terms, temp, cal.b_d)
        if step == w.stop - w.start:
            return acc.mean(axis=0)
        total += acc.sum(axis=0)
        count += acc.shape[0]
    return total / count


def predictive_limit(cal: Calibration, k: int, q: float = 0.95) -> float:
    """The ``q`` quantile of ``dᵀ·C⁻¹·d`` for a held-out residual ``d`` of ``k`` components.

    ``C`` is the covariance :func:`window_accel` gives. With no extra scatter
    estimated (``t_factor`` 1) that is ``χ²(k)``. With τ estimated from ``ν``
    degrees of freedom the predictive distribution of ``d`` is a Student t
    (multivariate, ``ν`` dof, scale ``C/t_factor``), so the quantile is
    ``k·F_q(k, ν)/t_factor``: for ``k = 1`` exactly ``z²`` (the t factor in
    ``C`` is the one-dimensional predictive), for ``k = 3`` and six faces
    (ν = 6) 9.16 instead of χ²₀.₉₅(3) = 7.81. ``ν`` is read back from
    ``t_factor = (t₀.₉₇₅(ν)/1.96)²``.

    Parameters
    ----------
    cal : Calibration
        The fit whose ``fit.extra_scatter`` says whether τ was estimated.
    k : int
        Components of the residual: 3 for a reference residual, 1 for a norm.
    q : float
        The coverage probability.

    Returns
    -------
    float
        The limit on ``dᵀ·C⁻¹·d``; the χ² quantile itself, bit for bit, when
        no scatter was estimated.
    """
    f = t_factor(cal)
    if f <= 1.0:
        return float(stats.chi2_ppf(q, k))
    z = math.sqrt(float(stats.chi2_ppf(0.95, 1)))
    nu = float(stats.t_dof(0.975, z * math.sqrt(f)))
    return k * float(stats.f_ppf(q, k, nu)) / f


def window_accel(
    cal: Calibration, window: StaticWindow, recording: Recording | RecordingSource | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """Mean calibrated specific force of a window and its covariance.

    Parameters
    ----------
    cal : Calibration
    window : StaticWindow
    recording : Recording or RecordingSource, optional
        The window's recording. When given and the temperature varies in the
        window, ``Ā`` is averaged over the samples.

    Returns
    -------
    accel : ndarray, shape (3,)
        ``Ā`` in m/s².
    cov : ndarray, shape (3, 3)
        Its covariance: window noise ``K·cov_mean·Kᵀ``, the calibration's
        ``J·Σ·Jᵀ``, and the fit's extra scatter (:func:`model_error`):
        ``τ²·I + τ_t²·(I − u·uᵀ) + τ_t⁴/g²·u·uᵀ`` per window (``u`` the
        direction of ``Ā``: an orientation error moves it across itself, and
        shortens it to second order, as in the fit's weights), the τ part
        times the fit's Student-t factor (:func:`t_factor`), and each
        coefficient's scatter about its polynomial. Judge a residual vector
        against :func:`predictive_limit`, not ``χ²(k)``, when τ was estimated.
    per_sample : bool
        Whether ``Ā`` was averaged over samples.
    """
    temp = None if math.isnan(window.temperature_c) else float(window.temperature_c)
    K, jac = _jacobian_terms(cal, np.asarray(window.mean, dtype=float), temp)
    source = MemorySource(recording) if isinstance(recording, Recording) else recording
    per_sample = (source is not None and source.header.has_temperature
                  and window.temperature_span_c > 0)
    if per_sample:
        assert source is not None
        accel = _mean_accel(cal, source, window)
    else:
        accel = model.forward(window.mean, cal.terms, temp, cal.b_d)
    cov = K @ np.asarray(window.cov_mean) @ K.T
    tcov = _term_covariance(cal)
    if tcov is not None:
        cov = cov + jac @ tcov @ jac.T
    tau, tilt, var_c = model_error(cal)
    jc = jac[:, :: model.N_TERMS]  # ∂A/∂C at any ΔT: the column of its constant term
    u = np.asarray(accel, float) / float(np.linalg.norm(accel))
    cov = cov + tau**2 * np.eye(3) + tilt**2 * (np.eye(3) - np.outer(u, u)) + (jc * var_c) @ jc.T
    if tilt > 0.0:
        # a tilt also shortens A along u by g·δθ²/2 (variance τ_t⁴/g², as in the fit's
        # weights): the predictive factor once on that variance, tilt² already carrying it
        g = float(np.linalg.norm(accel))
        cov = cov + tilt**4 / (t_factor(cal) * g**2) * np.outer(u, u)
    return np.asarray(accel, dtype=float), cov, bool(per_sample)


def window_residual(
    cal: Calibration, w: StaticWindow, rec: Recording | RecordingSource | None,
    branch: float | None = None,
) -> WindowResidual:
    """The residuals of one window (:class:`~calibfit.checks.results.WindowResidual`).

    ``branch`` (``±½``, :func:`calibfit.checks.branches.held_out_branches`)
    adds the offset a calibration with modelled hysteresis expects on that
    branch to the expected residuals (:func:`calibfit.checks.branches.branch_offset`).
    """
    accel, cov, per_sample = window_accel(cal, w, rec)
    mu, cov_mu = branch_offset(cal, w, branch or 0.0)
    cov = cov + cov_mu
    g = w.g_local
    norm = float(np.linalg.norm(accel))
    u = accel / norm
    e_norm = math.sqrt(max(float(u @ cov @ u), 0.0)) / MG  # about the branch's offset
    exp_norm = math.hypot(e_norm, float(u @ mu) / MG)
    if w.reference is not None:
        d = accel - g * np.asarray(w.reference)
        ref = float(np.linalg.norm(d)) / MG
        e_ref = math.sqrt(max(float(np.trace(cov)), 0.0)) / MG
        exp_ref = math.hypot(e_ref, float(np.linalg.norm(mu)) / MG)
        b_ref = float(np.linalg.norm(d - mu)) / MG
    else:
        ref = exp_ref = e_ref = b_ref = float("nan")
    temp = w.temperature_c
    lo_hi = None if math.isnan(temp) else [temp - w.temperature_span_c / 2,
                                            temp + w.temperature_span_c / 2]
    modelled = branch is not None
    return WindowResidual(
        recording=w.recording, source=w.source, start=w.start, stop=w.stop, label=w.label,
        n=w.n, temperature_c=temp, temperature_span_c=w.temperature_span_c, accel=accel,
        norm_mg=(norm - g) / MG, reference_mg=ref, expected_norm_mg=exp_norm,
        expected_reference_mg=exp_ref, per_sample=per_sample,
        extrapolated=cal.extrapolated(lo_hi), branch=branch,
        branch_norm_mg=(norm - g - float(u @ mu)) / MG if modelled else math.nan,
        branch_reference_mg=b_ref if modelled else math.nan,
        expected_branch_norm_mg=e_norm if modelled else math.nan,
        expected_branch_reference_mg=e_ref if modelled else math.nan,
    )


def group_temperatures(
    temperatures: Sequence[float] | NDArray[np.float64], tolerance_c: float = 2.0
) -> NDArray[np.int64]:
    """Group temperatures into plateaus: sorted values split where a gap exceeds the tolerance.

    Parameters
    ----------
    temperatures : sequence of float
        NaN (unknown) values form their own group.
    tolerance_c : float
        Largest gap between neighbouring temperatures of one plateau, °C.

    Returns
    -------
    ndarray of int, shape (len(temperatures),)
        Group index of each value, groups numbered by increasing temperature
        (the NaN group last).
    """
    t = np.asarray(temperatures, dtype=float)
    out = np.full(t.shape, -1, dtype=np.int64)
    finite = np.flatnonzero(np.isfinite(t))
    group = -1
    if finite.size:
        order = finite[np.argsort(t[finite], kind="stable")]
        gaps = np.diff(t[order]) > tolerance_c
        ids = np.concatenate([[0], np.cumsum(gaps)])
        out[order] = ids
        group = int(ids[-1])
    out[~np.isfinite(t)] = group + 1
    return out


def temperature_groups(
    temperatures: Sequence[float] | NDArray[np.float64], tolerance_c: float = 2.0,
    *, span_c: float = RAMP_SPAN_C, bin_c: float = RAMP_BIN_C,
) -> NDArray[np.int64]:
    """Plateaus (:func:`group_temperatures`), with every plateau wider than ``span_c`` binned.

    On a ramp neighbouring windows are always within the tolerance, so the
    plateau rule makes the whole ramp one row; such a group is split into
    bins of ``bin_c`` °C from its coldest window, as the fit bins a ramp.

    Returns
    -------
    ndarray of int
        Group index of each value, by increasing temperature (NaN group last).
    """
    t = np.asarray(temperatures, dtype=float)
    plat = group_temperatures(t, tolerance_c)
    keys = np.zeros(t.shape, dtype=np.int64)
    for gid in np.unique(plat):
        sel = plat == gid
        tt = t[sel]
        if np.all(np.isfinite(tt)) and np.ptp(tt) > span_c:
            keys[sel] = np.floor((tt - tt.min()) / bin_c).astype(np.int64)
    pairs = sorted(set(zip(plat.tolist(), keys.tolist(), strict=True)))
    index = {p: i for i, p in enumerate(pairs)}
    return np.array([index[p] for p in zip(plat.tolist(), keys.tolist(), strict=True)],
                    dtype=np.int64)


def distinct_poses(rows: Sequence[WindowResidual],
                   references: Sequence[NDArray[np.float64] | None] | None = None) -> int:
    """Distinct orientations among the windows of ``rows``.

    By their reference rows when every window has one; otherwise by the
    direction of ``Ā``: a window whose direction lies within a quarter of
    1 g (about 14°) of a pose already counted is that pose.
    """
    if references is not None and references and all(r is not None for r in references):
        return len({tuple(np.round(np.asarray(r), 3)) for r in references})
    poses: list[NDArray[np.float64]] = []
    for r in rows:
        n = float(np.linalg.norm(r.accel))
        if n == 0:
            continue
        u = r.accel / n
        if not any(np.linalg.norm(u - p) < _SAME_POSE for p in poses):
            poses.append(u)
    return len(poses)


def relative_to_level(rows: Sequence[WindowResidual],
                      levels: dict[tuple[str, str], float] | None = None) -> list[WindowResidual]:
    """Norm residuals about each recording's level ``|Ā|``, for a relative calibration.

    A soak-only calibration with nominal M and S (``fit.soak.relative``)
    calibrates the offset curve, not the absolute level: its windows are
    judged by how far ``|Ā|`` moves from the recording's level. That is the
    level the fit saw for a recording it was fitted on (``levels``, by source
    and name: held-out windows of the fit's own soak); otherwise the mean of
    the recording's rows, the expected residual then shrinking by
    ``√(1 − 1/W)`` (a single window tests nothing: 0 ± 0). The reference
    residual (which would count the nominal level) is not formed.
    """
    out = list(rows)
    recs: dict[tuple[str, str], list[int]] = {}
    for i, r in enumerate(rows):
        recs.setdefault((r.source, r.recording), []).append(i)
    for key, idx in recs.items():
        known = (levels or {}).get(key)
        level = known if known is not None else float(np.mean([rows[i].norm_mg for i in idx]))
        shrink = 1.0 if known is not None else math.sqrt(max(1.0 - 1.0 / len(idx), 0.0))
        # about the branch offsets (modelled hysteresis) the level is that of the mid-line
        b_level = known if known is not None else float(np.mean(
            [rows[i].branch_norm_mg for i in idx]))
        for i in idx:
            out[i] = replace(rows[i], norm_mg=rows[i].norm_mg - level,
                             expected_norm_mg=rows[i].expected_norm_mg * shrink,
                             reference_mg=float("nan"), expected_reference_mg=float("nan"),
                             branch_norm_mg=rows[i].branch_norm_mg - b_level,
                             expected_branch_norm_mg=rows[i].expected_branch_norm_mg * shrink,
                             branch_reference_mg=float("nan"),
                             expected_branch_reference_mg=float("nan"))
    return out


def summarise(
    cal: Calibration, rows: Sequence[WindowResidual], limits: AcceptanceLimits,
    tolerance_c: float, windows: Sequence[StaticWindow] = (),
) -> tuple[tuple[RecordingSummary, ...], tuple[TemperatureSummary, ...]]:
    """The rows per recording (against ``limits``) and per temperature plateau or ramp bin.

    ``windows`` (the rows' windows, in order) lets poses be counted by their
    reference rows; without them they are counted by direction.
    """
    recs: dict[tuple[str, str], list[WindowResidual]] = {}
    refs: dict[tuple[str, str], list[NDArray[np.float64] | None]] = {}
    for i, r in enumerate(rows):
        recs.setdefault((r.source, r.recording), []).append(r)
        if windows:
            refs.setdefault((r.source, r.recording), []).append(windows[i].reference)
    out_r = []
    for (source, name), rs in recs.items():
        temps = np.array([r.temperature_c for r in rs])
        spans = np.array([r.temperature_span_c for r in rs])
        trange = None
        if np.all(np.isfinite(temps)):
            trange = (float(np.min(temps - spans / 2)), float(np.max(temps + spans / 2)))
        norm = rms([r.norm_mg for r in rs])
        ref = rms([r.reference_mg for r in rs])
        e_norm = rms([r.expected_norm_mg for r in rs])
        e_ref = rms([r.expected_reference_mg for r in rs])
        lim_n = limits.norm_limit(e_norm)
        lim_r = limits.reference_limit(e_ref) if math.isfinite(e_ref) else float("nan")
        passed = norm <= lim_n and (math.isnan(ref) or ref <= lim_r)
        out_r.append(RecordingSummary(
            name=name, source=source, poses=distinct_poses(rs, refs.get((source, name))),
            windows=len(rs),
            labels=len({r.label for r in rs if r.label >= 0}), temperature_c=trange,
            extrapolated=any(r.extrapolated for r in rs), norm_rms_mg=norm,
            reference_rms_mg=ref, expected_norm_rms_mg=e_norm, expected_reference_rms_mg=e_ref,
            norm_limit_mg=lim_n, reference_limit_mg=lim_r, passed=bool(passed),
        ))
    groups = temperature_groups([r.temperature_c for r in rows], tolerance_c)
    out_t = []
    for gid in np.unique(groups):
        rs = [r for r, g in zip(rows, groups, strict=True) if g == gid]
        t = np.array([r.temperature_c for r in rs])
        known = bool(np.all(np.isfinite(t)))
        out_t.append(TemperatureSummary(
            temperature_c=float(np.mean(t)) if known else float("nan"),
            low_c=float(np.min(t)) if known else float("nan"),
            high_c=float(np.max(t)) if known else float("nan"),
            windows=len(rs), norm_rms_mg=rms([r.norm_mg for r in rs]),
            reference_rms_mg=rms([r.reference_mg for r in rs]),
            expected_norm_rms_mg=rms([r.expected_norm_mg for r in rs]),
            extrapolated=any(r.extrapolated for r in rs),
        ))
    return tuple(out_r), tuple(out_t)


def align_to_reference(
    rows: Sequence[WindowResidual], windows: Sequence[StaticWindow]
) -> list[WindowResidual]:
    """Reference residuals after the best rotation of ``Ā`` onto ``g·r``, per recording.

    A calibration fitted without orientation lives in the ``sensor-x-xy``
    frame, which differs from a rig's frame by a rotation; comparing the
    two directly would count that rotation as error. The rotation is the
    least-squares (Kabsch) solution over the recording's windows with a
    reference. The expected residual is scaled by ``√(1 − 3/(3·W))`` for the
    three fitted degrees of freedom.
    """
    out = list(rows)
    groups: dict[tuple[str, str], list[int]] = {}
    for i, r in enumerate(rows):
        if r.has_reference:
            groups.setdefault((r.source, r.recording), []).append(i)
    for idx in groups.values():
        a = np.array([rows[i].accel for i in idx])
        b = np.array([windows[i].g_local * np.asarray(windows[i].reference) for i in idx])
        u, _, vt = np.linalg.svd(b.T @ a)
        d = np.sign(np.linalg.det(u @ vt))
        rot = u @ np.diag([1.0, 1.0, d]) @ vt  # proper rotation, a ↦ b
        shrink = math.sqrt(max(1.0 - 1.0 / len(idx), 0.0))
        for k, i in enumerate(idx):
            ref = float(np.linalg.norm(rot @ a[k] - b[k])) / MG
            out[i] = replace(rows[i], reference_mg=ref,
                             expected_reference_mg=rows[i].expected_reference_mg * shrink)
    return out
