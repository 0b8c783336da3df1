"""Thermal calibration: every coefficient as a polynomial (up to a cubic) in ΔT.

    static windows ─▶ temperature groups (:mod:`calibfit.fit.grouping`)
      ─▶ stage 1: a tumble fit per group (:mod:`calibfit.fit.stage1`)
      ─▶ stage 2: per coefficient, a polynomial in ΔT through the stage-1 values
         (emcee posterior, or weighted least squares with ``--no-mcmc``;
         :mod:`calibfit.fit.stage2`)
      ─▶ optionally the joint fit of all terms on every window (:mod:`calibfit.fit.joint`)
      ─▶ ThermalFit (:mod:`calibfit.fit.thermal_result`) ─▶ Calibration

This module is the front end: :func:`fit_thermal`, :func:`fit_bias_only`
(:mod:`calibfit.fit.bias_only`), :func:`calibration_from_windows` (the
coefficient file's ``fit`` and the samples file), and the thermal options.
Grouping and the order rules are described in :mod:`calibfit.fit.grouping`
and :mod:`calibfit.fit.polynomial`.

Estimate: ``two-stage`` (default for plateaus, where each group's windows
share one temperature and the tumble fit is sufficient for it) or ``joint``
(default for ramps/bins, where windows of one bin sit at different
temperatures and only the joint fit uses each window at its own). The
uncertainty of two-stage is the emcee posterior (``mcmc``) or the weighted
least-squares covariance (``laplace``); that of joint is its Laplace
covariance.

``bias_only`` mode: a base tumble at one temperature plus a single-orientation
soak gives cubic biases, with M and S constant from the base tumble (see
:func:`fit_bias_only`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import (
    CalibfitError,
    FitQualityWarning,
    IdentifiabilityError,
    recorded_warnings,
    reissue,
)
from calibfit.core.options import FitOptions, ThermalOptions, TumbleOptions
from calibfit.core.recording import Recording
from calibfit.core.sensor import ACCELEROMETER, Sensor, residual_aliases
from calibfit.fit.bias_only import fit_biases
from calibfit.fit.grouping import (
    TemperatureGroup,
    group,
    has_temperature_groups,
    reference_known,
    temperatures,
)
from calibfit.fit.headline import final_residuals, soak_warnings
from calibfit.fit.hysteresis import BranchCheck, branch_check
from calibfit.fit.hysteresis_model import model_branches, models_branches
from calibfit.fit.joint import JointFit, fit_joint
from calibfit.fit.joint_mcmc import sample_joint
from calibfit.fit.polynomial import band as band_of
from calibfit.fit.polynomial import laplace_draws, location, powers, resolve_order
from calibfit.fit.stage1 import fit_stage1
from calibfit.fit.stage2 import coefficient_orders, fit_stage2
from calibfit.fit.thermal_result import ThermalFit
from calibfit.fit.tumble import TumbleFit
from calibfit.io.samples import write_samples
from calibfit.windows.static import StaticWindow

__all__ = [
    "TemperatureGroup",
    "ThermalFit",
    "ThermalOptions",
    "calibration_from_windows",
    "fit_bias_only",
    "fit_thermal",
    "group_windows",
    "wants_thermal",
]

_NC = len(model.COEFF_NAMES)
_NT = model.N_TERMS
_ETA_SEED = 0x4859  # the stream of the branch offset's draws (fit/hysteresis_model.py)


# ----------------------------------------------------------------------------- grouping
def group_windows(
    windows: Sequence[StaticWindow], options: ThermalOptions | None = None, *,
    orientation: str = "auto",
) -> tuple[str, tuple[TemperatureGroup, ...]]:
    """Group static windows by their mean sensor temperature (:mod:`calibfit.fit.grouping`).

    Parameters
    ----------
    windows : sequence of StaticWindow
        All with a finite temperature.
    options : ThermalOptions, optional
    orientation : str
        The tumble's orientation option (bins are merged until each can be
        fitted on its own, which depends on it).

    Returns
    -------
    grouping : str
        'plateaus' or 'bins'.
    groups : tuple of TemperatureGroup
        In increasing temperature.
    """
    windows = tuple(windows)
    return group(windows, options or ThermalOptions(), reference_known(windows, orientation))


def wants_thermal(windows: Sequence[StaticWindow], thermal_options: ThermalOptions) -> bool:
    """Whether the pipeline should fit a thermal model.

    Parameters
    ----------
    windows : sequence of StaticWindow
    thermal_options : ThermalOptions
        ``FitOptions.thermal``.

    Returns
    -------
    bool
        True when thermal fitting is enabled, every window has a temperature
        and the windows form at least two temperature groups.
    """
    opts = thermal_options
    if not opts.enabled or not windows:
        return False
    if not np.all(np.isfinite(temperatures(windows))):
        return False
    return has_temperature_groups(windows, opts)


# ----------------------------------------------------------------------------- the fit
def _stage1(groups: tuple[TemperatureGroup, ...], grouping: str, estimate: str,
            tumble: TumbleOptions, windows: tuple[StaticWindow, ...], sensor: Sensor,
            notes: list[str], quiet: list[str]) -> tuple[TumbleFit, ...]:
    """Stage 1; the per-bin fits of a joint ramp fit only start it.

    Windows of one bin sit at different temperatures, so those per-bin tumble
    fits misfit by design: their χ² warnings would blame the data for what the
    joint model fixes, and their outlier tests would drop windows the joint
    model fits well. For a joint fit on bins they keep every window and their
    warnings go to ``quiet`` (``fit.stage1_warnings``), not to the user.
    """
    if grouping == "bins" and estimate == "joint":
        # windows of one bin sit at different temperatures, so the per-bin tumble fits
        # misfit by design; they only start the joint fit: their χ² warnings are kept in
        # fit.stage1_warnings, not printed, and their extra scatter is off (the joint fit
        # estimates its own)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", FitQualityWarning)
            out = fit_stage1(groups, replace(tumble, drop_outliers=False, extra_scatter="off"),
                             windows, sensor=sensor)
        for w in caught:
            if issubclass(w.category, FitQualityWarning):
                quiet.append(str(w.message))
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return out
    stage1 = fit_stage1(groups, tumble, windows, sensor=sensor)
    if grouping == "bins":
        msg = ("two-stage fit on temperature bins: every window of a bin is treated as at "
               "the bin's mean temperature (biased on a ramp; --estimate joint uses each "
               "window at its own temperature)")
        warnings.warn(msg, FitQualityWarning, stacklevel=3)
        notes.append(msg)
    return stage1


def _joint(stage1: tuple[TumbleFit, ...], terms: np.ndarray, orders: Sequence[int],
           tumble: TumbleOptions, notes: list[str]) -> JointFit:
    """The joint fit of every term on every window used, started at the two-stage terms."""
    used = tuple(w for f in stage1 for w in f.windows)
    with recorded_warnings():
        joint_fit = fit_joint(used, terms, orders, known=stage1[0].frame == "reference",
                              chi2_p_warn=tumble.chi2_p_warn,
                              scale_covariance=tumble.scale_covariance,
                              scatter=tumble.extra_scatter)
    notes.extend(joint_fit.warnings)
    return joint_fit


def _checked_groups(windows: tuple[StaticWindow, ...], opts: ThermalOptions,
                    tumble: TumbleOptions) -> tuple[str, tuple[TemperatureGroup, ...]]:
    if not np.all(np.isfinite(temperatures(windows))):
        raise CalibfitError("a thermal fit needs the sensor temperature of every window",
                            field="temperature", **location(windows))
    grouping, groups = group_windows(windows, opts, orientation=tumble.orientation)
    if len(groups) < 2:
        raise IdentifiabilityError("a thermal fit needs at least 2 temperature groups, found 1",
                                   field="temperature", **location(windows))
    return grouping, groups


def fit_thermal(
    windows: Sequence[StaticWindow],
    options: ThermalOptions | None = None,
    *,
    tumble: TumbleOptions | None = None,
    mcmc: bool = True,
    rng: np.random.Generator | None = None,
    progress: bool = False,
    sensor: Sensor = ACCELEROMETER,
) -> ThermalFit:
    """Fit the thermal model to static windows at several temperatures.

    Parameters
    ----------
    windows : sequence of StaticWindow
    options : ThermalOptions, optional
    tumble : TumbleOptions, optional
    mcmc : bool
        Stage-2 uncertainty by emcee (else weighted least squares).
    rng : numpy.random.Generator, optional
        Source of every draw (a fresh, unseeded one when None).
    progress : bool
        A tqdm bar over the coefficients when stderr is a terminal.
    sensor : Sensor
        What is calibrated (passed to every tumble fit).

    Returns
    -------
    ThermalFit

    Raises
    ------
    IdentifiabilityError
        Too few temperatures for the asked order, or a group that cannot be fitted.
    """
    opts = options or ThermalOptions()
    tumble = tumble or TumbleOptions()
    rng = rng if rng is not None else np.random.default_rng()
    windows = tuple(windows)
    grouping, groups = _checked_groups(windows, opts, tumble)
    estimate = opts.estimate
    if estimate == "auto":
        estimate = "two-stage" if grouping == "plateaus" else "joint"
    notes: list[str] = []
    quiet: list[str] = []
    stage1 = _stage1(groups, grouping, estimate, tumble, windows, sensor, notes, quiet)
    order = resolve_order(opts.order, len(groups), windows, notes)
    dt = np.array([f.temperature_c for f in stage1]) - model.REFERENCE_TEMPERATURE_C
    orders = coefficient_orders(dt, stage1, order, min(3, len(groups) - 1))
    t = temperatures(windows)
    grid = np.linspace(float(t.min()), float(t.max()), opts.band_points)
    pg = powers(grid - model.REFERENCE_TEMPERATURE_C, 3)
    use_mcmc = mcmc and estimate == "two-stage"
    s2 = fit_stage2(stage1, dt, orders, pg, settings=opts, mcmc=use_mcmc, rng=rng,
                    progress=progress, scatter=tumble.extra_scatter, p_warn=tumble.chi2_p_warn)
    notes.extend(s2.notes)
    terms, std, covariance = s2.terms, s2.std, s2.covariance
    joint_fit = _joint(stage1, terms, orders, tumble, notes) if estimate == "joint" else None
    posteriors, draws, extra = s2.posteriors, s2.draws, {}
    if joint_fit is not None:
        terms, covariance, std = joint_fit.terms.copy(), joint_fit.covariance.copy(), joint_fit.std
        if mcmc:  # the joint posterior by emcee (fit/joint_mcmc.py)
            jp = sample_joint(joint_fit, rng=rng, options=opts.mcmc_options())
            terms, covariance, std, posteriors = jp.terms, jp.covariance, jp.std, jp.posteriors
            notes.extend(jp.notes)
            draws = {n: p.samples @ pg[:, : p.n_terms].T for n, p in posteriors.items()}
            extra = {"joint_mcmc": {"seconds": jp.seconds, "scatter": jp.scatter}}
    draws = draws or {  # without samples: the Gaussian band from the covariance (Laplace)
        name: laplace_draws(pg, terms[c], covariance[c * _NT : (c + 1) * _NT,
                                                     c * _NT : (c + 1) * _NT])
        for c, name in enumerate(model.COEFF_NAMES) if orders[c] >= 0}  # fmt: skip
    return ThermalFit(
        terms=terms, std=std, covariance=covariance, frame=stage1[0].frame, grouping=grouping,
        groups=groups, stage1=stage1, orders=tuple(orders), estimate=estimate,
        uncertainty_method="mcmc" if use_mcmc or (mcmc and joint_fit is not None) else "laplace",
        posteriors=posteriors, joint=joint_fit, band=band_of(grid, draws),
        extra={**extra, **({"stage1_warnings": quiet} if quiet else {})},
        warnings=tuple(notes), windows_used=tuple(w for f in stage1 for w in f.windows),
        scatter={} if joint_fit is not None else {n: c.to_dict() for n, c in s2.checks.items()},
    )


# ----------------------------------------------------------------------------- output
def _where(windows: Sequence[StaticWindow]) -> str:
    w = windows[0]
    return f"{w.source + ': ' if w.source else ''}"


def _unmoved_rms(fit: ThermalFit, windows: Sequence[StaticWindow]) -> float:
    """The final model's norm residual RMS (mg) on the windows as recorded, not moved."""
    original = {(w.source, w.recording, w.start): w for w in windows}
    unmoved = [original[(w.source, w.recording, w.start)] for w in fit.windows_used]
    relative = bool(fit.extra.get("soak", {}).get("relative", False))
    return final_residuals(fit.terms, unmoved, relative=relative).rms_mg


def calibration_from_windows(
    windows: Sequence[StaticWindow], rec0: Recording, opts: FitOptions, *,
    provenance: dict[str, Any], fitter: Callable[..., ThermalFit] | None = None,
    mode: str | None = None,
) -> Calibration:
    """The thermal :class:`Calibration` of static windows at several temperatures.

    Writes the samples file (``thermal.samples``) when MCMC ran.

    Parameters
    ----------
    windows : sequence of StaticWindow
    rec0 : Recording
        Any recording of the sensor (sensor_id, raw_units, B_D).
    opts : FitOptions
        Uses ``thermal``, ``tumble``, ``mcmc``, ``seed``, ``progress``.
    provenance : dict
    fitter : callable, optional
        The thermal fit, called as :func:`fit_thermal` is (default:
        :func:`fit_bias_only` with ``--bias-only``, else :func:`fit_thermal`).
    mode : str, optional
        ``fit.mode`` (default 'bias-only' or 'full', as the fitter).

    Returns
    -------
    Calibration
    """
    topts = opts.thermal
    fit_of = fitter or (fit_bias_only if topts.bias_only else fit_thermal)
    mode = mode or ("bias-only" if topts.bias_only else "full")
    where = _where(windows)

    def checked(ws: Sequence[StaticWindow], *, mcmc: bool = opts.mcmc
                ) -> tuple[ThermalFit, BranchCheck]:
        fit = fit_of(ws, topts, tumble=opts.tumble, mcmc=mcmc,
                     rng=np.random.default_rng(opts.seed), progress=opts.progress and mcmc,
                     sensor=rec0.kind)
        if mode != "full":  # the soak windows have no tumble fit to check them: check here
            soak = fit.windows_used[sum(len(f.windows) for f in fit.stage1):]
            n_terms = max(fit.orders[9:12]) + 1
            for msg in soak_warnings(fit.final_residuals(), soak, n_terms,
                                     opts.tumble.chi2_p_warn):
                warnings.warn(msg, FitQualityWarning, stacklevel=2)
        check = branch_check(fit, opts.tumble, where=where)
        for msg in check.notes:
            warnings.warn(msg, FitQualityWarning, stacklevel=2)
        return fit, check

    with recorded_warnings(passed_on=False) as caught:
        fit, branch = checked(windows)
    first_branch, branch_model = branch, None
    if models_branches(branch, topts.hysteresis, rec0.sensor):
        try:
            fit, branch, branch_model, caught = model_branches(
                windows, fit, branch, checked=checked,
                deterministic=lambda ws: checked(ws, mcmc=False)[0],
                rng=np.random.default_rng(None if opts.seed is None else [opts.seed, _ETA_SEED]),
                where=where, p_warn=opts.tumble.chi2_p_warn)
        except CalibfitError as exc:  # the mid-line cannot be fitted: keep the fit as it was
            with recorded_warnings(passed_on=False) as more:
                warnings.warn(f"{where}the heating/cooling offset could not be modelled "
                              f"({exc}); the extra scatter carries it", FitQualityWarning,
                              stacklevel=2)
            caught = [*caught, *more]
    reissue(caught)
    info = fit.diagnostics(
        mode=mode,
        n_recordings=len({(w.source, w.recording) for w in windows}),
        warnings=[str(w.message) for w in caught],
        mcmc_rules={"tau_factor": topts.tau_factor, "max_steps": topts.max_steps,
                    "burn_in": "2·max τ", "thin": "max(1, min τ / 2)",
                    "extra_scatter": opts.tumble.extra_scatter},
    )
    if rec0.sensor != "accelerometer":  # the windows used, for the magnetometer's alignment
        info["windows"] = [{"recording": w.recording, "start": w.start, "stop": w.stop,
                            "label": w.label, "n": w.n,
                            "temperature_c": None if np.isnan(w.temperature_c)
                            else w.temperature_c} for w in fit.windows_used]
    info["thermal_check"] = {"branches": first_branch.to_dict(),
                             "polynomials": info["extra_scatter"].get("stage2", {})}
    if branch_model is not None:
        info["hysteresis"] = {**branch_model.to_dict(fit.terms),
                              "check_after": branch.to_dict(),
                              "midline_norm_residual_mg_rms": _unmoved_rms(fit, windows)}
    if fit.posteriors and topts.samples:
        write_samples(topts.samples, fit.posterior(rec0.sensor_id))
        info["samples_file"] = Path(topts.samples).name
    return Calibration(
        sensor_id=rec0.sensor_id,
        raw_units=rec0.raw_units,
        frame=fit.frame,  # type: ignore[arg-type]
        b_d=rec0.b_d,
        terms=fit.terms,
        std=fit.std,
        uncertainty_method=fit.uncertainty_method,
        covariance=fit.covariance,
        valid_temperature_c=fit.temperature_range(),
        fit=residual_aliases(info, rec0.sensor),
        provenance=provenance,
        sensor_type=rec0.sensor,
    )


# ----------------------------------------------------------------------------- bias-only
def fit_bias_only(
    windows: Sequence[StaticWindow],
    options: ThermalOptions | None = None,
    *,
    tumble: TumbleOptions | None = None,
    mcmc: bool = True,
    rng: np.random.Generator | None = None,
    progress: bool = False,
    sensor: Sensor = ACCELEROMETER,
) -> ThermalFit:
    """Thermal biases from a base tumble plus a single-orientation soak.

    M and S are constant (from the base tumble, at its most populated
    temperature); the biases follow the soak's output (see
    :mod:`calibfit.fit.bias_only` for the model and what is observable).

    Parameters
    ----------
    windows, options, tumble, mcmc, rng, progress, sensor
        As for :func:`fit_thermal`.

    Returns
    -------
    ThermalFit
        ``estimate='two-stage'``; ``extra`` describes the soak.

    Raises
    ------
    IdentifiabilityError
        No soak, no base tumble, or a soak that does not cover the base temperature.
    """
    return fit_biases(windows, options or ThermalOptions(), tumble=tumble, mcmc=mcmc, rng=rng,
                      progress=progress, sensor=sensor)
