"""Held-out validation: the forward model on static windows the fit did not see.

For every static window the mean calibrated specific force ``Ā`` is compared
with gravity: the *norm residual* ``|Ā| − g_local`` and, when the pose has a
``reference``, the *reference residual* ``|Ā − g_local·r|``, both in mg
(1 mg = 9.80665e-3 m/s²).

``Ā`` is the model applied to the window's mean raw output at the window's
mean temperature. The model is linear in ``V`` at a fixed temperature, so
this is exactly the mean of the per-sample outputs when the temperature is
constant in the window. When the temperature varies inside a window and the
recording is at hand, ``Ā`` is the mean over the samples of ``A(V_i, T_i)``
instead (the coefficients follow each sample's temperature).

Each residual comes with the spread it would have if the calibration were
perfect up to its stated uncertainty: the window's noise (its mean's
covariance, through ``K = M·diag(1/S)``) plus the calibration's own
covariance (through the model's Jacobian in the 48 polynomial terms). A
recording passes when its RMS residuals are within :class:`AcceptanceLimits`:
an absolute limit in mg, or ``noise_factor`` times the expected RMS when the
held-out data are too noisy to test the absolute limit.

This module holds the one implementation of the residual computation; the
``validate`` verb and the held-out options of ``fit`` both call
:func:`validate_windows`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, CalibfitWarning, ExtrapolationWarning
from calibfit.core.gravity import MG
from calibfit.core.options import AcceptanceLimits
from calibfit.core.recording import Recording
from calibfit.windows.static import StaticWindow, WindowOptions

__all__ = [
    "MG",
    "AcceptanceLimits",
    "RecordingSummary",
    "TemperatureSummary",
    "ValidationResult",
    "WindowResidual",
    "check_units",
    "format_validation",
    "group_temperatures",
    "validate_recordings",
    "validate_windows",
    "window_accel",
]


@dataclass(frozen=True)
class WindowResidual:
    """Residuals of one held-out static window.

    Attributes
    ----------
    recording, source : str
    start, stop, label, n : int
        Sample range (half-open), pose label (−1 detected), samples used.
    temperature_c : float
        Mean temperature, NaN when unknown.
    temperature_span_c : float
    accel : ndarray, shape (3,)
        Mean calibrated specific force ``Ā``, m/s².
    norm_mg : float
        ``|Ā| − g_local``, mg.
    reference_mg : float
        ``|Ā − g_local·r|``, mg; NaN without a reference.
    expected_norm_mg : float
        Standard deviation of ``norm_mg`` under a perfect calibration with
        the stated uncertainty (window noise + calibration covariance).
    expected_reference_mg : float
        RMS of ``reference_mg`` expected likewise (``√trace`` of the
        covariance of ``Ā``); NaN without a reference.
    per_sample : bool
        ``Ā`` averaged over samples (temperature varied in the window).
    extrapolated : bool
        The window's temperature lies outside the fitted range.
    """

    recording: str
    source: str
    start: int
    stop: int
    label: int
    n: int
    temperature_c: float
    temperature_span_c: float
    accel: NDArray[np.float64]
    norm_mg: float
    reference_mg: float
    expected_norm_mg: float
    expected_reference_mg: float
    per_sample: bool
    extrapolated: bool

    @property
    def has_reference(self) -> bool:
        """True when the window's pose has a reference."""
        return not math.isnan(self.reference_mg)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready row."""
        return {
            "recording": self.recording,
            "start": self.start,
            "stop": self.stop,
            "label": self.label,
            "n": self.n,
            "temperature_c": _num(self.temperature_c),
            "temperature_span_c": self.temperature_span_c,
            "accel_m_s2": [float(x) for x in self.accel],
            "norm_residual_mg": self.norm_mg,
            "reference_residual_mg": _num(self.reference_mg),
            "expected_norm_mg": self.expected_norm_mg,
            "expected_reference_mg": _num(self.expected_reference_mg),
            "per_sample": self.per_sample,
            "extrapolated": self.extrapolated,
        }


@dataclass(frozen=True)
class RecordingSummary:
    """Residuals of one held-out recording, against the limits.

    Attributes
    ----------
    name, source : str
    poses : int
        Static windows validated.
    labels : int
        Distinct pose labels among them (detected windows count as none).
    temperature_c : (float, float) or None
        Range of the windows' temperatures; None without temperature.
    extrapolated : bool
    norm_rms_mg, reference_rms_mg : float
        RMS residuals; ``reference_rms_mg`` NaN without reference.
    expected_norm_rms_mg, expected_reference_rms_mg : float
        What a perfect calibration would give (noise + stated uncertainty).
    norm_limit_mg, reference_limit_mg : float
        Limits used (see :class:`AcceptanceLimits`).
    passed : bool
    """

    name: str
    source: str
    poses: int
    labels: int
    temperature_c: tuple[float, float] | None
    extrapolated: bool
    norm_rms_mg: float
    reference_rms_mg: float
    expected_norm_rms_mg: float
    expected_reference_rms_mg: float
    norm_limit_mg: float
    reference_limit_mg: float
    passed: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, with the contract's keys first."""
        return {
            "poses": self.poses,
            "temperature_c": None if self.temperature_c is None else list(self.temperature_c),
            "extrapolated": self.extrapolated,
            "norm_residual_mg_rms": self.norm_rms_mg,
            "reference_residual_mg_rms": _num(self.reference_rms_mg),
            "source": self.source,
            "distinct_labels": self.labels,
            "expected_norm_residual_mg_rms": self.expected_norm_rms_mg,
            "expected_reference_residual_mg_rms": _num(self.expected_reference_rms_mg),
            "norm_limit_mg": self.norm_limit_mg,
            "reference_limit_mg": _num(self.reference_limit_mg),
            "pass": self.passed,
        }


@dataclass(frozen=True)
class TemperatureSummary:
    """Residuals of the windows of one temperature plateau (all recordings).

    Attributes
    ----------
    temperature_c : float
        Mean of the windows' temperatures (NaN: no temperature known).
    low_c, high_c : float
    windows : int
    norm_rms_mg, reference_rms_mg : float
    expected_norm_rms_mg : float
    extrapolated : bool
    """

    temperature_c: float
    low_c: float
    high_c: float
    windows: int
    norm_rms_mg: float
    reference_rms_mg: float
    expected_norm_rms_mg: float
    extrapolated: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready row."""
        return {
            "temperature_c": _num(self.temperature_c),
            "range_c": None if math.isnan(self.temperature_c) else [self.low_c, self.high_c],
            "windows": self.windows,
            "norm_residual_mg_rms": self.norm_rms_mg,
            "reference_residual_mg_rms": _num(self.reference_rms_mg),
            "expected_norm_residual_mg_rms": self.expected_norm_rms_mg,
            "extrapolated": self.extrapolated,
        }


@dataclass(frozen=True)
class ValidationResult:
    """Everything a held-out check found.

    Attributes
    ----------
    windows : tuple of WindowResidual
    recordings : tuple of RecordingSummary
    temperatures : tuple of TemperatureSummary
    norm_rms_mg, reference_rms_mg : float
        Over every window (``reference_rms_mg`` over those with a reference,
        NaN when none has).
    expected_norm_rms_mg, expected_reference_rms_mg : float
    norm_limit_mg, reference_limit_mg : float
    limits : AcceptanceLimits
    passed : bool
        Every recording passes and the overall RMS is within the limits.
    warnings : tuple of str
    reference_alignment : str or None
        How the reference residuals were formed for a calibration in the
        ``sensor-x-xy`` frame (None: directly, the frames are the same).
    """

    windows: tuple[WindowResidual, ...]
    recordings: tuple[RecordingSummary, ...]
    temperatures: tuple[TemperatureSummary, ...]
    norm_rms_mg: float
    reference_rms_mg: float
    expected_norm_rms_mg: float
    expected_reference_rms_mg: float
    norm_limit_mg: float
    reference_limit_mg: float
    limits: AcceptanceLimits
    passed: bool
    warnings: tuple[str, ...] = field(default=())
    reference_alignment: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The ``validate --json`` object (contract section 3, plus extra keys)."""
        recs: dict[str, Any] = {}
        for r in self.recordings:
            key = r.name if r.name not in recs else f"{r.source}:{r.name}"
            recs[key] = r.to_dict()
        return {
            "recordings": recs,
            "overall": {
                "norm_residual_mg_rms": self.norm_rms_mg,
                "reference_residual_mg_rms": _num(self.reference_rms_mg),
                "pass": self.passed,
                "poses": len(self.windows),
                "expected_norm_residual_mg_rms": self.expected_norm_rms_mg,
                "expected_reference_residual_mg_rms": _num(self.expected_reference_rms_mg),
                "norm_limit_mg": self.norm_limit_mg,
                "reference_limit_mg": _num(self.reference_limit_mg),
                "extrapolated": any(r.extrapolated for r in self.recordings),
                "reference_alignment": self.reference_alignment,
            },
            "limits": asdict(self.limits),
            "temperatures": [t.to_dict() for t in self.temperatures],
            "windows": [w.to_dict() for w in self.windows],
            "warnings": list(self.warnings),
        }


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _rms(x: Sequence[float] | NDArray[np.float64]) -> float:
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


# ---------------------------------------------------------------- the residuals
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


def _window_samples(w: StaticWindow, rec: Recording) -> NDArray[np.int64]:
    """Indices of the samples the window used (saturated ones left out, as the fit did)."""
    idx = np.arange(w.start, w.stop)
    if idx.size != w.n:
        from calibfit.core.recording import saturated_mask

        idx = idx[~saturated_mask(rec)[w.start : w.stop]]
    return idx


def window_accel(
    cal: Calibration, window: StaticWindow, recording: Recording | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """Mean calibrated specific force of a window and its covariance.

    Parameters
    ----------
    cal : Calibration
    window : StaticWindow
    recording : Recording, optional
        The window's recording. When given and the temperature varies in the
        window, ``Ā`` is averaged over the samples.

    Returns
    -------
    accel : ndarray, shape (3,)
        ``Ā`` in m/s².
    cov : ndarray, shape (3, 3)
        Its covariance: window noise ``K·cov_mean·Kᵀ`` plus the
        calibration's ``J·Σ·Jᵀ``.
    per_sample : bool
        Whether ``Ā`` was averaged over samples.
    """
    temp = None if math.isnan(window.temperature_c) else float(window.temperature_c)
    K, jac = _jacobian_terms(cal, np.asarray(window.mean, dtype=float), temp)
    per_sample = (
        recording is not None
        and recording.temperature is not None
        and window.temperature_span_c > 0
    )
    if per_sample:
        assert recording is not None and recording.temperature is not None
        idx = _window_samples(window, recording)
        a = model.forward(recording.raw[idx], cal.terms, recording.temperature[idx], cal.b_d)
        accel = a.mean(axis=0)
    else:
        accel = model.forward(window.mean, cal.terms, temp, cal.b_d)
    cov = K @ np.asarray(window.cov_mean) @ K.T
    tcov = _term_covariance(cal)
    if tcov is not None:
        cov = cov + jac @ tcov @ jac.T
    return np.asarray(accel, dtype=float), cov, bool(per_sample)


def _residual(
    cal: Calibration, w: StaticWindow, rec: Recording | None
) -> WindowResidual:
    accel, cov, per_sample = window_accel(cal, w, rec)
    g = w.g_local
    norm = float(np.linalg.norm(accel))
    u = accel / norm
    exp_norm = math.sqrt(max(float(u @ cov @ u), 0.0)) / MG
    if w.reference is not None:
        ref = float(np.linalg.norm(accel - g * np.asarray(w.reference))) / MG
        exp_ref = math.sqrt(max(float(np.trace(cov)), 0.0)) / MG
    else:
        ref = exp_ref = float("nan")
    temp = w.temperature_c
    lo_hi = None if math.isnan(temp) else [temp - w.temperature_span_c / 2,
                                            temp + w.temperature_span_c / 2]
    return WindowResidual(
        recording=w.recording, source=w.source, start=w.start, stop=w.stop, label=w.label,
        n=w.n, temperature_c=temp, temperature_span_c=w.temperature_span_c, accel=accel,
        norm_mg=(norm - g) / MG, reference_mg=ref, expected_norm_mg=exp_norm,
        expected_reference_mg=exp_ref, per_sample=per_sample,
        extrapolated=cal.extrapolated(lo_hi),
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


def _summaries(
    cal: Calibration, rows: Sequence[WindowResidual], limits: AcceptanceLimits,
    tolerance_c: float,
) -> tuple[tuple[RecordingSummary, ...], tuple[TemperatureSummary, ...]]:
    recs: dict[tuple[str, str], list[WindowResidual]] = {}
    for r in rows:
        recs.setdefault((r.source, r.recording), []).append(r)
    out_r = []
    for (source, name), rs in recs.items():
        temps = np.array([r.temperature_c for r in rs])
        spans = np.array([r.temperature_span_c for r in rs])
        trange = None
        if np.all(np.isfinite(temps)):
            trange = (float(np.min(temps - spans / 2)), float(np.max(temps + spans / 2)))
        norm = _rms([r.norm_mg for r in rs])
        ref = _rms([r.reference_mg for r in rs])
        e_norm = _rms([r.expected_norm_mg for r in rs])
        e_ref = _rms([r.expected_reference_mg for r in rs])
        lim_n = limits.norm_limit(e_norm)
        lim_r = limits.reference_limit(e_ref) if math.isfinite(e_ref) else float("nan")
        passed = norm <= lim_n and (math.isnan(ref) or ref <= lim_r)
        out_r.append(RecordingSummary(
            name=name, source=source, poses=len(rs),
            labels=len({r.label for r in rs if r.label >= 0}), temperature_c=trange,
            extrapolated=any(r.extrapolated for r in rs), norm_rms_mg=norm,
            reference_rms_mg=ref, expected_norm_rms_mg=e_norm, expected_reference_rms_mg=e_ref,
            norm_limit_mg=lim_n, reference_limit_mg=lim_r, passed=bool(passed),
        ))
    groups = group_temperatures([r.temperature_c for r in rows], tolerance_c)
    out_t = []
    for gid in np.unique(groups):
        rs = [r for r, g in zip(rows, groups, strict=True) if g == gid]
        t = np.array([r.temperature_c for r in rs])
        known = bool(np.all(np.isfinite(t)))
        out_t.append(TemperatureSummary(
            temperature_c=float(np.mean(t)) if known else float("nan"),
            low_c=float(np.min(t)) if known else float("nan"),
            high_c=float(np.max(t)) if known else float("nan"),
            windows=len(rs), norm_rms_mg=_rms([r.norm_mg for r in rs]),
            reference_rms_mg=_rms([r.reference_mg for r in rs]),
            expected_norm_rms_mg=_rms([r.expected_norm_mg for r in rs]),
            extrapolated=any(r.extrapolated for r in rs),
        ))
    return tuple(out_r), tuple(out_t)


def validate_windows(
    cal: Calibration,
    windows: Sequence[StaticWindow],
    *,
    recordings: Sequence[Recording] = (),
    limits: AcceptanceLimits | None = None,
    temperature_tolerance_c: float = 2.0,
) -> ValidationResult:
    """Residuals of held-out static windows under a calibration.

    Parameters
    ----------
    cal : Calibration
    windows : sequence of StaticWindow
        The held-out windows (from :func:`calibfit.app.pipeline.collect_windows`
        or :func:`calibfit.checks.holdout.split_windows`).
    recordings : sequence of Recording, optional
        Their recordings; needed only to average ``A`` over the samples of
        windows whose temperature varies (matched by source and name).
    limits : AcceptanceLimits, optional
    temperature_tolerance_c : float
        Plateau grouping of the per-temperature rows (:func:`group_temperatures`).

    Returns
    -------
    ValidationResult

    Warns
    -----
    ExtrapolationWarning
        Once per recording with a window outside the fitted temperature range.
    CalibfitWarning
        Thermal coefficients applied to data without temperature (at 25 °C);
        data too noisy to test the absolute limit.
    """
    limits = limits or AcceptanceLimits()
    if not windows:
        raise CalibfitError("no static windows to validate")
    by_key = {(r.source, r.name): r for r in recordings}
    rows = [_residual(cal, w, by_key.get((w.source, w.recording))) for w in windows]
    notes: list[str] = []
    alignment = None
    if cal.frame == "sensor-x-xy" and any(r.has_reference for r in rows):
        rows = _align_to_reference(rows, windows)
        alignment = (
            "the calibration's sensor-x-xy frame is not the rig's: reference residuals are "
            "taken after the rotation that best maps it onto the rig frame, fitted per "
            "recording (3 of the 3·poses degrees of freedom used)"
        )

    def warn(msg: str, cat: type[Warning]) -> None:
        notes.append(msg)
        warnings.warn(msg, cat, stacklevel=3)

    rec_rows, temp_rows = _summaries(cal, rows, limits, temperature_tolerance_c)
    for r in rec_rows:
        label = f"{r.source}: recording '{r.name}'" if r.source else f"recording '{r.name}'"
        if r.extrapolated and r.temperature_c is not None and cal.valid_temperature_c:
            warn(cal.extrapolation_message(*r.temperature_c, label), ExtrapolationWarning)
        if r.temperature_c is None and cal.is_thermal:
            warn(f"{label}: no temperature; the thermal coefficients are evaluated at 25 °C",
                 CalibfitWarning)
        if limits.noise_factor > 0 and r.expected_norm_rms_mg * limits.noise_factor \
                > limits.max_norm_mg:
            warn(f"{label}: the expected residual from noise and calibration uncertainty "
                 f"({r.expected_norm_rms_mg:.3g} mg RMS) is too large to test the "
                 f"{limits.max_norm_mg:g} mg limit; using {r.norm_limit_mg:.3g} mg",
                 CalibfitWarning)
    norm = _rms([r.norm_mg for r in rows])
    ref = _rms([r.reference_mg for r in rows])
    e_norm = _rms([r.expected_norm_mg for r in rows])
    e_ref = _rms([r.expected_reference_mg for r in rows])
    lim_n = limits.norm_limit(e_norm)
    lim_r = limits.reference_limit(e_ref) if math.isfinite(e_ref) else float("nan")
    passed = all(r.passed for r in rec_rows) and norm <= lim_n and (
        math.isnan(ref) or ref <= lim_r)
    return ValidationResult(
        windows=tuple(rows), recordings=rec_rows, temperatures=temp_rows, norm_rms_mg=norm,
        reference_rms_mg=ref, expected_norm_rms_mg=e_norm, expected_reference_rms_mg=e_ref,
        norm_limit_mg=lim_n, reference_limit_mg=lim_r, limits=limits, passed=bool(passed),
        warnings=tuple(notes), reference_alignment=alignment,
    )


def _align_to_reference(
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


def check_units(cal: Calibration, rec: Recording, coeffs_file: object = None) -> list[str]:
    """Refuse a recording in other raw units than the coefficients; warn on other mismatches.

    Parameters
    ----------
    cal : Calibration
    rec : Recording
    coeffs_file : path, optional
        Named in the messages.

    Returns
    -------
    list of str
        Warnings issued (other sensor, other ``B_D``).

    Raises
    ------
    CalibfitError
        ``raw_units`` differ.
    """
    of = f" ({coeffs_file})" if coeffs_file is not None else ""
    if rec.raw_units != cal.raw_units:
        raise CalibfitError(
            f"raw_units is {rec.raw_units!r} but the coefficients{of} are for "
            f"{cal.raw_units!r}", file=rec.source or None, recording=rec.name, field="raw_units",
        )
    out = []
    if rec.sensor_id != cal.sensor_id:
        out.append(f"{rec.label}: sensor_id {rec.sensor_id!r} differs from the coefficients' "
                   f"{cal.sensor_id!r}{of}: these coefficients are another unit's")
    if not np.allclose(rec.b_d, cal.b_d):
        out.append(f"{rec.label}: B_D {list(rec.b_d)} differs from the coefficients' "
                   f"{list(cal.b_d)}{of}; the coefficients' B_D is used")
    for msg in out:
        warnings.warn(msg, CalibfitWarning, stacklevel=2)
    return out


def validate_recordings(
    cal: Calibration,
    recordings: Sequence[Recording],
    *,
    window_options: WindowOptions | None = None,
    limits: AcceptanceLimits | None = None,
    coeffs_file: object = None,
    temperature_tolerance_c: float = 2.0,
) -> ValidationResult:
    """Find the static windows of held-out recordings (as ``fit`` does) and validate them.

    Parameters
    ----------
    cal : Calibration
    recordings : sequence of Recording
    window_options : WindowOptions, optional
        The same options as the fit's (``--detect``, ``--trim``, ``--min-duration``).
    limits : AcceptanceLimits, optional
    coeffs_file : path, optional
        For messages.
    temperature_tolerance_c : float

    Returns
    -------
    ValidationResult

    Raises
    ------
    CalibfitError
        Other raw units; a recording without any static window.
    """
    from calibfit.app.pipeline import collect_windows

    notes: list[str] = []
    for rec in recordings:
        notes += check_units(cal, rec, coeffs_file)
    windows: list[StaticWindow] = []
    for rec in recordings:
        try:
            found = collect_windows([rec], window_options)
        except ModuleNotFoundError as exc:
            if exc.name != "calibfit.windows.detect":
                raise
            raise CalibfitError(
                "has no pose labels and static-window detection is not part of this build",
                file=rec.source or None, recording=rec.name, field="pose") from None
        if not found:
            raise CalibfitError(
                "no static windows found (is the sensor ever held still? see --min-duration)",
                file=rec.source or None, recording=rec.name)
        windows.extend(found)
    res = validate_windows(cal, windows, recordings=recordings, limits=limits,
                           temperature_tolerance_c=temperature_tolerance_c)
    return replace(res, warnings=tuple(notes) + res.warnings) if notes else res


# ------------------------------------------------------------------ the table
def _f(x: float | None, fmt: str = ".3f") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


def format_validation(result: ValidationResult, *, windows: bool = False) -> str:
    """The readable table of a held-out check.

    Parameters
    ----------
    result : ValidationResult
    windows : bool
        Also list every window.

    Returns
    -------
    str
    """
    lim = result.limits
    lines = [
        f"acceptance: |A| - g within {lim.max_norm_mg:g} mg RMS, |A - g·ref| within "
        f"{lim.max_reference_mg:g} mg RMS (or {lim.noise_factor:g}× the expected RMS "
        "from noise and calibration uncertainty, when larger)",
        "",
        f"{'recording':<24} {'poses':>5} {'temperature °C':>16} {'norm mg':>9} "
        f"{'ref mg':>9} {'expect mg':>9} {'limit mg':>9}  result",
    ]
    for r in result.recordings:
        t = "-" if r.temperature_c is None else f"{r.temperature_c[0]:.1f}…{r.temperature_c[1]:.1f}"
        t += " (extrap.)" if r.extrapolated else ""
        lines.append(
            f"{r.name:<24} {r.poses:>5} {t:>16} {_f(r.norm_rms_mg):>9} "
            f"{_f(r.reference_rms_mg):>9} {_f(r.expected_norm_rms_mg):>9} "
            f"{_f(r.norm_limit_mg, '.2f'):>9}  {'pass' if r.passed else 'FAIL'}")
    if len(result.temperatures) > 1 or not math.isnan(result.temperatures[0].temperature_c):
        lines += ["", f"{'temperature °C':>16} {'windows':>7} {'norm mg':>9} {'ref mg':>9} "
                  f"{'expect mg':>9}"]
        for t in result.temperatures:
            tt = _f(t.temperature_c, ".1f") + (" (extrap.)" if t.extrapolated else "")
            lines.append(f"{tt:>16} {t.windows:>7} {_f(t.norm_rms_mg):>9} "
                         f"{_f(t.reference_rms_mg):>9} {_f(t.expected_norm_rms_mg):>9}")
    if windows:
        lines += ["", f"{'window':<32} {'label':>5} {'T °C':>7} {'norm mg':>9} {'ref mg':>9} "
                  f"{'expect mg':>9}"]
        for w in result.windows:
            lines.append(f"{w.recording + f'[{w.start}:{w.stop}]':<32} {w.label:>5} "
                         f"{_f(w.temperature_c, '.1f'):>7} {_f(w.norm_mg):>9} "
                         f"{_f(w.reference_mg):>9} {_f(w.expected_norm_mg):>9}")
    ref = ("" if math.isnan(result.reference_rms_mg) else
           f", reference {_f(result.reference_rms_mg)} mg RMS "
           f"(limit {_f(result.reference_limit_mg, '.2f')})")
    lines += ["", f"overall: {len(result.windows)} poses, norm {_f(result.norm_rms_mg)} mg RMS "
              f"(limit {_f(result.norm_limit_mg, '.2f')}){ref}: "
              f"{'PASS' if result.passed else 'FAIL'}"]
    return "\n".join(lines)

