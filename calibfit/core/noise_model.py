"""The Allan-variance noise model of a static sensor, and processes that follow it.

IEEE Std 952-1997 (Annex C) and IEEE Std 1293-2018 write the Allan variance
of a sensor at rest as a sum of independent terms, one per noise process::

    σ²(τ) = 3Q²/τ² + N²/τ + (2 ln 2/π)·B² + K²·τ/3 + R²·τ²/2

========  =====================================  ==============  ======================
symbol    process (two-sided PSD of the output)  ADEV slope      units (raw output V)
========  =====================================  ==============  ======================
``Q``     quantisation (white noise of the        −1             raw·s
          output's integral: ``(2πf)²·Q²·T``)
``N``     white noise (``N²``): velocity or       −1/2           raw·√s
          angle random walk
``B``     bias instability (flicker,              0              raw
          ``B²/(2π f)`` below the cut-off)
``K``     rate random walk (``K²/(2πf)²``)        +1/2           raw/√s
``R``     rate ramp (a steady drift)              +1             raw/s
========  =====================================  ==============  ======================

Conventions (IEEE 952/1293): the PSDs are two-sided; ``N`` is the ADEV of
the white part at τ = 1 s (``ADEV = N/√τ``); ``B`` is the flicker floor
divided by ``√(2 ln 2/π) ≈ 0.664`` (the ADEV plateau is ``0.664·B``); ``K``
is read at τ = 3 s (``ADEV = K·√(τ/3)``). A sensor whose samples are rounded
to a step ``q`` has that rounding as white noise (``q²/12`` per sample, in
``N``), not as ``Q``: ``Q`` is the rounding of an *integrated* output.

:class:`FlickerProcess` draws bias-instability noise as a sum of first-order
Gauss–Markov processes with time constants spaced evenly in log time (three
per decade from half a sample period to ``tau_max_s``), each of variance
``B²·Δ/π`` (``Δ`` the log spacing): their PSDs add up to ``B²/(2πf)``
between the two cut-offs. Sampled, the ADEV plateau is within 2 % of
``0.664·B`` from ``τ = 2/f_s`` to ``tau_max_s/100`` (10 % high at one
sample: a sampled flicker has no single plateau there, it depends on the
band's upper edge). It keeps its state, so a long series can be drawn
in chunks. :func:`simulate` draws all five terms at once (the parametric
bootstrap of :mod:`calibfit.windows.noise_terms` and the tests use it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FLICKER_PLATEAU", "TERMS", "FlickerProcess", "NoiseTerms", "allan_variance",
           "avar_basis", "simulate"]

#: The ADEV plateau of bias instability per unit ``B``: ``√(2 ln 2/π)``.
FLICKER_PLATEAU = math.sqrt(2.0 * math.log(2.0) / math.pi)
#: The five terms, in the order of :func:`avar_basis`'s columns.
TERMS = ("quantization", "white", "bias_instability", "random_walk", "ramp")
_PER_DECADE = 3


@dataclass(frozen=True)
class NoiseTerms:
    """The coefficients of the Allan-variance model of one axis (0: absent).

    Attributes
    ----------
    quantization : float
        ``Q``, raw·s.
    white : float
        ``N``, raw·√s.
    bias_instability : float
        ``B``, raw.
    random_walk : float
        ``K``, raw/√s.
    ramp : float
        ``R``, raw/s.
    """

    quantization: float = 0.0
    white: float = 0.0
    bias_instability: float = 0.0
    random_walk: float = 0.0
    ramp: float = 0.0

    def __post_init__(self) -> None:
        for name in TERMS:
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"noise term {name} must be a finite number ≥ 0, got {v!r}")

    def as_array(self) -> NDArray[np.float64]:
        """The five coefficients in :data:`TERMS` order."""
        return np.array([getattr(self, n) for n in TERMS], dtype=float)

    @classmethod
    def from_array(cls, values: ArrayLike) -> NoiseTerms:
        """From five coefficients in :data:`TERMS` order."""
        v = np.asarray(values, dtype=float)
        return cls(**{n: float(x) for n, x in zip(TERMS, v, strict=True)})


def avar_basis(tau: ArrayLike) -> NDArray[np.float64]:
    """The model's columns at ``tau``: σ²(τ) = basis @ [Q², N², B², K², R²].

    Parameters
    ----------
    tau : array_like, shape (m,)
        Averaging times, s (> 0).

    Returns
    -------
    ndarray, shape (m, 5)
    """
    t = np.asarray(tau, dtype=float)
    return np.stack([3.0 / t**2, 1.0 / t, np.full_like(t, FLICKER_PLATEAU**2), t / 3.0,
                     t**2 / 2.0], axis=-1)


def allan_variance(terms: NoiseTerms, tau: ArrayLike) -> NDArray[np.float64]:
    """σ²(τ) of the model (IEEE 952 Annex C), raw units².

    Parameters
    ----------
    terms : NoiseTerms
    tau : array_like
        Averaging times, s.

    Returns
    -------
    ndarray
    """
    return avar_basis(tau) @ terms.as_array() ** 2


class FlickerProcess:
    """Bias-instability (flicker) noise on ``k`` axes, drawn chunk by chunk.

    Parameters
    ----------
    b : array_like, shape (k,)
        ``B`` per axis, raw units (0: none on that axis).
    rate_hz : float
        Sample rate.
    tau_max_s : float
        Longest time constant, s: the flicker band's low-frequency edge
        ``1/(2π·tau_max_s)``. The plateau holds to ``tau_max_s/100``.
    rng : numpy.random.Generator
        Draws the initial state (stationary) and every step.
    """

    def __init__(self, b: ArrayLike, rate_hz: float, tau_max_s: float,
                 rng: np.random.Generator) -> None:
        self.b = np.atleast_1d(np.asarray(b, dtype=float))
        dt = 1.0 / float(rate_hz)
        if not tau_max_s > 10.0 * dt:
            raise ValueError(f"tau_max_s must exceed 10 sample periods, got {tau_max_s!r}")
        k = math.ceil(math.log10(tau_max_s / (0.5 * dt)) * _PER_DECADE) + 1
        self.tau = np.geomspace(0.5 * dt, tau_max_s, k)
        delta = math.log(self.tau[1] / self.tau[0])
        self.phi = np.exp(-dt / self.tau)  # (k,)
        self.sd = np.tile(math.sqrt(delta / math.pi) * self.b, (k, 1))  # (k, axes): σ_i per axis
        self.rng = rng
        self.state = rng.standard_normal(self.sd.shape) * self.sd  # stationary start

    def draw(self, n: int) -> NDArray[np.float64]:
        """The next ``n`` samples, shape (n, axes)."""
        from scipy.signal import lfilter  # heavy: only when flicker is simulated

        out = np.zeros((n, self.b.size))
        if n == 0 or not np.any(self.b > 0):
            return out
        for i, phi in enumerate(self.phi):
            e = self.rng.standard_normal((n, self.b.size)) * (self.sd[i] * math.sqrt(1 - phi**2))
            y, _ = lfilter([1.0], [1.0, -phi], e, axis=0, zi=(phi * self.state[i])[None, :])
            self.state[i] = y[-1]
            out += y
        return out


def simulate(terms: NoiseTerms, n: int, rate_hz: float, rng: np.random.Generator,
             tau_max_s: float | None = None) -> NDArray[np.float64]:
    """``n`` samples of one axis following the model (zero mean apart from the walk and ramp).

    Parameters
    ----------
    terms : NoiseTerms
    n : int
    rate_hz : float
    rng : numpy.random.Generator
    tau_max_s : float, optional
        The flicker band's longest time constant (default 100 × the series' length).

    Returns
    -------
    ndarray, shape (n,)
    """
    dt = 1.0 / rate_hz
    x = rng.standard_normal(n) * (terms.white / math.sqrt(dt))
    if terms.quantization > 0:  # white noise of the integral: its differences, per second
        phase = rng.standard_normal(n + 1) * terms.quantization
        x += np.diff(phase) / dt
    if terms.bias_instability > 0:
        fp = FlickerProcess([terms.bias_instability], rate_hz,
                            tau_max_s if tau_max_s is not None else 100.0 * n * dt, rng)
        x += fp.draw(n)[:, 0]
    if terms.random_walk > 0:
        x += np.cumsum(rng.standard_normal(n)) * (terms.random_walk * math.sqrt(dt))
    if terms.ramp > 0:
        x += terms.ramp * dt * np.arange(n)
    return x
