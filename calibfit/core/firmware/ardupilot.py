"""What ArduPilot does with ``INS_ACC*``, ``INS_GYR*``, ``INS_TCALn_*`` and ``COMPASS_*``.

Written from ArduPilot (files in :data:`SOURCES`):

- ``libraries/AP_InertialSensor/AP_InertialSensor_Backend.cpp``,
  ``_rotate_and_correct_accel``: temperature correction, then
  ``(x − INS_ACCOFFS) ⊙ INS_ACCSCAL``, then the board rotation;
  ``_rotate_and_correct_gyro``: temperature correction, then
  ``− INS_GYROFFS``, then the board rotation.
- ``libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp``,
  ``TCal::correct_sensor``: only when ``INS_TCALn_ENABLE`` is 1 (2 is
  "learn"), ``v −= p(clip(T) − 35) − p(clip(T_cal) − 35)`` with
  ``clip`` = ``constrain_float(·, TMIN, TMAX)``, the fixed
  ``TEMP_REFERENCE`` 35 °C, ``T_cal`` = ``INS_ACCn_CALTEMP`` (accelerometer)
  or ``INS_GYRn_CALTEMP`` (gyroscope), and ``polynomial_eval``
  ``p(y) = (c1 + (c2 + c3·y)·y)·y·1e−6``. ``TMIN``/``TMAX`` are used as
  stored: their ``@Range −70 80`` is parameter-editor metadata, the firmware
  never clips them.
- ``libraries/AP_Compass/AP_Compass_Backend.cpp``, ``correct_field``:
  ``m = D·(s·(x + COMPASS_OFS))`` with ``D`` the symmetric matrix of
  ``COMPASS_DIA_*`` (all zero → 1) and ``COMPASS_ODI_*`` (xy, xz, yz), and
  ``s = COMPASS_SCALE`` applied only inside ``[1/1.5, 1.5]``
  (``Compass::have_scale_factor``, ``COMPASS_MAX_SCALE_FACTOR``); motor
  compensation is zero at rest. The field is in milligauss and is rotated to
  the body frame (``rotate_field``) *before* this correction.

Parameters are float32. Units: accelerometer m/s², gyroscope rad/s,
magnetometer milligauss.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "COMPASS_SCALE_LIMITS",
    "SCALE_FACTOR",
    "SOURCES",
    "TEMP_REFERENCE",
    "TempCal",
    "accel_names",
    "apply_accel",
    "apply_gyro",
    "apply_mag",
    "compass_names",
    "default",
    "gyro_names",
    "temp_cal",
    "undo_accel",
    "undo_gyro",
    "undo_mag",
]

#: Firmware file → the version these models follow.
SOURCES: Final = {
    "libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp":
        "b44478217fa4d7c33db9547391a912c5ffec71c8",
    "libraries/AP_InertialSensor/AP_InertialSensor_Backend.cpp":
        "4.1+ (HAL_INS_TEMPERATURE_CAL_ENABLE; _rotate_and_correct_accel/_gyro)",
    "libraries/AP_Compass/AP_Compass_Backend.cpp":
        "4.x (correct_field with Compass::have_scale_factor)",
    # names and defaults: INS_ACCn_CALTEMP / INS_GYRn_CALTEMP -300, INS_GYR_CAL 1
    "libraries/AP_InertialSensor/AP_InertialSensor.cpp": "4.x (var_info)",
}

#: ``TEMP_REFERENCE`` of ``AP_InertialSensor_tempcal.cpp``, °C.
TEMP_REFERENCE: Final = 35.0
#: ``SCALE_FACTOR``: the stored coefficients are 1e6 × the polynomial's.
SCALE_FACTOR: Final = 1.0e6
#: ``[COMPASS_MIN_SCALE_FACTOR, COMPASS_MAX_SCALE_FACTOR]`` = ``[1/1.5, 1.5]``.
COMPASS_SCALE_LIMITS: Final = (1.0 / 1.5, 1.5)
#: ``INS_ACCn_CALTEMP``/``INS_GYRn_CALTEMP`` default (not calibrated).
_CALTEMP_DEFAULT: Final = -300.0
_AXES = "XYZ"


def accel_names(n: int) -> tuple[str, str, str]:
    """``(offsets, scales, caltemp)`` parameter prefixes of IMU ``n`` (1–3)."""
    acc = "" if n == 1 else str(n)
    return f"INS_ACC{acc}OFFS", f"INS_ACC{acc}SCAL", f"INS_ACC{n}_CALTEMP"


def gyro_names(n: int) -> tuple[str, str]:
    """``(offsets, caltemp)`` parameter prefixes of IMU ``n`` (1–3)."""
    return ("INS_GYROFFS" if n == 1 else f"INS_GYR{n}OFFS"), f"INS_GYR{n}_CALTEMP"


def compass_names(n: int) -> tuple[str, str, str, str]:
    """``(offsets, diagonals, off-diagonals, scale)`` of compass ``n`` (1–3)."""
    s = "" if n == 1 else str(n)
    return f"COMPASS_OFS{s}", f"COMPASS_DIA{s}", f"COMPASS_ODI{s}", f"COMPASS_SCALE{s}"


def default(name: str) -> float:
    """ArduPilot's default of ``name``: scales 1, ``CALTEMP`` −300, ``TMAX`` 70, else 0."""
    if "ACC" in name and "SCAL_" in name:
        return 1.0
    if name.endswith("_CALTEMP"):
        return _CALTEMP_DEFAULT
    if name.startswith("INS_TCAL") and name.endswith("_TMAX"):
        return 70.0
    return 0.0


def _f(params: Mapping[str, float], name: str) -> float:
    return float(np.float32(params[name])) if name in params else default(name)


def _vec(params: Mapping[str, float], prefix: str) -> NDArray[np.float64]:
    return np.array([_f(params, f"{prefix}_{a}") for a in _AXES])


def _constrain(t: NDArray[np.float64], lo: float, hi: float) -> NDArray[np.float64]:
    """``constrain_float``: below ``lo`` → ``lo``, else above ``hi`` → ``hi``."""
    return np.where(t < lo, lo, np.where(t > hi, hi, t))


@dataclass(frozen=True)
class TempCal:
    """One ``INS_TCALn`` block.

    Attributes
    ----------
    enabled : bool
        ``ENABLE`` is 1.
    min_c, max_c : float
        ``TMIN``, ``TMAX`` as stored (no clipping to the ``@Range``).
    accel, gyro : ndarray, shape (3, 3)
        ``ACCp_{X,Y,Z}`` and ``GYRp_{X,Y,Z}``: row ``p − 1``, stored values
        (×1e6).
    """

    enabled: bool
    min_c: float
    max_c: float
    accel: NDArray[np.float64]
    gyro: NDArray[np.float64]

    def poly(self, coeff: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``polynomial_eval``: (N, 3) at ``y`` (N,)."""
        y = y[:, None]
        return (coeff[0] + (coeff[1] + coeff[2] * y) * y) * y / SCALE_FACTOR

    def correction(self, coeff: NDArray[np.float64], temperature_c: ArrayLike,
                   cal_temp_c: float) -> NDArray[np.float64]:
        """What ``correct_sensor`` subtracts, (N, 3): ``p(clip(T) − 35) − p(clip(T_cal) − 35)``."""
        t = np.atleast_1d(np.asarray(temperature_c, dtype=float))
        if not self.enabled:
            return np.zeros((len(t), 3))
        tc = _constrain(np.array([cal_temp_c]), self.min_c, self.max_c)
        return (self.poly(coeff, _constrain(t, self.min_c, self.max_c) - TEMP_REFERENCE)
                - self.poly(coeff, tc - TEMP_REFERENCE))


def temp_cal(params: Mapping[str, float], n: int) -> TempCal:
    """The ``INS_TCALn`` block of IMU ``n`` as the firmware uses it."""
    p = f"INS_TCAL{n}"
    return TempCal(
        enabled=int(_f(params, f"{p}_ENABLE")) == 1,
        min_c=_f(params, f"{p}_TMIN"),
        max_c=_f(params, f"{p}_TMAX"),
        accel=np.array([_vec(params, f"{p}_ACC{k}") for k in (1, 2, 3)]),
        gyro=np.array([_vec(params, f"{p}_GYR{k}") for k in (1, 2, 3)]),
    )


def _rows(x: ArrayLike) -> NDArray[np.float64]:
    return np.atleast_2d(np.asarray(x, dtype=float))


def _accel_scale(params: Mapping[str, float], name: str) -> NDArray[np.float64]:
    s = _vec(params, name)
    return np.ones(3) if np.all(s == 0) else s


def apply_accel(driver_out: ArrayLike, temperature_c: ArrayLike, params: Mapping[str, float],
                *, instance: int = 1) -> NDArray[np.float64]:
    """ArduPilot's corrected acceleration (N, 3), m/s², before the board rotation.

    Parameters
    ----------
    driver_out : array_like, shape (N, 3)
        The backend's m/s² output after the sensor orientation.
    temperature_c : array_like, shape (N,) or scalar
    params : mapping
    instance : int
        IMU 1–3.
    """
    x = _rows(driver_out)
    offs, scal, caltemp = accel_names(instance)
    tc = temp_cal(params, instance)
    v = x - tc.correction(tc.accel, np.broadcast_to(temperature_c, (len(x),)), _f(params, caltemp))
    return (v - _vec(params, offs)) * _accel_scale(params, scal)


def undo_accel(corrected: ArrayLike, temperature_c: ArrayLike, params: Mapping[str, float],
               *, instance: int = 1) -> NDArray[np.float64]:
    """The backend output (N, 3) that :func:`apply_accel` turns into ``corrected``."""
    a = _rows(corrected)
    offs, scal, caltemp = accel_names(instance)
    tc = temp_cal(params, instance)
    v = a / _accel_scale(params, scal) + _vec(params, offs)
    return v + tc.correction(tc.accel, np.broadcast_to(temperature_c, (len(a),)),
                             _f(params, caltemp))


def apply_gyro(driver_out: ArrayLike, temperature_c: ArrayLike, params: Mapping[str, float],
               *, instance: int = 1) -> NDArray[np.float64]:
    """ArduPilot's corrected rate (N, 3), rad/s: temperature correction, then ``− INS_GYROFFS``."""
    x = _rows(driver_out)
    offs, caltemp = gyro_names(instance)
    tc = temp_cal(params, instance)
    v = x - tc.correction(tc.gyro, np.broadcast_to(temperature_c, (len(x),)), _f(params, caltemp))
    return v - _vec(params, offs)


def undo_gyro(corrected: ArrayLike, temperature_c: ArrayLike, params: Mapping[str, float],
              *, instance: int = 1) -> NDArray[np.float64]:
    """The backend output (N, 3) that :func:`apply_gyro` turns into ``corrected``."""
    w = _rows(corrected)
    offs, caltemp = gyro_names(instance)
    tc = temp_cal(params, instance)
    return w + _vec(params, offs) + tc.correction(
        tc.gyro, np.broadcast_to(temperature_c, (len(w),)), _f(params, caltemp))


def _soft_iron(params: Mapping[str, float], instance: int) -> tuple[float, NDArray[np.float64]]:
    _, dia, odi, scale = compass_names(instance)
    d = _vec(params, dia)
    if np.all(d == 0):
        d = np.ones(3)
    o = _vec(params, odi)
    mat = np.array([[d[0], o[0], o[1]], [o[0], d[1], o[2]], [o[1], o[2], d[2]]])
    s = _f(params, scale)
    lo, hi = COMPASS_SCALE_LIMITS
    return (s if lo <= s <= hi else 1.0), mat


def apply_mag(driver_out: ArrayLike, params: Mapping[str, float], *, instance: int = 1
              ) -> NDArray[np.float64]:
    """ArduPilot's corrected field (N, 3), milligauss: ``D·(s·(x + COMPASS_OFS))``.

    ``driver_out`` is the backend's field after ``rotate_field`` (body frame).
    """
    x = _rows(driver_out)
    ofs = compass_names(instance)[0]
    s, mat = _soft_iron(params, instance)
    return ((x + _vec(params, ofs)) * s) @ mat.T


def undo_mag(corrected: ArrayLike, params: Mapping[str, float], *, instance: int = 1
             ) -> NDArray[np.float64]:
    """The backend field (N, 3) that :func:`apply_mag` turns into ``corrected``."""
    m = _rows(corrected)
    ofs = compass_names(instance)[0]
    s, mat = _soft_iron(params, instance)
    return np.linalg.solve(mat, m.T).T / s - _vec(params, ofs)
