"""What PX4 does with ``CAL_ACCn_*``, ``CAL_GYROn_*``, ``CAL_MAGn_*`` and ``TC_A*``/``TC_G*``.

Written from PX4-Autopilot (commit of each file in :data:`SOURCES`):

- ``src/lib/sensor_calibration/Utilities.cpp``, ``FindCurrentCalibrationIndex``:
  a sensor takes the calibration slot ``n`` whose ``CAL_<S>n_ID`` (int32,
  compared as uint32) equals its device id; none (or device id 0) → the
  driver object is ``Reset()``: offset 0, scale 1, no calibration at all.
- ``Accelerometer.cpp``, ``Gyroscope.cpp``, ``Magnetometer.cpp``,
  ``set_offset``/``set_scale``/``set_offdiagonal``: a parameter vector is
  taken only if it differs from the value the object holds by more than 0.01
  (``longerThan(0.01f)``: ``|new − current|² > 0.01²``, the norm over the
  three axes); at boot the object holds its ``Reset()`` values (offset 0,
  scale 1, off-diagonal 0), so a correction that small is never applied.
  Scales must also be positive.
- ``Accelerometer.hpp``/``Gyroscope.hpp``/``Magnetometer.hpp``, ``Correct``:
  ``a = R·((x − o_T − o) ⊙ s)``, ``ω = R·(x − o_T − o)``,
  ``m = R·(S·(x + P·c − o))`` with ``S`` the symmetric matrix of
  ``{X,Y,Z}SCALE`` (diagonal) and ``{X,Y,Z}ODIAG`` (xy, xz, yz).
- ``src/modules/temperature_compensation/TemperatureCompensation.cpp``:
  thermal offsets run only when ``TC_A_ENABLE`` (``TC_G_ENABLE``) is 1 and a
  slot ``j`` has ``TC_Aj_ID`` equal to the device id (default 0 never
  matches); ``calc_thermal_offsets_3D``: ``o_T = X0 + X1·d + X2·d² + X3·d³``,
  ``d = T − TREF`` with ``T`` held at ``TMAX`` above it and ``TMIN`` below;
  ``update_offsets_*`` republishes (``TemperatureCompensationModule.cpp``,
  ``_sensor_correction_pub``) only when ``|T − T_last| > 1 °C``, so the
  offset in use is the one at the last published temperature
  (``PerSensorData::last_temperature`` starts at −100 °C).

Parameters are float32 on the vehicle; ids are int32 holding a uint32
(:func:`device_id_param`). Missing parameters take PX4's defaults
(:func:`default`). Units: accelerometer m/s², gyroscope rad/s, magnetometer
gauss.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.core.errors import CalibfitError

__all__ = [
    "CHANGE_THRESHOLD",
    "REPUBLISH_DELTA_C",
    "SLOTS",
    "SOURCES",
    "BootState",
    "SensorState",
    "ThermalOffsets",
    "apply_accel",
    "apply_gyro",
    "apply_mag",
    "calibration_slot",
    "change_taken",
    "default",
    "device_id_param",
    "device_id_unsigned",
    "published_temperatures",
    "sensor_state",
    "thermal_offsets",
    "undo_accel",
    "undo_gyro",
    "undo_mag",
]

#: Firmware file → the commit these models were written from.
SOURCES: Final = {
    "src/lib/sensor_calibration/Accelerometer.cpp": "0c414ce08803518f419c0dbfe14b8675e80cc7f2",
    "src/lib/sensor_calibration/Gyroscope.cpp": "303aaabd0c10afeec3aa0c194e7e837543fcf7ca",
    "src/lib/sensor_calibration/Magnetometer.cpp": "0d086901fa93590fcd60702951b159fdbf187f0e",
    "src/lib/sensor_calibration/Utilities.cpp": "172eda5f37badb95e191088fd2a0c0073818bff7",
    "src/modules/temperature_compensation/TemperatureCompensation.cpp":
        "09f282b28201d5817080f4840211aaebb63b13b8",
    "src/modules/temperature_compensation/TemperatureCompensationModule.cpp":
        "1e944a5a8cc08b2bd95dc978ce006eb5a1980128",
    # defaults: TC_A_ENABLE 0 (reboot required); TC_A0_ID 0, X* 0, TREF 25, TMIN 0, TMAX 100
    "src/modules/temperature_compensation/temp_comp_params_accel.yaml":
        "f781c2885af81a59073eef47a0479e567eee83eb",
    "src/modules/temperature_compensation/temp_comp_params_accel_0.yaml":
        "354b7a4d2903fdcc40977d9750792a9266fde692",
}

#: ``set_offset``/``set_scale``/``set_offdiagonal``: ``longerThan(0.01f)``.
CHANGE_THRESHOLD: Final = 0.01
#: ``update_offsets_*``: republish when ``fabsf(T − last) > 1.0f``.
REPUBLISH_DELTA_C: Final = 1.0
#: ``PerSensorData::reset_temperature``: ``last_temperature = -100.0f``.
_INITIAL_LAST_C: Final = -100.0
#: ``Utilities.cpp``: ``MAX_SENSOR_COUNT = 4`` calibration slots per sensor type.
SLOTS: Final = 4

Sensor = Literal["ACC", "GYRO", "MAG"]
#: Sensor → the ``TC_`` letter of its thermal compensation (the magnetometer has none here).
_TC: Final = {"ACC": "A", "GYRO": "G"}
_AXES = "XYZ"

_DEFAULTS: Final = (
    (re.compile(r"CAL_(ACC|GYRO|MAG)\d_[XYZ]SCALE"), 1.0),
    (re.compile(r"CAL_(ACC|GYRO|MAG)\d_(PRIO|ROT)"), -1.0),
    (re.compile(r"TC_[AGMB]\d_TREF"), 25.0),
    (re.compile(r"TC_[AGMB]\d_TMIN"), 0.0),
    (re.compile(r"TC_[AGMB]\d_TMAX"), 100.0),
)


def default(name: str) -> float:
    """PX4's default of parameter ``name`` (0 for ids, offsets, enables, coefficients).

    ``CAL_*_SCALE`` 1, ``CAL_*_PRIO``/``ROT`` −1, ``TC_*_TREF`` 25 °C,
    ``TMIN`` 0 °C, ``TMAX`` 100 °C (``temp_comp_params_*.yaml``).
    """
    for pattern, value in _DEFAULTS:
        if pattern.fullmatch(name):
            return value
    return 0.0


def _f(params: Mapping[str, float], name: str) -> float:
    """A REAL32 parameter as the vehicle holds it."""
    return float(np.float32(params[name])) if name in params else default(name)


def _i(params: Mapping[str, float], name: str) -> int:
    """An INT32 parameter (never through float32: ids need all 32 bits)."""
    return int(params[name]) if name in params else int(default(name))


def _vec(params: Mapping[str, float], fmt: str) -> NDArray[np.float64]:
    return np.array([_f(params, fmt.format(a=a)) for a in _AXES])


# ------------------------------------------------------------------ device ids
def device_id_param(device_id: int) -> int:
    """A device id in the signed int32 form PX4 stores it in (``CAL_ACCn_ID``, ``TC_An_ID``).

    PX4 device ids are uint32 held in int32 parameters, so ids ≥ 2³¹ are
    written as negatives (``Utilities.cpp`` compares ``(uint32_t)value``).

    Parameters
    ----------
    device_id : int
        The id as PX4 prints it (0 < id < 2³²), or already in signed form
        (−2³¹ ≤ id < 0).

    Raises
    ------
    CalibfitError
        0 (no device), or outside both ranges.
    """
    d = int(device_id)
    if not -(2**31) <= d < 2**32:
        raise CalibfitError(
            f"--device-id must be an unsigned 32-bit id (1 to 4294967295) or its signed "
            f"int32 form (-2147483648 to -1), got {device_id}", field="--device-id")
    u = d % 2**32
    if u == 0:
        raise CalibfitError("--device-id 0 is no device: PX4 never matches it", field="--device-id")
    return u - 2**32 if u >= 2**31 else u


def device_id_unsigned(value: float) -> int:
    """The uint32 device id an int32 parameter value stands for (``(uint32_t)value``)."""
    return int(value) % 2**32


def calibration_slot(params: Mapping[str, float], sensor: Sensor, device_id: int) -> int | None:
    """The ``CAL_<sensor>n`` slot a device takes (``FindCurrentCalibrationIndex``), or None."""
    if device_id == 0:
        return None
    for n in range(SLOTS):
        if device_id_unsigned(_i(params, f"CAL_{sensor}{n}_ID")) == device_id % 2**32:
            return n
    return None


# ------------------------------------------------------------------ thermal
@dataclass(frozen=True)
class ThermalOffsets:
    """One ``TC_<x>j`` block (``calc_thermal_offsets_3D``).

    Attributes
    ----------
    slot : int
        ``j``, the block whose ``TC_<x>j_ID`` matched.
    coefficients : ndarray, shape (4, 3)
        ``X0 … X3`` (rows) per axis (columns).
    ref_c, min_c, max_c : float
        ``TREF``, ``TMIN``, ``TMAX``.
    """

    slot: int
    coefficients: NDArray[np.float64]
    ref_c: float
    min_c: float
    max_c: float

    def at(self, temperature_c: ArrayLike) -> NDArray[np.float64]:
        """Offsets (N, 3) at the given temperatures, clipped as the firmware does."""
        t = np.atleast_1d(np.asarray(temperature_c, dtype=float))
        d = np.where(t > self.max_c, self.max_c - self.ref_c,
                     np.where(t < self.min_c, self.min_c - self.ref_c, t - self.ref_c))
        x = self.coefficients
        return x[0] + np.multiply.outer(d, x[1]) + np.multiply.outer(d**2, x[2]) \
            + np.multiply.outer(d**3, x[3])


def thermal_offsets(
    params: Mapping[str, float], kind: Literal["A", "G"], device_id: int
) -> ThermalOffsets | None:
    """The thermal block that runs for a device, or None (disabled, or no ``TC_<x>j_ID`` match)."""
    if _i(params, f"TC_{kind}_ENABLE") != 1 or device_id % 2**32 == 0:
        return None
    for j in range(SLOTS):
        if device_id_unsigned(_i(params, f"TC_{kind}{j}_ID")) == device_id % 2**32:
            coef = np.array([[_f(params, f"TC_{kind}{j}_X{p}_{i}") for i in range(3)]
                             for p in range(4)])
            pre = f"TC_{kind}{j}"
            return ThermalOffsets(j, coef, _f(params, f"{pre}_TREF"),
                                  _f(params, f"{pre}_TMIN"), _f(params, f"{pre}_TMAX"))
    return None


def published_temperatures(temperature_c: ArrayLike) -> NDArray[np.float64]:
    """The temperature whose offsets are in effect at each sample (the 1 °C republish rule).

    ``update_offsets_*`` computes the offsets at every poll but the module
    publishes them only when ``|T − T_last| > 1 °C``; ``T_last`` starts at
    −100 °C, so the first sample publishes. (The module polls at 1 Hz; each
    sample here is one poll.)
    """
    t = np.atleast_1d(np.asarray(temperature_c, dtype=float))
    out = np.empty_like(t)
    last = _INITIAL_LAST_C
    for i, x in enumerate(t):
        if abs(x - last) > REPUBLISH_DELTA_C:
            last = float(x)
        out[i] = last
    return out


# ------------------------------------------------------------------ state
@dataclass(frozen=True)
class BootState:
    """What the driver's calibration object holds before it reads the parameters.

    Default: ``Reset()`` (offset 0, scale 1, off-diagonal 0), the state at
    every boot. After a parameter change without a reboot it is the old
    calibration instead.
    """

    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    offdiagonal: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SensorState:
    """What one PX4 sensor applies once the parameters are read.

    Attributes
    ----------
    sensor : {'ACC', 'GYRO', 'MAG'}
    device_id : int
        Unsigned.
    slot : int or None
        The ``CAL_<sensor>n`` slot matched; None: no calibration at all.
    offset : ndarray, shape (3,)
    scale : ndarray, shape (3, 3)
        Diagonal for the accelerometer, identity for the gyroscope, symmetric
        for the magnetometer.
    thermal : ThermalOffsets or None
    ignored : tuple of str
        Parameter vectors the 0.01 rule did not take (``'CAL_ACC0_*SCALE'``).
    """

    sensor: str
    device_id: int
    slot: int | None
    offset: NDArray[np.float64]
    scale: NDArray[np.float64]
    thermal: ThermalOffsets | None = None
    ignored: tuple[str, ...] = field(default_factory=tuple)


def change_taken(current: ArrayLike, new: ArrayLike) -> bool:
    """Whether PX4 takes ``new`` over ``current``: ``Vector3f(current − new).longerThan(0.01f)``."""
    d = (np.asarray(current, dtype=np.float32) - np.asarray(new, dtype=np.float32))
    return bool(np.sum(d * d, dtype=np.float32) > np.float32(CHANGE_THRESHOLD) ** 2)


def sensor_state(
    params: Mapping[str, float], sensor: Sensor, device_id: int,
    boot_state: BootState | None = None,
) -> SensorState:
    """What PX4 applies to device ``device_id`` of type ``sensor`` (``ParametersUpdate``)."""
    boot = boot_state or BootState()
    dev = int(device_id) % 2**32
    slot = calibration_slot(params, sensor, dev)
    kind = _TC.get(sensor)
    thermal = thermal_offsets(params, kind, dev) if kind else None  # type: ignore[arg-type]
    if slot is None:  # Reset(): nothing of CAL_<sensor>* applies
        return SensorState(sensor, dev, None, np.zeros(3), np.eye(3), thermal)
    ignored: list[str] = []
    offset = np.asarray(boot.offset, dtype=float)
    new = _vec(params, f"CAL_{sensor}{slot}_{{a}}OFF")
    if change_taken(offset, new) and np.all(np.isfinite(new)):
        offset = new
    elif np.any(new != offset):
        ignored.append(f"CAL_{sensor}{slot}_*OFF")
    scale = np.eye(3)
    if sensor in ("ACC", "MAG"):
        diag = np.asarray(boot.scale, dtype=float)
        new = _vec(params, f"CAL_{sensor}{slot}_{{a}}SCALE")
        if change_taken(diag, new) and np.all(new > 0) and np.all(np.isfinite(new)):
            diag = new
        elif np.any(new != diag):
            ignored.append(f"CAL_{sensor}{slot}_*SCALE")
        scale = np.diag(diag)
    if sensor == "MAG":
        od = np.asarray(boot.offdiagonal, dtype=float)
        new = _vec(params, f"CAL_MAG{slot}_{{a}}ODIAG")
        if change_taken(od, new) and np.all(np.isfinite(new)):
            od = new
        elif np.any(new != od):
            ignored.append(f"CAL_MAG{slot}_*ODIAG")
        scale[0, 1] = scale[1, 0] = od[0]
        scale[0, 2] = scale[2, 0] = od[1]
        scale[1, 2] = scale[2, 1] = od[2]
    return SensorState(sensor, dev, slot, offset, scale, thermal, tuple(ignored))


def _thermal(st: SensorState, temperature_c: ArrayLike, n: int, republish: bool
             ) -> NDArray[np.float64]:
    if st.thermal is None:
        return np.zeros((n, 3))
    t = np.broadcast_to(np.asarray(temperature_c, dtype=float), (n,))
    return st.thermal.at(published_temperatures(t) if republish else t)


def _rows(x: ArrayLike) -> NDArray[np.float64]:
    return np.atleast_2d(np.asarray(x, dtype=float))


# ------------------------------------------------------------------ apply / undo
def _device(params: Mapping[str, float], sensor: Sensor, device_id: int | None,
            instance: int | None) -> int:
    """The device the model is applied to: ``device_id``, else the one slot ``instance`` names.

    PX4 matches calibrations by device id alone; ``instance`` is a shorthand
    for "the device whose id ``CAL_<sensor>{instance}_ID`` holds".
    """
    if device_id is not None:
        return int(device_id) % 2**32
    if instance is None:
        raise ValueError("give device_id (or instance, the CAL slot whose id to use)")
    return device_id_unsigned(_i(params, f"CAL_{sensor}{int(instance)}_ID"))


def apply_accel(
    driver_out: ArrayLike, temperature_c: ArrayLike, params: Mapping[str, float], *,
    device_id: int | None = None, instance: int | None = None,
    boot_state: BootState | None = None, republish: bool = True,
) -> NDArray[np.float64]:
    """PX4's corrected acceleration (N, 3), m/s², before the rotation ``R``.

    Parameters
    ----------
    driver_out : array_like, shape (N, 3)
        The driver's ``sensor_accel`` output, m/s².
    temperature_c : array_like, shape (N,) or scalar
        The sensor temperature of each sample, in time order.
    params : mapping
        The vehicle's parameters (missing ones at PX4's defaults).
    device_id : int, optional
        The sensor's device id (uint32 or signed form).
    instance : int, optional
        Instead of ``device_id``: the ``CAL_ACCn`` slot whose ``CAL_ACCn_ID``
        names the device (PX4 itself matches by id only).
    boot_state : BootState, optional
        Default: a reboot after loading.
    republish : bool
        Apply the 1 °C republish rule over the sample sequence (default); off:
        the offsets at each sample's own temperature.
    """
    x = _rows(driver_out)
    st = sensor_state(params, "ACC", _device(params, "ACC", device_id, instance), boot_state)
    return (x - _thermal(st, temperature_c, len(x), republish) - st.offset) * np.diag(st.scale)


def undo_accel(
    corrected: ArrayLike, temperature_c: ArrayLike, params: Mapping[str, float], *,
    device_id: int | None = None, instance: int | None = None,
    boot_state: BootState | None = None, republish: bool = True,
) -> NDArray[np.float64]:
    """The driver output (N, 3) that :func:`apply_accel` turns into ``corrected``."""
    a = _rows(corrected)
    st = sensor_state(params, "ACC", _device(params, "ACC", device_id, instance), boot_state)
    return a / np.diag(st.scale) + st.offset + _thermal(st, temperature_c, len(a), republish)


def apply_gyro(
    driver_out: ArrayLike, temperature_c: ArrayLike, params: Mapping[str, float], *,
    device_id: int | None = None, instance: int | None = None,
    boot_state: BootState | None = None, republish: bool = True,
) -> NDArray[np.float64]:
    """PX4's corrected rate (N, 3), rad/s: ``x − o_T − CAL_GYROn_*OFF`` (no scale)."""
    x = _rows(driver_out)
    st = sensor_state(params, "GYRO", _device(params, "GYRO", device_id, instance), boot_state)
    return x - _thermal(st, temperature_c, len(x), republish) - st.offset


def undo_gyro(
    corrected: ArrayLike, temperature_c: ArrayLike, params: Mapping[str, float], *,
    device_id: int | None = None, instance: int | None = None,
    boot_state: BootState | None = None, republish: bool = True,
) -> NDArray[np.float64]:
    """The driver output (N, 3) that :func:`apply_gyro` turns into ``corrected``."""
    w = _rows(corrected)
    st = sensor_state(params, "GYRO", _device(params, "GYRO", device_id, instance), boot_state)
    return w + st.offset + _thermal(st, temperature_c, len(w), republish)


def apply_mag(
    driver_out: ArrayLike, params: Mapping[str, float], *, device_id: int | None = None,
    instance: int | None = None, boot_state: BootState | None = None, power: float = 0.0,
) -> NDArray[np.float64]:
    """PX4's corrected field (N, 3), gauss: ``S·(x + power·COMP − OFF)``.

    ``power`` is the throttle or current that ``CAL_MAGn_*COMP`` scales (0 on
    the bench). PX4's magnetometer has no ``TC_`` thermal block in this model.
    """
    x = _rows(driver_out)
    st = sensor_state(params, "MAG", _device(params, "MAG", device_id, instance), boot_state)
    comp = _vec(params, f"CAL_MAG{st.slot}_{{a}}COMP") if st.slot is not None else np.zeros(3)
    return (x + power * comp - st.offset) @ st.scale.T


def undo_mag(
    corrected: ArrayLike, params: Mapping[str, float], *, device_id: int | None = None,
    instance: int | None = None, boot_state: BootState | None = None, power: float = 0.0,
) -> NDArray[np.float64]:
    """The driver output (N, 3) that :func:`apply_mag` turns into ``corrected``."""
    m = _rows(corrected)
    st = sensor_state(params, "MAG", _device(params, "MAG", device_id, instance), boot_state)
    comp = _vec(params, f"CAL_MAG{st.slot}_{{a}}COMP") if st.slot is not None else np.zeros(3)
    return np.linalg.solve(st.scale, m.T).T + st.offset - power * comp
