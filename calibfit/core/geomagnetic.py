"""The local magnetic field's magnitude from the site and the day: the World Magnetic Model.

A magnetometer recording states the field it sat in by ``field_ut`` (a
measured value, best), or by its site (``latitude_deg``, ``longitude_deg``,
``height_m``) and day (``date``, ISO 8601), from which the World Magnetic
Model (WMM-2025, through ``pygeomag``, coefficients bundled, no network)
gives the main field's magnitude. The model ignores crustal anomalies and a
building's steel (a few µT is common indoors), so a lab that can measure the
field should give ``field_ut``.
"""

from __future__ import annotations

import datetime as _dt

from pygeomag import GeoMag

__all__ = ["decimal_year", "field_magnitude_ut"]


def decimal_year(date: str) -> float:
    """``'2026-12-16'`` (or an ISO 8601 date-time) as a decimal year.

    Parameters
    ----------
    date : str

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Not an ISO 8601 date.
    """
    day = _dt.date.fromisoformat(date[:10])
    start = _dt.date(day.year, 1, 1)
    length = (_dt.date(day.year + 1, 1, 1) - start).days
    return day.year + (day - start).days / length


def field_magnitude_ut(latitude_deg: float, longitude_deg: float, height_m: float,
                       date: str) -> float:
    """The WMM main field's total intensity at the site on the day, µT.

    Parameters
    ----------
    latitude_deg, longitude_deg : float
        Geodetic, degrees.
    height_m : float
        Above the WGS84 ellipsoid, m.
    date : str
        ISO 8601 date; the model is valid 2025–2030 and warns outside.

    Returns
    -------
    float
        µT.
    """
    result = GeoMag().calculate(glat=float(latitude_deg), glon=float(longitude_deg),
                                alt=float(height_m) / 1000.0, time=decimal_year(date),
                                allow_date_outside_lifespan=True)
    return float(result.f) / 1000.0  # nT → µT
