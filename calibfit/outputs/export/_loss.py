"""How much a lossy export loses, computed once for every format.

Each lossy format module implements its target's own correction equation,
``correct(params, x, temperature_c)``, on the numbers parsed back from the
text it wrote. The loss is the worst difference, in mg, between that and
calibfit's model over every orientation with ``|A| = 1 g`` and every
temperature of the fitted range (25 °C when the file has none):

    loss = max over T, over unit u, of | correct(x(V), T) − A |,
    A = g·u,  V = model.inverse(A, T).

Directions are a Fibonacci lattice on the sphere (deterministic); the error
is affine in ``A`` at each temperature, so 2000 points find its maximum to
about 0.1 %.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.outputs.export._common import MG

__all__ = ["Loss", "compute_loss", "loss_temperatures", "sphere_directions"]

#: Standard gravity, the |A| of every test orientation.
G0: Final = 9.80665


@dataclass(frozen=True)
class Loss:
    """The worst calibrated-output difference of an export.

    Parameters
    ----------
    worst_mg : float
        Maximum of ``|A_target − A_model|`` in mg.
    temperature_c : float
        Where the worst case sits.
    direction : tuple of float
        Unit specific-force direction of the worst case.
    temperatures_c : tuple of float
        ``(low, high)`` of the temperatures searched.
    dropped : tuple of str
        Model terms the format cannot hold (``NAME.k``, non-zero ones only).
    reference_mg : float
        The worst difference at 25 °C alone (what misalignment and any other
        temperature-independent loss cost; the rest is thermal).
    """

    worst_mg: float
    temperature_c: float
    direction: tuple[float, float, float]
    temperatures_c: tuple[float, float]
    dropped: tuple[str, ...]
    reference_mg: float

    def summary(self) -> str:
        """One line for stderr and file headers."""
        lo, hi = self.temperatures_c
        where = f"{lo:g} °C" if lo == hi else f"{lo:g} to {hi:g} °C"
        d = ", ".join(f"{c:+.3f}" for c in self.direction)
        dropped = ", ".join(self.dropped) if self.dropped else "none"
        return (
            f"worst difference from the calibfit model {self.worst_mg:.4g} mg over all 1 g "
            f"orientations at {where} (at {self.temperature_c:g} °C, direction [{d}]), "
            f"{self.reference_mg:.4g} mg at 25 °C; "
            f"dropped terms: {dropped}"
        )


def sphere_directions(n: int = 2000) -> NDArray[np.float64]:
    """``n`` unit vectors spread evenly on the sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def loss_temperatures(cal: Calibration, n: int = 25) -> NDArray[np.float64]:
    """The temperatures the loss is searched over: the fitted range, or 25 °C."""
    if cal.valid_temperature_c is None:
        return np.array([model.REFERENCE_TEMPERATURE_C])
    lo, hi = cal.valid_temperature_c
    if lo == hi:
        return np.array([lo])
    return np.linspace(lo, hi, n)


def compute_loss(
    cal: Calibration,
    correct: Callable[[NDArray[np.float64], float], NDArray[np.float64]],
    dropped: tuple[str, ...] = (),
    n_directions: int = 2000,
) -> Loss:
    """Worst difference between a target's correction and calibfit's model.

    Parameters
    ----------
    cal : Calibration
    correct : callable
        ``correct(raw, temperature_c) -> accel``: the target's equation applied
        to calibfit raw output ``raw`` (N, 3); it does its own conversion to
        the target's input units.
    dropped : tuple of str
        Names of the terms the format cannot hold.
    n_directions : int

    Returns
    -------
    Loss
    """
    dirs = sphere_directions(n_directions)
    accel = G0 * dirs

    def errors(t: float) -> NDArray[np.float64]:
        raw = model.inverse(accel, cal.terms, t, cal.b_d)
        return np.linalg.norm(correct(raw, t) - accel, axis=1) / MG

    temps = loss_temperatures(cal)
    worst, worst_t, worst_d = -1.0, float(temps[0]), dirs[0]
    for t in temps:
        err = errors(float(t))
        i = int(np.argmax(err))
        if err[i] > worst:
            worst, worst_t, worst_d = float(err[i]), float(t), dirs[i]
    return Loss(
        worst_mg=worst,
        temperature_c=worst_t,
        direction=(float(worst_d[0]), float(worst_d[1]), float(worst_d[2])),
        temperatures_c=(float(temps[0]), float(temps[-1])),
        dropped=tuple(dropped),
        reference_mg=float(np.max(errors(model.REFERENCE_TEMPERATURE_C))),
    )


def nonzero_terms(cal: Calibration, rows: range | list[int], ks: range | list[int]) -> list[str]:
    """``NAME.k`` of the non-zero terms among the given coefficient rows and powers."""
    return [f"{model.COEFF_NAMES[i]}.{k}" for i in rows for k in ks if cal.terms[i, k] != 0]


def offset_scale_dropped(cal: Calibration) -> tuple[str, ...]:
    """Terms an offset-and-diagonal-scale format (PX4, ArduPilot) cannot hold.

    Every misalignment term, and the temperature terms of the scale factors
    (their thermal compensation is offsets only).
    """
    return tuple(
        nonzero_terms(cal, range(6), range(4)) + nonzero_terms(cal, range(6, 9), range(1, 4))
    )
