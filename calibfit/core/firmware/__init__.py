"""Models of what autopilot and IMU firmware do with calibration parameters.

Pure numpy, no I/O. Each function follows one firmware code path and cites
the source file and the commit it was written from:

- :mod:`calibfit.core.firmware.px4`: PX4-Autopilot ``sensor_calibration``
  (``Accelerometer``, ``Gyroscope``, ``Magnetometer``: device-id matching,
  the 0.01 change threshold of ``set_offset``/``set_scale``) and
  ``temperature_compensation`` (``TC_x_ENABLE``, ``TC_xn_ID`` matching,
  ``TREF``, ``TMIN``/``TMAX`` clipping, the 1 °C republish rule); the
  signed int32 form of device ids.
- :mod:`calibfit.core.firmware.ardupilot`: ArduPilot ``AP_InertialSensor``
  (``_rotate_and_correct_accel``/``_gyro``, ``AP_InertialSensor_tempcal.cpp``)
  and ``AP_Compass_Backend::correct_field``.
- :mod:`calibfit.core.firmware.vectornav`: VN-100 user compensation
  registers (23 magnetometer, 25 accelerometer, 84 gyroscope) and register 26
  (reference frame rotation, applied after them).

Parameters are ``Mapping[str, float]``: name → value as the vehicle holds it
after the file is loaded. A parameter the mapping lacks takes the firmware's
default, so a model applied to a parsed file says what a vehicle that had the
defaults will do. Values are rounded to float32 (the firmware stores them so);
arithmetic is float64 (float32 arithmetic would differ by ~1e-7 relative).

Every ``apply_*`` returns the corrected vector before the board/sensor
rotation (``SENS_BOARD_ROT``/``CAL_xn_ROT``, ``AHRS_ORIENTATION``), which
calibfit leaves as the vehicle has it; ``undo_*`` is its inverse (the driver
output from a logged corrected one).
"""

from __future__ import annotations

__all__ = ["ardupilot", "px4", "vectornav"]
