"""Thermal chamber profiles and the sensor's first-order lag behind them.

The chamber air temperature is piecewise linear in time (plateaus, ramps,
and steps as two breakpoints at the same time). The sensor's own temperature
follows it as a first-order system, ``τ·dT_s/dt = T_chamber − T_s``, solved in
closed form on each linear piece, so any sample time can be evaluated on its
own (no time stepping, exact for steps and ramps alike):

    on a piece starting at t_j with chamber slope r:
    T_s(t) = T_ch(t) − r·τ + (T_s(t_j) − T_ch(t_j) + r·τ)·exp(−(t − t_j)/τ)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ChamberProfile", "plateau_profile", "ramp_profile"]


@dataclass(frozen=True)
class ChamberProfile:
    """A piecewise-linear chamber temperature; the sensor starts soaked at ``temps[0]``.

    Parameters
    ----------
    times : array_like, shape (J,)
        Non-decreasing breakpoint times, s (a repeated time is a step).
    temps : array_like, shape (J,)
        Chamber temperature at each breakpoint, °C.
    """

    times: NDArray[np.float64]
    temps: NDArray[np.float64]

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        y = np.asarray(self.temps, dtype=float)
        if t.ndim != 1 or t.shape != y.shape or t.size == 0:
            raise ValueError("times and temps must be 1-D of the same non-zero length")
        if np.any(np.diff(t) < 0):
            raise ValueError("breakpoint times must be non-decreasing")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "temps", y)

    def _piece(self, t: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        j = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.times.size - 1)
        d = np.diff(self.times)
        dy = np.diff(self.temps)
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(d > 0, dy / np.where(d > 0, d, 1.0), 0.0)
        slope = np.append(slope, 0.0)  # constant after the last breakpoint
        return j, slope

    def chamber(self, t: ArrayLike) -> NDArray[np.float64]:
        """Chamber temperature at times ``t``, °C (held before the first breakpoint)."""
        t = np.asarray(t, dtype=float)
        j, slope = self._piece(t)
        dt = np.maximum(t - self.times[j], 0.0)
        return self.temps[j] + slope[j] * dt

    def sensor(self, t: ArrayLike, tau_s: float) -> NDArray[np.float64]:
        """Sensor temperature at times ``t`` for lag time constant ``tau_s``, °C.

        Parameters
        ----------
        t : array_like
            Times, s.
        tau_s : float
            First-order time constant, s; 0 means no lag.

        Returns
        -------
        ndarray
        """
        t = np.asarray(t, dtype=float)
        if tau_s < 0:
            raise ValueError(f"tau_s must be ≥ 0, got {tau_s}")
        if tau_s == 0:
            return self.chamber(t)
        j, slope = self._piece(t)
        # sensor state at each breakpoint, by the closed form over each piece
        x = np.empty(self.times.size)
        x[0] = self.temps[0]
        for i in range(self.times.size - 1):
            d = self.times[i + 1] - self.times[i]
            if d == 0:
                x[i + 1] = x[i]
                continue
            r = slope[i]
            x[i + 1] = self.temps[i + 1] - r * tau_s + (
                x[i] - self.temps[i] + r * tau_s
            ) * np.exp(-d / tau_s)
        dt = np.maximum(t - self.times[j], 0.0)
        u = self.temps[j] + slope[j] * dt
        r = slope[j]
        return u - r * tau_s + (x[j] - self.temps[j] + r * tau_s) * np.exp(-dt / tau_s)

    @property
    def duration_s(self) -> float:
        """Time of the last breakpoint, s."""
        return float(self.times[-1])


def plateau_profile(
    temperatures: ArrayLike, rate_c_per_min: float | None, dwell_s: float
) -> tuple[ChamberProfile, NDArray[np.float64]]:
    """Plateaus at ``temperatures``: ramp (or step) to each, then dwell.

    Parameters
    ----------
    temperatures : array_like
        Plateau temperatures in order, °C. The sensor starts soaked at the first.
    rate_c_per_min : float or None
        Chamber ramp rate between plateaus; None steps instantly.
    dwell_s : float
        Time at each plateau after the chamber reaches it, s.

    Returns
    -------
    profile : ChamberProfile
    arrive : ndarray
        Time the chamber reaches each plateau, s (the dwell starts there).
    """
    temps = np.asarray(temperatures, dtype=float)
    times, vals, arrive = [0.0], [temps[0]], [0.0]
    t = 0.0
    for i, temp in enumerate(temps):
        if i > 0:
            ramp = 0.0 if rate_c_per_min is None else abs(temp - temps[i - 1]) / rate_c_per_min * 60
            t += ramp
            times.append(t)
            vals.append(temp)
            arrive.append(t)
        t += dwell_s
        times.append(t)
        vals.append(temp)
    return ChamberProfile(np.array(times), np.array(vals)), np.array(arrive)


def ramp_profile(t_start_c: float, t_end_c: float, rate_c_per_min: float, lead_s: float = 0.0
                 ) -> ChamberProfile:
    """A linear ramp after ``lead_s`` seconds at ``t_start_c``, then held at ``t_end_c``.

    Parameters
    ----------
    t_start_c, t_end_c : float
        °C.
    rate_c_per_min : float
        Positive ramp rate.
    lead_s : float
        Soak before the ramp starts, s.

    Returns
    -------
    ChamberProfile
    """
    if rate_c_per_min <= 0:
        raise ValueError(f"ramp rate must be positive, got {rate_c_per_min}")
    dur = abs(t_end_c - t_start_c) / rate_c_per_min * 60.0
    return ChamberProfile(
        np.array([0.0, lead_s, lead_s + dur]), np.array([t_start_c, t_start_c, t_end_c])
    )
