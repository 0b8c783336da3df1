"""Options of the fit: static windows, tumble, thermal fit, MCMC, held-out windows.

Plain frozen dataclasses, no numpy, each field declared once with its
command-line flag and recipe key (:mod:`calibfit.core.options.table`).
:mod:`calibfit.windows.static`, :mod:`calibfit.fit.tumble`,
:mod:`calibfit.fit.thermal`, :mod:`calibfit.fit.mcmc`,
:mod:`calibfit.checks.holdout` and :mod:`calibfit.app.pipeline` re-export them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from calibfit.core.errors import CalibfitError
from calibfit.core.options.reading import LogOptions
from calibfit.core.options.table import (
    Choice,
    Labels,
    Number,
    Numbers,
    Switch,
    Table,
    Text,
    Whole,
    group_of,
    nested,
    opt,
)
from calibfit.core.options.values import non_negative, positive, whole_at_least

__all__ = [
    "ESTIMATES",
    "GROUPINGS",
    "HYSTERESIS_MODES",
    "ORDERS",
    "ORIENTATIONS",
    "SENSOR_TYPES",
    "FitOptions",
    "HoldoutSpec",
    "MCMCOptions",
    "ThermalOptions",
    "TumbleOptions",
    "WindowOptions",
]

ORIENTATIONS = ("auto", "known", "unknown")
BIAS_DRIFTS = ("none", "linear")
GROUPINGS = ("auto", "plateaus", "bins")
ESTIMATES = ("auto", "two-stage", "joint")
SCATTERS = ("auto", "on", "off")
#: ``--hysteresis`` (:mod:`calibfit.fit.hysteresis_model`).
HYSTERESIS_MODES = ("auto", "on", "off")
ORDERS = ("auto", "auto-bic", "0", "1", "2", "3")
#: The triads a fit calibrates (contract section 5; :data:`calibfit.core.sensor.SENSORS`).
SENSOR_TYPES = ("accelerometer", "gyroscope", "magnetometer")


def _order(text: str) -> str | int:
    """``--order``: 'auto' and 'auto-bic' as they are, a digit as an int."""
    return text if text in ("auto", "auto-bic") else int(text)


@dataclass(frozen=True)
class WindowOptions:
    """How static windows are found and summarised.

    Parameters
    ----------
    trim_s : float
        Seconds cut from each end of a labelled or detected window (settling).
    min_duration_s : float
        Shorter windows (after trimming) are dropped.
    n_batches : int
        Batches per window for the noise-correlation estimate.
    detect : bool or None
        Detect windows from the data; None: only when there is no ``pose``.
    detector : dict
        Options passed to :func:`calibfit.windows.detect.detect_static`
        (recipes: ``[windows.detector]``; the recipe checks the names).
    noise_pooling : bool
        Give the windows of a recording one pooled noise covariance when
        their sample covariances are consistent with one
        (:mod:`calibfit.windows.pooling`).
    """

    trim_s: float = field(default=0.2, metadata=opt(
        conv=Number(parse=non_negative), flag="--trim", key="windows.trim_s",
        metavar="SECONDS",
        help="seconds cut from each end of every static window (default {default})"))
    min_duration_s: float = field(default=0.5, metadata=opt(
        conv=Number(parse=non_negative), flag="--min-duration",
        key="windows.min_duration_s", metavar="SECONDS",
        help="static windows shorter than this after trimming are dropped (default {default})"))
    n_batches: int = 16
    detect: bool | None = field(default=None, metadata=opt(
        conv=Switch(on=True), flag="--detect", key="windows.detect",
        help="detect static windows from the data even when pose labels exist"))
    detector: dict[str, object] = field(default_factory=dict, metadata=opt(
        conv=Table(), key="windows.detector"))
    noise_pooling: bool = field(default=True, metadata=opt(
        conv=Switch(on=False), flag="--no-noise-pooling", key="windows.noise_pooling",
        help="weight every window by its own noise covariance, even when the windows of a "
             "recording are consistent with one shared covariance"))


@dataclass(frozen=True)
class TumbleOptions:
    """Options of the tumble fit.

    Parameters
    ----------
    orientation : {'auto', 'known', 'unknown'}
        'auto': known when every window has a reference.
    drop_outliers : bool
        Drop clear outlier windows (at most ``max_outlier_fraction``, and at
        least one when the rest stays identifiable).
    max_outlier_fraction : float
    outlier_alpha : float
        False-drop rate of the outlier test over a whole fit. Only when the
        global χ² test fails is the window with the largest studentized
        deleted residual ``eᵀ·(Σ_w + J_w·Cov₍₋w₎·J_wᵀ)⁻¹·e`` (χ²(3) known, χ²(1)
        unknown orientation) tested, against the fit of the others: it is
        dropped when that p-value is below ``outlier_alpha / W`` (Bonferroni
        over the W windows), and also when scaled by the others' own χ²/dof
        (an F test), so a misfit shared by every window drops nothing.
    chi2_p_warn : float
        Warn when the χ² test's p-value is below this.
    condition_warn : float
        Warn when the condition number of the Fisher information, in
        relative units (misalignment in rad, scale relative, bias in g), is
        above this: some combination of coefficients is that many times
        less well determined than the best one (1.7 for a 26-pose rig).
    scale_covariance : bool
        Inflate the covariance by χ²/dof when the χ² test fails.
    bias_drift : {'none', 'linear'}
        'linear': the bias drifts linearly in time within each recording
        (3 nuisance rates per recording with at least two windows); ``B`` is
        then the bias at the start of the recording's first window, and the
        covariance of the coefficients includes the rates' uncertainty.
    extra_scatter : {'auto', 'on', 'off'}
        Model error as a random effect: an extra scatter τ² added to every
        window's covariance (isotropic in specific force), estimated by REML
        with the coefficients and used in the weights and the covariance
        (:mod:`calibfit.fit.scatter`); in a thermal fit also an extra
        scatter per coefficient in stage 2 and the bias-only soak. 'auto':
        only when the χ² test rejects at ``chi2_p_warn``; 'on': always;
        'off': never (a failed χ² test then scales the covariance by χ²/dof).
    """

    orientation: str = field(default="auto", metadata=opt(
        conv=Choice(choices=ORIENTATIONS), flag="--orientation",
        key="model.orientation",
        help="'known': use the reference rows of a rig (all 12 coefficients); 'unknown': "
        "gravity's magnitude only (frame sensor-x-xy, M_XY = M_XZ = M_YZ = 0); 'auto' "
        "(default): known when every static window has a reference"))
    drop_outliers: bool = field(default=True, metadata=opt(
        conv=Switch(on=False), flag="--no-drop-outliers", key="model.drop_outliers",
        help="keep every static window, even a clear outlier (a bumped hold)"))
    max_outlier_fraction: float = 0.1
    outlier_alpha: float = 1e-3
    chi2_p_warn: float = 1e-3
    condition_warn: float = 100.0
    scale_covariance: bool = True
    bias_drift: str = field(default="none", metadata=opt(
        conv=Choice(choices=BIAS_DRIFTS), flag="--bias-drift", key="model.bias_drift",
        help="'linear': fit a bias drifting linearly in time in each recording (3 nuisance "
        "rates per recording; B is then the bias at the recording's first window); 'none' "
        "(default): a constant bias"))
    extra_scatter: str = field(default="auto", metadata=opt(
        conv=Choice(choices=SCATTERS, kinds=("string", "boolean"), const="on", off="off"),
        flag="--extra-scatter", key="model.extra_scatter",
        help="model error as an extra per-window scatter τ (REML), in the weights and the "
        "covariance: 'auto' (default: when the χ² test rejects), 'on' (also the flag alone), "
        "'off'"))

    def __post_init__(self) -> None:
        if self.extra_scatter not in SCATTERS:
            raise CalibfitError(f"must be one of {', '.join(SCATTERS)}, got "
                                f"{self.extra_scatter!r}", field="--extra-scatter")


@dataclass(frozen=True)
class MCMCOptions:
    """How the stage-2 posteriors are sampled (:func:`calibfit.fit.mcmc.sample_linear`).

    The thermal fit sets ``n_walkers``, ``max_steps`` and ``tau_factor`` from
    its own options (:meth:`ThermalOptions.mcmc_options`).

    Parameters
    ----------
    n_walkers : int
        Walkers per coefficient (at least twice the number of parameters).
    initial_steps : int
        Steps before the first convergence check.
    tau_factor : float
        The chain must be at least this many autocorrelation times long.
    max_steps : int
        Longest chain; beyond it the result is kept and flagged.
    min_acceptance : float
        Warn below this mean acceptance fraction.
    """

    n_walkers: int = 32
    initial_steps: int = 800
    tau_factor: float = 50.0
    max_steps: int = 20000
    min_acceptance: float = 0.1


_SAMPLER = MCMCOptions()


@dataclass(frozen=True)
class ThermalOptions:
    """Options of the thermal fit (``FitOptions.thermal``).

    Parameters
    ----------
    enabled : bool
        False (``--no-thermal``): always a constant-coefficient fit.
    grouping : {'auto', 'plateaus', 'bins'}
    temperature_bin_c : float
        Bin width for ramps.
    plateau_gap_c : float
        Neighbouring window temperatures further apart than this start a new plateau.
    plateau_span_c : float
        ``auto`` calls the data plateaus when no plateau spans more than this.
    order : {'auto', 'auto-bic'} or int
    estimate : {'auto', 'two-stage', 'joint'}
    hysteresis : {'auto', 'on', 'off'}
        Thermal hysteresis (:mod:`calibfit.fit.hysteresis_model`): 'auto'
        models a bias offset between the heating and cooling branches when
        the branch test flags one (the coefficients are then the mid-line),
        'on' whenever both branches can be tested, 'off' never (the extra
        scatter carries the difference).
    bias_only : bool
        Base tumble plus single-orientation soak: thermal biases only.
    base : str or None
        Coefficient file whose M and S (and bias at the reference
        temperature) a single-orientation soak is fitted against
        (:mod:`calibfit.fit.soak`); None: a base tumble among the inputs, or nominal.
    samples : str or None
        HDF5 file for the posterior samples (written when MCMC runs). None
        here; ``calibfit fit`` and recipes default to one beside the output.
    n_walkers, max_steps : int
        MCMC walkers per coefficient and the longest chain.
    tau_factor : float
        Chains must be this many autocorrelation times long (recorded in
        ``fit.mcmc_rules``, not in ``provenance.options``).
    band_points : int
        Temperatures of the recorded posterior band of C(T) (``fit.band``;
        not in ``provenance.options``).

    Raises
    ------
    CalibfitError
        A grouping, estimate or order not among the choices, or a
        temperature width that is not a positive number.
    """

    enabled: bool = field(default=True, metadata=opt(
        conv=Switch(on=False), flag="--no-thermal", key="model.thermal",
        help="constant coefficients even when the data span several temperatures"))
    grouping: str = field(default="auto", metadata=opt(
        conv=Choice(choices=GROUPINGS), flag="--grouping", key="model.grouping",
        help="how windows are grouped by sensor temperature: 'plateaus' (split at gaps), "
        "'bins' (fixed width, for ramps), 'auto' (default: plateaus unless a plateau spans "
        "more than --plateau-span)"))
    temperature_bin_c: float = field(default=10.0, metadata=opt(
        conv=Number(), flag="--temperature-bin", key="model.temperature_bin_c",
        metavar="C", help="bin width for ramps, °C (default {default:g})"))
    plateau_gap_c: float = field(default=3.0, metadata=opt(
        conv=Number(), flag="--plateau-gap", key="model.plateau_gap_c", metavar="C",
        help="temperature gap that separates plateaus, °C (default {default:g})"))
    plateau_span_c: float = field(default=5.0, metadata=opt(
        conv=Number(), flag="--plateau-span", key="model.plateau_span_c", metavar="C",
        help="widest plateau before 'auto' grouping calls the data a ramp, °C "
        "(default {default:g})"))
    order: str | int = field(default="auto", metadata=opt(
        conv=Choice(choices=ORDERS, cast=_order, kinds=("string", "integer")),
        flag="--order", key="model.order",
        help="polynomial order in ΔT: 'auto' (default: 3, or groups − 1 with a warning), "
        "'auto-bic' (per coefficient by BIC), or 0–3 (refused when there are too few "
        "temperatures)"))
    estimate: str = field(default="auto", metadata=opt(
        conv=Choice(choices=ESTIMATES), flag="--estimate", key="model.estimate",
        help="'two-stage' (tumble per temperature, then a polynomial per coefficient with "
        "MCMC), 'joint' (all terms on every window, Laplace covariance), 'auto' (default: "
        "two-stage for plateaus, joint for ramps)"))
    bias_only: bool = field(default=False, metadata=opt(
        conv=Switch(on=True), flag="--bias-only", key="model.bias_only",
        help="base tumble + single-orientation soak: cubic biases, M and S constant"))
    base: str | None = field(default=None, metadata=opt(
        conv=Text(path=True), flag="--base", key="model.base", metavar="COEFFS.json",
        help="coefficient file giving M, S and the offset at the reference temperature for "
        "a single-orientation soak (default: a base tumble among the inputs, else nominal)"))
    samples: str | None = field(default=None, metadata=opt(
        conv=Text(path=True), flag="--samples", key="mcmc.samples", metavar="FILE.h5",
        help="HDF5 file for the MCMC samples (default: <output stem>.samples.h5)",
        off_flag="--no-samples", off_help="do not write the samples file"))
    n_walkers: int = field(default=_SAMPLER.n_walkers, metadata=opt(
        conv=Whole(), flag="--walkers", key="mcmc.walkers", metavar="N",
        help="MCMC walkers per coefficient (default {default})"))
    max_steps: int = field(default=_SAMPLER.max_steps, metadata=opt(
        conv=Whole(), flag="--max-steps", key="mcmc.max_steps",
        metavar="N", help="longest MCMC chain before giving up with a warning (default {default})"))
    hysteresis: str = field(default="auto", metadata=opt(
        conv=Choice(choices=HYSTERESIS_MODES), flag="--hysteresis", key="model.hysteresis",
        help="heating and cooling branches that differ (thermal hysteresis): 'auto' "
        "(default: when the branch test flags them, model a bias offset between the "
        "branches; the coefficients are the mid-line), 'on' (whenever both branches are "
        "present), 'off' (the extra scatter carries the difference)"))
    tau_factor: float = field(default=_SAMPLER.tau_factor, metadata=opt(record=False))
    band_points: int = field(default=11, metadata=opt(record=False))

    def __post_init__(self) -> None:
        for name, flag, choices in (("grouping", "--grouping", GROUPINGS),
                                    ("estimate", "--estimate", ESTIMATES),
                                    ("hysteresis", "--hysteresis", HYSTERESIS_MODES),
                                    ("order", "--order", ORDERS)):
            value = getattr(self, name)
            if str(value) not in choices:
                raise CalibfitError(f"must be one of {', '.join(choices)}, got {value!r}",
                                    field=flag)
        for name in ("plateau_gap_c", "plateau_span_c", "temperature_bin_c"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise CalibfitError(f"must be a positive number, got {v!r}", field=name)

    def mcmc_options(self) -> MCMCOptions:
        """The :class:`MCMCOptions` these options ask for."""
        return MCMCOptions(n_walkers=self.n_walkers, max_steps=self.max_steps,
                           tau_factor=self.tau_factor)


@dataclass(frozen=True)
class HoldoutSpec:
    """Which static windows to hold out of a fit.

    A window is held out when any of the rules picks it.

    Parameters
    ----------
    every : int or None
        Every k-th window (the k-th, 2k-th, … in the order the windows were
        found: files, recordings, time), k ≥ 2.
    labels : tuple of int
        Windows of these pose labels (every visit, at every temperature).
    temperatures : tuple of float
        Windows within ``tolerance_c`` of these temperatures (whole plateaus).
    tolerance_c : float
        °C.

    Raises
    ------
    CalibfitError
        A rule out of range, naming its command-line flag.
    """

    every: int | None = field(default=None, metadata=opt(
        conv=Whole(parse=whole_at_least(2)), flag="--holdout-every", key="holdout.every",
        metavar="K", help="hold out every K-th static window (K ≥ 2)"))
    labels: tuple[int, ...] = field(default=(), metadata=opt(
        conv=Labels(), flag="--holdout-labels", key="holdout.labels", metavar="L1,L2,...",
        help="hold out every window of these pose labels"))
    temperatures: tuple[float, ...] = field(default=(), metadata=opt(
        conv=Numbers(), flag="--holdout-temperatures", key="holdout.temperatures",
        metavar="T1,T2,...", help="hold out whole temperature plateaus (°C)"))
    tolerance_c: float = field(default=2.0, metadata=opt(
        conv=Number(parse=positive), flag="--holdout-tolerance", key="holdout.tolerance_c",
        metavar="DEG_C",
        help="a window belongs to a held-out plateau within this many °C (default {default:g})"))

    def __post_init__(self) -> None:
        if self.every is not None and (isinstance(self.every, bool) or int(self.every) != self.every
                                       or self.every < 2):
            raise CalibfitError(f"must be an integer ≥ 2, got {self.every!r}",
                                field="--holdout-every")
        if any(int(x) != x or x < 0 for x in self.labels):
            raise CalibfitError(f"labels must be integers ≥ 0, got {list(self.labels)}",
                                field="--holdout-labels")
        if any(not math.isfinite(t) for t in self.temperatures):
            raise CalibfitError("temperatures must be finite", field="--holdout-temperatures")
        if not (math.isfinite(self.tolerance_c) and self.tolerance_c > 0):
            raise CalibfitError(f"must be a positive number, got {self.tolerance_c!r}",
                                field="--holdout-tolerance")
        object.__setattr__(self, "labels", tuple(int(x) for x in self.labels))
        object.__setattr__(self, "temperatures", tuple(float(t) for t in self.temperatures))

    @property
    def empty(self) -> bool:
        """True when nothing is held out."""
        return self.every is None and not self.labels and not self.temperatures

    def to_dict(self) -> dict[str, object]:
        """JSON-ready."""
        return {"every": self.every, "labels": list(self.labels),
                "temperatures_c": list(self.temperatures), "tolerance_c": self.tolerance_c}


@dataclass(frozen=True)
class FitOptions:
    """Everything ``calibfit fit`` can be told.

    Parameters
    ----------
    windows : WindowOptions
        Static-window detection and statistics.
    tumble : TumbleOptions
        Orientation, outlier handling, covariance scaling.
    thermal : ThermalOptions
        Options of the thermal fit (see :mod:`calibfit.fit.thermal`).
    mcmc : bool
        Thermal uncertainty by emcee (True) or Laplace (False, ``--no-mcmc``).
    seed : int or None
        Seed of every random draw (MCMC).
    progress : bool
        Show progress bars (the command line: on a terminal, without ``--quiet``).
    holdout : HoldoutSpec or None
        Static windows held out of the fit and validated on
        (``--holdout-every``, ``--holdout-labels``, ``--holdout-temperatures``);
        the result goes to the coefficient file's ``fit.holdout``. A spec
        that holds nothing out is None.
    log : LogOptions
        How flight logs are read (instance, topic, the vehicle's calibration;
        recorded last in ``provenance.options``).
    sensor : str
        The triad to fit (``--sensor``): ``'accelerometer'`` (dataset ``raw``),
        ``'gyroscope'`` (``gyro``) or ``'magnetometer'`` (``mag``).
    accel : str or None
        An accelerometer coefficient file (``--accel``): a magnetometer fit is
        then aligned to its frame (``frame: accelerometer``); a hand-tumble
        gyroscope fit is referred to it (else the accelerometer is fitted
        from the same recording first).
    accel_out : str or None
        With ``sensor='gyroscope'`` on a hand tumble and no ``accel``: where
        ``fit`` also writes the accelerometer calibration it fitted
        (``--accel-out``).

    Raises
    ------
    TypeError
        A nested field that is not of its option class (a dict for ``thermal``).
    """

    windows: WindowOptions = field(default_factory=WindowOptions)
    tumble: TumbleOptions = field(default_factory=TumbleOptions)
    thermal: ThermalOptions = field(default_factory=ThermalOptions)
    mcmc: bool = field(default=True, metadata=opt(
        conv=Switch(on=False), flag="--no-mcmc", key="mcmc.enabled",
        help="thermal uncertainty by the Laplace approximation instead of emcee"))
    seed: int | None = field(default=None, metadata=opt(
        conv=Whole(), flag="--seed", key="mcmc.seed", metavar="N",
        help="seed of every random draw (MCMC), for reproducible output"))
    progress: bool = True
    holdout: HoldoutSpec | None = field(default=None, metadata=nested(HoldoutSpec))
    sensor: str = field(default="accelerometer", metadata=opt(
        conv=Choice(SENSOR_TYPES), flag="--sensor", key="model.sensor", record=False,
        help="the triad to fit: the recording's raw (accelerometer), gyro (gyroscope) or "
             "mag (magnetometer) dataset"))
    accel: str | None = field(default=None, metadata=opt(
        conv=Text(path=True), flag="--accel", key="model.accel", metavar="ACCEL.json",
        record=False,
        help="accelerometer coefficient file that a gyroscope or magnetometer fit is "
             "referred to (frame 'accelerometer')"))
    log: LogOptions = field(default_factory=LogOptions)
    accel_out: str | None = field(default=None, metadata=opt(
        conv=Text(path=True), flag="--accel-out", key="model.accel_out", metavar="ACCEL.json",
        record=False,
        help="hand-tumble gyroscope without --accel: also write the accelerometer calibration "
             "fitted from the same recording (the frame the gyroscope is referred to)"))

    def __post_init__(self) -> None:
        for f in fields(self):
            cls = group_of(f)
            value = getattr(self, f.name)
            if cls is not None and value is not None and not isinstance(value, cls):
                raise TypeError(f"FitOptions.{f.name} must be a {cls.__name__}, "
                                f"got {type(value).__name__}")
        if self.holdout is not None and self.holdout.empty:
            object.__setattr__(self, "holdout", None)
