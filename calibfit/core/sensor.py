"""What is calibrated: the sensor, and the reference field its static windows present.

The tumble fit is one fit for any three-axis sensor with the seed's model
``A = M·diag(1/S)·(B_D + B − V)``: each static window presents a reference
field of known magnitude (and, on a rig, known direction), and the fit finds
``M``, ``S`` and ``B`` from how the raw output follows it. For the
accelerometer that field is gravity, of magnitude ``g_local``; a gyroscope on
a rate table sees the table's rate, a magnetometer the local magnetic field.
Only the field's units, its typical magnitude and the unit residuals are
reported in differ, so they enter the fit as a :class:`Sensor` value, not as a
separate code path.

Each :class:`~calibfit.windows.static.StaticWindow` carries its field's
magnitude (``g_local``) and direction (``reference``); the fit reads them in
one place (:func:`calibfit.fit.design.stack`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from calibfit.core.gravity import MG, STANDARD_GRAVITY

__all__ = ["ACCELEROMETER", "GRAVITY", "FieldReference", "Sensor"]


@dataclass(frozen=True)
class FieldReference:
    """The reference field of a static window, and how residuals against it are reported.

    Attributes
    ----------
    name : str
        What the field is (``'gravity'``).
    units : str
        Units of the calibrated output and of the field's magnitude (``'m/s^2'``).
    nominal : float
        A typical magnitude, in ``units``: it sets the scale of the bias and
        drift parameters when the fit judges what is determined.
    residual_unit : str
        Name of the unit residuals are reported in (``'mg'``).
    residual_scale : float
        One ``residual_unit`` in ``units`` (:data:`calibfit.core.gravity.MG`).
    """

    name: str
    units: str
    nominal: float
    residual_unit: str
    residual_scale: float


@dataclass(frozen=True)
class Sensor:
    """A kind of three-axis sensor the tumble fit calibrates.

    Attributes
    ----------
    name : str
        The coefficient file's ``sensor_type`` (``'accelerometer'``).
    field : FieldReference
        What its static windows present.
    """

    name: str
    field: FieldReference


#: Gravity: magnitude ``g_local`` (m/s²), residuals in mg.
GRAVITY: Final = FieldReference(name="gravity", units="m/s^2", nominal=STANDARD_GRAVITY,
                                residual_unit="mg", residual_scale=MG)
#: The accelerometer, calibrated against gravity (the only sensor of this release).
ACCELEROMETER: Final = Sensor(name="accelerometer", field=GRAVITY)
