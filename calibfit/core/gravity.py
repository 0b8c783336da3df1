"""Local gravity from the site: WGS84 normal gravity with a second-order height term.

``g(φ, h)`` is Somigliana's closed formula for normal gravity on the WGS84
ellipsoid at geodetic latitude ``φ``, times the ellipsoidal height correction
of NIMA TR8350.2 (eq. 4-3):

    γ(φ)    = γe·(1 + k·sin²φ) / √(1 − e²·sin²φ)
    γ(φ, h) = γ(φ)·[1 − 2/a·(1 + f + m − 2f·sin²φ)·h + 3·h²/a²]

It ignores local anomalies (up to a few 10⁻⁴ relative in mountains); a lab
that knows its measured gravity gives ``g_local`` instead.
"""

from __future__ import annotations

import math

__all__ = ["MG", "STANDARD_GRAVITY", "normal_gravity"]

#: Standard gravity, m/s² (the default when neither g_local nor a site is known).
STANDARD_GRAVITY = 9.80665
#: One milli-g in m/s² (``STANDARD_GRAVITY / 1000``): the unit of every residual in mg.
MG = STANDARD_GRAVITY * 1e-3

_A = 6378137.0  # semi-major axis, m
_F = 1.0 / 298.257223563  # flattening
_GE = 9.7803253359  # normal gravity at the equator, m/s²
_K = 0.00193185265241  # Somigliana's constant
_E2 = 0.00669437999013  # first eccentricity squared
_M = 0.00344978650684  # ω²a²b/GM


def normal_gravity(latitude_deg: float, height_m: float = 0.0) -> float:
    """WGS84 normal gravity at a site, m/s².

    Parameters
    ----------
    latitude_deg : float
        Geodetic latitude, degrees, in [−90, 90].
    height_m : float
        Height above the ellipsoid, metres.

    Returns
    -------
    float

    Examples
    --------
    >>> round(normal_gravity(45.0), 5)
    9.80620
    """
    if not -90.0 <= latitude_deg <= 90.0:
        raise ValueError(f"latitude_deg must lie in [-90, 90], got {latitude_deg}")
    s2 = math.sin(math.radians(latitude_deg)) ** 2
    g0 = _GE * (1.0 + _K * s2) / math.sqrt(1.0 - _E2 * s2)
    h = float(height_m)
    return g0 * (1.0 - 2.0 / _A * (1.0 + _F + _M - 2.0 * _F * s2) * h + 3.0 * h * h / _A**2)
