"""PX4: a QGroundControl ``.params`` file, for the accelerometer, gyroscope or magnetometer.

The calibration's ``sensor_type`` picks the parameters:

- accelerometer: ``CAL_ACCn_{X,Y,Z}OFF``/``SCALE`` and the ``TC_An`` thermal
  offset cubic (:mod:`calibfit.outputs.export._px4_imu`);
- gyroscope: ``CAL_GYROn_{X,Y,Z}OFF`` and ``TC_Gn`` (same module; PX4 has no
  gyroscope scale);
- magnetometer: ``CAL_MAGn_{X,Y,Z}OFF``/``SCALE``/``ODIAG`` in gauss
  (:mod:`calibfit.outputs.export._px4_mag`).

The loss each export states is computed by parsing the text back and
applying PX4's own code path to it (:mod:`calibfit.core.firmware.px4`:
device-id matching, the 0.01 change threshold at boot, ``TC_x_ENABLE`` and
``TC_xn_ID`` matching, ``TMIN``/``TMAX`` clipping, the 1 °C republish rule),
with every parameter the file does not write at PX4's default. The file's
format is QGroundControl's (``ParameterManager::readParametersFromStream``):
``#`` comment lines, then ``vehicle-id<TAB>component-id<TAB>name<TAB>value<TAB>type``
with type 6 = INT32, 9 = REAL32.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import px4 as fw
from calibfit.outputs.export import _common as c
from calibfit.outputs.export import _px4_imu, _px4_mag
from calibfit.outputs.export._loss import Loss
from calibfit.outputs.export._px4_common import INT32, UNKNOWN_DEVICE

NAME = "px4"
SUFFIX = ".params"
#: The sensors this format writes parameters for (contract section 5).
SENSORS = ("accelerometer", "gyroscope", "magnetometer")
SUMMARY = ("PX4 QGroundControl .params: CAL_ACCn/TC_An, CAL_GYROn/TC_Gn or CAL_MAGn "
           "(by sensor_type)")
OPTIONS = frozenset(
    {"nominal_scale", "temperature_c", "temperature_range_c", "instance", "device_id",
     "tc_enable"}
)
LOSSY = True
DRIVER_UNITS = True


def _module(cal: Calibration) -> ModuleType:
    sensor = c.sensor_of(cal)
    if sensor == "magnetometer":
        return _px4_mag
    if sensor in ("accelerometer", "gyroscope"):
        return _px4_imu
    raise CalibfitError(f"px4 export has no parameters for sensor_type {sensor!r}",
                        field="sensor_type")


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``.params`` text, notes for the user, and the dropped terms."""
    return _module(cal).render(cal, opts)


def loss(cal: Calibration, opts: c.ExportOptions, params: dict[str, float]) -> Loss:
    """The loss of the parsed file through PX4's code path."""
    return _module(cal).loss(cal, opts, params)


def parse(text: str) -> dict[str, float]:
    """Parameter name → value of a QGroundControl ``.params`` text (INT32 kept exact)."""
    out: dict[str, float] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split("\t")
        if len(parts) != 5:
            raise ValueError(f"line {lineno}: expected 5 tab-separated fields, got {len(parts)}")
        out[parts[2]] = int(parts[3]) if int(parts[4]) == INT32 else float(parts[3])
    return out


def correct(params: dict[str, float], x: NDArray[np.float64], temperature_c: float,
            device_id: int | None = None) -> NDArray[np.float64]:
    """PX4's accelerometer path on driver output ``x`` (N, 3) at one temperature.

    ``device_id`` defaults to the id in ``CAL_ACCn_ID`` of the file (the
    first slot written), i.e. the file applied to the sensor it names.
    """
    if device_id is None:
        ids = [v for k, v in params.items() if k.startswith("CAL_ACC") and k.endswith("_ID")]
        device_id = fw.device_id_unsigned(ids[0]) if ids else UNKNOWN_DEVICE
    return fw.apply_accel(x, temperature_c, params, device_id=device_id, republish=False)
