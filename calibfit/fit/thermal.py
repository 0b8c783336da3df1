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

import argparse
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, FitQualityWarning, IdentifiabilityError
from calibfit.core.options import TumbleOptions
from calibfit.core.recording import Recording
from calibfit.core.sensor import ACCELEROMETER, Sensor
from calibfit.fit.bias_only import fit_biases
from calibfit.fit.grouping import (
    TemperatureGroup,
    group,
    has_temperature_groups,
    reference_known,
    temperatures,
)
from calibfit.fit.joint import JointFit, fit_joint
from calibfit.fit.polynomial import band as band_of
from calibfit.fit.polynomial import laplace_draws, location, powers, resolve_order
from calibfit.fit.stage1 import fit_stage1
from calibfit.fit.stage2 import coefficient_orders, fit_stage2
from calibfit.fit.thermal_result import ThermalFit
from calibfit.fit.tumble import TumbleFit
from calibfit.io.samples import write_samples
from calibfit.windows.static import StaticWindow

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.fit.mcmc import MCMCOptions

__all__ = [
    "FitSettings",
    "TemperatureGroup",
    "ThermalFit",
    "ThermalOptions",
    "add_thermal_arguments",
    "calibration_from_windows",
    "fit_bias_only",
    "fit_thermal",
    "group_windows",
    "thermal_options",
    "thermal_options_from_args",
    "wants_thermal",
]

GROUPINGS = ("auto", "plateaus", "bins")
ESTIMATES = ("auto", "two-stage", "joint")
ORDERS = ("auto", "auto-bic", "0", "1", "2", "3")
_NC = len(model.COEFF_NAMES)
_NT = model.N_TERMS


@dataclass(frozen=True)
class ThermalOptions:
    """Options of the thermal fit (``FitOptions.thermal`` as a typed object).

    Parameters
    ----------
    enabled : bool
        False (``--no-thermal``): always a constant-coefficient fit.
    grouping : {'auto', 'plateaus', 'bins'}
    plateau_gap_c : float
        Neighbouring window temperatures further apart than this start a new plateau.
    plateau_span_c : float
        ``auto`` calls the data plateaus when no plateau spans more than this.
    temperature_bin_c : float
        Bin width for ramps.
    order : {'auto', 'auto-bic'} or int
    estimate : {'auto', 'two-stage', 'joint'}
    extra_scatter : bool
        Add an extra scatter term per coefficient to the stage-2 likelihood.
    bias_only : bool
        Base tumble plus single-orientation soak: thermal biases only.
    samples : str or None
        HDF5 file for the posterior samples (written when MCMC runs).
    n_walkers, max_steps : int
        MCMC walkers per coefficient and the longest chain.
    tau_factor : float
        Chains must be this many autocorrelation times long.
    band_points : int
        Temperatures of the recorded posterior band of C(T).
    """

    enabled: bool = True
    grouping: str = "auto"
    plateau_gap_c: float = 3.0
    plateau_span_c: float = 5.0
    temperature_bin_c: float = 10.0
    order: str | int = "auto"
    estimate: str = "auto"
    extra_scatter: bool = False
    bias_only: bool = False
    samples: str | None = None
    n_walkers: int = 32
    max_steps: int = 20000
    tau_factor: float = 50.0
    band_points: int = 11

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> ThermalOptions:
        """Build from ``FitOptions.thermal``, refusing unknown keys and bad values."""
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise CalibfitError(f"unknown thermal option(s) {', '.join(bad)}", field="thermal")
        opts = cls(**d)
        if opts.grouping not in GROUPINGS:
            raise CalibfitError(f"must be one of {', '.join(GROUPINGS)}, got {opts.grouping!r}",
                                field="--grouping")
        if opts.estimate not in ESTIMATES:
            raise CalibfitError(f"must be one of {', '.join(ESTIMATES)}, got {opts.estimate!r}",
                                field="--estimate")
        if str(opts.order) not in ORDERS:
            raise CalibfitError(f"must be one of {', '.join(ORDERS)}, got {opts.order!r}",
                                field="--order")
        for name in ("plateau_gap_c", "plateau_span_c", "temperature_bin_c"):
            v = getattr(opts, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise CalibfitError(f"must be a positive number, got {v!r}", field=name)
        return opts

    def mcmc_options(self) -> MCMCOptions:
        """The :class:`calibfit.fit.mcmc.MCMCOptions` these options ask for."""
        from calibfit.fit.mcmc import MCMCOptions

        return MCMCOptions(n_walkers=self.n_walkers, max_steps=self.max_steps,
                           tau_factor=self.tau_factor)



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


def wants_thermal(windows: Sequence[StaticWindow], thermal_options: dict[str, Any]) -> bool:
    """Whether the pipeline should fit a thermal model.

    Parameters
    ----------
    windows : sequence of StaticWindow
    thermal_options : dict
        ``FitOptions.thermal``.

    Returns
    -------
    bool
        True when thermal fitting is enabled, every window has a temperature
        and the windows form at least two temperature groups.
    """
    opts = ThermalOptions.from_dict(thermal_options)
    if not opts.enabled or not windows:
        return False
    if not np.all(np.isfinite(temperatures(windows))):
        return False
    return has_temperature_groups(windows, opts)


# ----------------------------------------------------------------------------- the fit
def _stage1(groups: tuple[TemperatureGroup, ...], grouping: str, estimate: str,
            tumble: TumbleOptions, windows: tuple[StaticWindow, ...], sensor: Sensor,
            notes: list[str]) -> tuple[TumbleFit, ...]:
    """Stage 1; the per-bin fits of a joint ramp fit only start it, so their warnings are off."""
    if grouping == "bins" and estimate == "joint":
        # windows of one bin sit at different temperatures, so the per-bin tumble fits
        # misfit by design; they only start the joint fit, and their χ² warnings would mislead
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FitQualityWarning)
            return fit_stage1(groups, tumble, windows, sensor=sensor)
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
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        joint_fit = fit_joint(used, terms, orders, known=stage1[0].frame == "reference",
                              chi2_p_warn=tumble.chi2_p_warn,
                              scale_covariance=tumble.scale_covariance)
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=3)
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
    stage1 = _stage1(groups, grouping, estimate, tumble, windows, sensor, notes)
    order = resolve_order(opts.order, len(groups), windows, notes)
    dt = np.array([f.temperature_c for f in stage1]) - model.REFERENCE_TEMPERATURE_C
    orders = coefficient_orders(dt, stage1, order, min(3, len(groups) - 1))
    t = temperatures(windows)
    grid = np.linspace(float(t.min()), float(t.max()), opts.band_points)
    pg = powers(grid - model.REFERENCE_TEMPERATURE_C, 3)
    use_mcmc = mcmc and estimate == "two-stage"
    s2 = fit_stage2(stage1, dt, orders, pg, settings=opts, mcmc=use_mcmc, rng=rng,
                    progress=progress)
    notes.extend(s2.notes)
    terms, std, covariance = s2.terms, s2.std, s2.covariance
    joint_fit = _joint(stage1, terms, orders, tumble, notes) if estimate == "joint" else None
    if joint_fit is not None:
        terms, covariance, std = joint_fit.terms.copy(), joint_fit.covariance.copy(), joint_fit.std
    draws = s2.draws or {  # without samples: the Gaussian band from the covariance (Laplace)
        name: laplace_draws(pg, terms[c], covariance[c * _NT : (c + 1) * _NT,
                                                     c * _NT : (c + 1) * _NT])
        for c, name in enumerate(model.COEFF_NAMES) if orders[c] >= 0}  # fmt: skip
    return ThermalFit(
        terms=terms, std=std, covariance=covariance, frame=stage1[0].frame, grouping=grouping,
        groups=groups, stage1=stage1, orders=tuple(orders), estimate=estimate,
        uncertainty_method="mcmc" if use_mcmc else "laplace",
        posteriors=s2.posteriors, joint=joint_fit, band=band_of(grid, draws),
        warnings=tuple(notes), windows_used=tuple(w for f in stage1 for w in f.windows),
    )


# ----------------------------------------------------------------------------- output
class FitSettings(Protocol):
    """The fit options :func:`calibration_from_windows` uses (``app.pipeline.FitOptions``)."""

    @property
    def thermal(self) -> Mapping[str, Any]:
        """``FitOptions.thermal`` (:meth:`ThermalOptions.from_dict`)."""
        ...

    @property
    def tumble(self) -> TumbleOptions:
        """Options of every tumble fit."""
        ...

    @property
    def mcmc(self) -> bool:
        """Stage-2 uncertainty by emcee."""
        ...

    @property
    def seed(self) -> int | None:
        """Seed of every draw."""
        ...

    @property
    def progress(self) -> bool:
        """Progress bars on a terminal."""
        ...


def calibration_from_windows(
    windows: Sequence[StaticWindow], rec0: Recording, opts: FitSettings, *,
    provenance: dict[str, Any],
) -> Calibration:
    """The thermal :class:`Calibration` of static windows at several temperatures.

    Writes the samples file (``thermal.samples``) when MCMC ran.

    Parameters
    ----------
    windows : sequence of StaticWindow
    rec0 : Recording
        Any recording of the sensor (sensor_id, raw_units, B_D).
    opts : FitSettings
        :class:`calibfit.app.pipeline.FitOptions`; uses ``thermal``, ``tumble``,
        ``mcmc``, ``seed``, ``progress``.
    provenance : dict

    Returns
    -------
    Calibration
    """
    topts = ThermalOptions.from_dict(opts.thermal)
    rng = np.random.default_rng(opts.seed)
    fit_of = fit_bias_only if topts.bias_only else fit_thermal
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_of(windows, topts, tumble=opts.tumble, mcmc=opts.mcmc, rng=rng,
                     progress=opts.progress)
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    info = fit.diagnostics(
        mode="bias-only" if topts.bias_only else "full",
        n_recordings=len({(w.source, w.recording) for w in windows}),
        warnings=[str(w.message) for w in caught],
        mcmc_rules={"tau_factor": topts.tau_factor, "max_steps": topts.max_steps,
                    "burn_in": "2·max τ", "thin": "max(1, min τ / 2)",
                    "extra_scatter": topts.extra_scatter},
    )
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
        fit=info,
        provenance=provenance,
    )


# ----------------------------------------------------------------------------- command line
def add_thermal_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the thermal options of ``calibfit fit`` to ``parser``."""
    d = ThermalOptions()
    g = parser.add_argument_group("thermal fit (see docs/thermal.md)")
    g.add_argument("--no-thermal", action="store_true",
                   help="constant coefficients even when the data span several temperatures")
    g.add_argument("--grouping", choices=GROUPINGS, default=d.grouping,
                   help="how windows are grouped by sensor temperature: 'plateaus' (split at "
                   "gaps), 'bins' (fixed width, for ramps), 'auto' (default: plateaus unless "
                   "a plateau spans more than --plateau-span)")
    g.add_argument("--temperature-bin", type=float, default=d.temperature_bin_c, metavar="C",
                   help=f"bin width for ramps, °C (default {d.temperature_bin_c:g})")
    g.add_argument("--plateau-gap", type=float, default=d.plateau_gap_c, metavar="C",
                   help="temperature gap that separates plateaus, °C "
                   f"(default {d.plateau_gap_c:g})")
    g.add_argument("--plateau-span", type=float, default=d.plateau_span_c, metavar="C",
                   help="widest plateau before 'auto' grouping calls the data a ramp, °C "
                   f"(default {d.plateau_span_c:g})")
    g.add_argument("--order", choices=ORDERS, default="auto",
                   help="polynomial order in ΔT: 'auto' (default: 3, or groups − 1 with a "
                   "warning), 'auto-bic' (per coefficient by BIC), or 0–3 (refused when "
                   "there are too few temperatures)")
    g.add_argument("--estimate", choices=ESTIMATES, default="auto",
                   help="'two-stage' (tumble per temperature, then a polynomial per coefficient "
                   "with MCMC), 'joint' (all terms on every window, Laplace covariance), "
                   "'auto' (default: two-stage for plateaus, joint for ramps)")
    g.add_argument("--extra-scatter", action="store_true",
                   help="add an extra scatter term per coefficient to the stage-2 likelihood")
    g.add_argument("--bias-only", action="store_true",
                   help="base tumble + single-orientation soak: cubic biases, M and S constant")
    g.add_argument("--samples", metavar="FILE.h5", default=None,
                   help="HDF5 file for the MCMC samples (default: <output stem>.samples.h5)")
    g.add_argument("--no-samples", action="store_true", help="do not write the samples file")
    g.add_argument("--walkers", type=int, default=d.n_walkers, metavar="N",
                   help=f"MCMC walkers per coefficient (default {d.n_walkers})")
    g.add_argument("--max-steps", type=int, default=d.max_steps, metavar="N",
                   help="longest MCMC chain before giving up with a warning "
                   f"(default {d.max_steps})")


def thermal_options_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """``FitOptions.thermal`` from the parsed arguments of :func:`add_thermal_arguments`."""
    samples = getattr(args, "samples", None)
    if samples is None and not getattr(args, "no_samples", False) and getattr(args, "output", None):
        out = Path(args.output)
        samples = str(out.with_name(out.stem + ".samples.h5"))
    if getattr(args, "no_samples", False):
        samples = None
    if samples is not None:
        folder = Path(samples).parent if str(Path(samples).parent) else Path(".")
        if not folder.is_dir():
            raise CalibfitError(f"folder {folder} of the samples file does not exist",
                                file=samples, field="--samples")
    order: str | int = args.order
    if str(order) not in ("auto", "auto-bic"):
        order = int(order)
    out = {
        "enabled": not args.no_thermal,
        "grouping": args.grouping,
        "temperature_bin_c": float(args.temperature_bin),
        "plateau_gap_c": float(args.plateau_gap),
        "plateau_span_c": float(args.plateau_span),
        "order": order,
        "estimate": args.estimate,
        "extra_scatter": bool(args.extra_scatter),
        "bias_only": bool(args.bias_only),
        "samples": samples,
        "n_walkers": int(args.walkers),
        "max_steps": int(args.max_steps),
    }
    ThermalOptions.from_dict(out)  # refuse bad values before any work
    return out


#: The name :mod:`calibfit.cli.commands.fit` looks for.
thermal_options = thermal_options_from_args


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
