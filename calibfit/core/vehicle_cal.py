"""The accelerometer calibration a vehicle applies, from the parameters stored in its log.

A flight controller logs its accelerometer either before its own calibration
(PX4 ``sensor_accel``: the driver's m/s² output) or after it (PX4
``sensor_combined``, ArduPilot ``IMU`` and ``ACC``). To fit the driver output
that exported parameters apply to, the log readers undo the active
calibration; to check a vehicle after loading new parameters, they apply it.

The arithmetic is the firmware's own code path,
:mod:`calibfit.core.firmware.px4` (``CAL_ACCn_ID`` slot matching, the 0.01
change rule at boot, ``TC_A*`` thermal offsets with their ``TC_Aj_ID``
match, clipping and 1 °C republish rule) and
:mod:`calibfit.core.firmware.ardupilot` (``INS_ACC*OFFS``/``SCAL`` and
``INS_TCALn``), which stop before the rotation. This module adds the
rotation the logged corrected vector went through:

- PX4: an internal sensor (``CAL_ACCn_ROT = −1``) is rotated by the board's
  small offsets ``SENS_BOARD_{X,Y,Z}_OFF`` (degrees; ``matrix::Dcmf(Eulerf(
  roll, pitch, yaw))``, ``src/lib/sensor_calibration/Utilities.cpp``,
  ``GetBoardRotationMatrix``) with ``SENS_BOARD_ROT = 0``;
- ArduPilot: ``AHRS_ORIENTATION = 0`` (no rotation).

Other rotations (a board mounted at 90°, an external sensor's
``CAL_ACCn_ROT``) are refused by name: their rotation tables are not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import ardupilot as ap
from calibfit.core.firmware import px4

__all__ = ["VehicleCal", "ardupilot_cal", "px4_cal", "triad_correct"]


@dataclass(frozen=True)
class VehicleCal:
    """One accelerometer's active calibration, as the firmware applies it.

    Attributes
    ----------
    firmware : str
        ``px4`` or ``ardupilot``.
    params : mapping
        The stored parameters.
    device_id : int
        PX4: the device (unsigned); ArduPilot: unused (0).
    instance : int
        ArduPilot IMU 1–3; PX4: unused (0).
    rotation : ndarray, shape (3, 3)
        Applied after the firmware's correction (identity, or PX4's board offsets).
    thermal : bool
        Thermal correction runs for this sensor.
    summary : str
        The calibration in words (parameters, values, what the firmware ignores).
    identity : bool
        The calibration changes nothing.
    """

    firmware: str
    params: Mapping[str, float] = field(repr=False)
    device_id: int
    instance: int
    rotation: NDArray[np.float64]
    thermal: bool
    summary: str
    identity: bool

    @property
    def is_identity(self) -> bool:
        """True when the calibration changes nothing (never set, or not applied)."""
        return self.identity

    def _temperature(self, temperature: NDArray[np.float64] | None, n: int
                     ) -> NDArray[np.float64]:
        if temperature is not None:
            return np.asarray(temperature, dtype=float)
        if self.thermal:
            raise CalibfitError("thermal compensation is on but the log has no temperature for "
                                "this stream", field="temperature")
        return np.full(n, 25.0)  # unused: no thermal term runs

    def correct(self, x: NDArray[np.float64],
                temperature: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """The firmware's output for driver output ``x`` (n, 3), samples in time order."""
        x = np.asarray(x, dtype=float)
        t = self._temperature(temperature, len(x))
        if self.firmware == "px4":
            a = px4.apply_accel(x, t, self.params, device_id=self.device_id)
        else:
            a = ap.apply_accel(x, t, self.params, instance=self.instance)
        return a @ self.rotation.T

    def undo(self, a: NDArray[np.float64],
             temperature: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """The driver output the firmware turned into ``a`` (the inverse of :meth:`correct`)."""
        a = np.asarray(a, dtype=float) @ self.rotation
        t = self._temperature(temperature, len(a))
        if self.firmware == "px4":
            return px4.undo_accel(a, t, self.params, device_id=self.device_id)
        return ap.undo_accel(a, t, self.params, instance=self.instance)

    def describe(self) -> str:
        """One line: the parameters and their values."""
        return self.summary


def _vec_text(v: NDArray[np.float64]) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"


def _euler_dcm(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """PX4 ``matrix::Dcmf(Eulerf(roll, pitch, yaw))`` (body to world, 3-2-1)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cp * cy, -cr * sy + sr * sp * cy, sr * sy + cr * sp * cy],
        [cp * sy, cr * cy + sr * sp * sy, -sr * cy + cr * sp * sy],
        [-sp, sr * cp, cr * cp]])


def _px4_rotation(params: Mapping[str, float], slot: int | None) -> NDArray[np.float64]:
    rot = int(params.get(f"CAL_ACC{slot}_ROT", -1)) if slot is not None else -1
    board = int(params.get("SENS_BOARD_ROT", 0))
    if rot not in (-1, 0):
        raise CalibfitError(f"is {rot}: a rotated external sensor is not supported",
                            field=f"CAL_ACC{slot}_ROT")
    if rot == -1 and board != 0:
        raise CalibfitError(f"is {board}: a rotated board is not supported (only the small "
                            "SENS_BOARD_*_OFF angles are)", field="SENS_BOARD_ROT")
    if rot == 0:
        return np.eye(3)
    angles = (math.radians(float(np.float32(params.get(f"SENS_BOARD_{a}_OFF", 0.0))))
              for a in "XYZ")
    return _euler_dcm(*angles)


def px4_cal(params: Mapping[str, float], device_id: int | None) -> VehicleCal:
    """The PX4 calibration of accelerometer ``device_id`` from a log's parameters.

    Parameters
    ----------
    params : mapping
        The log's parameters (ULog ``initial_parameters``).
    device_id : int or None
        The accelerometer's device id; None (unknown) matches no slot.

    Returns
    -------
    VehicleCal
        With the firmware's own rules: no ``CAL_ACCn_ID`` match → no
        calibration; a stored vector within 0.01 of the boot value is not
        taken (named in the summary).

    Raises
    ------
    CalibfitError
        The sensor or board is rotated.
    """
    dev = 0 if device_id is None else int(device_id) % 2**32
    st = px4.sensor_state(params, "ACC", dev)
    rotation = _px4_rotation(params, st.slot)
    if st.slot is None:
        text = (f"none: no CAL_ACCn_ID is device {dev}, so PX4 applies no calibration to it"
                if dev else "none: the stream names no device")
    else:
        text = (f"CAL_ACC{st.slot}_* offsets {_vec_text(st.offset)} m/s², scales "
                f"{_vec_text(np.diag(st.scale))}")
        if st.ignored:
            text += f" ({', '.join(st.ignored)} stored but not taken: the 0.01 change rule)"
    if st.thermal is not None:
        text += f"; thermal TC_A{st.thermal.slot}_* on"
    if not np.allclose(rotation, np.eye(3), atol=0, rtol=0):
        text += "; board offsets SENS_BOARD_*_OFF"
    identity = (not np.any(st.offset) and np.array_equal(st.scale, np.eye(3))
                and st.thermal is None and np.array_equal(rotation, np.eye(3)))
    if identity and st.slot is not None:
        text = f"PX4 defaults on CAL_ACC{st.slot} (offsets 0, scales 1): no calibration"
    return VehicleCal("px4", dict(params), dev, 0, rotation, st.thermal is not None, text,
                      bool(identity))


def ardupilot_cal(params: Mapping[str, float], instance: int) -> VehicleCal:
    """The ArduPilot calibration of IMU ``instance`` (0-based, the log's ``I``).

    Raises
    ------
    CalibfitError
        The board is rotated (``AHRS_ORIENTATION`` ≠ 0).
    """
    if int(params.get("AHRS_ORIENTATION", 0)) != 0:
        raise CalibfitError(f"is {int(params['AHRS_ORIENTATION'])}: a rotated board is not "
                            "supported", field="AHRS_ORIENTATION")
    n = instance + 1
    offs, scal, _ = ap.accel_names(n)
    off = np.array([float(np.float32(params.get(f"{offs}_{a}", 0.0))) for a in "XYZ"])
    sc = np.array([float(np.float32(params.get(f"{scal}_{a}", 1.0))) for a in "XYZ"])
    sc = np.where(np.all(sc == 0), 1.0, sc)  # all zero (never set) means 1
    tc = ap.temp_cal(params, n)
    text = f"{offs}_* {_vec_text(off)} m/s², {scal}_* {_vec_text(sc)}"
    if tc.enabled:
        text += f"; INS_TCAL{n}_* on ({tc.min_c:g}…{tc.max_c:g} °C)"
    identity = not np.any(off) and np.all(sc == 1.0) and not tc.enabled
    if identity:
        text = f"ArduPilot defaults on IMU {n} (offsets 0, scales 1): no calibration"
    return VehicleCal("ardupilot", dict(params), 0, n, np.eye(3), tc.enabled, text,
                      bool(identity))


#: PX4 parameter family of each triad (``CAL_GYROn_*``, ``CAL_MAGn_*``).
_PX4_FAMILY = {"gyroscope": "GYRO", "magnetometer": "MAG"}


def _triad_checks(firmware: str, params: Mapping[str, float], sensor: str,
                  slot: int | None) -> None:
    """Refuse the rotations the gyroscope/magnetometer model leaves out (by parameter name)."""
    if firmware == "ardupilot":
        if int(params.get("AHRS_ORIENTATION", 0)) != 0:
            raise CalibfitError(f"is {int(params['AHRS_ORIENTATION'])}: a rotated board is not "
                                "supported", field="AHRS_ORIENTATION")
        return
    rot = int(params.get(f"CAL_{_PX4_FAMILY[sensor]}{slot}_ROT", -1)) if slot is not None else -1
    if rot not in (-1, 0):
        raise CalibfitError(f"is {rot}: a rotated external sensor is not supported",
                            field=f"CAL_{_PX4_FAMILY[sensor]}{slot}_ROT")
    if rot == -1:
        for name in ("SENS_BOARD_ROT", "SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF",
                     "SENS_BOARD_Z_OFF"):
            if float(params.get(name, 0.0)) != 0.0:
                raise CalibfitError(f"is {params[name]:g}: the board rotation of gyroscope and "
                                    "magnetometer streams is not modelled", field=name)


def triad_correct(firmware: str, params: Mapping[str, float], sensor: str,
                  x: NDArray[np.float64], temperature: NDArray[np.float64] | None, *,
                  device_id: int | None, instance: int, undo: bool) -> NDArray[np.float64]:
    """A gyroscope or magnetometer stream through the vehicle's calibration, or back.

    The firmware's arithmetic (:mod:`calibfit.core.firmware.px4`:
    ``CAL_GYROn_*OFF`` and ``TC_G*``, ``CAL_MAGn_*OFF``/``*SCALE``/``*ODIAG``
    at zero power; :mod:`calibfit.core.firmware.ardupilot`: ``INS_GYROFFS``
    and ``INS_TCALn`` gyro terms, ``COMPASS_OFS``/``DIA``/``ODI``/``SCALE``),
    with no board rotation (refused when the parameters name one).

    Parameters
    ----------
    firmware : str
        ``px4`` or ``ardupilot``.
    params : mapping
    sensor : str
        ``gyroscope`` or ``magnetometer``.
    x : ndarray, shape (n, 3)
        Driver output (``undo`` False) or the vehicle's corrected output.
    temperature : ndarray, shape (n,), or None
        °C (the gyroscope's thermal terms; 25 °C when absent).
    device_id : int or None
        PX4: the device, matched to a ``CAL_*n_ID`` slot (None: no slot).
    instance : int
        ArduPilot: the 0-based instance (``I``).
    undo : bool

    Returns
    -------
    ndarray, shape (n, 3)

    Raises
    ------
    CalibfitError
        A board or sensor rotation the model leaves out.
    """
    t = np.full(len(x), 25.0) if temperature is None else np.asarray(temperature, float)
    if firmware == "px4":
        fam = _PX4_FAMILY[sensor]
        dev = 0 if device_id is None else int(device_id) % 2**32
        _triad_checks(firmware, params, sensor, px4.calibration_slot(params, fam, dev))
        if sensor == "gyroscope":
            f = px4.undo_gyro if undo else px4.apply_gyro
            return f(x, t, params, device_id=dev)
        g = px4.undo_mag if undo else px4.apply_mag
        return g(x, params, device_id=dev)
    _triad_checks(firmware, params, sensor, None)
    if sensor == "gyroscope":
        h = ap.undo_gyro if undo else ap.apply_gyro
        return h(x, t, params, instance=instance + 1)
    k = ap.undo_mag if undo else ap.apply_mag
    return k(x, params, instance=instance + 1)
