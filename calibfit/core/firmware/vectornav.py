"""What a VN-100-class device does with its user compensation registers and register 26.

From the VN-100 user manual (UM001, "IMU Configuration Registers"):

- register 23, Magnetometer Compensation: ``m = C·(x − B)``, ``B`` in gauss;
- register 25, Accelerometer Compensation: ``a = C·(x − B)``, ``B`` in m/s²;
- register 84, Gyro Compensation: ``ω = C·(x − B)``, ``B`` in rad/s;

each acting on the device's own factory-calibrated measurement ``x`` in the
sensor's body frame, and then

- register 26, Reference Frame Rotation: ``y = R·v`` on every vector
  measurement (acceleration, rate, field), after the compensation above.

Each register is 12 (26: 9) float32 values, row-major ``C00 … C22``, then
``B0 B1 B2``. The defaults are identity and zero.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "FRAME_ROTATION_REGISTER",
    "REGISTERS",
    "UNITS",
    "apply",
    "compensation_for",
    "undo",
]

#: Sensor type → its user compensation register.
REGISTERS: Final = {"accelerometer": 25, "gyroscope": 84, "magnetometer": 23}
#: Sensor type → units of the register's bias and of the device's output.
UNITS: Final = {"accelerometer": "m/s^2", "gyroscope": "rad/s", "magnetometer": "gauss"}
#: Reference Frame Rotation.
FRAME_ROTATION_REGISTER: Final = 26


def _f32(a: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(a, dtype=np.float32).astype(float)


def apply(x: ArrayLike, C: ArrayLike, B: ArrayLike, frame_rotation: ArrayLike | None = None
          ) -> NDArray[np.float64]:
    """The device output (N, 3): ``R·C·(x − B)``, register values as float32.

    Parameters
    ----------
    x : array_like, shape (N, 3)
        Factory-calibrated measurement in the sensor body frame.
    C, B : array_like, shapes (3, 3), (3,)
        The compensation register (23, 25 or 84).
    frame_rotation : array_like, shape (3, 3), optional
        Register 26 (default identity).
    """
    v = (np.atleast_2d(np.asarray(x, dtype=float)) - _f32(B)) @ _f32(C).T
    return v if frame_rotation is None else v @ _f32(frame_rotation).T


def undo(y: ArrayLike, C: ArrayLike, B: ArrayLike, frame_rotation: ArrayLike | None = None
         ) -> NDArray[np.float64]:
    """The factory-calibrated measurement (N, 3) that :func:`apply` turns into ``y``."""
    v = np.atleast_2d(np.asarray(y, dtype=float))
    if frame_rotation is not None:
        v = np.linalg.solve(_f32(frame_rotation), v.T).T
    return np.linalg.solve(_f32(C), v.T).T + _f32(B)


def compensation_for(C_fit: ArrayLike, b_fit: ArrayLike, frame_rotation: ArrayLike | None = None
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The register's ``C``, ``B`` that make the device output ``C_fit·(y − b_fit)``.

    ``y`` is what was recorded: the device output with the compensation
    register at its default and register 26 = ``R``, so ``y = R·x``. The
    device will output ``R·C·(x − B)``; equal for every ``x`` when
    ``C = R⁻¹·C_fit·R`` and ``B = R⁻¹·b_fit`` (``R⁻¹ = Rᵀ`` for a rotation).
    With ``R`` identity, ``C = C_fit``, ``B = b_fit``.
    """
    C = np.asarray(C_fit, dtype=float)
    b = np.asarray(b_fit, dtype=float)
    if frame_rotation is None:
        return C.copy(), b.copy()
    R = np.asarray(frame_rotation, dtype=float)
    return np.linalg.solve(R, C @ R), np.linalg.solve(R, b)
