"""Tumble fit at one temperature: M, S and B from static windows.

:func:`fit_tumble` is the front end, in four named steps:

1. **check** (:mod:`calibfit.fit.design`): the windows' covariances, whether
   their orientation is known, and whether the poses can determine the
   coefficients (and the bias-drift terms), before any solving;
2. **solve** (:mod:`calibfit.fit.solve`): known orientation by exact
   generalised least squares (:mod:`calibfit.fit.solve_known`), unknown
   orientation by maximum likelihood on the reference field's magnitude
   (:mod:`calibfit.fit.solve_unknown`);
3. **outliers** (:mod:`calibfit.fit.outliers`): while the residuals fail the
   χ² test, a clear outlier window (studentized deleted residual) is dropped
   with a warning;
4. **result**: the Laplace covariance at the solution, the design's condition
   number, the χ² test against the window noise, as a :class:`TumbleFit`.

The sensor is a parameter (:class:`~calibfit.core.sensor.Sensor`, the
accelerometer by default): its reference field sets the scale of the bias
terms and the unit residuals are reported in (mg for gravity).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model, stats
from calibfit.core.errors import FitQualityWarning, IdentifiabilityError
from calibfit.core.options import TumbleOptions
from calibfit.core.sensor import ACCELEROMETER, Sensor
from calibfit.fit.design import Design, check_identifiable, is_known
from calibfit.fit.fisher import check_covariances
from calibfit.fit.outliers import Pruned, drop_outliers
from calibfit.fit.solve import Solution, solve
from calibfit.fit.tumble_scatter import ScatterFit, fit_scatter
from calibfit.fit.window_model import information, invertible, residuals
from calibfit.windows.static import StaticWindow

__all__ = ["TumbleFit", "TumbleOptions", "check_identifiable", "fit_tumble"]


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
        ``|A| − g`` per used window, in the sensor's residual unit (mg).
    reference_residual_mg : ndarray, shape (W,) or None
        ``|A − g·r|`` per used window, in the residual unit (known orientation).
    chi2, dof : float, int
        Goodness of fit in units of the window noise.
    covariance_scale : float
        Factor applied to the covariance: χ²/dof when the χ² test failed
        without extra scatter; with it, the Student-t factor
        ``(t₀.₉₇₅(dof)/1.96)²`` for a scatter estimated from the residuals; else 1.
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
    sensor : Sensor
        What was calibrated (the accelerometer).
    extra_scatter : dict
        The extra-scatter step (:class:`~calibfit.fit.tumble_scatter.ScatterFit`
        diagnostics): mode, whether on and why, τ in the residual unit.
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
    sensor: Sensor = ACCELEROMETER
    extra_scatter: dict[str, Any] = field(default_factory=dict)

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
            "extra_scatter": self.extra_scatter,
        }

    def _drift_diagnostics(self) -> dict[str, Any]:
        out: dict[str, Any] = {"model": self.bias_drift, "recordings": {}}
        if self.drift is None or self.drift_std is None:
            return out
        unit = self.sensor.field.residual_unit
        per = np.abs(self.values[6:9]) * self.sensor.field.residual_scale  # raw units per unit
        for name, d, sd in zip(self.drift_recordings, self.drift, self.drift_std, strict=True):
            out["recordings"][name] = {
                "raw_per_s": [float(x) for x in d],
                "raw_per_s_std": [float(x) for x in sd],
                f"{unit}_per_s": [float(x) for x in d / per],
                f"{unit}_per_s_std": [float(x) for x in sd / per],
            }
        return out


# ----------------------------------------------------------------------------- check
def _checked_design(windows: tuple[StaticWindow, ...], opts: TumbleOptions,
                    sensor: Sensor) -> Design:
    """Step 1: the design of ``windows``, refused when it cannot determine what is fitted."""
    if not windows:
        raise IdentifiabilityError("no static windows found: nothing to fit")
    known = is_known(windows, opts.orientation)
    check_covariances(windows)  # every weight below needs an invertible window covariance
    check_identifiable(windows, known, field=sensor.field)
    design = Design.of(windows, known, opts.bias_drift, sensor.field)
    # as many equations as unknowns is an exactly determined fit (the documented minimum of
    # 4 known poses): it has a covariance, only no χ² test; drift terms need more
    if design.dof < 0 or (design.dof == 0 and design.drift.n > 0):
        src0, rec0 = windows[0].source, windows[0].recording
        counts = (f"{len(windows)} windows give {design.q * len(windows)} equations for "
                  f"{design.n_coefficients} coefficients")
        what = (f"too few poses for the linear bias drift: {counts} and {design.drift.n} drift "
                "terms (add poses, or fit without bias drift)") if design.drift.n else (
                f"too few poses: {counts} (add poses)")
        raise IdentifiabilityError(what, file=src0 or None, recording=rec0, field="pose")
    return design


# ----------------------------------------------------------------------------- result
@dataclass(frozen=True)
class _Uncertainty:
    """The covariance at the solution: coefficients and drift terms (P × P), and conditioning."""

    cov_all: NDArray[np.float64]
    condition: float
    weak: tuple[str, ...]


def _where(w: StaticWindow) -> str:
    return f"{w.source + ': ' if w.source else ''}recording '{w.recording}'"


def _uncertainty(sol: Solution) -> _Uncertainty:
    """Laplace covariance of every parameter, and the coefficients' condition number."""
    design = sol.design
    Fs, free, mag, _ = information(design, sol.values, sol.drift)
    drift = design.drift
    if not invertible(Fs):
        ev = np.linalg.eigvalsh(Fs)
        # inverting it would give negative or meaningless variances: refuse instead
        raise IdentifiabilityError(
            "the fit's Fisher information is numerically singular at the solution "
            f"(eigenvalue ratio {ev.min() / ev.max() if ev.max() > 0 else 0.0:.1e}): the "
            f"{len(design.windows)} poses and their noise cannot determine the coefficients"
            + (" and the bias drift" if drift.n else "")
            + " (noise far above the signal, or poses that barely differ)",
            file=design.windows[0].source or None, recording=design.windows[0].recording,
            field="pose")
    inv = np.linalg.inv(Fs)
    full = 0.5 * (inv + inv.T) * np.outer(mag, mag)  # coefficients and drift terms
    P = 12 + drift.n
    cov_all = np.zeros((P, P))
    cov_all[np.ix_(free, free)] = full
    nc = len(free) - drift.n
    # the coefficients' own information, the drift terms profiled out (Schur complement)
    ev, evec = np.linalg.eigh(Fs if not drift.n else np.linalg.inv(inv[:nc, :nc]))
    condition = float(np.sqrt(ev.max() / ev.min())) if ev.min() > 0 else float("inf")
    coef_free = free[:nc]
    weak = tuple(model.COEFF_NAMES[coef_free[i]] for i in np.flatnonzero(np.abs(evec[:, 0]) > 0.3))
    return _Uncertainty(cov_all, condition, weak)


def _condition_note(where: str, u: _Uncertainty) -> str:
    weak, condition = u.weak, u.condition
    return (
        f"{where}: poorly conditioned "
        f"design (condition number {condition:.3g}): "
        + (f"{weak[0]} is" if len(weak) == 1 else f"the combination of {', '.join(weak)} is")
        + f" determined {condition:.3g}× worse than the best-determined one; "
        "add poses that tilt the axes involved up and down"
    )


def _chi2_note(where: str, sol: Solution, chi2: float, norm_mg: NDArray[np.float64]) -> str:
    design = sol.design
    unit = design.field.residual_unit
    covs = design.arrays[1]
    noise = float(np.sqrt(np.mean([np.trace(c) / 3 for c in covs]))) * np.mean(
        1 / np.abs(sol.values[6:9])) / design.field.residual_scale  # fmt: skip
    return (
        f"{where}: residuals sit far above the noise: χ²/dof = {chi2 / design.dof:.3g} "
        f"(RMS {'rate' if design.field.name == 'angular rate' else 'norm'} residual "
        f"{np.sqrt(np.mean(norm_mg**2)):.3g} {unit} against window noise "
        f"≈ {noise:.2g} {unit}); {_chi2_causes(design.known, design.drift.n > 0)}"
    )


def _chi2_causes(known: bool, drift_fitted: bool) -> str:
    """The causes of a failed χ² test that apply (only a trusted orientation can be wrong)."""
    drift = "a bias drift that is not linear in time" if drift_fitted else \
        "a bias drifting during the recording (thermal drift within or between holds)"
    if known:
        return ("poses placed by hand but trusted as exact orientations, a moving rig, "
                f"{drift}, or a sensor outside the linear model?")
    return ("holds that were bumped or still moving, noise correlated in time beyond what "
            f"the window covariance captures (colored noise), {drift}, or a sensor outside "
            "the linear model (scale nonlinearity)?")


def _scatter_note(scat: ScatterFit, design: Design) -> str:
    est = scat.estimate
    if not scat.on or est is None:
        return ""
    unit, scale = design.field.residual_unit, design.field.residual_scale
    tilt = (f" and an orientation scatter τ_t = {est.tilt / scale:.3g} {unit} across the "
            "reference direction" if est.tilt2 > 0 else "")
    return (f"; an extra scatter τ = {est.tau / scale:.3g} {unit} per window{tilt} was "
            "estimated and added to the weights and the covariance (fit.extra_scatter)")


def _result(pruned: Pruned, opts: TumbleOptions, sensor: Sensor, where: str) -> TumbleFit:
    """Step 4: extra scatter, covariance, conditioning and the χ² test of the fit kept."""
    scat = fit_scatter(pruned.solution, opts)
    sol = scat.solution
    design = pruned.solution.design  # the noise alone: the χ² test and the residuals
    notes = list(pruned.notes)
    norm_mg, ref_mg, stat = residuals(design, sol.values, sol.drift)
    u = _uncertainty(sol)
    if u.condition > opts.condition_warn:
        notes.append(_condition_note(where, u))
    dof = design.dof
    chi2 = float(stat.sum())
    cov_scale = 1.0
    cov_all = u.cov_all
    if dof > 0 and stats.chi2_sf(chi2, dof) < opts.chi2_p_warn:
        # a rate table's magnitudes differ by hold: its residual is against the rates
        shown = ref_mg if design.field.name == "angular rate" and ref_mg is not None else norm_mg
        notes.append(_chi2_note(where, pruned.solution, chi2, shown)
                     + _scatter_note(scat, design))
        if opts.scale_covariance and not scat.on:
            cov_scale = chi2 / dof
            cov_all = cov_all * cov_scale
    if scat.on and scat.estimate is not None and scat.estimate.on:
        # τ estimated from the residuals' dof degrees of freedom: Student-t intervals,
        # as for a variance estimated in regression (1.56 with six faces, 1.04 with 26 poses)
        cov_scale = float(stats.t_ppf(0.975, dof) / stats.t_ppf(0.975, 1e12)) ** 2
        cov_all = cov_all * cov_scale
    if not sol.converged:
        notes.append(f"{where}: the tumble fit did not converge")
    temps = np.array([w.temperature_c for w in design.windows])
    drift_rate = drift_std = None
    if opts.bias_drift != "none":
        drift_rate = np.asarray(sol.drift, dtype=float).reshape(-1, 3)
        drift_std = np.sqrt(np.clip(np.diag(cov_all)[12:], 0.0, None)).reshape(-1, 3)
    return TumbleFit(
        values=sol.values, covariance=cov_all[:12, :12].copy(),
        frame="reference" if design.known else "sensor-x-xy", windows=design.windows,
        dropped=pruned.dropped,
        temperature_c=float(np.mean(temps)) if np.all(np.isfinite(temps)) else float("nan"),
        norm_residual_mg=norm_mg, reference_residual_mg=ref_mg, chi2=chi2, dof=dof,
        covariance_scale=cov_scale, condition=u.condition, converged=sol.converged,
        warnings=tuple(notes), bias_drift=opts.bias_drift, drift=drift_rate,
        drift_std=drift_std, drift_recordings=tuple(r for _s, r in design.drift.keys),
        sensor=sensor, extra_scatter={
            **scat.diagnostics(design.field.residual_scale, design.field.residual_unit),
            "t_factor": cov_scale if scat.on else 1.0},
    )


# ----------------------------------------------------------------------------- front end
def fit_tumble(
    windows: Sequence[StaticWindow], options: TumbleOptions | None = None, *,
    sensor: Sensor = ACCELEROMETER,
) -> TumbleFit:
    """Fit M, S and B to the static windows of one temperature.

    Parameters
    ----------
    windows : sequence of StaticWindow
        All at (about) one temperature; with ``reference`` for a rig.
    options : TumbleOptions, optional
    sensor : Sensor
        What is calibrated (its reference field: magnitude, residual unit).

    Returns
    -------
    TumbleFit
        Its ``warnings`` are also issued as :class:`FitQualityWarning`.

    Raises
    ------
    IdentifiabilityError
        Too few or degenerate poses (also for the bias-drift terms, when asked).
    """
    opts = options or TumbleOptions()
    windows = tuple(windows)
    design = _checked_design(windows, opts, sensor)
    pruned = drop_outliers(solve(design), opts)
    for msg in pruned.notes:  # before step 4, which may still refuse the fit
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
    fit = _result(pruned, opts, sensor, _where(windows[0]))
    for msg in fit.warnings[len(pruned.notes) :]:
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
    return fit
