"""The result of a thermal fit (:class:`ThermalFit`), as every thermal estimate returns it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.fit.grouping import TemperatureGroup, temperatures
from calibfit.fit.headline import FinalResiduals, final_residuals
from calibfit.fit.joint import JointFit
from calibfit.fit.tumble import TumbleFit
from calibfit.io.samples import CoefficientPosterior, Posterior
from calibfit.windows.static import StaticWindow

__all__ = ["ThermalFit"]


@dataclass(frozen=True)
class ThermalFit:
    """The thermal model and everything it was made from.

    Attributes
    ----------
    terms, std : ndarray, shape (12, 4)
    covariance : ndarray, shape (48, 48)
    frame : str
    grouping : str
        'plateaus' or 'bins' (as resolved).
    groups : tuple of TemperatureGroup
    stage1 : tuple of TumbleFit
    orders : tuple of int
        Polynomial order per coefficient (−1 for gauge-fixed terms).
    estimate : str
        'two-stage' or 'joint'.
    uncertainty_method : str
        'mcmc' or 'laplace'.
    posteriors : dict of str to CoefficientPosterior
        Stage-2 posteriors by coefficient name (empty without MCMC).
    joint : JointFit or None
    band : dict
        Posterior band of C(T) (JSON-ready).
    warnings : tuple of str
    windows_used : tuple of StaticWindow
        Every window the fit used (outliers dropped in stage 1 left out).
    extra : dict
        Mode-specific diagnostics (bias-only: the soak), merged into ``fit``.
    scatter : dict
        Stage-2 (or soak-axis) polynomial checks by coefficient name
        (:meth:`calibfit.fit.thermal_check.PolyCheck.to_dict`).
    """

    terms: NDArray[np.float64]
    std: NDArray[np.float64]
    covariance: NDArray[np.float64]
    frame: str
    grouping: str
    groups: tuple[TemperatureGroup, ...]
    stage1: tuple[TumbleFit, ...]
    orders: tuple[int, ...]
    estimate: str
    uncertainty_method: str
    posteriors: dict[str, CoefficientPosterior] = field(default_factory=dict)
    joint: JointFit | None = None
    band: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    windows_used: tuple[StaticWindow, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)
    scatter: dict[str, Any] = field(default_factory=dict)

    def temperature_range(self) -> tuple[float, float]:
        """Lowest and highest sensor temperature of the windows used (each window's span in)."""
        t = temperatures(self.windows_used)
        span = np.array([w.temperature_span_c for w in self.windows_used])
        return float(np.min(t - span / 2)), float(np.max(t + span / 2))

    def group_rows(self) -> list[dict[str, Any]]:
        """JSON-ready stage-1 rows (``fit.groups`` of the coefficient file)."""
        rows = []
        for g, f in zip(self.groups, self.stage1, strict=True):
            rows.append({
                "temperature_c": g.temperature_c,
                "range_c": [g.low_c, g.high_c],
                "n_windows": len(f.windows),
                "windows_dropped": [w.key for w in f.dropped],
                "values": f.values.tolist(),
                "std": f.std.tolist(),
                "chi2_per_dof": f.chi2_per_dof,
                "norm_residual_mg_rms": float(np.sqrt(np.mean(f.norm_residual_mg**2))),
            })
        return rows

    def diagnostics(self, *, mode: str, n_recordings: int, warnings: Sequence[str],
                    mcmc_rules: Mapping[str, Any]) -> dict[str, Any]:
        """JSON-ready diagnostics for the coefficient file's ``fit``.

        Parameters
        ----------
        mode : str
            'full' or 'bias-only'.
        n_recordings : int
            Recordings the windows came from.
        warnings : sequence of str
            Every warning of the fit (repeats are dropped).
        mcmc_rules : mapping
            The convergence rules, recorded with the MCMC diagnostics.
        """
        info: dict[str, Any] = {
            "estimate": self.estimate,
            "mode": mode,
            "grouping": self.grouping,
            "n_recordings": n_recordings,
            "n_temperatures": len(self.groups),
            "windows_used": len(self.windows_used),
            "order": {n: o for n, o in zip(model.COEFF_NAMES, self.orders, strict=True)},
            "groups": self.group_rows(),
            "band": self.band,
            "warnings": list(dict.fromkeys(warnings)),
        }
        if self.posteriors:
            info["mcmc"] = {n: p.diagnostics() for n, p in self.posteriors.items()}
            info["mcmc_rules"] = dict(mcmc_rules)
        if self.joint is not None:
            info["joint"] = self.joint.diagnostics()
        final = self.final_residuals()
        info["norm_residual_mg_rms"] = final.rms_mg  # the headline: the final model
        info["residuals"] = final.to_dict()
        if self.stage1:
            norm = np.concatenate([f.norm_residual_mg for f in self.stage1])
            info["stage1_norm_residual_mg_rms"] = float(np.sqrt(np.mean(norm**2)))
        info["extra_scatter"] = self.scatter_diagnostics()
        info.update(self.extra)
        return info

    def final_residuals(self) -> FinalResiduals:
        """Norm residuals of the final terms on every window used (:mod:`calibfit.fit.headline`)."""
        relative = bool(self.extra.get("soak", {}).get("relative", False))
        return final_residuals(self.terms, self.windows_used, relative=relative)

    def scatter_diagnostics(self) -> dict[str, Any]:
        """``fit.extra_scatter``: τ per stage, and what ``validate`` adds to its expectation.

        ``window_tau_mg`` and ``window_tilt_mg`` are the extra scatter of one
        window about the final model (the joint fit's τ and τ_t; else the RMS
        of the stage-1 ones), and
        ``coefficient_scatter`` the stage-2 scatter ``s`` of each coefficient
        about its polynomial (coefficient units): a held-out window at a new
        temperature sees both.
        """
        stage1 = [f.extra_scatter for f in self.stage1]
        taus = [float(s.get("tau_mg", 0.0)) for s in stage1]
        tilts = [float(s.get("tilt_mg", 0.0)) for s in stage1]
        window = float(np.sqrt(np.mean(np.square(taus)))) if taus else 0.0
        tilt = float(np.sqrt(np.mean(np.square(tilts)))) if tilts else 0.0
        out: dict[str, Any] = {"mode": stage1[0].get("mode") if stage1 else None,
                               "stage1": stage1,
                               "stage2": dict(self.scatter)}
        if self.joint is not None:
            out["joint"] = self.joint.scatter
            window = float(self.joint.scatter.get("tau_mg", 0.0))
            tilt = float(self.joint.scatter.get("tilt_mg", 0.0))
        out["window_tau_mg"] = window
        out["window_tilt_mg"] = tilt
        factors = [float(s.get("t_factor", 1.0)) for s in stage1 if s.get("on")]
        out["t_factor"] = float(np.mean(factors)) if factors and self.joint is None else 1.0
        out["coefficient_scatter"] = {n: float(c["scatter"]) for n, c in self.scatter.items()
                                      if c.get("on")}
        return out

    def posterior(self, sensor_id: str = "") -> Posterior:
        """The stage-2 posterior as the samples file holds it (with the stage-1 values)."""
        return Posterior(
            coefficients=dict(self.posteriors),
            group_temperature_c=np.array([f.temperature_c for f in self.stage1]),
            group_values=np.array([f.values for f in self.stage1]),
            group_std=np.array([f.std for f in self.stage1]),
            sensor_id=sensor_id,
            estimate=self.estimate,
        )
