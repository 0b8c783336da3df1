"""From true specific force to the raw numbers a logger records.

    raw = model.inverse(f, truth.terms, T, B_D) + white noise + bias random walk
          + bias instability (flicker, off by default)
    then quantized to ``lsb`` and clipped at ``B_D ± full_scale``.

Noise is added in raw units: axis j has white noise of standard deviation
``σ_j = n_j·√(f_s/2)·|S_j(25 °C)|`` (``n_j`` the noise density in m/s²/√Hz,
one-sided, over the Nyquist band) and a bias random walk of
``K·|S_j(25 °C)|`` per √s, and, when asked, a bias instability of ``B·|S_j(25 °C)|``
(flicker noise, :class:`calibfit.core.noise_model.FlickerProcess`: its ADEV
plateau is ``0.664·B``). :class:`RawRenderer` keeps the random-walk and
flicker states, so a long recording can be rendered chunk by chunk.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.noise_model import FlickerProcess
from data_synth.truth import MG

__all__ = ["RawRenderer", "noise_terms_raw", "white_sigma_raw"]


def white_sigma_raw(
    truth: Calibration, noise_density_mg: ArrayLike, rate_hz: float
) -> NDArray[np.float64]:
    """Per-sample white-noise standard deviation in raw units, per axis.

    Parameters
    ----------
    truth : Calibration
    noise_density_mg : float or array_like of 3
        mg/√Hz (one-sided).
    rate_hz : float

    Returns
    -------
    ndarray, shape (3,)
    """
    nd = np.broadcast_to(np.asarray(noise_density_mg, dtype=float), 3) * MG
    return nd * np.sqrt(rate_hz / 2.0) * np.abs(truth.terms[6:9, 0])


def noise_terms_raw(truth: Calibration, opts: Mapping[str, Any], sigma_raw: NDArray[np.float64],
                    rate_hz: float) -> dict[str, list[float]]:
    """The true Allan-model terms per axis, raw units, named as ``calibfit noise`` reports them.

    White noise includes the rounding to ``lsb`` (white per sample, in
    ``sigma_raw``); bias random walk and instability scale with ``|S_j(25 °C)|``.
    """
    s = np.abs(truth.terms[6:9, 0]) * MG
    return {"white_raw_sqrt_s": (np.asarray(sigma_raw) / np.sqrt(rate_hz)).tolist(),
            "bias_instability_raw": (float(opts["bias_instability_mg"]) * s).tolist(),
            "random_walk_raw_per_sqrt_s": (float(opts["bias_rw_mg"]) * s).tolist()}


@dataclass
class RawRenderer:
    """Turns specific force into raw samples; holds the bias random-walk state.

    Parameters
    ----------
    truth : Calibration
    rng : numpy.random.Generator
        The noise stream.
    rate_hz : float
    sigma_white : ndarray, shape (3,)
        White noise per sample, raw units.
    bias_rw_mg : float
        Bias random walk, mg/√s (0: none).
    lsb : float or None
        Quantization step in raw units; None: no quantization.
    full_scale : float or None
        Clip at ``B_D ± full_scale`` (raw units); None: no saturation.
    bias_instability_mg : float
        Bias instability ``B``, mg (0: none); its ADEV plateau is ``0.664·B``.
    bias_instability_tau_s : float
        Longest time constant of the flicker, s (the plateau holds to a
        hundredth of it).
    """

    truth: Calibration
    rng: np.random.Generator
    rate_hz: float
    sigma_white: NDArray[np.float64]
    bias_rw_mg: float = 0.0
    lsb: float | None = 1.0
    full_scale: float | None = None
    bias_instability_mg: float = 0.0
    bias_instability_tau_s: float = 1e5
    _walk: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    _flicker: FlickerProcess | None = None

    @property
    def sigma_raw(self) -> NDArray[np.float64]:
        """Effective white noise per sample: white noise and quantization, ``√(σ² + q²/12)``."""
        q2 = 0.0 if self.lsb is None else self.lsb**2 / 12.0
        return np.sqrt(np.asarray(self.sigma_white) ** 2 + q2)

    def render(
        self, f: NDArray[np.float64], temperature_c: ArrayLike | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Raw samples for specific force ``f`` at true sensor temperatures.

        Parameters
        ----------
        f : ndarray, shape (n, 3)
            Specific force in the truth's platform frame, m/s².
        temperature_c : float, ndarray of shape (n,), or None
            True sensor temperature (None: 25 °C).

        Returns
        -------
        raw : ndarray, shape (n, 3)
            Quantized and clipped.
        clean : ndarray, shape (n, 3)
            The noiseless ``model.inverse`` output (before bias walk, noise,
            quantization and clipping).
        """
        clean = model.inverse(f, self.truth.terms, temperature_c, self.truth.b_d)
        n = f.shape[0]
        noise = self.rng.standard_normal((n, 3)) * self.sigma_white
        if self.bias_rw_mg > 0:
            step = self.bias_rw_mg * MG * np.abs(self.truth.terms[6:9, 0]) / np.sqrt(self.rate_hz)
            walk = self._walk + np.cumsum(self.rng.standard_normal((n, 3)) * step, axis=0)
            self._walk = walk[-1].copy()
            noise += walk
        if self.bias_instability_mg > 0:
            if self._flicker is None:
                b = self.bias_instability_mg * MG * np.abs(self.truth.terms[6:9, 0])
                self._flicker = FlickerProcess(b, self.rate_hz, self.bias_instability_tau_s,
                                               self.rng)
            noise += self._flicker.draw(n)
        raw = clean + noise
        if self.lsb is not None:
            raw = np.round(raw / self.lsb) * self.lsb
        if self.full_scale is not None:
            bd = self.truth.b_d
            raw = np.clip(raw, bd - self.full_scale, bd + self.full_scale)
        return raw, clean
