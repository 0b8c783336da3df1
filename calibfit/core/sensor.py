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

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

from calibfit.core.gravity import MG, STANDARD_GRAVITY

__all__ = [
    "ACCELEROMETER",
    "GRAVITY",
    "GYROSCOPE",
    "MAGNETIC_FIELD",
    "MAGNETOMETER",
    "RATE",
    "SENSORS",
    "FieldReference",
    "Sensor",
    "residual_aliases",
    "sensor_named",
]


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
    dataset : str
        The recording's dataset of its raw output (``'raw'``, ``'gyro'``, ``'mag'``).
    prefix : str
        Prefix of its attributes (``''``: ``raw_units``, ``B_D``, ``scale_sign``;
        ``'gyro_'``: ``gyro_units``, ``gyro_B_D``, ``gyro_scale_sign``).
    output : str
        The dataset ``calibfit apply`` writes (``'accel'``, ``'gyro'``, ``'mag'``).
    """

    name: str
    field: FieldReference
    dataset: str = "raw"
    prefix: str = ""
    output: str = "accel"

    @property
    def units_attr(self) -> str:
        """The attribute naming the raw units (``raw_units``, ``gyro_units``, ``mag_units``)."""
        return "raw_units" if not self.prefix else f"{self.prefix}units"

    def attr(self, name: str) -> str:
        """The attribute ``name`` of this sensor (``B_D`` → ``gyro_B_D``)."""
        return f"{self.prefix}{name}"


#: Gravity: magnitude ``g_local`` (m/s²), residuals in mg.
GRAVITY: Final = FieldReference(name="gravity", units="m/s^2", nominal=STANDARD_GRAVITY,
                                residual_unit="mg", residual_scale=MG)
#: Angular rate, rad/s, residuals in °/s. A window's field is its table rate
#: (``rate_reference``), carried as ``g_local = 1`` times a direction that is
#: the rate itself: the field of a window is ``g_local · reference`` for
#: every sensor, and a rate table's rates differ in magnitude (0 included).
RATE: Final = FieldReference(name="angular rate", units="rad/s", nominal=1.0,
                             residual_unit="dps", residual_scale=math.pi / 180.0)
#: The local magnetic field, µT (magnitude ``field_ut`` or a geomagnetic model).
MAGNETIC_FIELD: Final = FieldReference(name="magnetic field", units="uT", nominal=50.0,
                                       residual_unit="uT", residual_scale=1.0)
#: The accelerometer, calibrated against gravity.
ACCELEROMETER: Final = Sensor(name="accelerometer", field=GRAVITY)
#: The gyroscope: dataset ``gyro``, calibrated on a rate table (``rate_reference``).
GYROSCOPE: Final = Sensor(name="gyroscope", field=RATE, dataset="gyro", prefix="gyro_",
                          output="gyro")
#: The magnetometer: dataset ``mag``, calibrated against the local field's magnitude.
MAGNETOMETER: Final = Sensor(name="magnetometer", field=MAGNETIC_FIELD, dataset="mag",
                             prefix="mag_", output="mag")
#: Every sensor by its ``sensor_type``.
SENSORS: Final = {s.name: s for s in (ACCELEROMETER, GYROSCOPE, MAGNETOMETER)}


def sensor_named(name: str) -> Sensor:
    """The :class:`Sensor` whose ``sensor_type`` is ``name``.

    Parameters
    ----------
    name : str
        ``'accelerometer'``, ``'gyroscope'`` or ``'magnetometer'``.

    Returns
    -------
    Sensor

    Raises
    ------
    ValueError
        Another name.
    """
    try:
        return SENSORS[name]
    except KeyError:
        raise ValueError(f"sensor must be one of {', '.join(SENSORS)}, got {name!r}") from None


#: A fit's residual keys (named for the accelerometer, held in the sensor's residual
#: unit) and the names contract section 5 gives them for the other sensors.
_ALIASES: Final = {
    "gyroscope": {"reference_residual_mg_rms": "rate_residual_dps_rms"},
    "magnetometer": {"norm_residual_mg_rms": "norm_residual_ut_rms"},
}


def residual_aliases(info: Mapping[str, object], sensor: str) -> dict[str, object]:
    """``info`` with the sensor's own names for its residuals added beside the mg-named ones.

    A fit's diagnostics name their residuals ``norm_residual_mg_rms`` and
    ``reference_residual_mg_rms`` whatever the sensor, but hold them in the
    sensor's residual unit (°/s for a gyroscope, µT for a magnetometer: see
    :attr:`FieldReference.residual_unit`); this adds ``rate_residual_dps_rms``
    or ``norm_residual_ut_rms`` with the same value and a ``residual_unit`` key.

    Parameters
    ----------
    info : mapping
        A coefficient file's ``fit`` diagnostics.
    sensor : str

    Returns
    -------
    dict
    """
    out = dict(info)
    if sensor in _ALIASES:
        out["residual_unit"] = SENSORS[sensor].field.residual_unit
        for old, new in _ALIASES[sensor].items():
            if old in out:
                out[new] = out[old]
    return out
