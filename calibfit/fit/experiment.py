"""What a procedure will tell, before anything is recorded: the Cramér–Rao bound of a plan.

A planned procedure (:class:`Experiment`) is a pose table (the up-direction
of each pose in the platform frame, as a contract ``reference`` row), the
averaging time of each pose (its hold less the fit's trim), whether the fit
will know the orientations (a rig) or only the field's magnitude (hand
placement), and, for a thermal plan, the chamber plateaus. The sensor is
described by its nominal scale and its noise (:class:`NoiseModel`).

The information is that of the window-mean model of :mod:`calibfit.fit.fisher`
at the nominal coefficients (``M = I``, ``S = sign·scale``, ``B = 0``), with
each window mean's variance the Allan variance at the hold's averaging time
``t``: ``N²/t`` of white noise (``N`` in raw·√s, ``ADEV(τ) = N/√τ``), plus
``(2 ln 2/π)·B²`` of bias instability (flicker, ``B`` in raw units; the
Allan deviation's plateau is ``0.664·B``), plus ``K²·t/3`` of a bias random
walk ``K`` (raw/√s): half the expected squared difference of two adjacent
window means, which is what the fit's common bias leaves of each. Within a
hold the fit's batch means see only the white part; flicker and walk are
excess the fit does not weight for (docs/planning.md).
A thermal plan repeats the same tumble at every plateau, so its information
over the 48 terms is the Kronecker product of the tumble's information and
the moment matrix of ``[1, ΔT, ΔT², ΔT³]`` over the plateaus.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.gravity import MG, STANDARD_GRAVITY
from calibfit.fit.fisher import FREE_KNOWN, FREE_UNKNOWN, fisher

__all__ = [
    "DT_SCALE_C",
    "Experiment",
    "NoiseModel",
    "Prediction",
    "nominal_values",
    "predict",
    "thermal_gain",
    "to_target_units",
    "tumble_information",
]

_F = NDArray[np.float64]
#: ΔT is scaled by this inside the thermal moment matrix (its cubic spans 10⁵ otherwise).
DT_SCALE_C = 60.0
#: The unit of each family's target: S relative (ppm), B in mg, M in mrad.
TARGET_UNITS = {"S": "ppm", "B": "mg", "M": "mrad"}


@dataclass(frozen=True)
class NoiseModel:
    """The noise of one triad, per axis, in raw units.

    Attributes
    ----------
    white : ndarray, shape (3,)
        White-noise coefficient ``N``, raw·√s (``ADEV(τ) = N/√τ``).
    random_walk : ndarray, shape (3,)
        Bias random walk ``K``, raw/√s (zeros: none).
    floor_tau_s : float or None
        The averaging time at which the Allan deviation stops falling (the
        bias-instability minimum); a longer hold buys nothing.
    flicker : ndarray, shape (3,)
        Bias instability ``B``, raw units (zeros: none).
    """

    white: _F
    random_walk: _F
    floor_tau_s: float | None = None
    flicker: _F = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        w = np.broadcast_to(np.asarray(self.white, dtype=float), (3,)).copy()
        k = np.broadcast_to(np.asarray(self.random_walk, dtype=float), (3,)).copy()
        if not (np.all(np.isfinite(w)) and np.all(w > 0)):
            raise ValueError(f"white noise must be positive and finite, got {w.tolist()}")
        if not (np.all(np.isfinite(k)) and np.all(k >= 0)):
            raise ValueError(f"random walk must be ≥ 0 and finite, got {k.tolist()}")
        b = np.broadcast_to(np.asarray(self.flicker, dtype=float), (3,)).copy()
        if not (np.all(np.isfinite(b)) and np.all(b >= 0)):
            raise ValueError(f"bias instability must be ≥ 0 and finite, got {b.tolist()}")
        object.__setattr__(self, "white", w)
        object.__setattr__(self, "random_walk", k)
        object.__setattr__(self, "flicker", b)

    def mean_var(self, seconds: _F) -> _F:
        """Variance of a window mean per axis, (P, 3): the Allan variance at each time (P,)."""
        t = np.asarray(seconds, dtype=float)[:, None]
        flicker = 2 * np.log(2) / np.pi * self.flicker**2
        return self.white**2 / t + flicker + self.random_walk**2 * t / 3.0


@dataclass(frozen=True)
class Experiment:
    """A planned procedure as the fit will see it.

    Attributes
    ----------
    directions : ndarray, shape (P, 3)
        Unit up-direction of each pose, platform frame (a ``reference`` row).
    averaging_s : ndarray, shape (P,)
        Seconds of each hold the fit averages (the hold less its trim).
    known : bool
        Known orientation (a rig, 12 coefficients) or unknown (9, gauge fixed).
    plateaus_c : tuple of float
        Chamber plateaus, °C; empty for a constant-temperature tumble.
    """

    directions: _F
    averaging_s: _F
    known: bool
    plateaus_c: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        d = np.atleast_2d(np.asarray(self.directions, dtype=float))
        a = np.asarray(self.averaging_s, dtype=float).reshape(-1)
        if d.shape[1] != 3 or d.shape[0] != a.shape[0]:
            raise ValueError(f"directions (P, 3) and averaging_s (P,) differ: {d.shape}, {a.shape}")
        if not np.all(a > 0):
            raise ValueError("every pose needs a positive averaging time")
        object.__setattr__(self, "directions", d / np.linalg.norm(d, axis=1, keepdims=True))
        object.__setattr__(self, "averaging_s", a)
        object.__setattr__(self, "plateaus_c", tuple(float(t) for t in self.plateaus_c))

    @property
    def free(self) -> tuple[int, ...]:
        """Indices of the fitted coefficients among the 12."""
        return FREE_KNOWN if self.known else FREE_UNKNOWN


def nominal_values(scale: float, sign: float = -1.0) -> _F:
    """The 12 values a plan is evaluated at: ``M = I``, ``S = sign·scale``, ``B = 0``."""
    return model.pack(np.eye(3), np.full(3, sign * abs(scale)), np.zeros(3))


def tumble_information(exp: Experiment, noise: NoiseModel, scale: float,
                       g: float = STANDARD_GRAVITY) -> _F:
    """Fisher information of one tumble of ``exp`` about the 12 coefficient values.

    Parameters
    ----------
    exp : Experiment
    noise : NoiseModel
    scale : float
        Nominal ``|S|``, raw units per m/s².
    g : float
        Local gravity, m/s².

    Returns
    -------
    ndarray, shape (12, 12)
        Gauge-fixed rows and columns are zero for unknown orientation.
    """
    values = nominal_values(scale)
    u = g * exp.directions
    covs = np.zeros((u.shape[0], 3, 3))
    covs[:, [0, 1, 2], [0, 1, 2]] = noise.mean_var(exp.averaging_s)
    if exp.known:
        return fisher(values, np.zeros_like(u), covs, g_ref=u)
    means = -values[6:9] * u  # V = B_D + B − S∘(M⁻¹·g·u) at M = I, B = 0
    return fisher(values, means, covs, b_d=np.zeros(3))


def _moments(plateaus_c: Sequence[float]) -> _F:
    x = (np.asarray(plateaus_c, dtype=float) - model.REFERENCE_TEMPERATURE_C) / DT_SCALE_C
    t = np.vander(x, 4, increasing=True)
    return t.T @ t


def thermal_gain(plateaus_c: Sequence[float], temps_c: Sequence[float]) -> _F:
    """``tᵀ·(Σ_k t_k t_kᵀ)⁻¹·t`` at each temperature: var C(T) over one plateau's var C.

    With equal tumbles at every plateau, a coefficient's variance at ``T`` is
    its one-tumble variance times this gain (Kiefer–Wolfowitz: at best 4/K
    over the range for K plateaus, reached by the four Lobatto points).
    """
    minv = np.linalg.inv(_moments(plateaus_c))
    x = (np.asarray(temps_c, dtype=float) - model.REFERENCE_TEMPERATURE_C) / DT_SCALE_C
    t = np.vander(x, 4, increasing=True)
    return np.einsum("ti,ij,tj->t", t, minv, t)


@dataclass(frozen=True)
class Prediction:
    """The predicted standard deviation of every term a plan's fit will report.

    Attributes
    ----------
    names : tuple of str
        ``NAME.k`` of each term (k = 0 only for a constant plan).
    std : ndarray
        Raw units (S, B) or dimensionless (M), as the coefficient file.
    covariance : ndarray
        Over the free terms in ``names`` order (gauge terms have zero rows).
    curve_max : dict of str to float
        Thermal plans: the largest std of ``C(T)`` over the plateaus' range.
    """

    names: tuple[str, ...]
    std: _F
    covariance: _F
    curve_max: dict[str, float]

    def by_name(self) -> dict[str, float]:
        """``NAME.k`` → std."""
        return dict(zip(self.names, (float(s) for s in self.std), strict=True))


def predict(exp: Experiment, noise: NoiseModel, scale: float,
            g: float = STANDARD_GRAVITY) -> Prediction:
    """The Cramér–Rao bound of the plan: the std the fit will report, per term.

    Raises
    ------
    ValueError
        The plan cannot determine every fitted coefficient, or a thermal plan
        has fewer than 4 plateaus.
    """
    F = tumble_information(exp, noise, scale, g)
    free = list(exp.free)
    D = np.abs(nominal_values(scale)) + 0.0
    D[0:6], D[9:12] = 1.0, scale * g
    Fs = F[np.ix_(free, free)] * np.outer(D[free], D[free])
    ev = np.linalg.eigvalsh(Fs)
    if ev[0] <= 1e-10 * ev[-1]:
        raise ValueError("the poses cannot determine every coefficient (directions all in "
                         "one plane, or an axis never loaded)")
    cov_free = np.linalg.inv(Fs) * np.outer(D[free], D[free])
    cov12 = np.zeros((12, 12))
    cov12[np.ix_(free, free)] = cov_free
    if not exp.plateaus_c:
        names = tuple(f"{n}.0" for n in model.COEFF_NAMES)
        return Prediction(names, np.sqrt(np.diag(cov12)), cov12, {})
    if len(set(exp.plateaus_c)) < 4:
        raise ValueError(f"a cubic in ΔT needs at least 4 plateaus, got {len(exp.plateaus_c)}")
    minv = np.linalg.inv(_moments(exp.plateaus_c))
    scale_k = DT_SCALE_C ** -np.arange(4.0)
    cov_t = minv * np.outer(scale_k, scale_k)
    cov = np.kron(cov12, cov_t)
    names = tuple(f"{n}.{k}" for n in model.COEFF_NAMES for k in range(4))
    lo, hi = min(exp.plateaus_c), max(exp.plateaus_c)
    gain = float(thermal_gain(exp.plateaus_c, np.linspace(lo, hi, 251)).max())
    curve = {n: float(np.sqrt(cov12[i, i] * gain)) for i, n in enumerate(model.COEFF_NAMES)}
    return Prediction(names, np.sqrt(np.diag(cov)), cov, curve)


def to_target_units(name: str, std: float, scale: float) -> float:
    """A coefficient's std in its family's target unit: S ppm of ``scale``, B mg, M mrad."""
    family = name[0]
    if family == "S":
        return std / scale * 1e6
    if family == "B":
        return std / (scale * MG)
    return std * 1e3
