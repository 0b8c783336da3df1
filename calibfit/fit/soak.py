"""Soak-only thermal calibration: a single-orientation soak or ramp, alone.

What PX4 (``TC_A*``), ArduPilot (``INS_TCAL*``) and most labs do: the board
lies in one orientation in a chamber through the temperatures, and only the
drift of the offsets is fitted. With M and S constant, a soak at the fixed
(unknown) specific force ``a`` reads ``v(T) = B_D + B(T) − S∘(M⁻¹·a)``, so

    B(T) − B(T_ref) = v(T) − v(T_ref)

is observable along the soak orientation whatever M, S and ``a`` are: a
polynomial through the soak's window means, grouped by temperature (the
same fit and MCMC as ``--bias-only``, :mod:`calibfit.fit.bias_only`). The
absolute offset ``B(T_ref)``, M and S come from, in order:

1. ``--base COEFFS.json``: a coefficient file of the same unit (from an
   earlier tumble). M and S are its values at ``T_ref``, constant; the bias
   is carried over, ``B(T) = B_base(T_ref) + v(T) − v(T_ref)``, with the
   file's covariance. ``T_ref`` is 25 °C clipped to the file's
   ``valid_temperature_c`` and the soak must cover it.
2. A base tumble among the inputs: ``--bias-only`` (:mod:`calibfit.fit.bias_only`).
3. Neither: **nominal**. M = 0, S = ±(1 g in raw units)/``g_local``
   (:func:`calibfit.fit.orientation.one_g_raw`, the signs from
   ``scale_sign``), and the offsets are relative: ``B(T_ref) = 0`` at
   ``T_ref`` = 25 °C clipped to the soak's range. The coefficient file then
   holds exactly the offset curve ``B(T) − B(T_ref)`` that the firmware
   thermal parameters hold; its M, S and absolute offset are *not*
   calibrated (std 0 means not estimated here, see ``fit.soak``), which the
   fit says in a warning.

:func:`route` decides which fit a set of windows gets (soak-only,
bias-only, or the ordinary tumble/thermal fit) and refuses what one
orientation cannot give, with the advice of docs/thermal.md.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, FitQualityWarning, IdentifiabilityError
from calibfit.core.options import ThermalOptions, TumbleOptions
from calibfit.core.sensor import ACCELEROMETER, Sensor
from calibfit.fit.bias_only import (
    SoakGroup,
    _fit_axes,
    _soak_groups,
    scatter_info,
    scattered_groups,
)
from calibfit.fit.grouping import soak_grouping, temperatures
from calibfit.fit.orientation import by_recording, one_g_raw, single_orientation
from calibfit.fit.polynomial import band, location, powers, resolve_order
from calibfit.fit.thermal_result import ThermalFit
from calibfit.windows.static import StaticWindow

__all__ = ["SoakBase", "base_from_file", "fit_soak", "nominal_base", "route"]

_NC = len(model.COEFF_NAMES)
_NT = model.N_TERMS
_F = NDArray[np.float64]


@dataclass(frozen=True)
class SoakBase:
    """M, S and the bias at ``temperature_c`` that a soak is fitted against.

    Attributes
    ----------
    values : ndarray, shape (12,)
        The coefficients at ``temperature_c``.
    covariance : ndarray, shape (12, 12)
        Their covariance (zero for nominal values).
    temperature_c : float
        ``T_ref``: where the bias is taken, and the soak's reference temperature.
    frame : str
    kind : str
        'file' or 'nominal'.
    name : str or None
        The base coefficient file's name.
    """

    values: _F
    covariance: _F
    temperature_c: float
    frame: str
    kind: str
    name: str | None = None


# ----------------------------------------------------------------------------- routing
def _one_orientation_error(ws: Sequence[StaticWindow], why: str) -> IdentifiabilityError:
    return IdentifiabilityError(
        f"the static windows hold a single orientation {why}: M, S and B need a tumble "
        "(several orientations); a single-orientation soak gives the offset curve "
        "B(T) − B(T_ref) when it spans several temperatures (see docs/thermal.md, soak-only)",
        field="pose", **location(ws))


def route(windows: Sequence[StaticWindow], thermal: ThermalOptions,
          raw_units: str | None = None) -> str:
    """Which fit the windows get.

    Parameters
    ----------
    windows : sequence of StaticWindow
    thermal : ThermalOptions
        ``enabled``, ``bias_only``, ``base`` and the grouping rules.
    raw_units : str, optional
        Sets the raw size of 1 g (:func:`calibfit.fit.orientation.one_g_raw`).

    Returns
    -------
    str
        'soak' (every window one orientation, at two or more temperature
        groups: :func:`fit_soak`), 'bias-only' (``--bias-only`` with a soak and
        a base tumble, whatever the soak's grouping) or 'default'.
        A soak through two or more temperature groups beside a tumble, without
        ``--bias-only``, is refused (it cannot be part of a full thermal model).

    Raises
    ------
    IdentifiabilityError
        One orientation at one temperature (or without temperature, or with
        ``--no-thermal``): nothing but the offset curve is observable and
        there is no curve.
    CalibfitError
        ``--base`` with a tumble among the inputs (``field='--base'``).
    """
    windows = tuple(windows)
    if not windows:
        return "default"
    one_g = one_g_raw(windows, raw_units)
    recs = by_recording(windows)
    soaks = [ws for ws in recs.values() if single_orientation(ws, one_g)]
    if len(soaks) < len(recs):  # a tumble among the inputs
        if thermal.base is not None:
            tumble = next(ws for ws in recs.values() if not single_orientation(ws, one_g))
            raise CalibfitError(
                f"--base {thermal.base} gives M, S and the offsets for a single-orientation "
                f"soak, but recording '{tumble[0].recording}' holds several orientations: "
                "give the soak alone with --base, or drop --base to use the tumble as the "
                "base (--bias-only)", field="--base")
        if soaks and thermal.bias_only:
            return "bias-only"
        for ws in soaks:  # a soak through temperatures beside a tumble, without --bias-only
            if thermal.enabled and np.all(np.isfinite(temperatures(ws))) \
                    and len(_soak_groups(ws, thermal)) >= 2:
                t = temperatures(ws)
                raise IdentifiabilityError(
                    f"the static windows hold a single orientation through {t.min():.1f}…"
                    f"{t.max():.1f} °C: a full thermal model (M, S and B at every "
                    "temperature) needs a tumble at each temperature. Use --bias-only with a "
                    "base tumble (M and S from it, the offsets' drift from the soak)",
                    field="temperature", **location(ws))
        return "default"
    if not single_orientation(windows, one_g):
        return "default"  # several soaks in different orientations: not one soak
    t = temperatures(windows)
    if not thermal.enabled:
        raise _one_orientation_error(windows, "and --no-thermal asks for constant coefficients")
    if not np.all(np.isfinite(t)):
        raise _one_orientation_error(windows, "and have no temperature")
    groups = _soak_groups(windows, thermal)
    if len(groups) < 2:
        raise _one_orientation_error(windows, f"at one temperature ({float(np.mean(t)):.1f} °C)")
    return "soak"


# ----------------------------------------------------------------------------- bases
def base_from_file(cal: Calibration, name: str, soak: Sequence[StaticWindow],
                   raw_units: str | None) -> SoakBase:
    """M, S and B of a base coefficient file at its reference temperature.

    Raises
    ------
    CalibfitError
        Other raw units or ``B_D`` than the soak's (named by the file).
    """
    w = soak[0]
    if raw_units is not None and cal.raw_units != raw_units:
        raise CalibfitError(f"raw_units is {cal.raw_units!r} but the soak's is {raw_units!r}",
                            file=name, field="raw_units")
    if not np.allclose(cal.b_d, w.b_d):
        raise CalibfitError(f"B_D {list(cal.b_d)} differs from the soak's {list(w.b_d)}",
                            file=name, field="B_D")
    t_ref = model.REFERENCE_TEMPERATURE_C
    if cal.valid_temperature_c is not None:
        t_ref = float(np.clip(t_ref, *cal.valid_temperature_c))
    p = (t_ref - model.REFERENCE_TEMPERATURE_C) ** np.arange(_NT)
    P = np.kron(np.eye(_NC), p[None, :])  # values at t_ref from the 48 terms
    cov48 = (np.asarray(cal.covariance) if cal.covariance is not None
             else np.diag(np.asarray(cal.std).ravel() ** 2))
    return SoakBase(values=cal.values_at(t_ref), covariance=P @ cov48 @ P.T,
                    temperature_c=t_ref, frame=cal.frame, kind="file", name=name)


def nominal_base(soak: Sequence[StaticWindow], groups: Sequence[SoakGroup],
                 raw_units: str | None) -> SoakBase:
    """Nominal M = 0, S = ±(1 g raw)/g_local, B = 0 at 25 °C clipped to the soak's range."""
    ts = np.array([g.temperature_c for g in groups])
    t_ref = float(np.clip(model.REFERENCE_TEMPERATURE_C, ts.min(), ts.max()))
    g_local = float(np.median([w.g_local for w in soak]))
    values = np.zeros(_NC)
    values[6:9] = np.asarray(soak[0].scale_sign, dtype=float) * one_g_raw(soak, raw_units) \
        / g_local
    return SoakBase(values=values, covariance=np.zeros((_NC, _NC)), temperature_c=t_ref,
                    frame="sensor-x-xy", kind="nominal")


def _check_covers(groups: Sequence[SoakGroup], base: SoakBase, gap: float,
                  soak: Sequence[StaticWindow]) -> None:
    ts = np.array([g.temperature_c for g in groups])
    lo, hi = float(ts.min()), float(ts.max())
    if not lo - gap <= base.temperature_c <= hi + gap:
        raise IdentifiabilityError(
            f"the soak covers {lo:.1f}…{hi:.1f} °C but the base coefficient file "
            f"{base.name} holds its offsets at {base.temperature_c:.1f} °C (its "
            "valid_temperature_c): the soak must include that temperature to carry them "
            "over", field="temperature", **location(soak))


# ----------------------------------------------------------------------------- the fit
def _nominal_note(base: SoakBase, raw_units: str | None) -> str:
    s = abs(float(base.values[6]))
    return (f"soak-only fit without a base tumble or --base coefficient file: M and S are "
            f"left nominal (M = 0, |S| = {s:.6g} {raw_units or 'raw'} per m/s², from the "
            f"recording's own 1 g) and the offsets are relative to {base.temperature_c:.1f} °C "
            "(B(T_ref) = 0); only the offset curve B(T) − B(T_ref) is calibrated — give "
            "--base COEFFS.json from a tumble of this unit, or the tumble's recording with "
            "--bias-only, for absolute offsets and scales")


def _info(base: SoakBase, groups: Sequence[SoakGroup], v_ref: _F, grouping: str,
          soak: Sequence[StaticWindow]) -> dict[str, Any]:
    """``fit.soak``: what the soak-only fit took from where, and what it observed."""
    M, S, B = model.unpack(base.values)
    a = model.k_from_ms(M, S) @ (soak[0].b_d + B - v_ref)
    return {
        "base": base.kind,
        "base_file": base.name,
        "reference_temperature_c": base.temperature_c,
        "relative": base.kind == "nominal",
        "grouping": grouping,
        "soak_groups": [g.to_dict() for g in groups],
        "raw_at_reference": v_ref.tolist(),
        "soak_direction": (a / np.linalg.norm(a)).tolist(),
        "observable": ("B(T) − B(T_ref) along the soak orientation; M and S constant "
                       + ("from the base coefficient file" if base.kind == "file"
                          else "and nominal (not calibrated); B(T_ref) = 0")),
    }


def fit_soak(
    windows: Sequence[StaticWindow],
    settings: ThermalOptions,
    *,
    base: SoakBase | None = None,
    raw_units: str | None = None,
    tumble: TumbleOptions | None = None,
    mcmc: bool = True,
    rng: np.random.Generator | None = None,
    progress: bool = False,
    sensor: Sensor = ACCELEROMETER,
) -> ThermalFit:
    """The offset curve of a single-orientation soak, against a base or nominal M and S.

    Parameters
    ----------
    windows : sequence of StaticWindow
        The soak's windows (one orientation, two or more temperature groups).
    settings : ThermalOptions
    base : SoakBase, optional
        From :func:`base_from_file`; None: nominal (:func:`nominal_base`, warned).
    raw_units : str, optional
        The recordings' raw units (the nominal scale).
    tumble : TumbleOptions, optional
        Its ``extra_scatter`` and ``chi2_p_warn`` rule the soak's scatter checks
        (as for the bias-only fit); default options when None.
    mcmc : bool
        Soak polynomials sampled by emcee (else weighted least squares).
    rng : numpy.random.Generator, optional
    progress : bool
    sensor : Sensor
        Only the accelerometer is supported.

    Returns
    -------
    ThermalFit
        ``estimate='two-stage'``; ``extra['soak']`` is ``fit.soak``.

    Raises
    ------
    IdentifiabilityError
        A soak that does not cover the base file's temperature, or too few
        temperatures for the asked order.
    """
    del sensor  # one orientation: the field is gravity
    tumble = tumble if tumble is not None else TumbleOptions()
    rng = rng if rng is not None else np.random.default_rng()
    soak = tuple(windows)
    notes: list[str] = []
    groups = _soak_groups(soak, settings)
    if base is None:
        base = nominal_base(soak, groups, raw_units)
        msg = _nominal_note(base, raw_units)
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
        notes.append(msg)
    else:
        _check_covers(groups, base, settings.plateau_gap_c, soak)
    order = resolve_order(settings.order, len(groups), soak, notes)
    groups, s2_w = scattered_groups(soak, settings, list(groups), order, tumble)
    ts = np.array([g.temperature_c for g in groups])
    grid = np.linspace(min(float(ts.min()), base.temperature_c),
                       max(float(ts.max()), base.temperature_c), settings.band_points)
    pg = powers(grid - model.REFERENCE_TEMPERATURE_C, 3)
    # the soak polynomial and its shift through the base need only values,
    # covariance and temperature_c of the base: a SoakBase has them as a TumbleFit does
    terms, cov, orders, posteriors, draws, v_ref, checks = _fit_axes(
        list(groups), base, order, pg, settings=settings, mcmc=bool(mcmc),  # type: ignore[arg-type]
        rng=rng, progress=progress, notes=notes, scatter=tumble.extra_scatter,
        p_warn=tumble.chi2_p_warn)
    grouping = soak_grouping(soak, settings)
    return ThermalFit(
        terms=terms, std=np.sqrt(np.clip(np.diag(cov), 0, None)).reshape(_NC, _NT),
        covariance=cov, frame=base.frame, grouping=grouping, groups=(), stage1=(),
        orders=orders, estimate="two-stage", uncertainty_method="mcmc" if mcmc else "laplace",
        posteriors=posteriors, joint=None, band=band(grid, draws), warnings=tuple(notes),
        windows_used=soak,
        extra={"soak": _info(base, groups, v_ref, grouping, soak), "n_temperatures": len(groups)},
        scatter=scatter_info(checks, s2_w),
    )
