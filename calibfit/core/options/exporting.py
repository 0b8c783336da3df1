"""Options of an export (``calibfit export``, a recipe's ``[[outputs.exports]]``).

:mod:`calibfit.outputs.export` re-exports :class:`ExportOptions`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from calibfit.core.options.table import Number, Numbers, Pair, Switch, Text, Whole, opt

__all__ = ["REFERENCE_TEMPERATURE_C", "ExportOptions"]

#: The model's reference temperature, °C (ΔT = T − 25 °C), as
#: :data:`calibfit.core.model.REFERENCE_TEMPERATURE_C` (which imports numpy; a test
#: keeps the two equal).
REFERENCE_TEMPERATURE_C = 25.0


@dataclass(frozen=True)
class ExportOptions:
    """Settings of one export; each format uses only the ones it lists.

    Parameters
    ----------
    nominal_scale : float, optional
        Driver-level formats (px4, ardupilot, vectornav): the raw units per
        m/s² of the vector the target corrects. Needed unless ``raw_units``
        is ``m/s^2`` (then 1).
    temperature_c : float
        Where the terms a format cannot make temperature dependent are
        evaluated, °C (default the model's reference, 25 °C).
    temperature_range_c : tuple of float, optional
        The range a thermal format declares (PX4 ``TC_A*_TMIN/TMAX``,
        ArduPilot ``INS_TCAL*_TMIN/TMAX``); default the coefficient file's
        ``valid_temperature_c``.
    instance : int, optional
        Sensor slot of the target: PX4 0–3 (default 0), ArduPilot 1–3
        (default 1).
    device_id : int, optional
        PX4 device id written to ``CAL_<S>n_ID`` and ``TC_<x>n_ID`` (uint32,
        or its signed int32 form; written signed). Default the coefficient
        file's ``fit.device_id``.
    tc_enable : bool
        PX4: write ``TC_A_ENABLE``/``TC_G_ENABLE`` = 1, a global parameter
        (every accelerometer/gyroscope of the vehicle). Off: left as the
        vehicle has it.
    frame_rotation : tuple of 9 float, optional
        VectorNav: register 26 (Reference Frame Rotation, row-major) as it
        was when the recording was made and will stay.
    samples : str, optional
        HDF5 file of posterior samples to copy into an ``hdf5`` export.
    """

    nominal_scale: float | None = field(default=None, metadata=opt(
        conv=Number(), flag="--nominal-scale", key="outputs.exports.nominal_scale",
        metavar="K",
        help="px4/ardupilot/vectornav: raw units per m/s² of the vector the target corrects "
        "(x = (raw − B_D)/K); default 1 when raw_units is m/s^2"))
    temperature_c: float = field(default=REFERENCE_TEMPERATURE_C, metadata=opt(
        conv=Number(), flag="--temperature",
        key="outputs.exports.temperature_c", metavar="T",
        help="°C at which terms the target cannot make temperature dependent are evaluated "
        "(default {default:g})"))
    temperature_range_c: tuple[float, float] | None = field(default=None, metadata=opt(
        conv=Pair(), flag="--temperature-range", key="outputs.exports.temperature_range_c",
        metavar=("LOW", "HIGH"),
        help="px4/ardupilot: the range the thermal parameters declare (default the file's "
        "valid_temperature_c)"))
    instance: int | None = field(default=None, metadata=opt(
        conv=Whole(), flag="--instance", key="outputs.exports.instance", metavar="N",
        help="px4: CAL_ACCn/TC_An slot 0–3 (default 0); ardupilot: IMU 1–3 (default 1)"))
    device_id: int | None = field(default=None, metadata=opt(
        conv=Whole(), flag="--device-id", key="outputs.exports.device_id", metavar="ID",
        help="px4: the sensor's device id for CAL_<S>n_ID and TC_<x>n_ID (1 to 4294967295, or "
        "its signed form; written signed); default the coefficient file's fit.device_id"))
    tc_enable: bool = field(default=False, metadata=opt(
        conv=Switch(on=True), flag="--tc-enable", key="outputs.exports.tc_enable",
        help="px4: write TC_A_ENABLE/TC_G_ENABLE = 1, a GLOBAL parameter that switches thermal "
        "compensation on for every accelerometer/gyroscope of the vehicle (default: not written)"))
    frame_rotation: tuple[float, ...] | None = field(default=None, metadata=opt(
        conv=Numbers(), flag="--frame-rotation", key="outputs.exports.frame_rotation",
        metavar="R00,...,R22",
        help="vectornav: register 26 (reference frame rotation, 9 numbers row-major) as it was "
        "during the recording and will stay on the device (default identity)"))
    samples: str | None = field(default=None, metadata=opt(
        conv=Text(path=True), flag="--samples", key="outputs.exports.samples",
        metavar="FILE.h5", help="hdf5: posterior samples file to copy in"))
