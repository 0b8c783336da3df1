"""Thermal hysteresis as part of the model: a bias offset between heating and cooling.

When the heating/cooling test (:mod:`calibfit.fit.hysteresis`) finds that
the branches differ, one polynomial per coefficient cannot follow both. With
``--hysteresis auto`` (the default) the thermal fit then models the
difference rather than only widening its uncertainty by an extra scatter:

1. the offsets ``h`` the tests found (heating minus cooling, in raw output)
   are pooled by inverse covariance into one ``h``, constant in temperature;
   offsets that disagree beyond their errors (a hysteresis that changes with
   temperature) scale its covariance by their χ²/dof (:func:`pooled_offset`);
2. every window is labelled heating (``+½``) or cooling (``−½``) by the play
   operator of :func:`calibfit.fit.thermal_check.branch_runs`; the windows of
   a chain before its first temperature turn, whose branch the temperatures
   cannot tell, take the branch their residuals favour (the χ² of both
   choices under the fitted model, :func:`label_windows`);
3. each window's mean is moved to the mid-line, ``V − b·h``
   (:func:`to_midline`), and the thermal fit runs again on the moved windows:
   its polynomials are the mid-line between the branches, and its χ² and
   extra scatter are what is left once the branches are accounted for;
4. the uncertainty of ``h`` is carried into the terms (:func:`with_offset_uncertainty`):
   ``G = ∂terms/∂h`` by finite differences of the fit without MCMC,
   ``G·Σ_h·Gᵀ`` added to the covariance, ``G·η`` (``η ~ N(0, Σ_h)``) to each
   coefficient's samples, and the band redrawn.

The coefficient file holds the mid-line (no firmware applies a branch
offset); ``fit.hysteresis`` holds ``h`` with its covariance and the labels, so
that ``validate`` expects a held-out window on a known branch ``∓K·h/2``
away from gravity (:mod:`calibfit.checks.branches`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model, stats
from calibfit.core.errors import FitQualityWarning, recorded_warnings
from calibfit.core.gravity import MG
from calibfit.core.options.fitting import HYSTERESIS_MODES
from calibfit.fit.hysteresis import BranchCheck
from calibfit.fit.polynomial import band as band_of
from calibfit.fit.polynomial import laplace_draws, powers
from calibfit.fit.thermal_check import Hysteresis, branch_runs
from calibfit.fit.thermal_result import ThermalFit
from calibfit.windows.static import StaticWindow

__all__ = [
    "HYSTERESIS_MODES",
    "BranchModel",
    "label_windows",
    "model_branches",
    "models_branches",
    "pooled_offset",
    "run_sensitivity",
    "term_sensitivity",
    "to_midline",
    "window_chi2",
    "with_offset_uncertainty",
]

_F = NDArray[np.float64]
_NT = model.N_TERMS
_DECIDES = 3.841458820694124  # χ²₀.₉₅(1): the residuals tell a branch when Δχ² is above it


@dataclass(frozen=True)
class BranchModel:
    """The branch offset a thermal fit modelled.

    Attributes
    ----------
    h : ndarray, shape (3,)
        Heating minus cooling offset of the raw output (raw units): a window
        on the heating branch reads ``V + h/2`` against the mid-line.
    cov : ndarray, shape (3, 3)
        Covariance of ``h``.
    labels : ndarray, shape (W,)
        ``+½`` heating, ``−½`` cooling, per window given to the fit.
    inferred : list of dict
        The chains whose first windows took their branch from the residuals.
    consistency : dict
        χ², dof and p-value of the tests' offsets about the pooled one.
    """

    h: _F
    cov: _F
    labels: _F
    inferred: list[dict[str, Any]]
    consistency: dict[str, Any]

    def to_dict(self, terms: _F) -> dict[str, Any]:
        """JSON-ready ``fit.hysteresis``; ``terms`` give ``K`` at 25 °C for the mg figures."""
        M, S, _ = model.unpack(model.coefficients_at(terms, model.REFERENCE_TEMPERATURE_C))
        K = model.k_from_ms(M, S)
        d = -K @ self.h  # heating minus cooling, specific force
        cov_d = K @ self.cov @ K.T
        return {
            "modelled": True,
            "h_raw": self.h.tolist(),
            "h_cov_raw": self.cov.tolist(),
            "h_mg": float(np.linalg.norm(d) / MG),
            "h_mg_xyz": (d / MG).tolist(),
            "h_mg_xyz_std": (np.sqrt(np.clip(np.diag(cov_d), 0, None)) / MG).tolist(),
            "heating_windows": int(np.sum(self.labels > 0)),
            "cooling_windows": int(np.sum(self.labels < 0)),
            "inferred": self.inferred,
            "consistency": self.consistency,
        }


def pooled_offset(found: Sequence[Hysteresis]) -> tuple[_F, _F, dict[str, Any]]:
    """One branch offset from several tests: the inverse-covariance mean, and its consistency.

    Parameters
    ----------
    found : sequence of Hysteresis
        At least one test.

    Returns
    -------
    h, cov : ndarray
        The pooled offset (3,) and its covariance (3, 3), scaled by the
        consistency χ²/dof when that exceeds 1.
    consistency : dict
        ``chi2``, ``dof`` (3 per test beyond the first) and ``p_value``.
    """
    infos = [np.linalg.pinv(hy.cov) for hy in found]
    A = np.sum(infos, axis=0)
    cov = np.linalg.pinv(A)
    h = cov @ np.sum([i @ hy.h for i, hy in zip(infos, found, strict=True)], axis=0)
    chi2 = float(sum((hy.h - h) @ i @ (hy.h - h) for i, hy in zip(infos, found, strict=True)))
    dof = 3 * (len(found) - 1)
    p = float(stats.chi2_sf(chi2, dof)) if dof > 0 else math.nan
    if dof > 0 and chi2 > dof:  # offsets that disagree: a hysteresis that changes with T
        cov = cov * (chi2 / dof)
    return h, cov, {"chi2": chi2, "dof": dof, "p_value": None if math.isnan(p) else p}


def window_chi2(windows: Sequence[StaticWindow], terms: _F, shift: _F, known: bool, *,
                about_mean: bool = False) -> float:
    """χ² of windows, their means moved by ``−shift``, under ``terms`` (noise only).

    Reference residuals ``A − g·r`` where the orientation is known and the
    window has a reference, else norm residuals ``|A| − g``.

    Parameters
    ----------
    windows : sequence of StaticWindow
    terms : ndarray, shape (12, 4)
    shift : ndarray, shape (W, 3)
        Raw offsets subtracted from the means.
    known : bool
    about_mean : bool
        Residuals about their mean over the windows (a relative calibration).
    """
    res, var = [], []
    for w, s in zip(windows, shift, strict=True):
        t = model.REFERENCE_TEMPERATURE_C if math.isnan(w.temperature_c) else w.temperature_c
        a = model.forward(np.asarray(w.mean) - s, terms, t, w.b_d)
        M, S, _ = model.unpack(model.coefficients_at(terms, t))
        K = model.k_from_ms(M, S)
        C = K @ np.asarray(w.cov_mean) @ K.T
        if known and w.reference is not None:
            res.append(a - w.g_local * np.asarray(w.reference))
            var.append(C)
        else:
            n = float(np.linalg.norm(a))
            u = a / n
            res.append(np.array([n - w.g_local]))
            var.append(np.array([[max(float(u @ C @ u), 1e-300)]]))
    if about_mean and len({r.size for r in res}) == 1:
        mean = np.mean(res, axis=0)
        res = [r - mean for r in res]
    return float(sum(r @ np.linalg.solve(v, r) for r, v in zip(res, var, strict=True)))


def label_windows(windows: Sequence[StaticWindow], terms: _F, h: _F, known: bool,
                  width_c: float = 1.0, *, relative: bool = False
                  ) -> tuple[_F, list[dict[str, Any]]]:
    """Heating (``+½``) or cooling (``−½``) for every window with a temperature.

    The play operator labels what the temperatures tell; each chain's
    windows before its first turn take the branch under which their χ²
    (:func:`window_chi2`) is the smaller.

    Parameters
    ----------
    windows : sequence of StaticWindow
    terms : ndarray, shape (12, 4)
    h : ndarray, shape (3,)
        Heating minus cooling raw offset.
    known : bool
        Reference residuals (else norm residuals).
    width_c : float
        The play operator's width.
    relative : bool
        A relative calibration (soak-only, nominal M and S): residuals are
        taken about their recording's mean, so that the level the relative
        fit leaves open does not decide the branch.

    Returns
    -------
    labels : ndarray, shape (W,)
        0 for windows without a temperature, and for the first windows of a
        chain whose residuals do not tell the branch (Δχ² below
        χ²₀.₉₅(1) = 3.84: e.g. a base tumble whose own bias absorbs the shift).
    inferred : list of dict
        Per such chain: recording, source, windows, branch ('heating',
        'cooling' or 'unknown'), Δχ² between the choices.
    undetermined : list of ndarray of int
        The windows of the chains left 'unknown'.
    """
    labels, unknown = branch_runs(windows, width_c)
    rows, undetermined = [], []
    for run in unknown:
        first = windows[run[0]]
        pool = ([i for i, w in enumerate(windows) if (w.source, w.recording)
                 == (first.source, first.recording)] if relative else list(run))
        chi = {}
        for s in (0.5, -0.5):
            b = labels[pool].copy()
            b[np.isin(pool, run)] = s
            chi[s] = window_chi2([windows[i] for i in pool], terms, b[:, None] * h, known,
                                 about_mean=relative)
        delta = abs(chi[0.5] - chi[-0.5])
        s = 0.0 if delta < _DECIDES else 0.5 if chi[0.5] < chi[-0.5] else -0.5
        labels[run] = s
        if s == 0.0:
            undetermined.append(run)
        rows.append({"recording": first.recording, "source": first.source,
                     "windows": len(run), "delta_chi2": delta,
                     "branch": "heating" if s > 0 else "cooling" if s < 0 else "unknown"})
    return labels, rows, undetermined


def to_midline(windows: Sequence[StaticWindow], labels: _F, h: _F) -> tuple[StaticWindow, ...]:
    """The windows with their means moved to the mid-line between the branches, ``V − b·h``."""
    return tuple(w if b == 0 else replace(w, mean=np.asarray(w.mean) - b * h)
                 for w, b in zip(windows, labels, strict=True))


def term_sensitivity(refit: Callable[[tuple[StaticWindow, ...]], ThermalFit],
                     windows: Sequence[StaticWindow], labels: _F, h: _F, cov: _F) -> _F:
    """``G = ∂terms/∂h`` (48, 3) by forward differences of ``refit``, steps of one σ of ``h``."""
    base = refit(to_midline(windows, labels, h)).terms.ravel()
    G = np.zeros((base.size, 3))
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    for k in range(3):
        eps = float(sd[k]) if sd[k] > 0 else 1e-6 * max(float(np.linalg.norm(h)), 1e-12)
        hk = np.array(h, dtype=float)
        hk[k] += eps
        G[:, k] = (refit(to_midline(windows, labels, hk)).terms.ravel() - base) / eps
    return G


def with_offset_uncertainty(fit: ThermalFit, G: _F, cov_h: _F, rng: np.random.Generator,
                            unknown: Sequence[_F] = ()) -> ThermalFit:
    """``fit`` with the uncertainty of ``h`` carried into its covariance, samples and band.

    Parameters
    ----------
    fit : ThermalFit
        The mid-line fit.
    G : ndarray, shape (48, 3)
        :func:`term_sensitivity`.
    cov_h : ndarray, shape (3, 3)
    rng : numpy.random.Generator
        Draws ``η ~ N(0, Σ_h)``, one per sample row (the same for every
        coefficient, as ``h`` is), and the branch signs below.
    unknown : sequence of ndarray, shape (48,)
        For each chain of windows whose branch is unknown, ``g = ∂terms/∂t``
        for its windows moved by ``t·h``: they sit at ``t = ±½`` from the
        mid-line, so ``g·gᵀ/4`` joins the covariance and ``±g/2`` (a sign
        drawn per row) the samples.

    Returns
    -------
    ThermalFit
    """
    covariance = np.asarray(fit.covariance) + G @ cov_h @ G.T
    for g in unknown:
        covariance = covariance + np.outer(g, g) / 4.0
    std = np.sqrt(np.clip(np.diag(covariance), 0, None)).reshape(fit.terms.shape)
    rows = max((p.samples.shape[0] for p in fit.posteriors.values()), default=0)
    shift = rng.multivariate_normal(np.zeros(3), cov_h, size=rows) @ G.T  # (rows, 48)
    for g in unknown:
        shift = shift + rng.choice([-0.5, 0.5], size=(rows, 1)) * g
    posteriors = {}
    for name, p in fit.posteriors.items():
        c, k = model.COEFF_NAMES.index(name), p.n_terms
        samples = np.array(p.samples, dtype=float)
        samples[:, :k] += shift[: samples.shape[0], c * _NT : c * _NT + k]
        posteriors[name] = replace(p, samples=samples)
    band = fit.band
    if band.get("temperature_c"):
        grid = np.asarray(band["temperature_c"], dtype=float)
        pg = powers(grid - model.REFERENCE_TEMPERATURE_C, _NT - 1)
        draws = {}
        for c, name in enumerate(model.COEFF_NAMES):
            if name not in band:
                continue
            if name in posteriors:
                p = posteriors[name]
                curve = p.samples[:, : p.n_terms] @ pg[:, : p.n_terms].T
                if "scatter" in p.names:  # the predictive band, as stage 2 draws it
                    curve = curve + rng.standard_normal(curve.shape) * p.samples[:, -1:]
                draws[name] = curve
            else:
                sl = slice(c * _NT, (c + 1) * _NT)
                draws[name] = laplace_draws(pg, fit.terms[c], covariance[sl, sl])
        band = band_of(grid, draws)
    return replace(fit, covariance=covariance, std=std, posteriors=posteriors, band=band)


def run_sensitivity(refit: Callable[[tuple[StaticWindow, ...]], ThermalFit],
                    windows: Sequence[StaticWindow], labels: _F, h: _F, run: NDArray[np.int64]
                    ) -> _F:
    """``g = ∂terms/∂t`` (48,) for the windows of ``run`` moved by ``t·h`` (one σ-free step).

    The fit is linear in the window means up to its discrete choices, so a
    step of ``t = 0.1`` (a tenth of the branch offset) is taken.
    """
    base = refit(to_midline(windows, labels, h)).terms.ravel()
    moved = np.array(labels, dtype=float)
    moved[run] = 0.1
    return (refit(to_midline(windows, moved, h)).terms.ravel() - base) / 0.1


def models_branches(check: BranchCheck, mode: str, sensor: str) -> bool:
    """Whether a thermal fit models its branches (``--hysteresis``, module docstring).

    'auto' when the branch test flagged a difference, 'on' whenever a test
    could be made, 'off' never; accelerometers only (the branch offset of a
    gyroscope or magnetometer is left to the extra scatter).
    """
    if mode == "off" or sensor != "accelerometer" or not check.found:
        return False
    return mode == "on" or check.flagged


def model_branches(
    windows: Sequence[StaticWindow], fit: ThermalFit, check: BranchCheck, *,
    checked: Callable[[tuple[StaticWindow, ...]], tuple[ThermalFit, BranchCheck]],
    deterministic: Callable[[tuple[StaticWindow, ...]], ThermalFit],
    rng: np.random.Generator, where: str = "", p_warn: float = 1e-3,
) -> tuple[ThermalFit, BranchCheck, BranchModel, list[warnings.WarningMessage]]:
    """Refit a thermal model with its branch offset modelled (steps 1–4 of the module docstring).

    Parameters
    ----------
    windows : sequence of StaticWindow
        Every window given to the fit.
    fit, check : ThermalFit, BranchCheck
        The fit without the offset, and its branch test.
    checked : callable
        The fit with its checks and warnings, on moved windows (with MCMC if asked).
    deterministic : callable
        The fit without MCMC (for ``∂terms/∂h``); its warnings are dropped.
    rng : numpy.random.Generator
        Draws of ``h`` for the samples.
    where : str
        Prefix of the messages.
    p_warn : float
        Level of the consistency test of the offsets.

    Returns
    -------
    fit, check : ThermalFit, BranchCheck
        The mid-line fit, and the branch test of what is left.
    branch_model : BranchModel
    caught : list of warnings.WarningMessage
        The warnings of the mid-line fit and the hysteresis note.
    """
    h, cov, consistency = pooled_offset(check.found)
    relative = bool(fit.extra.get("soak", {}).get("relative", False))
    labels, inferred, undetermined = label_windows(windows, fit.terms, h,
                                                   fit.frame == "reference", relative=relative)
    bm = BranchModel(h, cov, labels, inferred, consistency)
    info = bm.to_dict(fit.terms)
    finding = check.finding or (f"{where}thermal-model check: the heating and cooling "
                                f"branches differ by {info['h_mg']:.3g} mg")
    note = (f"{finding}; modelled as a bias offset between the branches (--hysteresis): "
            "the coefficients are the mid-line, and the sensor reads "
            f"{info['h_mg'] / 2:.3g} mg off it on either branch, which no firmware parameter "
            "holds (fit.hysteresis); validate expects that offset on held-out windows")
    for row in inferred:
        note += (f"; the {row['windows']} windows before the first temperature turn of "
                 f"'{row['recording']}' " + (
                     f"took the {row['branch']} branch from their residuals"
                     if row["branch"] != "unknown" else
                     "cannot be placed on a branch from their residuals: their ±h/2 is "
                     "carried in the uncertainty"))
    p = consistency["p_value"]
    if p is not None and p < p_warn:
        note += (f"; the offset differs between temperatures (χ²/dof = "
                 f"{consistency['chi2'] / consistency['dof']:.3g}): a constant offset models "
                 "it only in part, and its uncertainty is scaled by that")
    with recorded_warnings(passed_on=False) as caught:
        midline, after = checked(to_midline(windows, labels, h))
        warnings.warn(note, FitQualityWarning, stacklevel=2)
    with recorded_warnings(passed_on=False):  # finite differences: the fit's warnings again
        G = term_sensitivity(deterministic, windows, labels, h, cov)
        unknown = [run_sensitivity(deterministic, windows, labels, h, run)
                   for run in undetermined]
    return with_offset_uncertainty(midline, G, cov, rng, unknown), after, bm, caught
