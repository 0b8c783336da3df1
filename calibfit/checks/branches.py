"""What a calibration with modelled hysteresis expects of a held-out window on each branch.

A thermal fit that modelled its heating and cooling branches
(:mod:`calibfit.fit.hysteresis_model`) holds the mid-line between them and,
in ``fit.hysteresis``, the branch offset ``h`` (heating minus cooling, raw
output) with its covariance ``Σ_h``. A held-out window on the heating branch
(label ``b = +½``) reads ``V + h/2`` against the mid-line, so its calibrated
specific force sits at ``μ = −b·K·h`` from gravity, with ``b²·K·Σ_h·Kᵀ``
added to its covariance (:func:`branch_offset`).

The held-out windows are labelled as the fit labelled its own
(:func:`held_out_branches`): the play operator on their temperatures, and for
each chain's windows before its first turn the branch their residuals favour.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.fit.hysteresis_model import label_windows
from calibfit.windows.static import StaticWindow

__all__ = ["branch_offset", "held_out_branches", "hysteresis_offset"]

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
    labels, _ = label_windows(windows, np.asarray(cal.terms), hy[0], cal.frame == "reference",
                              relative=relative)
    return labels


def branch_offset(cal: Calibration, window: StaticWindow, branch: float) -> tuple[_F, _F]:
    """The expected residual ``μ`` of a window on ``branch`` and the covariance it adds (m/s²).

    Parameters
    ----------
    cal : Calibration
    window : StaticWindow
    branch : float
        ``+½``, ``−½`` or 0 (:func:`held_out_branches`).

    Returns
    -------
    mu : ndarray, shape (3,)
        ``−b·K(T)·h``; zero without modelled hysteresis or with ``b = 0``.
    cov : ndarray, shape (3, 3)
        ``b²·K·Σ_h·Kᵀ``.
    """
    hy = hysteresis_offset(cal)
    if hy is None or branch == 0:
        return np.zeros(3), np.zeros((3, 3))
    t = None if math.isnan(window.temperature_c) else float(window.temperature_c)
    M, S, _ = model.unpack(model.coefficients_at(cal.terms, t))
    K = model.k_from_ms(M, S)
    return -branch * (K @ hy[0]), branch**2 * (K @ hy[1] @ K.T)
