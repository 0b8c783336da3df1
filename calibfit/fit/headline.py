"""The residuals a fit reports: the final model on every window it fitted.

A thermal fit passes through intermediate models (the stage-1 tumble fits of
each temperature group, the soak polynomial); their residuals say how well
*they* fit, not how well the coefficients written to the file do. On a ramp,
for instance, the stage-1 bins treat every window as at the bin's mean
temperature and misfit by more than 1 mg where the joint model that is kept
fits to the noise. The headline ``fit.norm_residual_mg_rms`` (the summary
line, the report's card) is therefore computed here from the final terms, at
each window's own mean temperature:

    r_w = |A(V̄_w, T_w)| − g_local,   in mg,

with the noise it would have under a perfect calibration,
``σ_w = √(uᵀ·K·Σ_w·Kᵀ·u)`` (``u`` the direction of ``A``, ``Σ_w`` the window
mean's covariance). For a *relative* calibration (a soak-only fit with
nominal M and S, :mod:`calibfit.fit.soak`) the absolute level is not
calibrated, and ``r_w`` is taken about the mean ``|A|`` of its recording.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.gravity import MG
from calibfit.core.stats import chi2_sf
from calibfit.fit.orientation import by_recording
from calibfit.windows.static import StaticWindow

__all__ = ["FinalResiduals", "final_residuals", "soak_warnings"]


@dataclass(frozen=True)
class FinalResiduals:
    """Norm residuals of the final model, per window and per recording.

    Attributes
    ----------
    windows : tuple of StaticWindow
    norm_mg : ndarray, shape (W,)
        ``|A| − g_local`` (or about the recording's mean ``|A|`` when ``relative``), mg.
    noise_mg : ndarray, shape (W,)
        Its standard deviation from the window's noise alone, mg.
    relative : bool
    levels_mg : tuple of float
        When ``relative``: the level ``|A| − g_local`` subtracted, per recording
        (in :func:`calibfit.fit.orientation.by_recording` order), mg.
    """

    windows: tuple[StaticWindow, ...]
    norm_mg: NDArray[np.float64]
    noise_mg: NDArray[np.float64]
    relative: bool
    levels_mg: tuple[float, ...] = ()

    @property
    def rms_mg(self) -> float:
        """RMS norm residual over every window, mg."""
        return float(np.sqrt(np.mean(self.norm_mg**2)))

    def by_recording(self) -> dict[str, dict[str, Any]]:
        """JSON-ready rows per recording: windows, RMS residual, RMS noise, χ² per window."""
        out: dict[str, dict[str, Any]] = {}
        idx = {id(w): i for i, w in enumerate(self.windows)}
        for k, ((src, name), ws) in enumerate(by_recording(self.windows).items()):
            i = np.array([idx[id(w)] for w in ws])
            r, s = self.norm_mg[i], self.noise_mg[i]
            out[name] = {"source": src, "windows": len(ws),
                         "norm_residual_mg_rms": float(np.sqrt(np.mean(r**2))),
                         "noise_mg_rms": float(np.sqrt(np.mean(s**2))),
                         "chi2_per_window": float(np.mean((r / s) ** 2))}  # fmt: skip
            if self.relative:
                out[name]["level_mg"] = self.levels_mg[k]
        return out

    def to_dict(self) -> dict[str, Any]:
        """``fit.residuals`` of the coefficient file."""
        return {
            "model": "final",
            "about": "the recording's mean |A| (relative calibration)" if self.relative
                     else "g_local",
            "windows": len(self.windows),
            "norm_residual_mg_rms": self.rms_mg,
            "noise_mg_rms": float(np.sqrt(np.mean(self.noise_mg**2))),
            "recordings": self.by_recording(),
        }


def final_residuals(terms: NDArray[np.float64], windows: Sequence[StaticWindow], *,
                    relative: bool = False) -> FinalResiduals:
    """The final model's norm residuals on ``windows`` (module docstring).

    Parameters
    ----------
    terms : ndarray, shape (12, 4)
    windows : sequence of StaticWindow
        At least one; a NaN temperature is evaluated at 25 °C.
    relative : bool
        Residuals about each recording's mean ``|A|`` instead of ``g_local``.

    Returns
    -------
    FinalResiduals
    """
    ws = tuple(windows)
    norm = np.empty(len(ws))
    noise = np.empty(len(ws))
    for i, w in enumerate(ws):
        t = None if np.isnan(w.temperature_c) else float(w.temperature_c)
        a = model.forward(w.mean, terms, t, w.b_d)
        K = model.k_from_ms(*model.unpack(model.coefficients_at(terms, t))[:2])
        u = a / np.linalg.norm(a)
        noise[i] = np.sqrt(max(float(u @ K @ w.cov_mean @ K.T @ u), 0.0)) / MG
        norm[i] = (np.linalg.norm(a) - w.g_local) / MG
    levels: list[float] = []
    if relative:
        idx = {id(w): j for j, w in enumerate(ws)}
        for grp in by_recording(ws).values():
            i = np.array([idx[id(w)] for w in grp])
            levels.append(float(norm[i].mean()))
            norm[i] -= levels[-1]
    return FinalResiduals(ws, norm, noise, relative, tuple(levels))


def soak_warnings(res: FinalResiduals, soak: Sequence[StaticWindow], n_terms: int,
                  p_warn: float) -> list[str]:
    """A warning per soak recording whose windows scatter about one curve beyond their noise.

    A soak's corrected output should be the same at every temperature: its
    windows' norm residuals, taken about their recording's mean (the common
    part is the base calibration's error at the soak orientation, which the
    soak cannot test), should scatter by the window noise alone. The χ² of
    those deviations has ``W − n_terms`` degrees of freedom (``n_terms`` the
    polynomial's terms, fitted through the same windows); the test fails
    below ``p_warn``.
    """
    idx = {id(w): i for i, w in enumerate(res.windows)}
    out = []
    for (src, name), ws in by_recording(soak).items():
        i = np.array([idx[id(w)] for w in ws if id(w) in idx], dtype=int)
        dof = len(i) - n_terms
        if dof < 1:
            continue
        r = res.norm_mg[i] - res.norm_mg[i].mean()
        s = res.noise_mg[i]
        chi2 = float(np.sum((r / s) ** 2))
        if chi2_sf(chi2, dof) >= p_warn:
            continue
        label = f"{src}: recording '{name}'" if src else f"recording '{name}'"
        out.append(
            f"{label}: the soak's corrected output is not the same at every temperature: "
            f"its windows scatter by {np.sqrt(np.mean(r**2)):.3g} mg RMS about their mean "
            f"against ≈ {np.sqrt(np.mean(s**2)):.2g} mg noise (χ²/dof = {chi2 / dof:.3g}); "
            "the offsets do not follow one curve in temperature: thermal hysteresis (heating "
            "and cooling differ), the sensor not settled at each temperature, a bias that "
            "wanders in time, or the board moved; the stated uncertainty is too small unless "
            "--extra-scatter is given")
    return out
