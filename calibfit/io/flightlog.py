"""Flight-controller logs as recordings: the part PX4 ULog and ArduPilot DataFlash share.

A format reader (:mod:`calibfit.io.ulog`, :mod:`calibfit.io.dataflash`)
returns a :class:`FlightLog`: the accelerometer streams the log holds (each
an :class:`AccelStream`, with its device id and temperature), every other
topic or message as a line of :class:`TopicInfo`, the parameters stored in
the log and, when the log has a GPS fix, the site. :func:`log_recording`
chooses one stream (:class:`~calibfit.core.options.LogOptions`) and makes it
a :class:`~calibfit.core.recording.Recording`, checked by the contract's
rules like any other:

- ``raw_units`` ``m/s^2``, ``B_D`` 0, ``scale_sign`` −1 (the driver's output
  rises with specific force), so the fit's ``S`` is about −1 and the
  exports' nominal scale is 1;
- ``time`` from the log's µs timestamps (seconds since the stream's first
  sample); non-increasing samples are dropped and gaps (steps above 1.5
  nominal steps, where static windows are split) reported, both as warnings;
- ``g_local`` from the GPS fix (WGS84 normal gravity), else 9.80665;
- gyroscope and magnetometer streams (``sensor=``, :data:`SENSOR_UNITS`)
  the same way: ``raw`` the driver's (or vehicle's) output in its own unit,
  rad/s, gauss (PX4) or milligauss (ArduPilot), so ``S`` is about −1, −0.01
  or −10 (raw units per output unit: rad/s, µT); ``g_local`` is 1
  (gyroscope) or the field's magnitude ``--log-field-ut`` (magnetometer);
- ``attrs``: ``device_id``, ``log_format``, ``firmware``, ``log_topic``,
  ``log_instance``, ``log_calibration`` and ``active_calibration`` (the
  stored parameters, in words).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import CalibfitError, CalibfitWarning, RecordingError
from calibfit.core.gravity import STANDARD_GRAVITY, normal_gravity
from calibfit.core.options.reading import LogOptions
from calibfit.core.recording import Recording
from calibfit.core.vehicle_cal import VehicleCal, ardupilot_cal, px4_cal, triad_correct

__all__ = [
    "SENSOR_UNITS",
    "AccelStream",
    "FlightLog",
    "LogWarning",
    "TopicInfo",
    "choose_stream",
    "gaps_of",
    "log_recording",
    "vehicle_cal",
]

#: A step above this many nominal steps is a gap (the windows' rule, windows.moving).
GAP_STEPS = 1.5
#: Streams ``auto`` prefers, per firmware and sensor: uncorrected first.
_PREFERENCE = {
    ("px4", "accelerometer"): ("sensor_accel", "sensor_combined"),
    ("ardupilot", "accelerometer"): ("ACC", "IMU"),
    ("px4", "gyroscope"): ("sensor_gyro", "sensor_combined"),
    ("ardupilot", "gyroscope"): ("GYR", "IMU"),
    ("px4", "magnetometer"): ("sensor_mag",),
    ("ardupilot", "magnetometer"): ("MAG",),
}
#: The raw unit of each sensor's stream, per firmware (the driver's output unit).
SENSOR_UNITS = {
    ("px4", "accelerometer"): "m/s^2", ("ardupilot", "accelerometer"): "m/s^2",
    ("px4", "gyroscope"): "rad/s", ("ardupilot", "gyroscope"): "rad/s",
    ("px4", "magnetometer"): "gauss", ("ardupilot", "magnetometer"): "mGauss",
}
_SHORT = {"accelerometer": "accel", "gyroscope": "gyro", "magnetometer": "mag"}


class LogWarning(CalibfitWarning):
    """Something about a flight log that does not stop reading it."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic (ULog) or message type and instance (DataFlash) of a log.

    Attributes
    ----------
    name : str
    instance : int
    n : int
        Messages.
    rate_hz : float
        Messages per second (0 for fewer than two).
    duration_s : float
    device_id : int or None
    """

    name: str
    instance: int
    n: int
    rate_hz: float
    duration_s: float
    device_id: int | None = None


@dataclass(frozen=True)
class AccelStream:
    """One sensor stream of a log (accelerometer, gyroscope or magnetometer), as logged.

    Attributes
    ----------
    topic : str
        ``sensor_accel``, ``sensor_gyro``, ``sensor_mag``, ``sensor_combined``
        (PX4), ``ACC``, ``GYR``, ``MAG``, ``IMU`` (ArduPilot).
    instance : int
    time_us : ndarray of int64, shape (n,)
        Sample times, µs since boot (``timestamp_sample`` when logged).
    xyz : ndarray, shape (n, 3)
        As logged, in :data:`SENSOR_UNITS` of the firmware and sensor.
    temperature : ndarray, shape (n,), or None
        °C.
    device_id : int or None
    corrected : bool
        True when the vehicle's calibration has been applied before logging.
    sensor : str
        ``accelerometer``, ``gyroscope`` or ``magnetometer``.
    """

    topic: str
    instance: int
    time_us: NDArray[np.int64]
    xyz: NDArray[np.float64]
    temperature: NDArray[np.float64] | None
    device_id: int | None
    corrected: bool
    sensor: str = "accelerometer"

    @property
    def label(self) -> str:
        """``topic[instance]``."""
        return f"{self.topic}[{self.instance}]"


@dataclass(frozen=True)
class FlightLog:
    """What a flight log holds, as far as calibration is concerned.

    Attributes
    ----------
    path : Path
    log_format : str
        ``ulog``, ``dataflash`` (binary) or ``dataflash-text``.
    firmware : str
        ``px4`` or ``ardupilot``.
    streams : tuple of AccelStream
        The accelerometer streams.
    topics : tuple of TopicInfo
        Every topic or message type (accelerometer streams included).
    params : mapping of str to float
        Parameters stored at the start of the log.
    site : tuple of float, or None
        ``(latitude_deg, height_m)`` of the GPS fix.
    info : mapping of str to str
        Free-form facts (firmware version, hardware, dropouts, …).
    dropouts_s : tuple of (float, float)
        Logger dropouts: (time since boot, duration), seconds.
    triad_streams : tuple of AccelStream
        The gyroscope and magnetometer streams.
    """

    path: Path
    log_format: str
    firmware: str
    streams: tuple[AccelStream, ...]
    topics: tuple[TopicInfo, ...]
    params: Mapping[str, float]
    site: tuple[float, float] | None = None
    info: Mapping[str, str] = field(default_factory=dict)
    dropouts_s: tuple[tuple[float, float], ...] = ()
    triad_streams: tuple[AccelStream, ...] = ()

    def streams_of(self, sensor: str) -> tuple[AccelStream, ...]:
        """The streams of ``sensor`` (``accelerometer``, ``gyroscope``, ``magnetometer``)."""
        if sensor == "accelerometer":
            return self.streams
        return tuple(s for s in self.triad_streams if s.sensor == sensor)


def _fail(log: FlightLog, fld: str, msg: str) -> RecordingError:
    return RecordingError(msg, file=log.path, field=fld)


def choose_stream(log: FlightLog, options: LogOptions | None = None, *,
                  quiet: bool = False, sensor: str = "accelerometer") -> AccelStream:
    """The ``sensor`` stream ``options`` ask for (default: the preferred, first instance).

    Parameters
    ----------
    log : FlightLog
    options : LogOptions, optional
    quiet : bool
        No warning when the choice was ambiguous (``inspect``).
    sensor : str
        ``accelerometer`` (default), ``gyroscope`` or ``magnetometer``.

    Returns
    -------
    AccelStream

    Raises
    ------
    RecordingError
        The log has no such stream, or not the one asked for (the message
        lists what it has).
    """
    opts = options or LogOptions()
    streams = log.streams_of(sensor)
    order = _PREFERENCE[(log.firmware, sensor)]
    have = ", ".join(s.label for s in streams) or "none"
    if not streams:
        raise _fail(log, sensor, f"the log holds no {sensor} stream (looked for "
                    f"{', '.join(order)}); see calibfit inspect")
    if opts.topic != "auto":
        cands = [s for s in streams if s.topic == opts.topic]
        if not cands:
            raise _fail(log, "--log-topic", f"the log has no {opts.topic} for the {sensor} "
                        f"(it has {have})")
    else:
        best = min(order.index(s.topic) for s in streams if s.topic in order)
        cands = [s for s in streams if s.topic == order[best]]
    if opts.instance is not None:
        pick = [s for s in cands if s.instance == opts.instance]
        if not pick:
            raise _fail(log, "--instance", f"{cands[0].topic} has no instance {opts.instance} "
                        f"(the log has {have})")
        return pick[0]
    cands = sorted(cands, key=lambda s: s.instance)
    if len(cands) > 1 and not quiet:
        ids = ", ".join(f"{s.instance} (device {s.device_id})" for s in cands)
        warnings.warn(f"{log.path}: {cands[0].topic} has instances {ids}; using instance "
                      f"{cands[0].instance} (choose with --instance N)", LogWarning, stacklevel=2)
    return cands[0]


def vehicle_cal(log: FlightLog, stream: AccelStream) -> VehicleCal:
    """The calibration the vehicle applied (or applies) to ``stream``, from the log's parameters.

    Raises
    ------
    RecordingError
        The parameters name a rotation this model does not support, or hold
        no calibration slot for the device.
    """
    try:
        if log.firmware == "px4":
            return px4_cal(log.params, stream.device_id)
        return ardupilot_cal(log.params, stream.instance)
    except CalibfitError as exc:
        raise RecordingError(exc.reason, file=log.path, field=exc.field) from None


def gaps_of(time_us: NDArray[np.int64], rate_hz: float) -> NDArray[np.int64]:
    """Indices ``i`` where the step from sample ``i − 1`` to ``i`` is a gap."""
    steps = np.diff(time_us.astype(np.float64)) * 1e-6
    return np.flatnonzero(steps > GAP_STEPS / rate_hz) + 1


def _increasing(log: FlightLog, s: AccelStream) -> AccelStream:
    """The stream with samples whose time does not increase dropped (warned)."""
    t = s.time_us
    keep = np.ones(t.size, dtype=bool)
    if t.size > 1:
        keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
    if keep.all():
        return s
    warnings.warn(f"{log.path}: {s.label}: {int((~keep).sum())} sample(s) whose time does not "
                  "increase (repeated or out of order) left out", LogWarning, stacklevel=3)
    temp = None if s.temperature is None else s.temperature[keep]
    return replace(s, time_us=t[keep], xyz=s.xyz[keep], temperature=temp)


def _temperature(log: FlightLog, s: AccelStream) -> NDArray[np.float64] | None:
    temp = s.temperature
    if temp is None:
        return None
    bad = ~np.isfinite(temp)
    if bad.all():
        warnings.warn(f"{log.path}: {s.label}: the temperature field holds no value; the "
                      "recording has no temperature", LogWarning, stacklevel=3)
        return None
    if bad.any():  # the previous reading holds (a sensor reads temperature less often)
        idx = np.where(~bad, np.arange(temp.size), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.flatnonzero(~bad)[0])
        temp = temp[idx]
        temp[:first] = temp[first]
    return temp


def _name(log: FlightLog, s: AccelStream) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.\-]", "_", log.path.stem) or "log"
    return f"{stem}.{s.topic}.{s.instance}"


def _calibrated(log: FlightLog, s: AccelStream, how: str
                ) -> tuple[NDArray[np.float64], str, VehicleCal | None]:
    """The samples with the vehicle's calibration kept, undone or applied; what was done."""
    if how == "as-logged" and not s.corrected:
        return s.xyz, "as logged (driver output, before the vehicle's calibration)", None
    cal = vehicle_cal(log, s)
    if how == "as-logged":
        if not cal.is_identity:
            warnings.warn(f"{log.path}: {s.label} is already corrected by the vehicle's "
                          f"calibration ({cal.describe()}); a fit of it is a correction on top "
                          "of that: --log-calibration undo fits the driver output the "
                          "parameters apply to", LogWarning, stacklevel=3)
        return s.xyz, "as logged (after the vehicle's calibration)", cal
    if how == "undo":
        if not s.corrected:
            return s.xyz, "as logged (driver output: nothing to undo)", cal
        return cal.undo(s.xyz, s.temperature), "undone: driver output", cal
    if s.corrected:
        return s.xyz, "as logged (already the vehicle's output)", cal
    return cal.correct(s.xyz, s.temperature), "applied: the vehicle's output", cal


def _triad_calibrated(log: FlightLog, s: AccelStream, how: str
                      ) -> tuple[NDArray[np.float64], str]:
    """A gyroscope or magnetometer stream with the vehicle's calibration kept, undone or applied."""
    state = "after" if s.corrected else "before"
    if how != "as-logged" and (how == "undo") != s.corrected:  # nothing to undo or apply
        return s.xyz, f"as logged ({state} the vehicle's calibration: nothing to {how})"
    try:
        out = triad_correct(log.firmware, log.params, s.sensor, s.xyz, s.temperature,
                            device_id=s.device_id, instance=s.instance,
                            undo=how != "vehicle")
    except CalibfitError as exc:
        if how != "as-logged":
            raise RecordingError(exc.reason, file=log.path, field=exc.field) from None
        out = None  # a rotation the model leaves out: as logged, with the warning below
    if how == "as-logged":
        if s.corrected and (out is None or not np.array_equal(out, s.xyz)):
            warnings.warn(f"{log.path}: {s.label} is the vehicle's output, already corrected "
                          "by its stored calibration; --log-calibration undo fits the driver "
                          "output the parameters apply to", LogWarning, stacklevel=3)
        return s.xyz, f"as logged ({state} the vehicle's calibration)"
    assert out is not None
    return out, "undone: driver output" if how == "undo" else "applied: the vehicle's output"


def log_recording(log: FlightLog, options: LogOptions | None = None,
                  sensor: str = "accelerometer") -> Recording:
    """The chosen ``sensor`` stream of ``log`` as a checked recording.

    Parameters
    ----------
    log : FlightLog
    options : LogOptions, optional
    sensor : str
        ``accelerometer`` (default), ``gyroscope`` or ``magnetometer`` (which
        needs ``options.field_ut``).

    Returns
    -------
    Recording
        Named ``<file stem>.<topic>.<instance>``; its ``sensor_id`` is
        ``<firmware>-<accel|gyro|mag>-<device id>`` (the same unit in two logs is one
        sensor), or the file stem when the log has no device id.

    Raises
    ------
    RecordingError
        No such stream, too few samples, or a broken contract rule.
    """
    opts = options or LogOptions()
    s = _increasing(log, choose_stream(log, opts, sensor=sensor))
    if sensor == "magnetometer" and opts.field_ut is None:
        raise _fail(log, "--log-field-ut", "a magnetometer fit needs the local field's "
                    "magnitude in µT, which a flight log does not hold: give --log-field-ut")
    if s.time_us.size < 2:
        raise _fail(log, s.topic, f"{s.label} has {s.time_us.size} sample(s); nothing to fit")
    steps = np.diff(s.time_us.astype(np.float64)) * 1e-6
    rate = 1.0 / float(np.median(steps))
    gaps = gaps_of(s.time_us, rate)
    if gaps.size:
        lost = steps[gaps - 1]
        k = int(np.argmax(lost))
        warnings.warn(f"{log.path}: {s.label}: {gaps.size} gap(s) in time (longest {lost[k]:.3g} "
                      f"s at {(s.time_us[gaps[k]] - s.time_us[0]) * 1e-6:.3f} s, "
                      f"{int(lost.sum() * rate - gaps.size)} sample(s) missing at "
                      f"{rate:.4g} Hz); static windows are split at gaps", LogWarning,
                      stacklevel=2)
    s = replace(s, temperature=_temperature(log, s))
    cal = None
    try:
        if sensor == "accelerometer":
            raw, done, cal = _calibrated(log, s, opts.calibration)
        else:
            raw, done = _triad_calibrated(log, s, opts.calibration)
    except RecordingError:
        raise
    except CalibfitError as exc:  # thermal terms without a temperature
        raise RecordingError(exc.reason, file=log.path, recording=_name(log, s),
                             field=exc.field) from None
    g = STANDARD_GRAVITY if log.site is None else normal_gravity(*log.site)
    if sensor != "accelerometer":  # a rate fit's field is 1; a magnetometer's is µT
        g = 1.0 if sensor == "gyroscope" else float(opts.field_ut or 0.0)
    attrs: dict[str, object] = {
        "log_format": log.log_format, "firmware": log.firmware, "log_topic": s.topic,
        "log_instance": s.instance, "log_calibration": done,
        "log_time_offset_s": float(s.time_us[0]) * 1e-6, "gaps": int(gaps.size),
    }
    if cal is not None:
        attrs["active_calibration"] = cal.describe()
    if s.device_id is not None:
        attrs["device_id"] = int(s.device_id)
    if log.site is not None:
        attrs["latitude_deg"], attrs["height_m"] = log.site
    sensor_id = (f"{log.firmware}-{_SHORT[sensor]}-{s.device_id}" if s.device_id is not None
                 else re.sub(r"[^A-Za-z0-9_.\-]", "_", log.path.stem) or "log")
    return Recording(
        name=_name(log, s), sensor_id=sensor_id, sample_rate_hz=rate,
        raw_units=SENSOR_UNITS[(log.firmware, sensor)], sensor=sensor,
        time=(s.time_us - s.time_us[0]).astype(np.float64) * 1e-6, raw=raw,
        temperature=s.temperature, g_local=g, source=str(log.path), attrs=attrs,
        raw_dtype="float32" if raw is s.xyz else None)
