"""The accelerometer calibration a vehicle applies, from the parameters stored in its log.

A flight controller logs its accelerometer either before its own calibration
(PX4 ``sensor_accel``: the driver's m/s² output) or after it (PX4
``sensor_combined``, ArduPilot ``IMU`` and ``ACC``). To fit the driver output
that exported parameters apply to, the log readers undo the active
calibration; to check a vehicle after loading new parameters, they apply it.
This module is that calibration, read from the log's parameters:

PX4 (``src/lib/sensor_calibration/Accelerometer.cpp``, ``Correct``; thermal
offsets from ``src/modules/temperature_compensation/TemperatureCompensation.cpp``,
``calc_thermal_offsets_3D``)::

    a = R · ((x − o_T − o) ⊙ s)
    o_T = X0 + X1·d + X2·d² + X3·d³,   d = clip(T, TMIN, TMAX) − TREF

with ``o = CAL_ACCn_{X,Y,Z}OFF``, ``s = CAL_ACCn_{X,Y,Z}SCALE`` of the slot
whose ``CAL_ACCn_ID`` is the device, ``o_T`` from the ``TC_Am_*`` slot whose
``TC_Am_ID`` is the device when ``TC_A_ENABLE = 1``, and ``R`` the board
rotation (``SENS_BOARD_ROT``, ``SENS_BOARD_{X,Y,Z}_OFF``) for an internal
sensor (``CAL_ACCn_ROT = −1``).

ArduPilot (``libraries/AP_InertialSensor/AP_InertialSensor_Backend.cpp``,
``_rotate_and_correct_accel``; ``AP_InertialSensor_tempcal.cpp``,
``correct_accel``)::

    x' = x − p(clip(T) − 35) + p(clip(T_cal) − 35)
    a  = R_board · ((x' − INS_ACCOFFS) ⊙ INS_ACCSCAL)

Only rotations that are the identity up to the small board offsets are
supported (a rotated board is refused by name): a board rotated by 90° needs
its rotation table, which this module does not hold. The full firmware-path
models (thresholds, republish rule) are the exporters'; this one is the
arithmetic a log was recorded through.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import CalibfitError

__all__ = ["VehicleCal", "ardupilot_cal", "px4_cal"]

_AXES = "XYZ"
#: ArduPilot's fixed thermal reference (``TEMP_REFERENCE``) and coefficient scale.
AP_TEMP_REFERENCE = 35.0
AP_SCALE_FACTOR = 1.0e6


@dataclass(frozen=True)
class VehicleCal:
    """One accelerometer's active calibration, as the firmware applies it.

    Attributes
    ----------
    firmware : str
        ``px4`` or ``ardupilot``.
    offset, scale : ndarray, shape (3,)
        ``o`` and ``s`` above (m/s², 1).
    rotation : ndarray, shape (3, 3)
        ``R`` (identity, or the small board offsets).
    thermal : ndarray, shape (4, 3) or None
        Polynomial coefficients (rows: powers 0–3) of the thermal offset in
        the firmware's own variable, None when thermal correction is off.
    t_ref : float
        PX4 ``TREF``; ArduPilot 35 °C.
    t_range : tuple of float
        Clip range of the temperature.
    t_cal : float or None
        ArduPilot ``INS_ACCn_CALTEMP`` (the thermal term is relative to it).
    names : tuple of str
        The parameters that hold it (for messages and reports).
    note : str
        Why the calibration is the identity although parameters are stored
        (PX4: no ``CAL_ACCn_ID`` is the device).
    """

    firmware: str
    offset: NDArray[np.float64]
    scale: NDArray[np.float64]
    rotation: NDArray[np.float64]
    thermal: NDArray[np.float64] | None
    t_ref: float
    t_range: tuple[float, float]
    t_cal: float | None
    names: tuple[str, ...]
    note: str = ""

    @property
    def is_identity(self) -> bool:
        """True when the calibration changes nothing (never set)."""
        return (not np.any(self.offset) and np.all(self.scale == 1.0)
                and np.array_equal(self.rotation, np.eye(3)) and self.thermal is None)

    def _thermal_offset(self, temperature: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """The offset the thermal term subtracts, per sample (n, 3), or zeros."""
        if self.thermal is None:
            return np.zeros((1, 3))
        if temperature is None:
            raise CalibfitError("thermal compensation is on but the log has no temperature",
                                field="temperature")
        lo, hi = self.t_range

        def poly(t: NDArray[np.float64]) -> NDArray[np.float64]:
            d = (np.clip(t, lo, hi) - self.t_ref)[:, None]
            c = self.thermal
            assert c is not None
            return c[0] + d * (c[1] + d * (c[2] + d * c[3]))

        off = poly(np.asarray(temperature, dtype=float))
        if self.t_cal is not None:  # ArduPilot: relative to the calibration temperature
            off = off - poly(np.array([self.t_cal]))
        return off

    def correct(self, x: NDArray[np.float64],
                temperature: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """The firmware's output for driver output ``x`` (n, 3) at ``temperature`` (n,)."""
        y = (np.asarray(x, dtype=float) - self._thermal_offset(temperature) - self.offset)
        return (y * self.scale) @ self.rotation.T

    def undo(self, a: NDArray[np.float64],
             temperature: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """The driver output the firmware turned into ``a`` (the inverse of :meth:`correct`)."""
        y = (np.asarray(a, dtype=float) @ self.rotation) / self.scale
        return y + self.offset + self._thermal_offset(temperature)

    def describe(self) -> str:
        """One line: the parameters and their values."""
        if self.note:
            return self.note
        if self.is_identity:
            return f"{self.firmware} defaults (no calibration: {self.names[0]}… unset)"
        off = ", ".join(f"{v:.6g}" for v in self.offset)
        sc = ", ".join(f"{v:.6g}" for v in self.scale)
        therm = "" if self.thermal is None else f"; thermal on ({self.names[-1]})"
        return f"{self.names[0]}… offsets [{off}] m/s², scales [{sc}]{therm}"


def _f(params: Mapping[str, float], name: str, default: float) -> float:
    value = params.get(name, default)
    return float(np.float32(value))  # the firmware holds float32


def _euler_dcm(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """PX4 ``matrix::Dcmf(Eulerf(roll, pitch, yaw))`` (body to world, 3-2-1)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cp * cy, -cr * sy + sr * sp * cy, sr * sy + cr * sp * cy],
        [cp * sy, cr * cy + sr * sp * sy, -sr * cy + cr * sp * sy],
        [-sp, sr * cp, cr * cp]])


def px4_cal(params: Mapping[str, float], device_id: int | None) -> VehicleCal:
    """The PX4 calibration of accelerometer ``device_id`` from a log's parameters.

    Parameters
    ----------
    params : mapping
        The log's parameters (ULog ``initial_parameters``).
    device_id : int or None
        The accelerometer's device id (``sensor_accel.device_id``); None
        picks ``CAL_ACC0``.

    Returns
    -------
    VehicleCal

    Raises
    ------
    CalibfitError
        The sensor or board is rotated. (No slot for the device is the
        identity, as on the vehicle, with a ``note``.)
    """
    slots = [n for n in range(4) if f"CAL_ACC{n}_XOFF" in params]
    if device_id is None:
        n = slots[0] if slots else 0
    else:
        found = [k for k in slots if int(params.get(f"CAL_ACC{k}_ID", -1)) & 0xFFFFFFFF
                 == device_id & 0xFFFFFFFF]
        if not found:  # PX4 then applies no calibration to this device
            return VehicleCal("px4", np.zeros(3), np.ones(3), np.eye(3), None, 25.0,
                              (0.0, 100.0), None, ("CAL_ACCn_ID",),
                              note=f"none: no CAL_ACCn_ID is device {device_id}, so PX4 "
                              "applies no calibration to it")
        n = found[0]
    p = f"CAL_ACC{n}_"
    offset = np.array([_f(params, f"{p}{a}OFF", 0.0) for a in _AXES])
    scale = np.array([_f(params, f"{p}{a}SCALE", 1.0) for a in _AXES])
    rot = int(params.get(f"{p}ROT", -1))
    board = int(params.get("SENS_BOARD_ROT", 0))
    if rot not in (-1, 0) or (rot == -1 and board != 0):
        name = f"{p}ROT" if rot not in (-1, 0) else "SENS_BOARD_ROT"
        raise CalibfitError(f"is {rot if rot not in (-1, 0) else board}: a rotated sensor is "
                            "not supported (only the small SENS_BOARD_*_OFF angles are)",
                            field=name)
    rotation = np.eye(3)
    if rot == -1:  # internal sensor: the board's small offsets (degrees)
        r, pi, y = (math.radians(_f(params, f"SENS_BOARD_{a}_OFF", 0.0)) for a in _AXES)
        rotation = _euler_dcm(r, pi, y)
    thermal, t_ref, t_range = None, 25.0, (0.0, 100.0)
    tname = "TC_A_ENABLE"
    if int(params.get("TC_A_ENABLE", 0)) == 1 and device_id is not None:
        for m in range(4):
            if int(params.get(f"TC_A{m}_ID", 0)) & 0xFFFFFFFF == device_id & 0xFFFFFFFF:
                q = f"TC_A{m}_"
                thermal = np.array([[_f(params, f"{q}X{k}_{j}", 0.0) for j in range(3)]
                                    for k in range(4)])
                t_ref = _f(params, f"{q}TREF", 25.0)
                t_range = (_f(params, f"{q}TMIN", 0.0), _f(params, f"{q}TMAX", 100.0))
                tname = f"{q}*"
                break
    return VehicleCal("px4", offset, scale, rotation, thermal, t_ref, t_range, None,
                      (f"{p}XOFF", f"{p}XSCALE", tname))


def ardupilot_cal(params: Mapping[str, float], instance: int) -> VehicleCal:
    """The ArduPilot calibration of IMU ``instance`` (0-based) from a log's ``PARM`` values.

    Raises
    ------
    CalibfitError
        The board is rotated (``AHRS_ORIENTATION`` ≠ 0).
    """
    n = instance + 1
    acc = "" if n == 1 else str(n)
    if int(params.get("AHRS_ORIENTATION", 0)) != 0:
        raise CalibfitError(f"is {int(params['AHRS_ORIENTATION'])}: a rotated board is not "
                            "supported", field="AHRS_ORIENTATION")
    offset = np.array([_f(params, f"INS_ACC{acc}OFFS_{a}", 0.0) for a in _AXES])
    scale = np.array([_f(params, f"INS_ACC{acc}SCAL_{a}", 1.0) for a in _AXES])
    scale = np.where(scale == 0.0, 1.0, scale)  # 0 (never set) means 1 in the firmware
    tcal = f"INS_TCAL{n}"
    thermal, t_range, t_cal = None, (0.0, 70.0), None
    if int(params.get(f"{tcal}_ENABLE", 0)) == 1:
        c = [[_f(params, f"{tcal}_ACC{k}_{a}", 0.0) / AP_SCALE_FACTOR for a in _AXES]
             for k in (1, 2, 3)]
        thermal = np.array([[0.0, 0.0, 0.0], *c])
        t_range = (_f(params, f"{tcal}_TMIN", 0.0), _f(params, f"{tcal}_TMAX", 70.0))
        t_cal = _f(params, f"INS_ACC{n}_CALTEMP", -300.0)
    return VehicleCal("ardupilot", offset, scale, np.eye(3), thermal, AP_TEMP_REFERENCE,
                      t_range, t_cal, (f"INS_ACC{acc}OFFS_X", f"INS_ACC{acc}SCAL_X",
                                       f"{tcal}_*"))
