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
import os
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import replace

import numpy as np

from calibfit.checks.branches import branch_summary, held_out_branches
from calibfit.checks.residuals import (
    align_to_reference,
    distinct_poses,
    group_temperatures,
    relative_to_level,
    summarise,
    window_accel,
    window_residual,
)
from calibfit.checks.results import (
    RecordingSummary,
    TemperatureSummary,
    ValidationResult,
    WindowResidual,
    rms,
)
from calibfit.checks.sensors import for_sensor
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, CalibfitWarning, ExtrapolationWarning
from calibfit.core.options import AcceptanceLimits
from calibfit.core.options.reading import LogOptions
from calibfit.core.recording import Recording, RecordingHeader
from calibfit.fit.sweep import tumble_score
from calibfit.io.chunks import MemorySource, RecordingSource, drain
from calibfit.io.readers import open_sources, should_stream
from calibfit.windows.collect import source_windows
from calibfit.windows.static import StaticWindow, WindowOptions

__all__ = [
    "AcceptanceLimits",
    "RecordingSummary",
    "TemperatureSummary",
    "ValidationResult",
    "WindowResidual",
    "check_units",
    "format_validation",
    "group_temperatures",
    "validate_files",
    "validate_recordings",
    "validate_sources",
    "validate_windows",
    "window_accel",
]


def validate_windows(
    cal: Calibration,
    windows: Sequence[StaticWindow],
    *,
    recordings: Sequence[Recording | RecordingSource] = (),
    limits: AcceptanceLimits | None = None,
    temperature_tolerance_c: float = 2.0,
    fitted_levels: bool = False,
) -> ValidationResult:
    """Residuals of held-out static windows under a calibration.

    Parameters
    ----------
    cal : Calibration
    windows : sequence of StaticWindow
        The held-out windows (from :func:`calibfit.windows.collect.source_windows`
        or :func:`calibfit.checks.holdout.split_windows`).
    recordings : sequence of Recording or RecordingSource, optional
        Their recordings; needed only to average ``A`` over the samples of
        windows whose temperature varies (matched by source and name).
    limits : AcceptanceLimits, optional
    temperature_tolerance_c : float
        Plateau grouping of the per-temperature rows (:func:`group_temperatures`).
    fitted_levels : bool
        The windows were held out of this calibration's own fit (``fit``'s
        held-out options, cross-validation): a relative calibration's windows
        are judged against the level ``|A|`` of the fitted windows of their
        recording (``fit.residuals``) rather than their own mean.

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
    if cal.sensor_type != "accelerometer":  # the absolute limits are in mg: noise-based only
        limits = replace(limits, max_norm_mg=0.0, max_reference_mg=0.0)
    if not windows:
        raise CalibfitError("no static windows to validate")
    sources = [MemorySource(r) if isinstance(r, Recording) else r for r in recordings]
    by_key = {(s.header.source, s.header.name): s for s in sources}
    labels = held_out_branches(cal, windows)  # hysteresis modelled: the branch of each window
    branch = [None] * len(windows) if labels is None else [float(b) for b in labels]
    rows = [window_residual(cal, w, by_key.get((w.source, w.recording)), b)
            for w, b in zip(windows, branch, strict=True)]
    notes: list[str] = []
    alignment = None
    relative = bool((cal.fit.get("soak") or {}).get("relative"))
    if cal.frame == "sensor-x-xy" and any(r.has_reference for r in rows) and not relative:
        rows = align_to_reference(rows, windows)
        alignment = (
            "the calibration's sensor-x-xy frame is not the rig's: reference residuals are "
            "taken after the rotation that best maps it onto the rig frame, fitted per "
            "recording (3 of the 3·poses degrees of freedom used)"
        )

    def warn(msg: str, cat: type[Warning]) -> None:
        notes.append(msg)
        warnings.warn(msg, cat, stacklevel=3)

    if relative:
        fitted = (cal.fit.get("residuals") or {}).get("recordings") or {}
        levels = {(str(v.get("source", "")), name): float(v["level_mg"])
                  for name, v in fitted.items()
                  if fitted_levels and v.get("level_mg") is not None}
        rows = relative_to_level(rows, levels)
        warn("the calibration is relative (a soak-only fit with nominal M and S): norm "
             "residuals are taken about each recording's level |A| (the fit's, for its own "
             "recordings; else their mean), which tests the offset curve; no reference "
             "residual is formed", CalibfitWarning)
    if labels is not None:
        h_mg = float(cal.fit["hysteresis"]["h_mg"])
        warn(f"the calibration models thermal hysteresis (fit.hysteresis: branches {h_mg:.3g} "
             f"mg apart): {int(np.sum(labels > 0))} held-out windows on the heating branch are "
             f"expected {h_mg / 2:.3g} mg to one side of gravity, {int(np.sum(labels < 0))} on "
             f"the cooling branch to the other, {int(np.sum(labels == 0))} of unknown branch "
             "±that (the windows before the first temperature turn take the branch their "
             "residuals favour, when they tell one)", CalibfitWarning)
    rec_rows, temp_rows = summarise(cal, rows, limits, temperature_tolerance_c, windows)
    branch_info = branch_summary(rows, limits) if labels is not None else None
    if branch_info is not None:
        failed = {name for name, b in branch_info["recordings"].items() if not b["pass"]}
        rec_rows = tuple(replace(r, passed=False) if r.name in failed else r
                         for r in rec_rows)
        for name in sorted(failed):
            b = branch_info["recordings"][name]
            warn(f"recording '{name}': the held-out windows are off the branches the "
                 f"calibration's hysteresis predicts ({b['norm_residual_mg_rms']:.3g} mg "
                 f"RMS about the branch offsets, limit {b['norm_limit_mg']:.3g} mg): a "
                 "unit on the other branch, a hysteresis that changed, or another unit",
                 CalibfitWarning)
    for r in rec_rows:
        label = f"{r.source}: recording '{r.name}'" if r.source else f"recording '{r.name}'"
        if r.extrapolated and r.temperature_c is not None and cal.valid_temperature_c:
            warn(cal.extrapolation_message(*r.temperature_c, label), ExtrapolationWarning)
        if r.temperature_c is None and cal.is_thermal:
            warn(f"{label}: no temperature; the thermal coefficients are evaluated at 25 °C",
                 CalibfitWarning)
        if cal.sensor_type == "accelerometer" and limits.noise_factor > 0 \
                and r.expected_norm_rms_mg * limits.noise_factor > limits.max_norm_mg:
            warn(f"{label}: the expected residual from noise and calibration uncertainty "
                 f"({r.expected_norm_rms_mg:.3g} mg RMS) is too large to test the "
                 f"{limits.max_norm_mg:g} mg limit; using {r.norm_limit_mg:.3g} mg",
                 CalibfitWarning)
    norm = rms([r.norm_mg for r in rows])
    ref = rms([r.reference_mg for r in rows])
    e_norm = rms([r.expected_norm_mg for r in rows])
    e_ref = rms([r.expected_reference_mg for r in rows])
    lim_n = limits.norm_limit(e_norm)
    lim_r = limits.reference_limit(e_ref) if math.isfinite(e_ref) else float("nan")
    passed = all(r.passed for r in rec_rows) and norm <= lim_n and (
        math.isnan(ref) or ref <= lim_r) and (branch_info is None
                                               or branch_info["overall"]["pass"])
    return for_sensor(cal, ValidationResult(
        windows=tuple(rows), recordings=rec_rows, temperatures=temp_rows, norm_rms_mg=norm,
        reference_rms_mg=ref, expected_norm_rms_mg=e_norm, expected_reference_rms_mg=e_ref,
        norm_limit_mg=lim_n, reference_limit_mg=lim_r, limits=limits, passed=bool(passed),
        warnings=tuple(notes), reference_alignment=alignment,
        poses=distinct_poses(rows, [w.reference for w in windows]), hysteresis=branch_info,
    ), windows)


def check_units(cal: Calibration, rec: RecordingHeader | Recording,
                coeffs_file: object = None) -> list[str]:
    """Refuse a recording in other raw units than the coefficients; warn on other mismatches.

    Parameters
    ----------
    cal : Calibration
    rec : RecordingHeader or Recording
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


def validate_sources(
    cal: Calibration,
    sources: Iterable[RecordingSource],
    *,
    window_options: WindowOptions | None = None,
    limits: AcceptanceLimits | None = None,
    coeffs_file: object = None,
    temperature_tolerance_c: float = 2.0,
    buffer_samples: int | None = None,
) -> ValidationResult:
    """Find the static windows of held-out recordings (as ``fit`` does) and validate them.

    The one body of validation: each recording's units are checked against
    the coefficients, then its windows found as it is read (in memory or in
    chunks), then every window is validated (:func:`validate_windows`). A
    recording in other raw units is refused once every recording's samples
    have been checked (a broken rule in any of them is reported first).

    Parameters
    ----------
    cal : Calibration
    sources : iterable of RecordingSource
    window_options : WindowOptions, optional
        The same options as the fit's (``--detect``, ``--trim``, ``--min-duration``).
    limits : AcceptanceLimits, optional
    coeffs_file : path, optional
        For messages.
    temperature_tolerance_c : float
    buffer_samples : int, optional
        Longest static piece held in memory (:class:`calibfit.windows.pieces.Pieces`).

    Returns
    -------
    ValidationResult

    Raises
    ------
    CalibfitError
        Other raw units; a recording without any static window.
    """
    notes: list[str] = []
    windows: list[StaticWindow] = []
    used: list[RecordingSource] = []
    it = iter(sources)
    for src in it:
        hdr = src.header
        try:
            notes += check_units(cal, hdr, coeffs_file)
        except CalibfitError:
            drain([src])
            drain(it)
            raise
        found = source_windows(src, window_options, score=tumble_score,
                               buffer_samples=buffer_samples)
        if not found:
            raise CalibfitError(
                "no static windows found (is the sensor ever held still? see --min-duration)",
                file=hdr.source or None, recording=hdr.name)
        windows.extend(found)
        used.append(src)
    res = validate_windows(cal, windows, recordings=used, limits=limits,
                           temperature_tolerance_c=temperature_tolerance_c)
    return replace(res, warnings=tuple(notes) + res.warnings) if notes else res


def validate_recordings(
    cal: Calibration,
    recordings: Sequence[Recording],
    *,
    window_options: WindowOptions | None = None,
    limits: AcceptanceLimits | None = None,
    coeffs_file: object = None,
    temperature_tolerance_c: float = 2.0,
) -> ValidationResult:
    """:func:`validate_sources` of recordings in memory.

    Parameters
    ----------
    cal : Calibration
    recordings : sequence of Recording
    window_options : WindowOptions, optional
    limits : AcceptanceLimits, optional
    coeffs_file : path, optional
    temperature_tolerance_c : float

    Returns
    -------
    ValidationResult
    """
    return validate_sources(cal, [MemorySource(r) for r in recordings],
                            window_options=window_options, limits=limits,
                            coeffs_file=coeffs_file,
                            temperature_tolerance_c=temperature_tolerance_c)


def validate_files(
    cal: Calibration,
    inputs: Sequence[str | os.PathLike[str]],
    *,
    streaming: bool | None = None,
    chunk_samples: int | None = None,
    buffer_samples: int | None = None,
    window_options: WindowOptions | None = None,
    limits: AcceptanceLimits | None = None,
    coeffs_file: object = None,
    temperature_tolerance_c: float = 2.0,
    log: LogOptions | None = None,
) -> ValidationResult:
    """:func:`validate_sources` of recording files, read whole or chunk by chunk.

    Parameters
    ----------
    cal : Calibration
    inputs : sequence of path
    streaming : bool or None
        Read HDF5 recordings chunk by chunk; None: when a recording has more
        than :data:`calibfit.io.readers.STREAM_THRESHOLD` samples.
    chunk_samples, buffer_samples : int, optional
        See :func:`calibfit.app.pipeline.fit_files`.
    window_options, limits, coeffs_file, temperature_tolerance_c
        As for :func:`validate_sources`.
    log : LogOptions, optional
        How flight logs are read (:func:`calibfit.io.readers.open_sources`).

    Returns
    -------
    ValidationResult
    """
    sources = open_sources(inputs, streaming=should_stream(inputs, streaming),
                           chunk_samples=chunk_samples, log=log, sensor=cal.sensor_type)
    return validate_sources(cal, sources, window_options=window_options, limits=limits,
                            coeffs_file=coeffs_file,
                            temperature_tolerance_c=temperature_tolerance_c,
                            buffer_samples=buffer_samples)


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
        f"{'recording':<24} {'windows':>7} {'poses':>5} {'temperature °C':>16} {'norm mg':>9} "
        f"{'ref mg':>9} {'expect mg':>9} {'limit mg':>9}  result",
    ]
    for r in result.recordings:
        t = "-" if r.temperature_c is None else f"{r.temperature_c[0]:.1f}…{r.temperature_c[1]:.1f}"
        t += " (extrap.)" if r.extrapolated else ""
        lines.append(
            f"{r.name:<24} {r.windows:>7} {r.poses:>5} {t:>16} {_f(r.norm_rms_mg):>9} "
            f"{_f(r.reference_rms_mg):>9} {_f(r.expected_norm_rms_mg):>9} "
            f"{_f(r.norm_limit_mg, '.2f'):>9}  {'pass' if r.passed else 'FAIL'}")
    if len(result.temperatures) > 1 or not math.isnan(result.temperatures[0].temperature_c):
        lines += ["", f"{'temperature °C':>16} {'range °C':>13} {'windows':>7} {'norm mg':>9} "
                  f"{'ref mg':>9} {'expect mg':>9}"]
        for t in result.temperatures:
            tt = _f(t.temperature_c, ".1f") + (" (extrap.)" if t.extrapolated else "")
            span = "-" if math.isnan(t.temperature_c) else f"{t.low_c:.1f}…{t.high_c:.1f}"
            lines.append(f"{tt:>16} {span:>13} {t.windows:>7} {_f(t.norm_rms_mg):>9} "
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
    lines += ["", f"overall: {len(result.windows)} windows, {result.poses} distinct poses, "
              f"norm {_f(result.norm_rms_mg)} mg RMS "
              f"(limit {_f(result.norm_limit_mg, '.2f')}){ref}: "
              f"{'PASS' if result.passed else 'FAIL'}"]
    return "\n".join(lines)

