"""Thermal biases from a base tumble plus a single-orientation soak (``--bias-only``).

The recordings whose windows all hold one orientation (one reference row, or
raw means within a quarter of the field's magnitude of each other) are the
soak; the others are the base tumble, fitted at its most populated
temperature ``T_b``. With M and S constant (from the base), a soak at the
fixed but unknown specific force ``a`` reads ``v(T) = B_D + B(T) − S∘(M⁻¹·a)``, so

    B(T) = B_b + v(T) − v(T_b)

where ``B_b`` is the base tumble's bias and ``v(T_b)`` the soak's output at the
base temperature (from the polynomial fitted through the soak, so the soak
must cover ``T_b``). The soak orientation itself cancels; it is still
estimated, ``a = K_b·(B_D + B_b − v(T_b))``, and reported. Whatever the scale
factor does with temperature is absorbed into the biases, exactly at the
soak orientation.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.errors import FitQualityWarning, IdentifiabilityError
from calibfit.core.options import ThermalOptions, TumbleOptions
from calibfit.core.sensor import ACCELEROMETER, Sensor
from calibfit.fit.grouping import make_group, plateaus, soak_grouping, temperatures
from calibfit.fit.mcmc import sample_linear, wls
from calibfit.fit.polynomial import (
    band,
    bic_order,
    laplace_draws,
    location,
    powers,
    resolve_order,
)
from calibfit.fit.stage1 import field_raw, single_orientation
from calibfit.fit.stage2 import progress_bar
from calibfit.fit.thermal_check import PolyCheck, poly_check, window_scatter
from calibfit.fit.thermal_result import ThermalFit
from calibfit.fit.tumble import TumbleFit, fit_tumble
from calibfit.io.samples import CoefficientPosterior
from calibfit.windows.static import StaticWindow

__all__ = ["SoakGroup", "fit_biases"]

_NC = len(model.COEFF_NAMES)
_NT = model.N_TERMS
_F = NDArray[np.float64]


@dataclass(frozen=True)
class SoakGroup:
    """Soak windows of one temperature: inverse-variance means per axis.

    Attributes
    ----------
    temperature_c : float
    range_c : tuple of float
        Lowest and highest window temperature.
    n_windows : int
    mean, var : ndarray, shape (3,)
        Raw output and its variance.
    """

    temperature_c: float
    range_c: tuple[float, float]
    n_windows: int
    mean: _F
    var: _F

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready row of ``fit.bias_only.soak_groups``."""
        return {"temperature_c": self.temperature_c, "range_c": list(self.range_c),
                "n_windows": self.n_windows, "mean": self.mean.tolist(),
                "std": np.sqrt(self.var).tolist()}  # fmt: skip


@dataclass(frozen=True)
class _AxisFit:
    """One bias axis: its order, terms, the covariance added, and the soak output at T_b."""

    k: int
    terms: _F
    cov: _F
    v_tb: float
    posterior: CoefficientPosterior | None
    curve: _F | None
    check: PolyCheck | None = None


def _split(windows: Sequence[StaticWindow]) -> tuple[list[StaticWindow], list[StaticWindow]]:
    """The soak windows and the base tumble's, by recording; refused when one is missing."""
    scale = field_raw(windows)
    by_rec: dict[tuple[str, str], list[StaticWindow]] = {}
    for w in windows:
        by_rec.setdefault((w.source, w.recording), []).append(w)
    soak = [w for ws in by_rec.values() if single_orientation(ws, scale) for w in ws]
    base_all = [w for ws in by_rec.values() if not single_orientation(ws, scale) for w in ws]
    if not soak:
        raise IdentifiabilityError(
            "--bias-only needs a soak: a recording held in one orientation through the "
            "temperatures; every recording here holds several orientations (fit the full "
            "thermal model without --bias-only)", field="pose", **location(windows))
    if not base_all:
        raise IdentifiabilityError(
            "--bias-only needs a base tumble (a recording with several orientations at one "
            "temperature) besides the soak: M and S cannot be observed from one orientation",
            field="pose", **location(windows))
    return soak, base_all


def _base_windows(base_all: list[StaticWindow], gap: float, notes: list[str]) -> list[StaticWindow]:
    """The base tumble's most populated plateau (nearest 25 °C on a tie)."""
    parts = plateaus(base_all, gap)
    base_ws = max(parts, key=lambda p: (len(p), -abs(temperatures(p).mean() - 25.0)))
    if len(parts) > 1:
        msg = (f"--bias-only: the base tumble is taken at {temperatures(base_ws).mean():.1f} °C; "
               f"{len(base_all) - len(base_ws)} tumble window(s) at other temperatures are "
               "not used (a full thermal fit would use them)")
        warnings.warn(msg, FitQualityWarning, stacklevel=4)  # the front end's caller
        notes.append(msg)
    return base_ws


def _soak_groups(ws: Sequence[StaticWindow], rule: ThermalOptions,
                 extra_var: _F | None = None) -> list[SoakGroup]:
    """Soak windows grouped by temperature: inverse-variance means per axis.

    Plateaus are averaged. A ramp (grouping 'bins') is fitted window by window,
    each at its own temperature: a bin's mean output is not the output at its
    mean temperature when its windows are unevenly spread (plateau windows
    crowd one end), which biased the curve by about 2σ of the window noise.
    ``extra_var`` (per axis) is added to every window's variance: the soak
    windows' own scatter (:func:`calibfit.fit.thermal_check.window_scatter`).
    """
    parts = plateaus(ws, rule.plateau_gap_c)
    if soak_grouping(ws, rule) == "bins":
        parts = [[w] for w in ws]
    out = []
    for p in parts:
        m = np.array([w.mean for w in p])
        v = np.array([np.diag(w.cov_mean) for w in p]) + (0.0 if extra_var is None else extra_var)
        wgt = 1.0 / v
        t = temperatures(p)
        out.append(SoakGroup(float(t.mean()), (float(t.min()), float(t.max())), len(p),
                             np.sum(m * wgt, axis=0) / wgt.sum(axis=0), 1.0 / wgt.sum(axis=0)))
    return sorted(out, key=lambda r: r.temperature_c)


def _check_coverage(sg: list[SoakGroup], t_b: float, gap: float,
                    soak: Sequence[StaticWindow]) -> None:
    ts = np.array([g.temperature_c for g in sg])
    lo, hi = float(ts.min()), float(ts.max())
    if not lo - gap <= t_b <= hi + gap:
        raise IdentifiabilityError(
            f"the soak covers {lo:.1f}…{hi:.1f} °C but the base tumble is at {t_b:.1f} °C: the "
            "soak must include the base temperature to tie its unknown orientation to the base "
            "calibration", field="temperature", **location(soak))
    if len(sg) < 2:
        raise IdentifiabilityError(
            f"the soak holds only one temperature ({lo:.1f} °C): no thermal term is observable",
            field="temperature", **location(soak))


def _sampled_axis(post: CoefficientPosterior, k: int, T: _F, base: TumbleFit, c: int,
                  pg: _F, rng: np.random.Generator) -> tuple[_F, _F, _F, CoefficientPosterior, _F]:
    """B's terms from the soak polynomial's draws: (terms, cov_p, p_hat, posterior, curve)."""
    p_samp = post.samples[:, : k + 1]
    b_b = base.values[c] + np.sqrt(base.covariance[c, c]) * rng.standard_normal(p_samp.shape[0])
    b_samp = p_samp @ T.T
    b_samp[:, 0] += b_b
    p_hat = np.median(p_samp, axis=0)
    terms = np.median(b_samp, axis=0)
    cov_p = np.cov(p_samp, rowvar=False).reshape(k + 1, k + 1)
    extra_s = post.samples[:, k + 1 :]
    posterior = CoefficientPosterior(
        names=post.names, samples=np.column_stack([b_samp, extra_s]),
        mean_wls=T @ post.mean_wls + np.eye(k + 1)[0] * base.values[c],
        cov_wls=T @ post.cov_wls @ T.T, tau=post.tau, acceptance=post.acceptance,
        n_walkers=post.n_walkers, n_steps=post.n_steps, burn_in=post.burn_in,
        thin=post.thin, n_effective=post.n_effective, converged=post.converged,
        warnings=post.warnings)
    curve = b_samp @ pg[:, : k + 1].T
    if extra_s.shape[1]:
        curve = curve + rng.standard_normal(curve.shape) * extra_s
    return terms, cov_p, p_hat, posterior, curve


def _axis(j: int, k: int, dt: _F, y: _F, var: _F, base: TumbleFit, pb: _F, pg: _F, *,
          settings: ThermalOptions, mcmc: bool, rng: np.random.Generator,
          scatter: str = "auto", p_warn: float = 1e-3) -> _AxisFit:
    """The bias terms of axis ``j``: B = T·p + e0·B_b, p the soak polynomial of order ``k``."""
    c = 9 + j
    name = model.COEFF_NAMES[c]
    X = powers(dt, k)
    T = np.eye(k + 1)
    T[0, :] -= pb[: k + 1]  # B0 = B_b + p0 − p(T_b)
    post = curve = None
    check = poly_check(X, y[:, j], var[:, j], mode=scatter, p_warn=p_warn)
    if mcmc:
        draw = sample_linear(X, y[:, j], var[:, j], rng=rng, names=tuple(
            f"{name}.{i}" for i in range(k + 1)), extra_scatter=check.scatter,
            options=settings.mcmc_options(), label=name)
        terms, cov_p, p_hat, post, curve = _sampled_axis(draw, k, T, base, c, pg, rng)
    else:
        p_hat, cov_p = wls(X, y[:, j], var[:, j] + check.s2)
        terms = T @ p_hat
        terms[0] += base.values[c]
    return _AxisFit(k, terms, T @ cov_p @ T.T, float(pb[: k + 1] @ p_hat), post, curve, check)


def _soak_info(base: TumbleFit, sg: list[SoakGroup], v_tb: _F,
               soak: Sequence[StaticWindow]) -> dict[str, Any]:
    """``fit.bias_only``: the base temperature, soak groups and the soak's specific force."""
    M, S, B = model.unpack(base.values)
    a = model.k_from_ms(M, S) @ (base.windows[0].b_d + B - v_tb)
    info: dict[str, Any] = {
        "base_temperature_c": base.temperature_c,
        "soak_groups": [g.to_dict() for g in sg],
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
        info["soak_angle_from_reference_deg"] = float(np.degrees(np.arccos(cosang)))
    return info


def fit_biases(
    windows: Sequence[StaticWindow],
    settings: ThermalOptions,
    *,
    tumble: TumbleOptions | None = None,
    mcmc: bool = True,
    rng: np.random.Generator | None = None,
    progress: bool = False,
    sensor: Sensor = ACCELEROMETER,
) -> ThermalFit:
    """Thermal biases from a base tumble plus a single-orientation soak (module docstring).

    The front end is :func:`calibfit.fit.thermal.fit_bias_only`.

    Parameters
    ----------
    windows : sequence of StaticWindow
    settings : ThermalOptions
        The thermal options.
    tumble : TumbleOptions, optional
    mcmc : bool
        Soak polynomials sampled by emcee (else weighted least squares).
    rng : numpy.random.Generator, optional
        Source of every draw (a fresh, unseeded one when None).
    progress : bool
        A tqdm bar over the three axes when stderr is a terminal.
    sensor : Sensor

    Returns
    -------
    ThermalFit
        ``estimate='two-stage'``; ``extra`` describes the soak.

    Raises
    ------
    IdentifiabilityError
        No soak, no base tumble, or a soak that does not cover ``T_b``.
    """
    tumble = tumble or TumbleOptions()
    rng = rng if rng is not None else np.random.default_rng()
    windows = tuple(windows)
    notes: list[str] = []
    soak, base_all = _split(windows)
    base_ws = _base_windows(base_all, settings.plateau_gap_c, notes)
    base = fit_tumble(base_ws, tumble, sensor=sensor)
    t_b = base.temperature_c
    sg = _soak_groups(soak, settings)
    _check_coverage(sg, t_b, settings.plateau_gap_c, soak)
    order = resolve_order(settings.order, len(sg), soak, notes)
    sg, s2_w = scattered_groups(soak, settings, sg, order, tumble)
    ts = np.array([g.temperature_c for g in sg])
    grid = np.linspace(min(float(ts.min()), t_b), max(float(ts.max()), t_b), settings.band_points)
    pg = powers(grid - model.REFERENCE_TEMPERATURE_C, 3)
    fit = _fit_axes(sg, base, order, pg, settings=settings, mcmc=bool(mcmc), rng=rng,
                    progress=progress, notes=notes, scatter=tumble.extra_scatter,
                    p_warn=tumble.chi2_p_warn)  # fmt: skip
    return ThermalFit(
        terms=fit[0], std=np.sqrt(np.clip(np.diag(fit[1]), 0, None)).reshape(_NC, _NT),
        covariance=fit[1], frame=base.frame, grouping=soak_grouping(soak, settings),
        groups=(make_group(base_ws),),
        stage1=(base,), orders=fit[2], estimate="two-stage",
        uncertainty_method="mcmc" if mcmc else "laplace", posteriors=fit[3], joint=None,
        band=band(grid, fit[4]), warnings=tuple(notes), windows_used=(*base.windows, *soak),
        extra={"bias_only": _soak_info(base, sg, fit[5], soak), "n_temperatures": len(sg)},
        scatter=scatter_info(fit[6], s2_w),
    )


def scattered_groups(soak: Sequence[StaticWindow], settings: ThermalOptions,
                     sg: list[SoakGroup], order: int | str, tumble: TumbleOptions
                     ) -> tuple[list[SoakGroup], _F]:
    """The soak groups with the soak windows' own scatter, when they disagree, in their weights.

    Returns
    -------
    groups : list of SoakGroup
        ``sg``, or regrouped with the per-axis window scatter added.
    s2_w : ndarray, shape (3,)
        That scatter (variance per axis; 0 where the windows agree).
    """
    s2_w = window_scatter(soak, min(3, len(sg) - 1) if order == "auto-bic" else int(order),
                          mode=tumble.extra_scatter, p_warn=tumble.chi2_p_warn)
    if np.any(s2_w > 0):  # windows of one temperature that disagree: their scatter counts
        sg = _soak_groups(soak, settings, extra_var=s2_w)
    return sg, s2_w


def scatter_info(checks: dict[str, Any], s2_w: _F) -> dict[str, Any]:
    """``ThermalFit.scatter`` of a soak fit: each B polynomial's check and the window scatter."""
    return {n: {**c, "window_scatter": float(np.sqrt(s2_w[j])),
                "on": c["on"] or bool(s2_w[j] > 0),
                "scatter": float(np.hypot(c["scatter"], np.sqrt(s2_w[j])))}
            for j, (n, c) in enumerate(checks.items())}


def _fit_axes(
    sg: list[SoakGroup], base: TumbleFit, order: int | str, pg: _F, *,
    settings: ThermalOptions, mcmc: bool, rng: np.random.Generator, progress: bool,
    notes: list[str], scatter: str = "auto", p_warn: float = 1e-3,
) -> tuple[_F, _F, tuple[int, ...], dict[str, CoefficientPosterior], dict[str, _F], _F,
           dict[str, Any]]:
    """The three bias axes: (terms, covariance, orders, posteriors, draws, v(T_b), checks)."""
    ts = np.array([g.temperature_c for g in sg])
    dt = ts - model.REFERENCE_TEMPERATURE_C
    y = np.array([g.mean for g in sg])
    var = np.array([g.var for g in sg])
    top = min(3, len(sg) - 1)
    pb = powers(np.array([base.temperature_c - model.REFERENCE_TEMPERATURE_C]), 3)[0]
    terms = np.zeros((_NC, _NT))
    terms[:, 0] = base.values
    cov = np.zeros((_NC * _NT, _NC * _NT))
    i0 = np.arange(_NC) * _NT
    cov[np.ix_(i0, i0)] = base.covariance  # B_b ↔ M, S correlations from the base block
    orders = [0] * _NC
    posteriors: dict[str, CoefficientPosterior] = {}
    draws: dict[str, _F] = {}
    v_tb = np.zeros(3)
    checks: dict[str, Any] = {}
    bar = progress_bar(3, progress and mcmc)
    for j in range(3):
        c = 9 + j
        k = bic_order(dt, y[:, j], var[:, j], top) if order == "auto-bic" else int(order)
        ax = _axis(j, k, dt, y, var, base, pb, pg, settings=settings, mcmc=mcmc, rng=rng,
                   scatter=scatter, p_warn=p_warn)
        orders[c] = k
        terms[c, : k + 1] = ax.terms
        if ax.posterior is not None and ax.curve is not None:
            notes.extend(ax.posterior.warnings)
            posteriors[model.COEFF_NAMES[c]] = ax.posterior
            draws[model.COEFF_NAMES[c]] = ax.curve
            if bar is not None:
                bar.update(1)
        v_tb[j] = ax.v_tb
        if ax.check is not None:
            checks[model.COEFF_NAMES[c]] = ax.check.to_dict()
        sl = slice(c * _NT, c * _NT + k + 1)
        cov[sl, sl] += ax.cov
    if bar is not None:
        bar.close()
    if not draws:
        for c in range(9, 12):
            blk = cov[c * _NT : (c + 1) * _NT, c * _NT : (c + 1) * _NT]
            draws[model.COEFF_NAMES[c]] = laplace_draws(pg, terms[c], blk)
    return terms, cov, tuple(orders), posteriors, draws, v_tb, checks
