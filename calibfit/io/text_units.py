"""Units a text recording does not state: the raw units and the time unit, inferred and said.

A CSV or imu_tk text file often says nothing about its units. Reading raw
values of about 9.8 as ``counts`` would label every coefficient wrongly (and
an autopilot export would take the wrong nominal scale), so a missing
``raw_units`` is inferred from the samples' own magnitude, with a warning
that says what was chosen and how to state it: a median sample norm within
25 % of 1 g in m/s² is read as ``m/s^2``, within 25 % of 1 as ``g``, and
anything else as ``counts``. A time column in milliseconds, microseconds or
nanoseconds (imu_tk's ``TIMESTAMP_UNIT_*``) is recognised the same way:
the smallest unit whose median step is at most one second.
"""

from __future__ import annotations

import warnings
from typing import Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import CalibfitWarning
from calibfit.core.gravity import STANDARD_GRAVITY

__all__ = ["TIME_UNITS", "infer_raw_units", "time_unit_factor"]

#: Time units a text file may state (``# time_unit: ms``), and seconds per unit.
TIME_UNITS: Final = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
#: How far the median norm may be from 1 g (relative) to be read as that unit.
_NEAR: Final = 0.25


def infer_raw_units(raw: NDArray[np.float64], g_local: float | None, where: str) -> str:
    """The raw units of samples whose file does not say them, with a warning.

    Parameters
    ----------
    raw : ndarray, shape (n, 3)
        The raw samples.
    g_local : float or None
        The recording's local gravity in m/s² (standard gravity if None).
    where : str
        The file and recording, for the warning.

    Returns
    -------
    str
        ``'m/s^2'``, ``'g'`` or ``'counts'``.
    """
    g = float(g_local) if g_local else STANDARD_GRAVITY
    norms = np.linalg.norm(raw, axis=1)
    norms = norms[np.isfinite(norms)]
    median = float(np.median(norms)) if norms.size else float("nan")
    if abs(median / g - 1.0) <= _NEAR:
        units, why = "m/s^2", f"about 1 g in m/s^2 (g = {g:.5g})"
    elif abs(median - 1.0) <= _NEAR:
        units, why = "g", "about 1 g in g"
    else:
        units, why = "counts", "not near 1 g in m/s^2 or in g"
    warnings.warn(
        f"{where}: raw_units not given: read as {units!r} (the samples' median norm "
        f"{median:.6g} is {why}); state it with '# raw_units: …' above the header",
        CalibfitWarning, stacklevel=2,
    )
    return units


def time_unit_factor(time: NDArray[np.float64], stated: str | None, where: str) -> float:
    """Seconds per unit of a time column: the stated unit, or inferred with a warning.

    Parameters
    ----------
    time : ndarray, shape (n,)
        The time column as written.
    stated : str or None
        The file's ``time_unit`` (one of :data:`TIME_UNITS`), if given.
    where : str
        The file and recording, for the warning.

    Returns
    -------
    float
        Multiply the column by this to get seconds.
    """
    if stated is not None:
        return TIME_UNITS[stated]
    steps = np.diff(time)
    step = float(np.median(steps)) if steps.size else 0.0
    for unit, factor in TIME_UNITS.items():
        if step * factor <= 1.0 or unit == "ns":
            if unit != "s":
                warnings.warn(
                    f"{where}: time read in {unit} (its median step {step:.6g} would be "
                    f"{step:.3g} s); state it with '# time_unit: {unit}'",
                    CalibfitWarning, stacklevel=2,
                )
            return factor
    return 1.0  # pragma: no cover - the loop always returns at 'ns'
