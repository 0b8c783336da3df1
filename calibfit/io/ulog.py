"""PX4 ULog files (``.ulg``) read with ``pyulog``: accelerometer streams, parameters, site.

Topics read (see ``docs/flight-logs.md``):

- ``sensor_accel`` (each ``multi_id`` an instance): the driver's output in
  m/s², **before** the vehicle's ``CAL_ACC*`` calibration, with
  ``device_id`` and ``temperature``; time from ``timestamp_sample``.
- ``sensor_combined``: the primary accelerometer **after** the vehicle's
  calibration (offsets, scales, thermal offsets, board rotation), with the
  temperature of the same device's ``sensor_accel`` (nearest earlier sample;
  none when that is not logged); time ``timestamp +
  accelerometer_timestamp_relative``. Its
  device is ``sensor_selection.accel_device_id`` (else ``CAL_ACC_PRIME``,
  else ``CAL_ACC0_ID``).
- ``sensor_gyro`` (rad/s) and ``sensor_mag`` (gauss), each ``multi_id`` an
  instance: driver output **before** ``CAL_GYRO*``/``CAL_MAG*``, with
  ``device_id`` and ``temperature``; ``sensor_combined.gyro_rad`` (after the
  calibration; device ``sensor_selection.gyro_device_id``, else
  ``CAL_GYRO0_ID``; temperature from that device's ``sensor_gyro``).
- ``sensor_gps`` / ``vehicle_gps_position`` (3-D fix): the site for ``g_local``.

Parameters are the log's ``initial_parameters`` (changes during the log are
counted in ``info``); logger dropouts are listed.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.io.flightlog import AccelStream, FlightLog, LogWarning, TopicInfo

__all__ = ["ULOG_MAGIC", "read_ulog"]

#: The first 7 bytes of every ULog file.
ULOG_MAGIC = b"ULog\x01\x12\x35"
#: ``accelerometer_timestamp_relative`` of a sample without accelerometer data.
_RELATIVE_INVALID = 2**31 - 1


def _xyz(d: dict[str, NDArray[Any]], names: tuple[str, str, str]) -> NDArray[np.float64]:
    return np.column_stack([d[n].astype(np.float64) for n in names])


def _topic_info(data: Any) -> TopicInfo:
    t = data.data["timestamp"].astype(np.int64)
    n = int(t.size)
    dur = float(t[-1] - t[0]) * 1e-6 if n > 1 else 0.0
    dev = data.data.get("device_id")
    return TopicInfo(data.name, int(data.multi_id), n, (n - 1) / dur if dur > 0 else 0.0, dur,
                     None if dev is None or not n else int(dev[0]))


#: The driver-output topics and the sensor each holds.
_RAW_TOPICS = {"sensor_accel": "accelerometer", "sensor_gyro": "gyroscope",
               "sensor_mag": "magnetometer"}


def _sensor_raw(data: Any) -> AccelStream:
    """``sensor_accel``, ``sensor_gyro`` or ``sensor_mag``: driver output, device id, °C."""
    d = data.data
    t = (d["timestamp_sample"] if "timestamp_sample" in d else d["timestamp"]).astype(np.int64)
    dev = d.get("device_id")
    temp = d["temperature"].astype(np.float64) if "temperature" in d else None
    return AccelStream(data.name, int(data.multi_id), t, _xyz(d, ("x", "y", "z")), temp,
                       None if dev is None else int(dev[0]), corrected=False,
                       sensor=_RAW_TOPICS[data.name])


def _primary_device(ulog: Any, params: dict[str, float], kind: str = "accel",
                    family: str = "ACC") -> int | None:
    for d in ulog.data_list:
        if d.name == "sensor_selection" and f"{kind}_device_id" in d.data and d.data[
                f"{kind}_device_id"].size:
            return int(d.data[f"{kind}_device_id"][0])
    for name in (f"CAL_{family}_PRIME", f"CAL_{family}0_ID"):
        if int(params.get(name, 0)):
            return int(params[name]) & 0xFFFFFFFF
    return None


def _combined_gyro(data: Any, device: int | None) -> AccelStream | None:
    d = data.data
    if "gyro_rad[0]" not in d:
        return None
    xyz = _xyz(d, ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"))
    return AccelStream("sensor_combined", int(data.multi_id), d["timestamp"].astype(np.int64),
                       xyz, None, device, corrected=True, sensor="gyroscope")


def _sensor_combined(data: Any, device: int | None) -> AccelStream:
    d = data.data
    rel = d.get("accelerometer_timestamp_relative")
    t = d["timestamp"].astype(np.int64)
    xyz = _xyz(d, ("accelerometer_m_s2[0]", "accelerometer_m_s2[1]", "accelerometer_m_s2[2]"))
    if rel is not None:
        ok = rel.astype(np.int64) != _RELATIVE_INVALID
        t, xyz = t[ok] + rel[ok].astype(np.int64), xyz[ok]
    return AccelStream("sensor_combined", int(data.multi_id), t, xyz, None, device,
                       corrected=True)


def _borrow_temperature(s: AccelStream, streams: list[AccelStream]) -> AccelStream:
    """``sensor_combined`` with its device's driver-topic temperature (nearest earlier)."""
    if s.temperature is not None or s.device_id is None:
        return s
    src = [a for a in streams if not a.corrected and a.sensor == s.sensor
           and a.device_id == s.device_id
           and a.temperature is not None and a.time_us.size]
    if not src:
        return s
    k = np.clip(np.searchsorted(src[0].time_us, s.time_us, side="right") - 1, 0, None)
    return replace(s, temperature=src[0].temperature[k])


def _site(ulog: Any) -> tuple[float, float] | None:
    for name in ("sensor_gps", "vehicle_gps_position"):
        for d in ulog.data_list:
            if d.name != name:
                continue
            x = d.data
            ok = x["fix_type"] >= 3 if "fix_type" in x else np.ones(x["timestamp"].size, bool)
            if "latitude_deg" in x:
                lat, h = x["latitude_deg"].astype(float), x["altitude_ellipsoid_m"].astype(float)
            elif "lat" in x and "alt_ellipsoid" in x:  # before PX4 1.14: 1e-7 deg, mm
                lat, h = x["lat"] * 1e-7, x["alt_ellipsoid"] * 1e-3
            else:
                continue
            ok &= np.isfinite(lat) & np.isfinite(h) & (lat != 0.0)
            if ok.any():
                return float(np.median(lat[ok])), float(np.median(h[ok]))
    return None


def read_ulog(path: str | Path) -> FlightLog:
    """Read a PX4 ULog file.

    Parameters
    ----------
    path : path

    Returns
    -------
    FlightLog

    Raises
    ------
    RecordingError
        Not a ULog file, or one ``pyulog`` cannot parse.
    """
    from pyulog import ULog  # reason: heavy library, only for .ulg inputs

    p = Path(path)
    with open(p, "rb") as fh:
        if fh.read(len(ULOG_MAGIC)) != ULOG_MAGIC:
            raise RecordingError("is not a ULog file (no 'ULog' header)", file=p)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ulog = ULog(str(p))
    except Exception as exc:  # pyulog raises bare exceptions of many kinds on damaged files
        raise RecordingError(f"cannot be read as ULog ({type(exc).__name__}: {exc})",
                             file=p) from None
    params = {str(k): v for k, v in ulog.initial_parameters.items()}
    device = _primary_device(ulog, params)
    gyro_device = _primary_device(ulog, params, "gyro", "GYRO")
    streams, triads = [], []
    for d in sorted(ulog.data_list, key=lambda x: (x.name, x.multi_id)):
        if not d.data["timestamp"].size:
            continue
        if d.name == "sensor_accel":
            streams.append(_sensor_raw(d))
        elif d.name in _RAW_TOPICS:
            triads.append(_sensor_raw(d))
        elif d.name == "sensor_combined":
            streams.append(_sensor_combined(d, device))
            gyro = _combined_gyro(d, gyro_device)
            if gyro is not None:
                triads.append(gyro)
    streams = [_borrow_temperature(s, streams) for s in streams]
    triads = [_borrow_temperature(s, triads) for s in triads]
    if ulog.file_corruption:
        warnings.warn(f"{p}: the ULog file is damaged in places (pyulog skipped what it could "
                      "not read)", LogWarning, stacklevel=2)
    info = {k: str(v) for k, v in ulog.msg_info_dict.items()
            if k in ("sys_name", "ver_hw", "ver_sw", "ver_sw_release", "sys_os_name")}
    info["changed_parameters"] = str(len(ulog.changed_parameters))
    dropouts = tuple((float(x.timestamp) * 1e-6, float(x.duration) * 1e-3)
                     for x in ulog.dropouts)
    return FlightLog(path=p, log_format="ulog", firmware="px4", streams=tuple(streams),
                     topics=tuple(_topic_info(d) for d in sorted(
                         ulog.data_list, key=lambda x: (x.name, x.multi_id))
                         if d.data["timestamp"].size),
                     params=params, site=_site(ulog), info=info, dropouts_s=dropouts,
                     triad_streams=tuple(triads))
