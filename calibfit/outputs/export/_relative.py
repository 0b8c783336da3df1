"""Exports of a relative soak-only fit: the thermal curve alone, on the vehicle's own calibration.

A soak-only fit without a base (``fit.soak.relative`` true,
:mod:`calibfit.fit.soak`) calibrates only the offset curve
``B(T) − B(T_ref)``; its M, S and ``B(T_ref)`` are nominal values, not calibrated. A
PX4 or ArduPilot export of it writes only the thermal block (``TC_An*``,
``INS_TCALn*``): the vehicle keeps its own offsets and scales, and the curve
adds to them. Writing the nominal 0 and ≈1 as ``CAL_ACC*``/``INS_ACC*``
would overwrite the vehicle's accelerometer calibration.

What the stated loss compares: the firmware's output with the file loaded on
a vehicle whose own calibration is the identity (offsets 0, scales 1; for
ArduPilot taken at ``INS_ACCn_CALTEMP`` = ``T_ref``) against

    a = x − (B(T) − B(T_ref))/k,

the same vehicle with the fitted curve removed exactly
(:func:`thermal_reference`). It is the error of the thermal correction
alone, relative to ``T_ref``, per unit of the vehicle's scale: on a vehicle
with offsets ``o`` and scales ``s`` both outputs go through the same
``(· − o) ⊙ s``, so the difference there is ``s ⊙`` this one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.outputs.export._loss import Probe, probe_for

__all__ = ["is_relative", "reference_temperature", "relative_probe", "thermal_reference"]


def is_relative(cal: Calibration) -> bool:
    """True when ``cal`` is a relative soak-only fit (``fit.soak.relative`` is true)."""
    soak = cal.fit.get("soak")
    return isinstance(soak, Mapping) and soak.get("relative") is True


def reference_temperature(cal: Calibration) -> float:
    """``T_ref`` of a relative fit: ``fit.soak.reference_temperature_c``.

    Raises
    ------
    CalibfitError
        Missing or not a finite number (``field='fit.soak.reference_temperature_c'``).
    """
    t = cal.fit["soak"].get("reference_temperature_c")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not np.isfinite(t):
        raise CalibfitError(f"must be a temperature in °C for a relative soak fit, got {t!r}",
                            field="fit.soak.reference_temperature_c")
    return float(t)


def thermal_reference(cal: Calibration, k: float, fmt: str) -> Calibration:
    """The model a relative export is measured against: ``a = x − (B(T) − B(T_ref))/k``.

    M = 0, S = −k (scale exactly 1 in driver units), the bias curve shifted
    to 0 at ``T_ref`` (already so for a fit from :mod:`calibfit.fit.soak`).

    Raises
    ------
    CalibfitError
        The curve has no temperature terms: there is nothing a thermal block
        could carry (``field='fit.soak.relative'``).
    """
    terms = np.zeros_like(cal.terms)
    terms[6:9, 0] = -k
    terms[9:12] = cal.terms[9:12]
    if not np.any(terms[9:12, 1:] != 0):
        raise CalibfitError(
            f"the relative soak-only fit has no bias temperature terms: its {fmt} export "
            "would write only the nominal offsets and scales over the vehicle's own; nothing "
            "to export", field="fit.soak.relative")
    terms[9:12, 0] -= cal.values_at(reference_temperature(cal))[9:12]
    return dataclasses.replace(cal, terms=terms, covariance=None)


def relative_probe(cal: Calibration, base: str) -> Probe:
    """The probe of ``cal`` described as the thermal correction alone on ``base``."""
    p = probe_for(cal)
    t_ref = reference_temperature(cal)
    return dataclasses.replace(
        p, described=f"{p.described} for the thermal correction alone (relative to "
                     f"{t_ref:g} °C, on {base})")
