"""A window's calibrated mean output: what the magnetometer's alignment and its check compare."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.recording import Recording

__all__ = ["window_vectors"]


def window_vectors(cal: Calibration, rec: Recording, start: int, stop: int
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The calibrated mean output of samples ``start … stop − 1`` and its covariance.

    Parameters
    ----------
    cal : Calibration
    rec : Recording
        Of ``cal``'s sensor.
    start, stop : int

    Returns
    -------
    vector : ndarray, shape (3,)
    cov : ndarray, shape (3, 3)
        From the samples' covariance over their number (white noise).
    """
    v = rec.raw[start:stop]
    temp = None if rec.temperature is None else float(np.mean(rec.temperature[start:stop]))
    vec = model.forward(v.mean(axis=0), cal.terms, temp, cal.b_d)
    values = cal.values_at(temp)
    M, S, _ = model.unpack(values)
    K = model.k_from_ms(M, S)
    cov_v = np.cov(v, rowvar=False) / len(v)
    return vec, K @ cov_v @ K.T
