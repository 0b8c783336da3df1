"""Static windows grouped by their mean sensor temperature, for the stage-1 tumble fits.

Grouping uses each window's mean *sensor* temperature (which lags the
chamber). ``plateaus``: sorted window temperatures are split where two
neighbours differ by more than ``plateau_gap_c``. ``bins``: fixed-width bins of
``temperature_bin_c``, a bin too small for its own tumble fit merged with the
next. ``auto``: plateaus when every plateau spans at most ``plateau_span_c``,
bins otherwise (a ramp).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import IdentifiabilityError
from calibfit.core.options import ThermalOptions
from calibfit.fit.design import check_identifiable
from calibfit.windows.static import StaticWindow

__all__ = [
    "TemperatureGroup",
    "bins",
    "group",
    "has_temperature_groups",
    "make_group",
    "plateaus",
    "reference_known",
    "soak_grouping",
    "temperatures",
]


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


def reference_known(windows: Sequence[StaticWindow], orientation: str) -> bool:
    """Whether the tumble fits of the groups will use reference directions."""
    if orientation == "unknown":
        return False
    return bool(windows) and all(w.reference is not None for w in windows)


def temperatures(windows: Sequence[StaticWindow]) -> NDArray[np.float64]:
    """Mean sensor temperature of each window, °C."""
    return np.array([w.temperature_c for w in windows], dtype=float)


def make_group(ws: Sequence[StaticWindow]) -> TemperatureGroup:
    """The group of ``ws`` (its mean, lowest and highest temperature)."""
    t = temperatures(ws)
    return TemperatureGroup(float(t.mean()), float(t.min()), float(t.max()), tuple(ws))


def plateaus(windows: Sequence[StaticWindow], gap: float) -> list[list[StaticWindow]]:
    """Windows sorted by temperature, split where neighbours differ by more than ``gap``."""
    order = np.argsort(temperatures(windows), kind="stable")
    t = temperatures(windows)[order]
    cuts = np.flatnonzero(np.diff(t) > gap) + 1
    return [[windows[i] for i in part] for part in np.split(order, cuts)]


def _fittable(ws: Sequence[StaticWindow], known: bool) -> bool:
    try:
        check_identifiable(ws, known)
    except IdentifiabilityError:
        return False
    return True


def bins(windows: Sequence[StaticWindow], width: float, known: bool,
         enough: int | None = None) -> list[list[StaticWindow]]:
    """Fixed-width bins, each merged with the next until it can be fitted on its own.

    ``enough``: stop once that many bins are fittable (the count can then only
    grow: a remainder is merged into the last bin), for :func:`has_temperature_groups`.
    """
    t = temperatures(windows)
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


def group(windows: Sequence[StaticWindow], rule: ThermalOptions,
          known: bool) -> tuple[str, tuple[TemperatureGroup, ...]]:
    """Group windows by temperature as ``rule`` says.

    Parameters
    ----------
    windows : sequence of StaticWindow
        All with a finite temperature.
    rule : ThermalOptions
    known : bool
        The groups' tumble fits use reference directions (bins are merged
        until each can be fitted on its own, which depends on it).

    Returns
    -------
    grouping : str
        'plateaus' or 'bins'.
    groups : tuple of TemperatureGroup
        In increasing temperature.
    """
    windows = tuple(windows)
    parts = plateaus(windows, rule.plateau_gap_c)
    grouping = rule.grouping
    if grouping == "auto":
        spans = [np.ptp(temperatures(p)) for p in parts]
        grouping = "plateaus" if max(spans) <= rule.plateau_span_c else "bins"
    if grouping == "bins":
        parts = bins(windows, rule.temperature_bin_c, known)
    groups = sorted((make_group(p) for p in parts), key=lambda g: g.temperature_c)
    return grouping, tuple(groups)


def has_temperature_groups(windows: Sequence[StaticWindow], rule: ThermalOptions) -> bool:
    """Whether the windows (all with a finite temperature) form at least two groups."""
    if len(plateaus(windows, rule.plateau_gap_c)) >= 2:
        return True
    span = np.ptp(temperatures(windows))  # one plateau: it is binned only when it spans a ramp
    if rule.grouping == "plateaus" or span <= rule.temperature_bin_c or (
            rule.grouping == "auto" and span <= rule.plateau_span_c):
        return False
    return len(bins(tuple(windows), rule.temperature_bin_c, reference_known(windows, "auto"),
                    enough=2)) >= 2


def soak_grouping(ws: Sequence[StaticWindow], rule: ThermalOptions) -> str:
    """How a single-orientation soak's windows are grouped: 'plateaus' or 'bins'.

    A soak needs no tumble per group, so its bins are never merged: 'auto'
    bins it when some plateau spans more than ``plateau_span_c``.
    """
    if rule.grouping != "auto":
        return rule.grouping
    parts = plateaus(ws, rule.plateau_gap_c)
    return "bins" if max(np.ptp(temperatures(p)) for p in parts) > rule.plateau_span_c \
        else "plateaus"
