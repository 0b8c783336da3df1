"""Options of the flight-log readers (PX4 ULog, ArduPilot DataFlash): which stream, how.

Plain frozen dataclasses, no numpy (``calibfit VERB --help`` builds from them).
Every verb that reads recordings takes them (``calibfit fit flight.ulg
--instance 1``); they do nothing to HDF5 and CSV files. See
``docs/flight-logs.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from calibfit.core.options.table import Choice, Number, Whole, opt
from calibfit.core.options.values import positive, whole_at_least

__all__ = ["LOG_CALIBRATIONS", "LOG_TOPICS", "LogOptions"]

#: What the readers do with the vehicle's own calibration (stored in the log).
LOG_CALIBRATIONS = ("as-logged", "undo", "vehicle")
#: Streams the readers know (accelerometer, gyroscope, magnetometer), ``auto``
#: choosing the first the log has for the sensor asked for.
LOG_TOPICS = ("auto", "sensor_accel", "sensor_combined", "IMU", "ACC", "sensor_gyro",
              "sensor_mag", "GYR", "MAG")


@dataclass(frozen=True)
class LogOptions:
    """How a flight log becomes a recording.

    Parameters
    ----------
    instance : int or None
        Which accelerometer instance (PX4 ``multi_id``, ArduPilot ``I``);
        None: the first (with a warning naming the others when there are several).
    topic : str
        One of :data:`LOG_TOPICS`: PX4 ``sensor_accel`` (driver output, before
        the vehicle's calibration; preferred by ``auto``) or
        ``sensor_combined`` (after it); ArduPilot ``ACC`` (preferred) or ``IMU``
        (both after it).
    calibration : str
        One of :data:`LOG_CALIBRATIONS`: ``as-logged`` keeps the values as
        logged (a warning says when they are already corrected); ``undo``
        turns corrected values back into driver output with the log's stored
        parameters (what a fit wants); ``vehicle`` applies the stored
        parameters to uncorrected values (what the vehicle uses: the check
        of a calibration in effect).
    field_ut : float or None
        The local magnetic field's magnitude, µT, for a magnetometer stream
        (a log holds no date for the geomagnetic model); required by
        ``--sensor magnetometer``.
    """

    instance: int | None = field(default=None, metadata=opt(
        conv=Whole(parse=whole_at_least(0)), flag="--instance", key="log.instance",
        metavar="N",
        help="flight logs: sensor instance (PX4 multi id, ArduPilot I; default the "
        "first; `calibfit inspect LOG` lists them)"))
    topic: str = field(default="auto", metadata=opt(
        conv=Choice(choices=LOG_TOPICS), flag="--log-topic", key="log.topic",
        help="flight logs: stream (default auto: sensor_accel, else sensor_combined; "
        "ArduPilot ACC, else IMU; --sensor gyroscope: sensor_gyro, else sensor_combined; "
        "GYR, else IMU; --sensor magnetometer: sensor_mag; MAG)"))
    calibration: str = field(default="as-logged", metadata=opt(
        conv=Choice(choices=LOG_CALIBRATIONS), flag="--log-calibration",
        key="log.calibration",
        help="flight logs: keep values as logged (default), undo the vehicle's stored "
        "calibration where the stream is corrected (to fit driver output), or apply it "
        "where it is not (to check the vehicle)"))
    field_ut: float | None = field(default=None, metadata=opt(
        conv=Number(parse=positive), flag="--log-field-ut", key="log.field_ut", metavar="UT",
        help="flight logs, --sensor magnetometer: the local magnetic field's magnitude in µT "
        "(e.g. from the NOAA/BGS calculator for the site and day)"))

    def __post_init__(self) -> None:
        if self.topic not in LOG_TOPICS:
            raise ValueError(f"topic must be one of {LOG_TOPICS}, got {self.topic!r}")
        if self.calibration not in LOG_CALIBRATIONS:
            raise ValueError(f"calibration must be one of {LOG_CALIBRATIONS}, "
                             f"got {self.calibration!r}")
        if self.instance is not None and self.instance < 0:
            raise ValueError(f"instance must be ≥ 0, got {self.instance}")
        if self.field_ut is not None and not self.field_ut > 0:
            raise ValueError(f"field_ut must be > 0, got {self.field_ut}")
