"""How much a lossy export loses, computed once for every format.

Each lossy format module parses back the text it wrote and applies its
target firmware's own code path to those numbers
(:mod:`calibfit.core.firmware`: thresholds, clipping, enable flags, id
matching, the republish rule). The loss is the worst difference between that
and calibfit's model over every direction of a test vector of the sensor's
magnitude (:class:`Probe`: 1 g for the accelerometer, 1 rad/s for the
gyroscope, the local field for the magnetometer) and every temperature of
the fitted range (25 °C when the file has none):

    loss = max over T, over unit u, (over held temperatures τ), of | firmware(x(V), T) − A |,
    A = magnitude·u,  V = model.inverse(A, T).

Directions are a Fibonacci lattice on the sphere (deterministic); the error
is affine in ``A`` at each temperature, so 2000 points find its maximum to
about 0.1 % (and the maximum over the ball ``|A| ≤ magnitude`` is on the
sphere). A firmware correction may return several candidates per sample
(shape ``(K, N, 3)``, e.g. PX4's offsets held at any temperature within 1 °C
of the current one); the loss takes the worst.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.outputs.export._common import MG, sensor_of

__all__ = ["PROBES", "Correct", "Loss", "Probe", "compute_loss", "loss_temperatures", "probe_for",
           "sphere_directions"]

#: Standard gravity, the |A| of every accelerometer test orientation.
G0: Final = 9.80665
#: The field magnitude a magnetometer loss uses when the file names none, µT.
FIELD_UT_DEFAULT: Final = 50.0


@dataclass(frozen=True)
class Probe:
    """What a loss is measured over, and in which unit it is reported.

    Attributes
    ----------
    magnitude : float
        ``|A|`` of the test vectors, in the calibration's output units.
    unit : str
        Unit of the reported loss (``'mg'``, ``'deg/s'``, ``'uT'``).
    unit_scale : float
        One ``unit`` in output units.
    described : str
        The test vectors, for the summary (``'all 1 g orientations'``).
    """

    magnitude: float
    unit: str
    unit_scale: float
    described: str


#: The probe of each sensor type (the magnetometer's magnitude is refined by :func:`probe_for`).
PROBES: Final = {
    "accelerometer": Probe(G0, "mg", MG, "all 1 g orientations"),
    "gyroscope": Probe(1.0, "deg/s", math.pi / 180.0, "every direction of a 1 rad/s rate"),
    "magnetometer": Probe(FIELD_UT_DEFAULT, "uT", 1.0,
                          f"every direction of a {FIELD_UT_DEFAULT:g} uT field"),
}


def probe_for(cal: Calibration) -> Probe:
    """The probe of ``cal``'s sensor; a magnetometer uses ``fit.field_ut`` when present."""
    sensor = sensor_of(cal)
    p = PROBES[sensor]
    if sensor == "magnetometer":
        f = cal.fit.get("field_ut")
        if isinstance(f, (int, float)) and math.isfinite(f) and f > 0:
            return Probe(float(f), "uT", 1.0, f"every direction of a {float(f):g} uT field")
    return p


@dataclass(frozen=True)
class Loss:
    """The worst calibrated-output difference of an export.

    Parameters
    ----------
    worst : float
        Maximum of ``|A_target − A_model|`` in ``unit``.
    temperature_c : float
        Where the worst case sits.
    direction : tuple of float
        Unit direction of the worst case.
    temperatures_c : tuple of float
        ``(low, high)`` of the temperatures searched.
    dropped : tuple of str
        Model terms the format cannot hold (``NAME.k``, non-zero ones only).
    reference : float
        The worst difference at 25 °C alone.
    unit : str
        ``'mg'`` (accelerometer), ``'deg/s'``, ``'uT'``.
    described : str
        The test vectors.
    scenarios : tuple of (str, float)
        The loss if a stated condition on the vehicle held (``'TC_A_ENABLE is
        already 1'``), same unit; the stated loss assumes the firmware's
        defaults for every parameter the file does not write.
    """

    worst: float
    temperature_c: float
    direction: tuple[float, float, float]
    temperatures_c: tuple[float, float]
    dropped: tuple[str, ...]
    reference: float
    unit: str = "mg"
    described: str = PROBES["accelerometer"].described
    scenarios: tuple[tuple[str, float], ...] = field(default_factory=tuple)

    @property
    def worst_mg(self) -> float:
        """:attr:`worst` of an accelerometer loss, mg."""
        return self._mg(self.worst)

    @property
    def reference_mg(self) -> float:
        """:attr:`reference` of an accelerometer loss, mg."""
        return self._mg(self.reference)

    def _mg(self, v: float) -> float:
        if self.unit != "mg":
            raise AttributeError(f"this loss is in {self.unit}, not mg")
        return v

    def summary(self) -> str:
        """One line for stderr and file headers."""
        lo, hi = self.temperatures_c
        where = f"{lo:g} °C" if lo == hi else f"{lo:g} to {hi:g} °C"
        d = ", ".join(f"{c:+.3f}" for c in self.direction)
        dropped = ", ".join(self.dropped) if self.dropped else "none"
        line = (
            f"worst difference from the calibfit model {self.worst:.4g} {self.unit} over "
            f"{self.described} at {where} (at {self.temperature_c:g} °C, direction [{d}]), "
            f"{self.reference:.4g} {self.unit} at 25 °C; dropped terms: {dropped}"
        )
        for label, value in self.scenarios:
            line += f"; if {label}: {value:.4g} {self.unit}"
        return line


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


Correct = Callable[[NDArray[np.float64], float], NDArray[np.float64]]


def _worst(cal: Calibration, correct: Correct, probe: Probe, dirs: NDArray[np.float64],
           temps: NDArray[np.float64]) -> tuple[float, float, NDArray[np.float64], float]:
    vec = probe.magnitude * dirs

    def errors(t: float) -> NDArray[np.float64]:
        raw = model.inverse(vec, cal.terms, t, cal.b_d)
        out = np.asarray(correct(raw, t), dtype=float)
        err = np.linalg.norm(out - vec, axis=-1) / probe.unit_scale
        return err.max(axis=0) if err.ndim == 2 else err

    worst, worst_t, worst_d = -1.0, float(temps[0]), dirs[0]
    for t in temps:
        err = errors(float(t))
        i = int(np.argmax(err))
        if err[i] > worst:
            worst, worst_t, worst_d = float(err[i]), float(t), dirs[i]
    return worst, worst_t, worst_d, float(np.max(errors(model.REFERENCE_TEMPERATURE_C)))


def compute_loss(
    cal: Calibration,
    correct: Correct,
    dropped: tuple[str, ...] = (),
    n_directions: int = 2000,
    *,
    probe: Probe | None = None,
    scenarios: Sequence[tuple[str, Correct]] = (),
) -> Loss:
    """Worst difference between a target's correction and calibfit's model.

    Parameters
    ----------
    cal : Calibration
    correct : callable
        ``correct(raw, temperature_c) -> output``: the target's code path
        applied to calibfit raw output ``raw`` (N, 3); it does its own
        conversion to the target's units and back. It may return (K, N, 3):
        K candidate outputs per sample, the worst counts.
    dropped : tuple of str
        Names of the terms the format cannot hold.
    n_directions : int
    probe : Probe, optional
        Default :func:`probe_for` ``cal``.
    scenarios : sequence of (label, correct)
        Other vehicle states to state the loss for.

    Returns
    -------
    Loss
    """
    probe = probe or probe_for(cal)
    dirs = sphere_directions(n_directions)
    temps = loss_temperatures(cal)
    worst, worst_t, worst_d, ref = _worst(cal, correct, probe, dirs, temps)
    extra = tuple((label, _worst(cal, fn, probe, dirs, temps)[0]) for label, fn in scenarios)
    return Loss(
        worst=worst,
        temperature_c=worst_t,
        direction=(float(worst_d[0]), float(worst_d[1]), float(worst_d[2])),
        temperatures_c=(float(temps[0]), float(temps[-1])),
        dropped=tuple(dropped),
        reference=ref,
        unit=probe.unit,
        described=probe.described,
        scenarios=extra,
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


def offset_only_dropped(cal: Calibration, k: float) -> tuple[str, ...]:
    """Terms an offsets-only format (PX4 and ArduPilot gyroscopes) cannot hold.

    Every misalignment term, every scale temperature term, and ``S_a.0``
    where the scale ``−k/S`` is not exactly 1.
    """
    s0 = [f"{model.COEFF_NAMES[i]}.0" for i in range(6, 9) if -k / cal.terms[i, 0] != 1.0]
    return tuple(nonzero_terms(cal, range(6), range(4)) + s0
                 + nonzero_terms(cal, range(6, 9), range(1, 4)))


def matrix_dropped(cal: Calibration, matrix: NDArray[np.float64], kept: NDArray[np.float64],
                   what: str) -> tuple[str, ...]:
    """Every temperature term, and ``what`` when ``kept`` (what a format holds) ≠ ``matrix``."""
    out = nonzero_terms(cal, range(12), range(1, 4))
    if np.any(np.asarray(kept, dtype=float) != np.asarray(matrix, dtype=float)):
        out.append(what)
    return tuple(out)


def soft_iron(cal: Calibration, k: float, t: float) -> tuple[NDArray[np.float64], ...]:
    """A magnetometer file's correction at ``t`` in driver units: ``(C, sym(C), B/k)``.

    ``C = M·diag(−k/S)`` is the matrix the firmware would need; PX4's and
    ArduPilot's compass parameters hold only its symmetric part (diagonal and
    off-diagonal soft iron) and the offsets ``B/k``.
    """
    M, S, B = model.unpack(cal.values_at(t))
    C = M @ np.diag(-k / S)
    return C, (C + C.T) / 2, B / k


def compass_soft_iron(cal: Calibration, k: float, t: float
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(sym(C), B/k)`` of :func:`soft_iron` for a compass parameter file, checked.

    Raises
    ------
    CalibfitError
        A diagonal soft-iron term that would not be positive (PX4's and
        ArduPilot's compass scales must be).
    """
    _, sym, b = soft_iron(cal, k, t)
    if np.any(np.diag(sym) <= 0):
        raise CalibfitError("a diagonal soft-iron term would not be positive: the sign of "
                            "--nominal-scale or of a driver axis disagrees with S", field="S")
    return sym, b


def soft_iron_dropped(cal: Calibration, k: float, t: float) -> tuple[str, ...]:
    """What a symmetric soft-iron matrix cannot hold of the file (:func:`matrix_dropped`)."""
    C, sym, _ = soft_iron(cal, k, t)
    w = float(np.linalg.norm(C - sym))
    return matrix_dropped(cal, C, sym, f"antisymmetric part of M·diag(-k/S) (norm {w:.3g})")
