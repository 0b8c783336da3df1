"""What a calibration with modelled hysteresis expects of a held-out window on each branch.

A thermal fit that modelled its heating and cooling branches
(:mod:`calibfit.fit.hysteresis_model`) holds the mid-line between them and,
in ``fit.hysteresis``, the branch offset ``h`` (heating minus cooling, raw
output) with its covariance ``Σ_h``. A held-out window on the heating branch
(label ``b = +½``) reads ``V + h/2`` against the mid-line, so its calibrated
specific force sits at ``μ = −b·K·h`` from gravity, with ``b²·K·Σ_h·Kᵀ``
added to its covariance (:func:`branch_offset`). ``validate`` holds each
window's residual about ``μ`` against the limits (:func:`branch_summary`),
so a held-out unit on the other branch than predicted fails.

The held-out windows are labelled as the fit labelled its own
(:func:`held_out_branches`): the play operator on their temperatures, and for
each chain's windows before its first turn the branch their residuals favour.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.checks.results import WindowResidual, num, rms
from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.options import AcceptanceLimits
from calibfit.fit.hysteresis_model import label_windows
from calibfit.windows.static import StaticWindow

__all__ = ["branch_offset", "branch_summary", "held_out_branches", "hysteresis_offset"]

_F = NDArray[np.float64]


def hysteresis_offset(cal: Calibration) -> tuple[_F, _F] | None:
    """``h`` and ``Σ_h`` (raw) of a calibration that modelled hysteresis, else None."""
    info = cal.fit.get("hysteresis") if isinstance(cal.fit, Mapping) else None
    if not isinstance(info, Mapping) or not info.get("modelled"):
        return None
    return (np.asarray(info["h_raw"], dtype=float),
            np.asarray(info["h_cov_raw"], dtype=float))


def held_out_branches(cal: Calibration, windows: Sequence[StaticWindow]) -> _F | None:
    """``+½`` heating, ``−½`` cooling per held-out window; None without modelled hysteresis.

    Windows without a temperature are labelled 0 (no offset expected).
    """
    hy = hysteresis_offset(cal)
    if hy is None:
        return None
    relative = bool((cal.fit.get("soak") or {}).get("relative"))
    labels, _, _ = label_windows(windows, np.asarray(cal.terms), hy[0],
                                 cal.frame == "reference", relative=relative)
    return labels


def branch_offset(cal: Calibration, window: StaticWindow, branch: float) -> tuple[_F, _F]:
    """The expected residual ``μ`` of a window on ``branch`` and the covariance it adds (m/s²).

    Parameters
    ----------
    cal : Calibration
    window : StaticWindow
    branch : float
        ``+½``, ``−½``, or 0 for a window whose branch is not known
        (:func:`held_out_branches`).

    Returns
    -------
    mu : ndarray, shape (3,)
        ``−b·K(T)·h``; zero without modelled hysteresis or with ``b = 0``.
    cov : ndarray, shape (3, 3)
        ``b²·K·Σ_h·Kᵀ``; for an unknown branch ``K·(h·hᵀ + Σ_h)·Kᵀ/4``
        (the window is ``±K·h/2`` away, either way); zero without modelled
        hysteresis.
    """
    hy = hysteresis_offset(cal)
    if hy is None:
        return np.zeros(3), np.zeros((3, 3))
    t = None if math.isnan(window.temperature_c) else float(window.temperature_c)
    M, S, _ = model.unpack(model.coefficients_at(cal.terms, t))
    K = model.k_from_ms(M, S)
    h, cov_h = hy
    if branch == 0:
        return np.zeros(3), K @ (np.outer(h, h) + cov_h) @ K.T / 4.0
    return -branch * (K @ h), branch**2 * (K @ cov_h @ K.T)


def branch_summary(rows: Sequence[WindowResidual], limits: AcceptanceLimits
                   ) -> dict[str, Any]:
    """``validate``'s check of the branches: residuals about ``μ`` per recording, and overall.

    A window on a known branch should sit at ``μ`` from gravity, not merely
    ``|μ|`` away: its residual about ``μ`` (``branch_norm_mg``,
    ``branch_reference_mg``) is held against ``max(--max-*-mg, K × expected
    RMS about μ)``, so that a held-out unit on the other branch than
    predicted, or whose hysteresis changed, fails.

    Parameters
    ----------
    rows : sequence of WindowResidual
        With ``branch`` set (a calibration with modelled hysteresis).
    limits : AcceptanceLimits

    Returns
    -------
    dict
        ``recordings`` (by name) and ``overall``: the RMS about the branch
        offsets, what is expected, the limits and ``pass``.
    """
    def one(rs: Sequence[WindowResidual]) -> dict[str, Any]:
        known = [r for r in rs if r.branch]
        norm = rms([r.branch_norm_mg for r in known])
        ref = rms([r.branch_reference_mg for r in known])
        e_norm = rms([r.expected_branch_norm_mg for r in known])
        e_ref = rms([r.expected_branch_reference_mg for r in known])
        lim_n = limits.norm_limit(e_norm) if known else math.nan
        lim_r = limits.reference_limit(e_ref) if math.isfinite(e_ref) else math.nan
        ok = not known or (norm <= lim_n and (math.isnan(ref) or ref <= lim_r))
        return {"windows": len(known), "norm_residual_mg_rms": num(norm),
                "expected_norm_residual_mg_rms": num(e_norm), "norm_limit_mg": num(lim_n),
                "reference_residual_mg_rms": num(ref),
                "expected_reference_residual_mg_rms": num(e_ref),
                "reference_limit_mg": num(lim_r), "pass": bool(ok)}

    by_rec: dict[tuple[str, str], list[WindowResidual]] = {}
    for r in rows:
        by_rec.setdefault((r.source, r.recording), []).append(r)
    recs = {name: one(rs) for (_src, name), rs in by_rec.items()}
    return {"about": "residuals about each window's branch offset (fit.hysteresis)",
            "recordings": recs, "overall": one(rows)}
