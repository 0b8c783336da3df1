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


def _sensor_accel(data: Any) -> AccelStream:
    d = data.data
    t = (d["timestamp_sample"] if "timestamp_sample" in d else d["timestamp"]).astype(np.int64)
    dev = d.get("device_id")
    temp = d["temperature"].astype(np.float64) if "temperature" in d else None
    return AccelStream("sensor_accel", int(data.multi_id), t, _xyz(d, ("x", "y", "z")), temp,
                       None if dev is None else int(dev[0]), corrected=False)


def _primary_device(ulog: Any, params: dict[str, float]) -> int | None:
    for d in ulog.data_list:
        if d.name == "sensor_selection" and "accel_device_id" in d.data and d.data[
                "accel_device_id"].size:
            return int(d.data["accel_device_id"][0])
    for name in ("CAL_ACC_PRIME", "CAL_ACC0_ID"):
        if int(params.get(name, 0)):
            return int(params[name]) & 0xFFFFFFFF
    return None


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
    """``sensor_combined`` with its device's ``sensor_accel`` temperature (nearest earlier)."""
    if s.temperature is not None or s.device_id is None:
        return s
    src = [a for a in streams if a.topic == "sensor_accel" and a.device_id == s.device_id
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
    streams = []
    for d in sorted(ulog.data_list, key=lambda x: (x.name, x.multi_id)):
        if d.name == "sensor_accel" and d.data["timestamp"].size:
            streams.append(_sensor_accel(d))
        elif d.name == "sensor_combined" and d.data["timestamp"].size:
            streams.append(_sensor_combined(d, device))
    streams = [_borrow_temperature(s, streams) for s in streams]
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
                     params=params, site=_site(ulog), info=info, dropouts_s=dropouts)
