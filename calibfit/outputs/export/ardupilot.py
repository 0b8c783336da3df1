"""ArduPilot: a ``.parm`` file for the accelerometer, gyroscope or compass.

The calibration's ``sensor_type`` picks the parameters:

- accelerometer: ``INS_ACC{,2,3}OFFS_*``, ``INS_ACC{,2,3}SCAL_*``,
  ``INS_ACCn_CALTEMP`` and ``INS_TCALn_ACCp_*``;
- gyroscope: ``INS_GYR{O,2,3}OFFS_*``, ``INS_GYRn_CALTEMP`` and
  ``INS_TCALn_GYRp_*`` (:mod:`calibfit.outputs.export._ardupilot_imu`);
- magnetometer: ``COMPASS_OFS*``, ``COMPASS_DIA*``, ``COMPASS_ODI*``
  (:mod:`calibfit.outputs.export._ardupilot_mag`).

The file is ``NAME VALUE`` lines, ``#`` comments (the form ArduPilot's own
``Tools/scripts/tempcal_IMU.py`` writes, and ``pymavlink.mavparm`` loads).
The stated loss is the file parsed back and run through ArduPilot's code path
(:mod:`calibfit.core.firmware.ardupilot`).
"""

from __future__ import annotations

from types import ModuleType

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.firmware.ardupilot import SCALE_FACTOR, TEMP_REFERENCE
from calibfit.outputs.export import _ardupilot_imu, _ardupilot_mag
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._ardupilot_imu import shifted_terms
from calibfit.outputs.export._loss import Loss

__all__ = ["SCALE_FACTOR", "TEMP_REFERENCE", "loss", "parse", "render", "shifted_terms"]

NAME = "ardupilot"
SUFFIX = ".parm"
#: The sensors this format writes parameters for (contract section 5).
SENSORS = ("accelerometer", "gyroscope", "magnetometer")
SUMMARY = ("ArduPilot .parm: INS_ACC*/INS_TCALn_ACC*, INS_GYR*/INS_TCALn_GYR* or COMPASS_* "
           "(by sensor_type)")
OPTIONS = frozenset({"nominal_scale", "temperature_c", "temperature_range_c", "instance"})
LOSSY = True
DRIVER_UNITS = True


def _module(cal: Calibration) -> ModuleType:
    sensor = c.sensor_of(cal)
    if sensor == "magnetometer":
        return _ardupilot_mag
    if sensor in ("accelerometer", "gyroscope"):
        return _ardupilot_imu
    raise CalibfitError(f"ardupilot export has no parameters for sensor_type {sensor!r}",
                        field="sensor_type")


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``.parm`` text, notes for the user, and the dropped terms."""
    return _module(cal).render(cal, opts)


def loss(cal: Calibration, opts: c.ExportOptions, params: dict[str, float]) -> Loss:
    """The loss of the parsed file through ArduPilot's code path."""
    return _module(cal).loss(cal, opts, params)


def parse(text: str) -> dict[str, float]:
    """Parameter name → value of a ``.parm`` text (``NAME VALUE`` or ``NAME,VALUE``)."""
    out: dict[str, float] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 2:
            raise ValueError(f"line {lineno}: expected NAME VALUE, got {line!r}")
        out[parts[0]] = float(parts[1])
    return out
