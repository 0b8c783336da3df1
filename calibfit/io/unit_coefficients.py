"""The coefficient files of one unit: one per sensor type (``apply --also``, ``report --also``)."""

from __future__ import annotations

import os

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.io.coefficients import read_coefficients

__all__ = ["read_unit_coefficients"]


def read_unit_coefficients(
    paths: list[str | os.PathLike[str]], *, field: str = "--also"
) -> list[Calibration]:
    """The coefficient files of one unit's sensors, at most one per sensor type.

    Parameters
    ----------
    paths : list of path
        The first file, then the others (``--also``).
    field : str
        The option named when a sensor type repeats.

    Returns
    -------
    list of Calibration
        In the order given.

    Raises
    ------
    CoefficientFileError
        A file that does not read.
    CalibfitError
        A second file of one sensor type (exit status 2).
    """
    cals = [read_coefficients(p) for p in paths]
    seen: dict[str, str | os.PathLike[str]] = {}
    for p, cal in zip(paths, cals, strict=True):
        if cal.sensor_type in seen:
            raise CalibfitError(f"is a second {cal.sensor_type} calibration (the first is "
                                f"{seen[cal.sensor_type]}); give one coefficient file per "
                                "sensor", file=p, field=field)
        seen[cal.sensor_type] = p
    return cals
