"""Shared pieces of the exporters: options, results, units, number formatting.

The autopilot and VectorNav formats do not see calibfit's raw output ``V``:
they correct a vector their own driver (or factory calibration) has already
turned into m/s². Every such export assumes one documented relation between
the two,

    x = (V − B_D) / k,

with ``k`` the driver's *nominal scale* in raw units per m/s² (1 when
``raw_units`` is ``m/s^2``; otherwise ``--nominal-scale``). Substituting it
into ``A = M·diag(1/S)·(B_D + B − V)`` gives the model in driver units,

    A = M·diag(−k/S)·(x − B/k),

so the offsets a driver-level format holds are ``B/k`` (m/s²) and its scales
``−k/S`` (dimensionless, near +1 for a sensor whose nominal scale is right).

The same holds for a gyroscope (``x`` in rad/s, ``k`` raw units per rad/s)
and a magnetometer (``x`` in µT, ``k`` raw units per µT); each format converts
µT to its own field unit (PX4 and VectorNav gauss, ArduPilot milligauss).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, CalibfitWarning
from calibfit.core.gravity import MG
from calibfit.core.options import ExportOptions
from calibfit.io.safe_text import escape_controls

__all__ = [
    "MG",
    "ExportOptions",
    "ExportResult",
    "ExportWarning",
    "comment_block",
    "declared_range",
    "driver_input",
    "driver_offset_terms",
    "driver_scale",
    "float32_text",
    "hysteresis_note",
    "nominal_scale",
    "sensor_of",
]

#: Raw-unit spellings taken to mean the driver already outputs m/s².
_MS2_UNITS: Final = ("m/s^2", "m/s2", "m s^-2", "m s-2", "m/s/s")
#: Sensor type → (driver unit, {raw-unit spelling: k in raw units per driver unit}).
_DRIVER_UNITS: Final = {
    "accelerometer": ("m/s²", dict.fromkeys(_MS2_UNITS, 1.0)),
    "gyroscope": ("rad/s", dict.fromkeys(("rad/s", "rad s^-1", "rad s-1", "rad/sec"), 1.0)),
    "magnetometer": ("µT", {"ut": 1.0, "µt": 1.0, "microtesla": 1.0, "gauss": 0.01, "g": 0.01,
                            "mg": 10.0, "milligauss": 10.0, "mgauss": 10.0}),
}


def hysteresis_note(cal: Calibration) -> str | None:
    """What a file without ``fit`` loses of a calibration that modelled hysteresis, or None.

    The coefficients are the mid-line between the heating and cooling
    branches (``fit.hysteresis``, docs/thermal.md §4b); no firmware format
    applies a branch offset.
    """
    info = cal.fit.get("hysteresis") if isinstance(cal.fit, Mapping) else None
    if not isinstance(info, Mapping) or not info.get("modelled"):
        return None
    h = float(info["h_mg"])
    xyz = ", ".join(f"{a} {float(v) / 2:+.3g}" for a, v in zip("xyz", info["h_mg_xyz"],
                                                             strict=True))
    return (f"the calibration models thermal hysteresis (fit.hysteresis): this file holds "
            f"the mid-line between the heating and cooling branches, {h:.3g} mg apart, and "
            f"no parameter here holds the offset, so the sensor reads {h / 2:.3g} mg off it "
            f"on either branch (heating: {xyz} mg)")


def sensor_of(cal: Calibration) -> str:
    """The calibration's ``sensor_type`` (``accelerometer``, ``gyroscope``, ``magnetometer``)."""
    return str(getattr(cal, "sensor_type", "accelerometer"))


class ExportWarning(CalibfitWarning):
    """An export that loses information, or needs the user to check a setting."""


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote and what it lost.

    Parameters
    ----------
    format : str
    path : str
    loss : calibfit.outputs.export._loss.Loss or None
        None for formats that hold the model exactly.
    notes : tuple of str
        Decisions the user should know (also written into the file's header
        where the format has comments).
    """

    format: str
    path: str
    loss: Any = None
    notes: tuple[str, ...] = field(default_factory=tuple)


def nominal_scale(cal: Calibration, opts: ExportOptions, fmt: str) -> float:
    """The driver's nominal scale ``k``: raw units per m/s², rad/s or µT of the driver's output.

    Raises
    ------
    CalibfitError
        ``raw_units`` is not the driver's unit (or, for a magnetometer,
        gauss/milligauss) and no ``--nominal-scale`` was given, or it is zero
        or not finite.
    """
    if opts.nominal_scale is not None:
        k = float(opts.nominal_scale)
        if not math.isfinite(k) or k == 0:
            raise CalibfitError(f"--nominal-scale must be a finite non-zero number, got {k}")
        return k
    unit, known = _DRIVER_UNITS.get(sensor_of(cal), _DRIVER_UNITS["accelerometer"])
    k = known.get(cal.raw_units.strip().lower())
    if k is not None:
        return k
    raise CalibfitError(
        f"is {cal.raw_units!r}; the {fmt} export corrects the driver's {unit} output, so give "
        f"--nominal-scale (raw {cal.raw_units} per {unit} of that output)",
        field="raw_units",
    )


def driver_input(raw: NDArray[np.float64], cal: Calibration, k: float) -> NDArray[np.float64]:
    """``x = (V − B_D)/k``: what a driver-level target sees for raw output ``V``."""
    return (np.asarray(raw, dtype=float) - cal.b_d) / k


def driver_offset_terms(cal: Calibration, k: float) -> NDArray[np.float64]:
    """Cubic terms (3, 4) of the offsets ``B/k`` in driver m/s², ΔT = T − 25 °C."""
    return cal.terms[9:12] / k


def driver_scale(cal: Calibration, k: float, temperature_c: float) -> NDArray[np.float64]:
    """Diagonal scales ``−k/S(T)`` of the model in driver units."""
    return -k / cal.values_at(temperature_c)[6:9]


def declared_range(
    cal: Calibration,
    opts: ExportOptions,
    default: tuple[float, float],
    limits: tuple[float, float] | None = None,
) -> tuple[tuple[float, float], list[str]]:
    """The temperature range a thermal format declares, and warnings about it.

    Parameters
    ----------
    cal, opts
    default
        The format's own default range, used when neither the options nor the
        file give one.
    limits
        The range the format's parameters accept; a wider one is clipped.

    Returns
    -------
    (low, high), list of str
    """
    notes: list[str] = []
    if opts.temperature_range_c is not None:
        lo, hi = (float(x) for x in opts.temperature_range_c)
        if not lo < hi:
            raise CalibfitError(
                f"--temperature-range must be LOW HIGH with LOW < HIGH, got {lo} {hi}"
            )
    elif cal.valid_temperature_c is not None:
        lo, hi = cal.valid_temperature_c
    else:
        lo, hi = default
        notes.append(
            f"the coefficient file has no valid_temperature_c; the declared range is the "
            f"format's default {lo:g} to {hi:g} °C"
        )
    if limits is not None and (lo < limits[0] or hi > limits[1]):
        nlo, nhi = max(lo, limits[0]), min(hi, limits[1])
        notes.append(
            f"range {lo:g} to {hi:g} °C clipped to the format's limits {nlo:g} to {nhi:g} °C; "
            "outside it the firmware holds the correction at the end value"
        )
        lo, hi = nlo, nhi
    if cal.valid_temperature_c is not None and cal.is_thermal:
        vlo, vhi = cal.valid_temperature_c
        if lo < vlo or hi > vhi:
            notes.append(
                f"declared range {lo:g} to {hi:g} °C is wider than the fitted range "
                f"{vlo:g} to {vhi:g} °C (valid_temperature_c): the firmware will extrapolate "
                "the thermal polynomials there"
            )
    elif cal.valid_temperature_c is None and cal.is_thermal:
        notes.append("the fitted temperature range is unknown: the declared range may extrapolate")
    return (lo, hi), notes


def float32_text(value: float) -> str:
    """The shortest positional decimal that reads back as the same float32.

    Firmware parameters are 32-bit floats; a positional (no exponent) number
    is what parameter editors and loaders accept everywhere.
    """
    v = np.float32(value)
    if not np.isfinite(v):
        raise CalibfitError(f"value {value!r} does not fit a 32-bit float parameter")
    return np.format_float_positional(v, unique=True, trim="0")


def comment_block(cal: Calibration, title: str, lines: list[str], prefix: str = "# ") -> str:
    """A comment header: title, sensor, provenance and the given lines.

    Every line goes through :func:`calibfit.io.safe_text.escape_controls`: a
    string from the coefficient file (``sensor_id``, ``raw_units``) cannot
    end the comment and start a live parameter line.
    """
    out = [
        title,
        f"sensor_id: {cal.sensor_id}",
        f"raw_units: {cal.raw_units}",
        f"frame: {cal.frame}",
    ]
    valid = cal.valid_temperature_c
    out.append(
        "valid_temperature_c: " + ("none" if valid is None else f"{valid[0]:g} to {valid[1]:g}")
    )
    prov = json.dumps(dict(cal.provenance), sort_keys=True, default=str, ensure_ascii=True)
    out.append(f"provenance: {prov}")
    out.extend(lines)
    return "".join(f"{prefix}{escape_controls(line)}".rstrip() + "\n" for line in out)
