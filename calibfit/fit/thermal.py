"""Thermal calibration: every coefficient as a polynomial (up to a cubic) in ΔT.

    static windows ─▶ temperature groups ─▶ stage 1: a tumble fit per group
      ─▶ stage 2: per coefficient, a polynomial in ΔT through the stage-1 values
         (emcee posterior, or weighted least squares with ``--no-mcmc``)
      ─▶ optionally the joint fit of all terms on every window (:mod:`calibfit.fit.joint`)
      ─▶ Calibration

Grouping uses each window's mean *sensor* temperature (which lags the
chamber). ``plateaus``: sorted window temperatures are split where two
neighbours differ by more than ``plateau_gap_c``. ``bins``: fixed-width bins of
``temperature_bin_c``, a bin too small for its own tumble fit merged with the
next. ``auto``: plateaus when every plateau spans at most ``plateau_span_c``,
bins otherwise (a ramp).

Order: a cubic needs 4 temperature groups. With fewer, ``order='auto'`` fits
the highest order the groups support (groups − 1) and warns; an explicit
order above that is an :class:`IdentifiabilityError`. ``'auto-bic'`` picks
each coefficient's order by the Bayesian information criterion.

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
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.errors import CalibfitError, FitQualityWarning, IdentifiabilityError
from calibfit.windows.static import StaticWindow

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.core.calibration import Calibration
    from calibfit.core.recording import Recording
    from calibfit.fit.joint import JointFit
    from calibfit.fit.mcmc import MCMCOptions, Posterior
    from calibfit.fit.tumble import TumbleFit, TumbleOptions

__all__ = [
    "TemperatureGroup",
    "ThermalFit",
    "ThermalOptions",
    "add_thermal_arguments",
    "calibration_from_windows",
    "fit_thermal",
    "group_windows",
    "thermal_options",
    "thermal_options_from_args",
    "wants_thermal",
    "write_samples",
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


@dataclass(frozen=True)
class TemperatureGroup:
    """Windows fitted together in stage 1.

    Attributes
    ----------
    temperature_c : float
        Mean of the windows' mean sensor temperatures.
    low_c, high_c : float
        Lowest and highest window temperature.
    windows : tuple of StaticWindow
    """

    temperature_c: float
    low_c: float
    high_c: float
    windows: tuple[StaticWindow, ...]


@dataclass(frozen=True)
class ThermalFit:
    """The thermal model and everything it was made from.

    Attributes
    ----------
    terms, std : ndarray, shape (12, 4)
    covariance : ndarray, shape (48, 48)
    frame : str
    grouping : str
        'plateaus' or 'bins' (as resolved).
    groups : tuple of TemperatureGroup
    stage1 : tuple of TumbleFit
    orders : tuple of int
        Polynomial order per coefficient (−1 for gauge-fixed terms).
    estimate : str
        'two-stage' or 'joint'.
    uncertainty_method : str
        'mcmc' or 'laplace'.
    posteriors : dict of str to Posterior
        Stage-2 posteriors by coefficient name (empty without MCMC).
    joint : JointFit or None
    band : dict
        Posterior band of C(T) (JSON-ready).
    warnings : tuple of str
    windows_used : tuple of StaticWindow
        Every window the fit used (outliers dropped in stage 1 left out).
    extra : dict
        Mode-specific diagnostics (bias-only: the soak), merged into ``fit``.
    """

    terms: NDArray[np.float64]
    std: NDArray[np.float64]
    covariance: NDArray[np.float64]
    frame: str
    grouping: str
    groups: tuple[TemperatureGroup, ...]
    stage1: tuple[TumbleFit, ...]
    orders: tuple[int, ...]
    estimate: str
    uncertainty_method: str
    posteriors: dict[str, Posterior] = field(default_factory=dict)
    joint: JointFit | None = None
    band: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    windows_used: tuple[StaticWindow, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------- grouping
def _known(windows: Sequence[StaticWindow], orientation: str) -> bool:
    if orientation == "unknown":
        return False
    return bool(windows) and all(w.reference is not None for w in windows)


def _temps(windows: Sequence[StaticWindow]) -> NDArray[np.float64]:
    return np.array([w.temperature_c for w in windows], dtype=float)


def _make_group(ws: Sequence[StaticWindow]) -> TemperatureGroup:
    t = _temps(ws)
    return TemperatureGroup(float(t.mean()), float(t.min()), float(t.max()), tuple(ws))


def _plateaus(windows: Sequence[StaticWindow], gap: float) -> list[list[StaticWindow]]:
    order = np.argsort(_temps(windows), kind="stable")
    t = _temps(windows)[order]
    cuts = np.flatnonzero(np.diff(t) > gap) + 1
    return [[windows[i] for i in part] for part in np.split(order, cuts)]


def _fittable(ws: Sequence[StaticWindow], known: bool) -> bool:
    from calibfit.fit.tumble import check_identifiable

    try:
        check_identifiable(ws, known)
    except IdentifiabilityError:
        return False
    return True


def _bins(windows: Sequence[StaticWindow], width: float, known: bool,
          enough: int | None = None) -> list[list[StaticWindow]]:
    """Fixed-width bins, each merged with the next until it can be fitted on its own.

    ``enough``: stop once that many bins are fittable (the count can then only
    grow: a remainder is merged into the last bin), for :func:`wants_thermal`.
    """
    t = _temps(windows)
    idx = np.floor((t - t.min()) / width).astype(int)
    order = np.argsort(idx, kind="stable")
    cuts = np.flatnonzero(np.diff(idx[order])) + 1
    raw = [[windows[i] for i in part] for part in np.split(order, cuts)]
    out: list[list[StaticWindow]] = []
    acc: list[StaticWindow] = []
    for part in raw:
        acc = acc + part
        if _fittable(acc, known):
            out.append(acc)
            acc = []
            if enough is not None and len(out) >= enough:
                return out
    if acc:
        if out:
            out[-1] = out[-1] + acc
        else:
            out.append(acc)
    return out


def group_windows(
    windows: Sequence[StaticWindow], options: ThermalOptions | None = None, *,
    orientation: str = "auto",
) -> tuple[str, tuple[TemperatureGroup, ...]]:
    """Group static windows by their mean sensor temperature.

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
    opts = options or ThermalOptions()
    windows = tuple(windows)
    parts = _plateaus(windows, opts.plateau_gap_c)
    grouping = opts.grouping
    if grouping == "auto":
        spans = [np.ptp(_temps(p)) for p in parts]
        grouping = "plateaus" if max(spans) <= opts.plateau_span_c else "bins"
    if grouping == "bins":
        parts = _bins(windows, opts.temperature_bin_c, _known(windows, orientation))
    groups = sorted((_make_group(p) for p in parts), key=lambda g: g.temperature_c)
    return grouping, tuple(groups)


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
    if not np.all(np.isfinite(_temps(windows))):
        return False
    if len(_plateaus(windows, opts.plateau_gap_c)) >= 2:
        return True
    span = np.ptp(_temps(windows))  # one plateau: it is binned only when it spans a ramp
    if opts.grouping == "plateaus" or span <= opts.temperature_bin_c or (
            opts.grouping == "auto" and span <= opts.plateau_span_c):
        return False
    return len(_bins(tuple(windows), opts.temperature_bin_c, _known(windows, "auto"),
                     enough=2)) >= 2


# ----------------------------------------------------------------------------- order rules
def _where(windows: Sequence[StaticWindow]) -> dict[str, Any]:
    w = windows[0]
    return {"file": w.source or None, "recording": w.recording}


def resolve_order(order: str | int, n_groups: int, windows: Sequence[StaticWindow],
                  notes: list[str]) -> int | str:
    """The polynomial order to fit (or 'auto-bic'), by the order rules.

    Raises
    ------
    IdentifiabilityError
        An explicit order above ``n_groups − 1``.
    """
    top = min(3, n_groups - 1)
    if str(order) in ("auto", "auto-bic"):
        if top < 3:
            msg = (f"only {n_groups} temperature groups: a cubic needs 4; fitting order {top} "
                   "(C{k} above it are 0) — add temperatures for a full cubic")
            warnings.warn(msg, FitQualityWarning, stacklevel=3)
            notes.append(msg)
        return top if str(order) == "auto" else "auto-bic"
    k = int(order)
    if k > top:
        raise IdentifiabilityError(
            f"order {k} asked but the static windows form only {n_groups} temperature "
            f"group(s); order {k} needs at least {k + 1} (use --order auto)",
            field="temperature", **_where(windows),
        )
    return k


def _design(dt: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    return np.vander(np.asarray(dt, float), order + 1, increasing=True)


def _bic_order(dt: NDArray[np.float64], y: NDArray[np.float64], var: NDArray[np.float64],
               top: int) -> int:
    from calibfit.fit.mcmc import wls

    best, best_k = np.inf, 0
    for k in range(top + 1):
        X = _design(dt, k)
        beta, _ = wls(X, y, var)
        bic = float(np.sum((y - X @ beta) ** 2 / var)) + (k + 1) * np.log(len(y))
        if bic < best - 1e-12:
            best, best_k = bic, k
    return best_k


# ----------------------------------------------------------------------------- stage 1
def _single_orientation(ws: Sequence[StaticWindow], scale: float) -> bool:
    refs = [w.reference for w in ws]
    if all(r is not None for r in refs):
        return len({tuple(np.round(r, 3)) for r in refs}) == 1
    m = np.array([w.mean for w in ws])
    return bool(np.max(np.linalg.norm(m - m.mean(axis=0), axis=1)) < 0.25 * scale)


def _raw_g(windows: Sequence[StaticWindow]) -> float:
    """Raw units of one g, from the spread of all window means."""
    m = np.array([w.mean for w in windows])
    return float(np.median(np.ptp(m, axis=0)) / 2.0) or 1.0


def fit_stage1(groups: Sequence[TemperatureGroup], tumble: TumbleOptions,
               all_windows: Sequence[StaticWindow]) -> tuple[TumbleFit, ...]:
    """A tumble fit per group; a single-orientation group is refused with what is observable."""
    from calibfit.fit.tumble import fit_tumble

    out = []
    scale = _raw_g(all_windows)
    for g in groups:
        try:
            out.append(fit_tumble(g.windows, tumble))
        except IdentifiabilityError as exc:
            if _single_orientation(g.windows, scale):
                raise IdentifiabilityError(
                    f"the static windows at {g.temperature_c:.1f} °C hold a single orientation: "
                    "a full thermal model (M, S and B at every temperature) needs a tumble at "
                    "each temperature; a single-orientation soak only shows the drift of the raw "
                    "output along that orientation (the bias tempcos, with the scale tempco "
                    "projected on the soak direction). Use --bias-only with a base tumble",
                    field="temperature", **_where(g.windows),
                ) from None
            raise IdentifiabilityError(
                f"temperature group {g.low_c:.1f}…{g.high_c:.1f} °C: {exc.reason}",
                file=exc.file, recording=exc.recording, field=exc.field,
            ) from None
    return tuple(out)


# ----------------------------------------------------------------------------- stage 2
def _progress(total: int, enabled: bool):
    if not enabled or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="calibfit MCMC", unit="coef", file=sys.stderr, leave=False)


def _band(grid: NDArray[np.float64], draws: dict[str, NDArray[np.float64]]) -> dict[str, Any]:
    out: dict[str, Any] = {"temperature_c": grid.tolist()}
    for name, c in draws.items():
        lo, med, hi = np.quantile(c, [0.025, 0.5, 0.975], axis=0)
        out[name] = {"q025": lo.tolist(), "median": med.tolist(), "q975": hi.tolist()}
    return out


def _cross_covariance(dt: NDArray[np.float64], stage1: Sequence[TumbleFit],
                      orders: Sequence[int]) -> NDArray[np.float64]:
    """Sandwich covariance of the 48 stage-2 WLS terms (cross-coefficient terms included)."""
    G = len(stage1)
    covs = np.array([f.covariance for f in stage1])  # (G,12,12)
    A = np.zeros((_NC, _NT, G))  # term = A[c] @ y_c
    for c in range(_NC):
        k = orders[c]
        if k < 0:
            continue
        X = _design(dt, k)
        w = 1.0 / covs[:, c, c]
        Xs = X * np.sqrt(w)[:, None]
        A[c, : k + 1] = np.linalg.pinv(Xs) * np.sqrt(w)[None, :]
    # Cov(term_ck, term_dl) = Σ_g A[c,k,g] Σ_g[c,d] A[d,l,g]
    cov = np.einsum("ckg,gcd,dlg->ckdl", A, covs, A).reshape(_NC * _NT, _NC * _NT)
    return 0.5 * (cov + cov.T)


def fit_thermal(
    windows: Sequence[StaticWindow],
    options: ThermalOptions | None = None,
    *,
    tumble: TumbleOptions | None = None,
    mcmc: bool = True,
    rng: np.random.Generator | None = None,
    progress: bool = False,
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

    Returns
    -------
    ThermalFit

    Raises
    ------
    IdentifiabilityError
        Too few temperatures for the asked order, or a group that cannot be fitted.
    """
    from calibfit.fit.mcmc import sample_linear, wls
    from calibfit.fit.tumble import TumbleOptions

    opts = options or ThermalOptions()
    tumble = tumble or TumbleOptions()
    rng = rng if rng is not None else np.random.default_rng()
    windows = tuple(windows)
    if not np.all(np.isfinite(_temps(windows))):
        raise CalibfitError("a thermal fit needs the sensor temperature of every window",
                            field="temperature", **_where(windows))
    notes: list[str] = []
    grouping, groups = group_windows(windows, opts, orientation=tumble.orientation)
    if len(groups) < 2:
        raise IdentifiabilityError("a thermal fit needs at least 2 temperature groups, found 1",
                                   field="temperature", **_where(windows))
    estimate = opts.estimate
    if estimate == "auto":
        estimate = "two-stage" if grouping == "plateaus" else "joint"
    if grouping == "bins" and estimate == "joint":
        # windows of one bin sit at different temperatures, so the per-bin tumble fits
        # misfit by design; they only start the joint fit, and their χ² warnings would mislead
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FitQualityWarning)
            stage1 = fit_stage1(groups, tumble, windows)
    else:
        stage1 = fit_stage1(groups, tumble, windows)
        if grouping == "bins":
            msg = ("two-stage fit on temperature bins: every window of a bin is treated as at "
                   "the bin's mean temperature (biased on a ramp; --estimate joint uses each "
                   "window at its own temperature)")
            warnings.warn(msg, FitQualityWarning, stacklevel=2)
            notes.append(msg)
    frame = stage1[0].frame
    known = frame == "reference"
    order = resolve_order(opts.order, len(groups), windows, notes)
    dt = np.array([f.temperature_c for f in stage1]) - model.REFERENCE_TEMPERATURE_C
    vals = np.array([f.values for f in stage1])
    var = np.array([np.diag(f.covariance) for f in stage1])
    top = min(3, len(groups) - 1)
    orders = []
    for c, name in enumerate(model.COEFF_NAMES):
        if not known and name in model.GAUGE_FIXED:
            orders.append(-1)
        elif order == "auto-bic":
            orders.append(_bic_order(dt, vals[:, c], var[:, c], top))
        else:
            orders.append(int(order))
    terms = np.zeros((_NC, _NT))
    std = np.zeros((_NC, _NT))
    posteriors: dict[str, Posterior] = {}
    grid = np.linspace(float(_temps(windows).min()), float(_temps(windows).max()),
                       opts.band_points)
    pg = _design(grid - model.REFERENCE_TEMPERATURE_C, 3)
    draws: dict[str, NDArray[np.float64]] = {}
    use_mcmc = mcmc and estimate == "two-stage"
    bar = _progress(sum(o >= 0 for o in orders), progress and use_mcmc)
    for c, name in enumerate(model.COEFF_NAMES):
        k = orders[c]
        if k < 0:
            continue
        X = _design(dt, k)
        tnames = tuple(f"{name}.{j}" for j in range(k + 1))
        if use_mcmc:
            post = sample_linear(X, vals[:, c], var[:, c], rng=rng, names=tnames,
                                 extra_scatter=opts.extra_scatter,
                                 options=opts.mcmc_options(), label=name)
            posteriors[name] = post
            notes.extend(post.warnings)
            terms[c, : k + 1] = post.median[: k + 1]
            std[c, : k + 1] = post.std[: k + 1]
            curve = post.samples[:, : k + 1] @ pg[:, : k + 1].T
            if "scatter" in post.names:
                curve = curve + rng.standard_normal(curve.shape) * post.samples[:, -1:]
            draws[name] = curve
            if bar is not None:
                bar.update(1)
        else:
            beta, cov = wls(X, vals[:, c], var[:, c])
            terms[c, : k + 1] = beta
            std[c, : k + 1] = np.sqrt(np.diag(cov))
    if bar is not None:
        bar.close()
    sand = _cross_covariance(dt, stage1, orders)
    d = np.sqrt(np.clip(np.diag(sand), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(np.outer(d, d) > 0, sand / np.outer(d, d), 0.0)
    s = std.reshape(-1)
    covariance = corr * np.outer(s, s)
    method = "mcmc" if use_mcmc else "laplace"

    joint_fit = None
    if estimate == "joint":
        from calibfit.fit.joint import fit_joint

        used = tuple(w for f in stage1 for w in f.windows)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            joint_fit = fit_joint(used, terms, orders, known=known,
                                  chi2_p_warn=tumble.chi2_p_warn,
                                  scale_covariance=tumble.scale_covariance)
        for w in caught:
            warnings.warn(w.message, w.category, stacklevel=2)
        notes.extend(joint_fit.warnings)
        terms = joint_fit.terms.copy()
        covariance = joint_fit.covariance.copy()
        std = joint_fit.std
        method = "laplace"
    if not draws:
        # Gaussian band from the covariance (Laplace)
        for c, name in enumerate(model.COEFF_NAMES):
            if orders[c] < 0:
                continue
            blk = covariance[c * _NT : (c + 1) * _NT, c * _NT : (c + 1) * _NT]
            mean = pg @ terms[c]
            sd = np.sqrt(np.clip(np.einsum("ti,ij,tj->t", pg, blk, pg), 0, None))
            draws[name] = mean[None, :] + np.array([-1.959964, 0.0, 1.959964])[:, None] * sd
    return ThermalFit(
        terms=terms, std=std, covariance=covariance, frame=frame, grouping=grouping,
        groups=groups, stage1=stage1, orders=tuple(orders), estimate=estimate,
        uncertainty_method=method, posteriors=posteriors, joint=joint_fit,
        band=_band(grid, draws), warnings=tuple(notes),
        windows_used=tuple(w for f in stage1 for w in f.windows),
    )


# ----------------------------------------------------------------------------- output
def _temperature_range(windows: Sequence[StaticWindow]) -> tuple[float, float]:
    t = _temps(windows)
    span = np.array([w.temperature_span_c for w in windows])
    return float(np.min(t - span / 2)), float(np.max(t + span / 2))


def _group_rows(fit: ThermalFit) -> list[dict[str, Any]]:
    rows = []
    for g, f in zip(fit.groups, fit.stage1, strict=True):
        rows.append({
            "temperature_c": g.temperature_c,
            "range_c": [g.low_c, g.high_c],
            "n_windows": len(f.windows),
            "windows_dropped": [w.key for w in f.dropped],
            "values": f.values.tolist(),
            "std": f.std.tolist(),
            "chi2_per_dof": f.chi2_per_dof,
            "norm_residual_mg_rms": float(np.sqrt(np.mean(f.norm_residual_mg**2))),
        })
    return rows


def write_samples(path: str | Path, fit: ThermalFit, *, sensor_id: str = "") -> None:
    """Write the stage-2 posterior samples to HDF5, atomically.

    Layout: root attributes ``format = 'calibfit.io.samples'``, ``format_version
    = 1``, ``sensor_id``, ``estimate``; ``/groups/temperature_c`` [G],
    ``/groups/values`` and ``/groups/std`` [G, 12] (stage 1); one group
    ``/posterior/<NAME>`` per sampled coefficient with dataset ``samples``
    [n, k] (terms ``C0…``, then the scatter if sampled) and attributes
    ``names``, ``tau``, ``acceptance``, ``n_walkers``, ``n_steps``,
    ``burn_in``, ``thin``, ``converged``, ``mean_wls``, ``cov_wls``.

    Parameters
    ----------
    path : path-like
    fit : ThermalFit
        With posteriors (MCMC ran).
    sensor_id : str
    """
    from calibfit.io.atomic import atomic_hdf5

    with atomic_hdf5(path) as fh:
        fh.attrs["format"] = "calibfit.io.samples"
        fh.attrs["format_version"] = 1
        fh.attrs["sensor_id"] = sensor_id
        fh.attrs["estimate"] = fit.estimate
        fh.attrs["coefficient_names"] = list(model.COEFF_NAMES)
        g = fh.create_group("groups")
        g.create_dataset("temperature_c", data=[f.temperature_c for f in fit.stage1])
        g.create_dataset("values", data=np.array([f.values for f in fit.stage1]))
        g.create_dataset("std", data=np.array([f.std for f in fit.stage1]))
        root = fh.create_group("posterior")
        for name, p in fit.posteriors.items():
            pg = root.create_group(name)
            pg.create_dataset("samples", data=p.samples, compression="gzip")
            pg.attrs["names"] = list(p.names)
            for key in ("acceptance", "n_walkers", "n_steps", "burn_in", "thin", "converged"):
                pg.attrs[key] = getattr(p, key)
            pg.attrs["tau"] = p.tau
            pg.attrs["mean_wls"] = p.mean_wls
            pg.attrs["cov_wls"] = p.cov_wls


def calibration_from_windows(
    windows: Sequence[StaticWindow], rec0: Recording, opts: Any, *, provenance: dict[str, Any]
) -> Calibration:
    """The thermal :class:`Calibration` of static windows at several temperatures.

    Parameters
    ----------
    windows : sequence of StaticWindow
    rec0 : Recording
        Any recording of the sensor (sensor_id, raw_units, B_D).
    opts : calibfit.app.pipeline.FitOptions
        Uses ``thermal``, ``tumble``, ``mcmc``, ``seed``, ``progress``.
    provenance : dict

    Returns
    -------
    Calibration
    """
    from calibfit.core.calibration import Calibration

    topts = ThermalOptions.from_dict(opts.thermal)
    rng = np.random.default_rng(opts.seed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if topts.bias_only:
            fit = fit_bias_only(windows, topts, tumble=opts.tumble, mcmc=opts.mcmc, rng=rng,
                                progress=opts.progress)
        else:
            fit = fit_thermal(windows, topts, tumble=opts.tumble, mcmc=opts.mcmc, rng=rng,
                              progress=opts.progress)
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    used = list(fit.windows_used)
    info: dict[str, Any] = {
        "estimate": fit.estimate,
        "mode": "bias-only" if topts.bias_only else "full",
        "grouping": fit.grouping,
        "n_recordings": len({(w.source, w.recording) for w in windows}),
        "n_temperatures": len(fit.groups),
        "windows_used": len(used),
        "order": {n: o for n, o in zip(model.COEFF_NAMES, fit.orders, strict=True)},
        "groups": _group_rows(fit),
        "band": fit.band,
        "warnings": list(dict.fromkeys(str(w.message) for w in caught)),
    }
    if fit.posteriors:
        info["mcmc"] = {n: p.diagnostics() for n, p in fit.posteriors.items()}
        info["mcmc_rules"] = {"tau_factor": topts.tau_factor, "max_steps": topts.max_steps,
                              "burn_in": "2·max τ", "thin": "max(1, min τ / 2)",
                              "extra_scatter": topts.extra_scatter}
    if fit.joint is not None:
        info["joint"] = fit.joint.diagnostics()
    norm = np.concatenate([f.norm_residual_mg for f in fit.stage1])
    info["norm_residual_mg_rms"] = float(np.sqrt(np.mean(norm**2)))
    info.update(fit.extra)
    if fit.posteriors and topts.samples:
        write_samples(topts.samples, fit, sensor_id=rec0.sensor_id)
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
        valid_temperature_c=_temperature_range(used),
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
def _soak_groups(ws: Sequence[StaticWindow], opts: ThermalOptions) -> list[dict[str, Any]]:
    """Soak windows grouped by temperature: inverse-variance means per axis."""
    parts = _plateaus(ws, opts.plateau_gap_c)
    if opts.grouping == "bins" or (
        opts.grouping == "auto" and max(np.ptp(_temps(p)) for p in parts) > opts.plateau_span_c
    ):
        t = _temps(ws)
        idx = np.floor((t - t.min()) / opts.temperature_bin_c).astype(int)
        parts = [[ws[i] for i in np.flatnonzero(idx == b)] for b in np.unique(idx)]
    out = []
    for p in parts:
        m = np.array([w.mean for w in p])
        v = np.array([np.diag(w.cov_mean) for w in p])
        wgt = 1.0 / v
        out.append({
            "temperature_c": float(_temps(p).mean()),
            "range_c": [float(_temps(p).min()), float(_temps(p).max())],
            "n_windows": len(p),
            "mean": np.sum(m * wgt, axis=0) / wgt.sum(axis=0),
            "var": 1.0 / wgt.sum(axis=0),
        })
    return sorted(out, key=lambda r: r["temperature_c"])


def fit_bias_only(
    windows: Sequence[StaticWindow],
    options: ThermalOptions | None = None,
    *,
    tumble: TumbleOptions | None = None,
    mcmc: bool = True,
    rng: np.random.Generator | None = None,
    progress: bool = False,
) -> ThermalFit:
    """Thermal biases from a base tumble plus a single-orientation soak.

    The recordings whose windows all hold one orientation (one reference row,
    or raw means within a quarter g of each other) are the soak; the others
    are the base tumble, fitted at its most populated temperature ``T_b``.
    With M and S constant (from the base), a soak at the fixed but unknown
    specific force ``a`` reads ``v(T) = B_D + B(T) − S∘(M⁻¹·a)``, so

        B(T) = B_b + v(T) − v(T_b)

    where ``B_b`` is the base tumble's bias and ``v(T_b)`` the soak's output at
    the base temperature (from the polynomial fitted through the soak, so the
    soak must cover ``T_b``). The soak orientation itself cancels; it is still
    estimated, ``a = K_b·(B_D + B_b − v(T_b))``, and reported. Whatever the
    scale factor does with temperature is absorbed into the biases, exactly
    at the soak orientation.

    Parameters
    ----------
    windows, options, tumble, mcmc, rng, progress
        As for :func:`fit_thermal`.

    Returns
    -------
    ThermalFit
        ``estimate='two-stage'``; ``extra`` describes the soak.

    Raises
    ------
    IdentifiabilityError
        No soak, no base tumble, or a soak that does not cover ``T_b``.
    """
    from calibfit.fit.mcmc import Posterior, sample_linear, wls
    from calibfit.fit.tumble import TumbleOptions, fit_tumble

    opts = options or ThermalOptions()
    tumble = tumble or TumbleOptions()
    rng = rng if rng is not None else np.random.default_rng()
    windows = tuple(windows)
    notes: list[str] = []
    scale = _raw_g(windows)
    by_rec: dict[tuple[str, str], list[StaticWindow]] = {}
    for w in windows:
        by_rec.setdefault((w.source, w.recording), []).append(w)
    soak = [w for ws in by_rec.values() if _single_orientation(ws, scale) for w in ws]
    base_all = [w for ws in by_rec.values() if not _single_orientation(ws, scale) for w in ws]
    if not soak:
        raise IdentifiabilityError(
            "--bias-only needs a soak: a recording held in one orientation through the "
            "temperatures; every recording here holds several orientations (fit the full "
            "thermal model without --bias-only)", field="pose", **_where(windows))
    if not base_all:
        raise IdentifiabilityError(
            "--bias-only needs a base tumble (a recording with several orientations at one "
            "temperature) besides the soak: M and S cannot be observed from one orientation",
            field="pose", **_where(windows))
    parts = _plateaus(base_all, opts.plateau_gap_c)
    base_ws = max(parts, key=lambda p: (len(p), -abs(_temps(p).mean() - 25.0)))
    if len(parts) > 1:
        msg = (f"--bias-only: the base tumble is taken at {_temps(base_ws).mean():.1f} °C; "
               f"{len(base_all) - len(base_ws)} tumble window(s) at other temperatures are "
               "not used (a full thermal fit would use them)")
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
    base = fit_tumble(base_ws, tumble)
    t_b = base.temperature_c
    sg = _soak_groups(soak, opts)
    ts = np.array([g["temperature_c"] for g in sg])
    lo, hi = float(ts.min()), float(ts.max())
    if not lo - opts.plateau_gap_c <= t_b <= hi + opts.plateau_gap_c:
        raise IdentifiabilityError(
            f"the soak covers {lo:.1f}…{hi:.1f} °C but the base tumble is at {t_b:.1f} °C: the "
            "soak must include the base temperature to tie its unknown orientation to the base "
            "calibration", field="temperature", **_where(soak))
    if len(sg) < 2:
        raise IdentifiabilityError(
            f"the soak holds only one temperature ({lo:.1f} °C): no thermal term is observable",
            field="temperature", **_where(soak))
    order = resolve_order(opts.order, len(sg), soak, notes)
    top = min(3, len(sg) - 1)
    dt = ts - model.REFERENCE_TEMPERATURE_C
    y = np.array([g["mean"] for g in sg])
    var = np.array([g["var"] for g in sg])
    pb = _design(np.array([t_b - model.REFERENCE_TEMPERATURE_C]), 3)[0]
    grid = np.linspace(min(lo, t_b), max(hi, t_b), opts.band_points)
    pg = _design(grid - model.REFERENCE_TEMPERATURE_C, 3)

    terms = np.zeros((_NC, _NT))
    terms[:, 0] = base.values
    cov = np.zeros((_NC * _NT, _NC * _NT))
    i0 = np.arange(_NC) * _NT
    cov[np.ix_(i0, i0)] = base.covariance
    orders = [0] * _NC
    posteriors: dict[str, Posterior] = {}
    draws: dict[str, NDArray[np.float64]] = {}
    use_mcmc = bool(mcmc)
    bar = _progress(3, progress and use_mcmc)
    p_tb = np.zeros(3)
    for j in range(3):
        c = 9 + j
        name = model.COEFF_NAMES[c]
        k = _bic_order(dt, y[:, j], var[:, j], top) if order == "auto-bic" else int(order)
        orders[c] = k
        X = _design(dt, k)
        # B terms = T·p + e0·B_b, with T mapping the soak polynomial p onto B's terms
        T = np.eye(k + 1)
        T[0, :] -= pb[: k + 1]  # B0 = B_b + p0 − p(T_b)
        if use_mcmc:
            post = sample_linear(X, y[:, j], var[:, j], rng=rng, names=tuple(
                f"{name}.{i}" for i in range(k + 1)), extra_scatter=opts.extra_scatter,
                options=opts.mcmc_options(), label=name)
            notes.extend(post.warnings)
            p_samp = post.samples[:, : k + 1]
            b_b = base.values[c] + np.sqrt(base.covariance[c, c]) * rng.standard_normal(
                p_samp.shape[0])
            b_samp = p_samp @ T.T
            b_samp[:, 0] += b_b
            p_hat = np.median(p_samp, axis=0)
            terms[c, : k + 1] = np.median(b_samp, axis=0)
            cov_p = np.cov(p_samp, rowvar=False).reshape(k + 1, k + 1)
            extra_s = post.samples[:, k + 1 :]
            posteriors[name] = Posterior(
                names=post.names, samples=np.column_stack([b_samp, extra_s]),
                mean_wls=T @ post.mean_wls + np.eye(k + 1)[0] * base.values[c],
                cov_wls=T @ post.cov_wls @ T.T, tau=post.tau, acceptance=post.acceptance,
                n_walkers=post.n_walkers, n_steps=post.n_steps, burn_in=post.burn_in,
                thin=post.thin, n_effective=post.n_effective, converged=post.converged,
                warnings=post.warnings)
            curve = b_samp @ pg[:, : k + 1].T
            if extra_s.shape[1]:
                curve = curve + rng.standard_normal(curve.shape) * extra_s
            draws[name] = curve
            if bar is not None:
                bar.update(1)
        else:
            p_hat, cov_p = wls(X, y[:, j], var[:, j])
            terms[c, : k + 1] = T @ p_hat
            terms[c, 0] += base.values[c]
        p_tb[j] = float(pb[: k + 1] @ p_hat)
        sl = slice(c * _NT, c * _NT + k + 1)
        cov[sl, sl] += T @ cov_p @ T.T
    if bar is not None:
        bar.close()
    # the base bias enters B0 (already in cov via the base block: B_b ↔ M, S correlations)
    std = np.sqrt(np.clip(np.diag(cov), 0, None)).reshape(_NC, _NT)
    if not draws:
        for c in range(9, 12):
            blk = cov[c * _NT : (c + 1) * _NT, c * _NT : (c + 1) * _NT]
            sd = np.sqrt(np.clip(np.einsum("ti,ij,tj->t", pg, blk, pg), 0, None))
            draws[model.COEFF_NAMES[c]] = (pg @ terms[c])[None, :] + np.array(
                [-1.959964, 0.0, 1.959964])[:, None] * sd
    M, S, B = model.unpack(base.values)
    a = model.k_from_ms(M, S) @ (base.windows[0].b_d + B - p_tb)
    soak_info: dict[str, Any] = {
        "base_temperature_c": t_b,
        "soak_groups": [{"temperature_c": g["temperature_c"], "range_c": g["range_c"],
                         "n_windows": g["n_windows"], "mean": g["mean"].tolist(),
                         "std": np.sqrt(g["var"]).tolist()} for g in sg],
        "soak_specific_force": a.tolist(),
        "soak_direction": (a / np.linalg.norm(a)).tolist(),
        "observable": "B(T) along the soak orientation; M and S are constant from the base "
                      "tumble (their tempcos, projected on the soak direction, are absorbed "
                      "into the bias terms)",
    }
    refs = [w.reference for w in soak if w.reference is not None]
    if refs:
        r = refs[0]
        cosang = float(np.clip(a @ r / np.linalg.norm(a), -1, 1))
        soak_info["soak_angle_from_reference_deg"] = float(np.degrees(np.arccos(cosang)))
    group = _make_group(base_ws)
    return ThermalFit(
        terms=terms, std=std, covariance=cov, frame=base.frame, grouping="plateaus",
        groups=(group,), stage1=(base,), orders=tuple(orders), estimate="two-stage",
        uncertainty_method="mcmc" if use_mcmc else "laplace", posteriors=posteriors,
        joint=None, band=_band(grid, draws), warnings=tuple(notes),
        windows_used=(*base.windows, *soak),
        extra={"bias_only": soak_info, "n_temperatures": len(sg)},
    )
