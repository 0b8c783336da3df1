"""The score of one threshold of static detection's sweep: an unknown-orientation tumble fit.

``WindowOptions.detector = {'threshold': 'sweep'}`` detects the windows at
each of several thresholds and keeps the one whose windows fit best
(:mod:`calibfit.windows.detect`). The windows layer cannot fit; the callers
that can (the pipeline, validation, reports) pass :func:`tumble_score`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from calibfit.core.errors import IdentifiabilityError
from calibfit.fit.tumble import TumbleOptions, fit_tumble
from calibfit.windows.static import StaticWindow

__all__ = ["tumble_score"]


def tumble_score(windows: Sequence[StaticWindow]) -> tuple[float, float]:
    """χ²/dof and norm residual RMS (mg) of the unknown-orientation tumble fit of ``windows``.

    Parameters
    ----------
    windows : sequence of StaticWindow

    Returns
    -------
    (float, float)
        ``(inf, nan)`` when the windows cannot be fitted (too few, fewer than
        3 degrees of freedom, or no convergence).
    """
    topts = TumbleOptions(orientation="unknown", drop_outliers=False, scale_covariance=False)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = fit_tumble(windows, topts)
    except IdentifiabilityError:
        return float("inf"), float("nan")
    if fit.dof >= 3 and fit.converged:
        return fit.chi2 / fit.dof, float(np.sqrt(np.mean(fit.norm_residual_mg**2)))
    return float("inf"), float("nan")
