"""Held-out selection inside ``fit`` and leave-one-temperature-out cross-validation.

``fit --holdout-every K``, ``--holdout-labels 3,7`` and
``--holdout-temperatures 45,85`` keep some static windows out of the fit; the
fit is made on the rest and the held windows are validated with
:func:`calibfit.checks.validate.validate_windows` (the same residuals as the
``validate`` verb). The result is stored in the coefficient file under
``fit.holdout``.

:func:`cross_validate_temperatures` refits once per temperature plateau with
that plateau left out and reports how well each plateau is predicted by the
others (:func:`format_cross_validation`).

This module is imported when ``calibfit fit --help`` builds its parser, so
its top level stays light (numpy and the fits are imported where used).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from calibfit.checks.validate import group_temperatures, validate_windows
from calibfit.core.errors import CalibfitError, recorded_warnings
from calibfit.core.options import FitOptions, HoldoutSpec
from calibfit.fit.calibrate import fit_windows

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.checks.validate import AcceptanceLimits, ValidationResult
    from calibfit.core.calibration import Calibration
    from calibfit.core.recording import Recording
    from calibfit.windows.static import StaticWindow

__all__ = [
    "CrossValidation",
    "CrossValidationFold",
    "HoldoutSpec",
    "attach_holdout",
    "cross_validate_temperatures",
    "format_cross_validation",
    "split_windows",
]


def split_windows(
    windows: Sequence[StaticWindow], spec: HoldoutSpec
) -> tuple[tuple[StaticWindow, ...], tuple[StaticWindow, ...]]:
    """Split static windows into those to fit and those held out.

    Parameters
    ----------
    windows : sequence of StaticWindow
    spec : HoldoutSpec

    Returns
    -------
    fit_windows, held_windows : tuple of StaticWindow
        Both in the original order.

    Raises
    ------
    CalibfitError
        A label or temperature that matches no window, temperatures asked of
        windows without temperature, or nothing left to fit.
    """
    held = [False] * len(windows)
    if spec.every is not None:
        for i in range(spec.every - 1, len(windows), spec.every):
            held[i] = True
        if not any(held):
            raise CalibfitError(f"holds out nothing: only {len(windows)} static window(s)",
                                field="--holdout-every")
    for label in spec.labels:
        hits = [i for i, w in enumerate(windows) if w.label == label]
        if not hits:
            known = sorted({w.label for w in windows if w.label >= 0})
            raise CalibfitError(f"label {label} matches no static window (labels: {known})",
                                field="--holdout-labels")
        for i in hits:
            held[i] = True
    for temp in spec.temperatures:
        if any(math.isnan(w.temperature_c) for w in windows):
            raise CalibfitError("the recordings have no temperature to hold out by",
                                field="--holdout-temperatures")
        hits = [i for i, w in enumerate(windows) if abs(w.temperature_c - temp) <= spec.tolerance_c]
        if not hits:
            seen = sorted({round(w.temperature_c, 1) for w in windows})
            raise CalibfitError(f"{temp:g} °C matches no static window within "
                                f"{spec.tolerance_c:g} °C (window temperatures: {seen})",
                                field="--holdout-temperatures")
        for i in hits:
            held[i] = True
    fit = tuple(w for w, h in zip(windows, held, strict=True) if not h)
    out = tuple(w for w, h in zip(windows, held, strict=True) if h)
    if not fit:
        raise CalibfitError("every static window is held out; nothing is left to fit",
                            field="--holdout")
    return fit, out


def attach_holdout(
    cal: Calibration,
    held: Sequence[StaticWindow],
    spec: HoldoutSpec,
    *,
    recordings: Sequence[Recording] = (),
    limits: AcceptanceLimits | None = None,
    n_fit: int | None = None,
) -> Calibration:
    """Validate the held-out windows and record the result in ``fit.holdout``.

    Parameters
    ----------
    cal : Calibration
        Fitted without ``held``.
    held : sequence of StaticWindow
    spec : HoldoutSpec
    recordings : sequence of Recording
        For per-sample averaging in windows whose temperature varies.
    limits : AcceptanceLimits, optional
    n_fit : int, optional
        Windows the fit was given (recorded).

    Returns
    -------
    Calibration
        ``cal`` with ``fit['holdout']`` = ``{spec, n_fit_windows,
        n_held_windows, held, validation}`` (the validation as
        ``validate --json`` writes it); its warnings are appended to
        ``fit['warnings']``.
    """
    if not held:
        return cal
    result = validate_windows(cal, held, recordings=recordings, limits=limits,
                              temperature_tolerance_c=spec.tolerance_c, fitted_levels=True)
    fit = dict(cal.fit)
    fit["holdout"] = {
        "spec": spec.to_dict(),
        "n_fit_windows": n_fit if n_fit is not None else fit.get("windows_used"),
        "n_held_windows": len(held),
        "held": [w.key for w in held],
        "validation": result.to_dict(),
    }
    if result.warnings:
        fit["warnings"] = [*fit.get("warnings", []), *result.warnings]
    return replace(cal, fit=fit)


# ------------------------------------------------------------- cross-validation
@dataclass(frozen=True)
class CrossValidationFold:
    """One plateau predicted by a fit on all the others.

    Attributes
    ----------
    temperature_c : float
        Mean temperature of the held plateau.
    n_held, n_fit : int
        Windows held out and fitted.
    estimate : str or None
        What the fit was (``fit['estimate']``: 'tumble', thermal order, …).
    validation : ValidationResult or None
        None when the fit failed.
    error : str or None
        Why the fit failed (too few temperatures left, …).
    """

    temperature_c: float
    n_held: int
    n_fit: int
    estimate: str | None
    validation: ValidationResult | None
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary row."""
        v = self.validation
        num = (lambda x: None if x is None or not math.isfinite(x) else float(x))  # noqa: E731
        return {
            "temperature_c": self.temperature_c,
            "n_held": self.n_held,
            "n_fit": self.n_fit,
            "estimate": self.estimate,
            "error": self.error,
            "norm_residual_mg_rms": None if v is None else num(v.norm_rms_mg),
            "reference_residual_mg_rms": None if v is None else num(v.reference_rms_mg),
            "expected_norm_residual_mg_rms": None if v is None else num(v.expected_norm_rms_mg),
            "extrapolated": None if v is None else any(r.extrapolated for r in v.recordings),
            "pass": None if v is None else v.passed,
        }


@dataclass(frozen=True)
class CrossValidation:
    """Leave-one-temperature-out cross-validation.

    Attributes
    ----------
    folds : tuple of CrossValidationFold
        One per plateau, by increasing temperature.
    tolerance_c : float
        Plateau grouping.
    warnings : tuple of str
    """

    folds: tuple[CrossValidationFold, ...]
    tolerance_c: float
    warnings: tuple[str, ...] = field(default=())

    @property
    def norm_rms_mg(self) -> float:
        """RMS of the norm residual over every predicted window of every fold."""
        r = [w.norm_mg for f in self.folds if f.validation for w in f.validation.windows]
        return float(np.sqrt(np.mean(np.square(r)))) if r else float("nan")

    @property
    def reference_rms_mg(self) -> float:
        """RMS of the reference residual likewise (NaN without reference)."""
        r = [w.reference_mg for f in self.folds if f.validation for w in f.validation.windows
             if w.has_reference]
        return float(np.sqrt(np.mean(np.square(r)))) if r else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        num = (lambda x: None if not math.isfinite(x) else x)  # noqa: E731
        return {"tolerance_c": self.tolerance_c, "folds": [f.to_dict() for f in self.folds],
                "norm_residual_mg_rms": num(self.norm_rms_mg),
                "reference_residual_mg_rms": num(self.reference_rms_mg),
                "warnings": list(self.warnings)}


def cross_validate_temperatures(
    windows: Sequence[StaticWindow],
    options: FitOptions | None = None,
    *,
    sensor: Recording,
    recordings: Sequence[Recording] = (),
    limits: AcceptanceLimits | None = None,
    tolerance_c: float = 2.0,
) -> CrossValidation:
    """Refit with each temperature plateau left out and predict it.

    Each fold is a full fit (:func:`calibfit.fit.calibrate.fit_windows`: thermal
    when the remaining plateaus allow it, constant terms otherwise) on the
    other plateaus, validated on the left-out one. An end plateau is then
    predicted by extrapolation, which the fold reports.

    Parameters
    ----------
    windows : sequence of StaticWindow
        Every static window (e.g. :func:`calibfit.windows.collect.collect_windows`).
    options : FitOptions, optional
    sensor : Recording
        Any recording of the sensor (sensor_id, raw_units, B_D).
    recordings : sequence of Recording
        For per-sample averaging (optional).
    limits : AcceptanceLimits, optional
    tolerance_c : float
        Plateau grouping (:func:`calibfit.checks.validate.group_temperatures`).

    Returns
    -------
    CrossValidation

    Raises
    ------
    CalibfitError
        Windows without temperature, or fewer than two plateaus.
    """
    opts = options or FitOptions()
    temps = np.array([w.temperature_c for w in windows])
    if temps.size == 0 or not np.all(np.isfinite(temps)):
        raise CalibfitError("cross-validation over temperature needs a temperature in every "
                            "static window", file=sensor.source or None, recording=sensor.name,
                            field="temperature")
    groups = group_temperatures(temps, tolerance_c)
    if groups.max() < 1:
        raise CalibfitError("cross-validation over temperature needs at least two plateaus, "
                            f"found one ({temps.mean():.1f} °C)", file=sensor.source or None,
                            recording=sensor.name, field="temperature")
    folds = []
    notes: list[str] = []
    for gid in range(int(groups.max()) + 1):
        held = [w for w, g in zip(windows, groups, strict=True) if g == gid]
        rest = [w for w, g in zip(windows, groups, strict=True) if g != gid]
        t_mean = float(np.mean([w.temperature_c for w in held]))
        with recorded_warnings(passed_on=False) as caught:
            try:
                cal = fit_windows(rest, sensor, opts, provenance={"cross_validation": t_mean})
                val = validate_windows(cal, held, recordings=recordings, limits=limits,
                                       temperature_tolerance_c=tolerance_c, fitted_levels=True)
                folds.append(CrossValidationFold(t_mean, len(held), len(rest),
                                                 str(cal.fit.get("estimate")), val))
            except CalibfitError as exc:
                folds.append(CrossValidationFold(t_mean, len(held), len(rest), None, None,
                                                 str(exc)))
        notes += [f"fold {t_mean:.1f} °C: {w.message}" for w in caught]
    return CrossValidation(tuple(folds), float(tolerance_c), tuple(notes))


def format_cross_validation(cv: CrossValidation) -> str:
    """Report section: how well each plateau is predicted by the others.

    Parameters
    ----------
    cv : CrossValidation

    Returns
    -------
    str
    """
    def f(x: float | None) -> str:
        return "-" if x is None or not math.isfinite(x) else f"{x:.3f}"

    lines = ["Leave-one-temperature-out cross-validation",
             "(each plateau predicted by a fit on all the others; end plateaus are extrapolated)",
             "",
             f"{'plateau °C':>10} {'windows':>7} {'fit on':>6} {'norm mg':>9} {'ref mg':>9} "
             f"{'expect mg':>9}  {'fit':<12} note"]
    for fold in cv.folds:
        v = fold.validation
        if v is None:
            lines.append(f"{fold.temperature_c:>10.1f} {fold.n_held:>7} {fold.n_fit:>6} "
                         f"{'-':>9} {'-':>9} {'-':>9}  {'failed':<12} {fold.error}")
            continue
        extrap = any(r.extrapolated for r in v.recordings)
        note = ("extrapolated; " if extrap else "") + ("pass" if v.passed else "FAIL")
        lines.append(f"{fold.temperature_c:>10.1f} {fold.n_held:>7} {fold.n_fit:>6} "
                     f"{f(v.norm_rms_mg):>9} {f(v.reference_rms_mg):>9} "
                     f"{f(v.expected_norm_rms_mg):>9}  {fold.estimate or '-':<12} {note}")
    lines += ["", f"all plateaus: norm {f(cv.norm_rms_mg)} mg RMS, reference "
              f"{f(cv.reference_rms_mg)} mg RMS"]
    return "\n".join(lines)
