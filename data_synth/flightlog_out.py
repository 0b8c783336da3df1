"""A simulated recording written as a flight-controller log: PX4 ULog or ArduPilot DataFlash.

The recording's ``raw`` must be the driver's output in m/s² (scenario option
``raw_units = "m/s^2"``). What a real vehicle would log is written:

- **ULog** (the format of PX4's ``docs/en/dev_log/ulog_file_format.md``,
  version 1): ``sensor_accel`` (``timestamp``, ``timestamp_sample``,
  ``device_id``, ``x``, ``y``, ``z`` float32, ``temperature``), optionally
  ``sensor_combined`` (the same samples after the vehicle's stored
  calibration), one ``sensor_gps`` fix, and the parameters ``CAL_ACC0_*``
  (the given ones, else PX4's defaults); with ``gyro=``/``mag=`` also
  ``sensor_gyro`` (rad/s) and ``sensor_mag`` (gauss), driver output with
  ``device_id`` and ``temperature``, and ``CAL_GYRO0_ID``/``CAL_MAG0_ID``.
- **DataFlash** (binary; or text, the ``.log`` form): ``FMT`` for each
  message, ``PARM``, ``MSG``, one ``GPS`` fix and ``IMU`` (``AccX…`` float32,
  ``T``) after the stored calibration, as ArduPilot logs it; with
  ``gyro=``/``mag=`` also ``GYR`` (rad/s, float32) and ``MAG`` (milligauss,
  int16 as ArduPilot logs it: 1 mGauss = 0.1 µT resolution), after the
  stored ``INS_GYROFFS``/``COMPASS_*`` parameters, and ``INS_GYR_ID``/
  ``COMPASS_DEV_ID``; message layouts from ``pymavlink.DFReader.DFFormat``.

Times are whole µs (``round(t·1e6)``). The GPS fix is put at a site whose
WGS84 normal gravity is the scenario's ``g_local``, so a reader that takes
``g_local`` from the fix gets the simulated gravity back (to 1e-9).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import CalibfitError
from calibfit.core.gravity import normal_gravity
from calibfit.core.recording import Recording
from calibfit.core.vehicle_cal import ardupilot_cal, px4_cal, triad_correct

__all__ = ["LOG_SUFFIX_FORMATS", "dataflash_bytes", "log_bytes", "site_for_gravity", "ulog_bytes"]

#: Output suffix → log format written by :func:`calibfit.app.jobs.synthesize`.
LOG_SUFFIX_FORMATS = {".ulg": "ulog", ".bin": "dataflash", ".log": "dataflash-text"}
_BOOT_US = 10_000_000  # the log starts 10 s after boot, like a real one
#: PX4 parameters of type INT32 (the rest are FLOAT).
_INT_SUFFIXES = ("_ID", "_ENABLE", "_PRIO", "_ROT", "_PRIME")


def site_for_gravity(g: float) -> tuple[float, float]:
    """A (latitude °, ellipsoidal height m) whose WGS84 normal gravity is ``g``."""
    lo, hi = 0.0, 90.0
    g0, g90 = normal_gravity(0.0), normal_gravity(90.0)
    target = min(max(g, g0), g90)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if normal_gravity(mid) < target else (lo, mid)
    lat = 0.5 * (lo + hi)
    h_lo, h_hi = -5000.0, 20000.0  # the rest by height (free air, about −3.1e-6 m/s² per m)
    for _ in range(200):
        mid = 0.5 * (h_lo + h_hi)
        h_lo, h_hi = (mid, h_hi) if normal_gravity(lat, mid) > g else (h_lo, mid)
    return lat, 0.5 * (h_lo + h_hi)


def _check(rec: Recording) -> None:
    if rec.raw_units != "m/s^2":
        raise CalibfitError(f"a flight log holds the driver's m/s² output; recording "
                            f"{rec.name!r} has raw_units {rec.raw_units!r} (give "
                            "--raw-units m/s^2)", field="--raw-units")


def _time_us(rec: Recording) -> NDArray[np.uint64]:
    return (_BOOT_US + np.round(rec.time * 1e6)).astype(np.uint64)


def _temperature(rec: Recording) -> NDArray[np.float64]:
    return rec.temperature if rec.temperature is not None else np.full(rec.n_samples, 25.0)


# ----------------------------------------------------------------------------- ULog
def _msg(kind: bytes, body: bytes) -> bytes:
    return struct.pack("<HB", len(body), kind[0]) + body


def _key_value(type_name: str, name: str, value: bytes) -> bytes:
    key = f"{type_name} {name}".encode()
    return struct.pack("<B", len(key)) + key + value


_ACCEL = [("timestamp", "uint64_t", "u8"), ("timestamp_sample", "uint64_t", "u8"),
          ("device_id", "uint32_t", "u4"), ("x", "float", "f4"), ("y", "float", "f4"),
          ("z", "float", "f4"), ("temperature", "float", "f4"), ("error_count", "uint32_t", "u4"),
          ("samples", "uint8_t", "u1")]
_COMBINED = [("timestamp", "uint64_t", "u8"), ("accelerometer_timestamp_relative", "int32_t",
                                                "i4"),
             ("accelerometer_m_s2[0]", "float", "f4"), ("accelerometer_m_s2[1]", "float", "f4"),
             ("accelerometer_m_s2[2]", "float", "f4")]
_TRIAD = [("timestamp", "uint64_t", "u8"), ("timestamp_sample", "uint64_t", "u8"),
          ("device_id", "uint32_t", "u4"), ("x", "float", "f4"), ("y", "float", "f4"),
          ("z", "float", "f4"), ("temperature", "float", "f4"), ("error_count", "uint32_t", "u4")]
#: Default device ids of the simulated gyroscope (the accelerometer's chip) and magnetometer.
GYRO_DEVICE_ID, MAG_DEVICE_ID = 2490634, 396297
_GPS = [("timestamp", "uint64_t", "u8"), ("latitude_deg", "double", "f8"),
        ("longitude_deg", "double", "f8"), ("altitude_ellipsoid_m", "double", "f8"),
        ("fix_type", "uint8_t", "u1")]


def _format(name: str, fields: list[tuple[str, str, str]]) -> bytes:
    parts = []
    for fname, ctype, _ in fields:
        if "[" in fname:  # an array field is declared once: float[3] accelerometer_m_s2
            base, idx = fname[:-1].split("[")
            if idx == "0":
                n = sum(1 for f, _, _ in fields if f.startswith(base + "["))
                parts.append(f"{ctype}[{n}] {base};")
        else:
            parts.append(f"{ctype} {fname};")
    return _msg(b"F", f"{name}:{''.join(parts)}".encode())


def _data(msg_id: int, fields: list[tuple[str, str, str]], columns: Mapping[str, object],
          n: int) -> bytes:
    dt = np.dtype([("size", "<u2"), ("kind", "u1"), ("msg_id", "<u2")]
                  + [(f, "<" + code) for f, _, code in fields])
    arr = np.zeros(n, dtype=dt)
    arr["size"] = dt.itemsize - 3
    arr["kind"] = ord("D")
    arr["msg_id"] = msg_id
    for f, _, _ in fields:
        arr[f] = columns.get(f, 0)
    return arr.tobytes()


def _triad_arrays(rec: Recording, gyro: NDArray[np.float64] | None,
                  mag: NDArray[np.float64] | None) -> dict[str, NDArray[np.float32]]:
    out = {}
    for name, x in (("gyro", gyro), ("mag", mag)):
        if x is None:
            continue
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (rec.n_samples, 3):
            raise CalibfitError(f"{name} must be ({rec.n_samples}, 3) on the recording's time "
                                f"base, got {x.shape}", field=name)
        out[name] = x.astype(np.float32)
    return out


def ulog_bytes(rec: Recording, *, device_id: int = 2490378,
               params: Mapping[str, float] | None = None, combined: bool = True,
               gyro: NDArray[np.float64] | None = None, mag: NDArray[np.float64] | None = None,
               gyro_device_id: int = GYRO_DEVICE_ID, mag_device_id: int = MAG_DEVICE_ID
               ) -> bytes:
    """The ULog file of ``rec`` as PX4 would log it.

    Parameters
    ----------
    rec : Recording
        ``raw`` in m/s² (driver output).
    device_id : int
        ``sensor_accel.device_id`` and ``CAL_ACC0_ID`` (default an ICM-42688P on SPI).
    params : mapping, optional
        Stored parameters (the vehicle's calibration); default PX4's
        uncalibrated values for ``CAL_ACC0``.
    combined : bool
        Also write ``sensor_combined``: the samples after the stored calibration.
    gyro, mag : ndarray, shape (n, 3), optional
        Gyroscope (rad/s) and magnetometer (gauss) driver output on the
        recording's time base: written as ``sensor_gyro`` and ``sensor_mag``.
    gyro_device_id, mag_device_id : int
        Their ``device_id`` and ``CAL_GYRO0_ID``/``CAL_MAG0_ID``.

    Returns
    -------
    bytes
    """
    _check(rec)
    p: dict[str, float] = {"CAL_ACC0_ID": int(np.int32(np.uint32(device_id))),
                           "CAL_ACC0_PRIO": 50, "CAL_ACC0_ROT": -1, "SENS_BOARD_ROT": 0,
                           **{f"CAL_ACC0_{a}OFF": 0.0 for a in "XYZ"},
                           **{f"CAL_ACC0_{a}SCALE": 1.0 for a in "XYZ"}}
    triads = _triad_arrays(rec, gyro, mag)
    ids = {"gyro": int(gyro_device_id), "mag": int(mag_device_id)}
    for name, family in (("gyro", "GYRO"), ("mag", "MAG")):
        if name in triads:
            p[f"CAL_{family}0_ID"] = int(np.int32(np.uint32(ids[name])))
    p.update(params or {})
    t, n = _time_us(rec), rec.n_samples
    temp = _temperature(rec)
    lat, h = site_for_gravity(rec.g_local)
    out = [b"ULog\x01\x12\x35", struct.pack("<BQ", 1, int(t[0])),
           _msg(b"B", bytes(16) + bytes(24)),
           _format("sensor_accel", _ACCEL), _format("sensor_gps", _GPS)]
    if combined:
        out.append(_format("sensor_combined", _COMBINED))
    for name in triads:
        out.append(_format(f"sensor_{name}", _TRIAD))
    for key, value in (("sys_name", "PX4"), ("ver_hw", "CALIBFIT_SIM"),
                       ("sensor_id", rec.sensor_id)):
        out.append(_msg(b"I", _key_value(f"char[{len(value.encode())}]", key, value.encode())))
    for name, value in p.items():
        if name.endswith(_INT_SUFFIXES) or (isinstance(value, int) and not isinstance(value, bool)):
            v = int(value) & 0xFFFFFFFF  # PX4 stores ids ≥ 2³¹ as negative int32
            value = v - 2**32 if v >= 2**31 else v
            out.append(_msg(b"P", _key_value("int32_t", name, struct.pack("<i", value))))
        else:
            out.append(_msg(b"P", _key_value("float", name, struct.pack("<f", float(value)))))
    topics = (["sensor_accel", "sensor_gps"] + (["sensor_combined"] if combined else [])
              + [f"sensor_{name}" for name in triads])
    for k, name in enumerate(topics):
        out.append(_msg(b"A", struct.pack("<BH", 0, k) + name.encode()))
    out.append(_data(1, _GPS, {"timestamp": t[0], "latitude_deg": lat, "longitude_deg": 8.5,
                               "altitude_ellipsoid_m": h, "fix_type": 3}, 1))
    x = rec.raw.astype(np.float32)
    out.append(_data(0, _ACCEL, {"timestamp": t, "timestamp_sample": t, "device_id": device_id,
                                 "x": x[:, 0], "y": x[:, 1], "z": x[:, 2],
                                 "temperature": temp, "samples": 1}, n))
    if combined:
        a = px4_cal(p, device_id).correct(x.astype(np.float64), temp).astype(np.float32)
        out.append(_data(2, _COMBINED, {"timestamp": t, "accelerometer_m_s2[0]": a[:, 0],
                                        "accelerometer_m_s2[1]": a[:, 1],
                                        "accelerometer_m_s2[2]": a[:, 2]}, n))
    for name, v in triads.items():
        out.append(_data(topics.index(f"sensor_{name}"), _TRIAD, {
            "timestamp": t, "timestamp_sample": t, "device_id": ids[name], "x": v[:, 0],
            "y": v[:, 1], "z": v[:, 2], "temperature": temp}, n))
    return b"".join(out)


# ----------------------------------------------------------------------------- DataFlash
_DF = {  # name: (type id, format, columns), ArduPilot's LogStructure layouts
    "FMT": (128, "BBnNZ", "Type,Length,Name,Format,Columns"),
    "PARM": (64, "QNff", "TimeUS,Name,Value,Default"),
    "MSG": (65, "QZ", "TimeUS,Message"),
    "GPS": (66, "QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,"
            "Yaw,U"),
    "IMU": (67, "QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,"
            "AHz"),
    "ACC": (68, "QBQfff", "TimeUS,I,SampleUS,AccX,AccY,AccZ"),
    "GYR": (69, "QBQfff", "TimeUS,I,SampleUS,GyrX,GyrY,GyrZ"),
    "MAG": (70, "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
}


def _df_formats() -> dict[str, object]:
    from pymavlink.DFReader import DFFormat  # reason: heavy library, only for DataFlash output

    return {name: DFFormat(tid, name, 0, fmt, cols) for name, (tid, fmt, cols) in _DF.items()}


def _df_rows(rec: Recording, params: Mapping[str, float], device_id: int, acc: bool,
             triads: Mapping[str, NDArray[np.float32]], ids: Mapping[str, int]
             ) -> list[tuple[str, tuple[object, ...]]]:
    t = _time_us(rec)
    temp = _temperature(rec)
    x = rec.raw.astype(np.float32).astype(np.float64)
    a = ardupilot_cal(params, 0).correct(x, temp).astype(np.float32)
    w = (triad_correct("ardupilot", params, "gyroscope", triads["gyro"].astype(np.float64), temp,
                       device_id=None, instance=0, undo=False).astype(np.float32)
         if "gyro" in triads else np.zeros((rec.n_samples, 3), np.float32))
    m = (np.round(triad_correct("ardupilot", params, "magnetometer",
                                triads["mag"].astype(np.float64), None, device_id=None,
                                instance=0, undo=False)).astype(int) if "mag" in triads else None)
    ofs = [round(float(params.get(f"COMPASS_OFS_{c}", 0.0))) for c in "XYZ"]
    lat, h = site_for_gravity(rec.g_local)
    t0 = int(t[0])
    rows: list[tuple[str, tuple[object, ...]]] = [
        ("MSG", (t0, "ArduCopter V4.5.7 (calibfit simulation)"))]
    names = {"gyro": "INS_GYR_ID", "mag": "COMPASS_DEV_ID"}
    for name, value in {"INS_ACC_ID": device_id, **{names[k]: ids[k] for k in triads},
                        **params}.items():
        rows.append(("PARM", (t0, name, float(value), 0.0)))
    # the site: 'L' holds 1e-7 degrees, 'e' centimetres (ArduPilot logs MSL; here = ellipsoid)
    rows.append(("GPS", (t0, 0, 3, 0, 0, 12, 70, round(lat * 1e7), 85000000, round(h * 100), 0.0,
                         0.0, 0.0, 0.0, 1)))
    for i in range(rec.n_samples):
        if acc:  # each sample, logged a little after it was taken (TimeUS > SampleUS)
            rows.append(("ACC", (int(t[i]) + 250, 0, int(t[i]), float(a[i, 0]), float(a[i, 1]),
                                 float(a[i, 2]))))
        if "gyro" in triads:
            rows.append(("GYR", (int(t[i]) + 250, 0, int(t[i]), float(w[i, 0]), float(w[i, 1]),
                                 float(w[i, 2]))))
        if m is not None:
            rows.append(("MAG", (int(t[i]), 0, *(int(v) for v in m[i]), *ofs, 0, 0, 0, 1,
                                 int(t[i]))))
        if not acc or i % 4 == 0:  # IMU at a quarter of the rate when ACC is logged
            rows.append(("IMU", (int(t[i]), 0, float(w[i, 0]), float(w[i, 1]), float(w[i, 2]),
                                 float(a[i, 0]), float(a[i, 1]),
                                 float(a[i, 2]), 0, 0, float(np.float32(temp[i])), 1, 1, 400,
                                 400)))
    return rows


def _default_params(params: Mapping[str, float] | None) -> dict[str, float]:
    out = {**{f"INS_ACCOFFS_{a}": 0.0 for a in "XYZ"}, **{f"INS_ACCSCAL_{a}": 1.0 for a in "XYZ"},
           "INS_TCAL1_ENABLE": 0.0, "AHRS_ORIENTATION": 0.0}
    out.update(params or {})
    return out


def dataflash_bytes(rec: Recording, *, device_id: int = 3408162,
                    params: Mapping[str, float] | None = None, text: bool = False,
                    acc: bool = False, gyro: NDArray[np.float64] | None = None,
                    mag: NDArray[np.float64] | None = None,
                    gyro_device_id: int = GYRO_DEVICE_ID, mag_device_id: int = MAG_DEVICE_ID
                    ) -> bytes:
    """The DataFlash log of ``rec`` as ArduPilot would log it (``IMU`` after its calibration).

    Parameters
    ----------
    rec : Recording
        ``raw`` in m/s² (driver output).
    device_id : int
        ``INS_ACC_ID`` (default an ICM-20602 on SPI).
    params : mapping, optional
        Stored calibration parameters (default ArduPilot's uncalibrated values).
    text : bool
        The text form (``.log``) instead of binary.
    acc : bool
        Also log every sample as ``ACC`` (``INS_RAW_LOG_OPT``), ``IMU`` then at
        a quarter of the rate.
    gyro, mag : ndarray, shape (n, 3), optional
        Gyroscope (rad/s) and magnetometer (milligauss) output of the
        backend on the recording's time base: logged as ``GYR`` (and in
        ``IMU``) and ``MAG`` after the stored parameters; ``MAG`` rounds to
        whole milligauss as ArduPilot's int16 fields do.
    gyro_device_id, mag_device_id : int
        ``INS_GYR_ID`` and ``COMPASS_DEV_ID``.

    Returns
    -------
    bytes
    """
    _check(rec)
    p = _default_params(params)
    fmts = _df_formats()
    triads = _triad_arrays(rec, gyro, mag)
    rows = _df_rows(rec, p, device_id, acc, triads,
                    {"gyro": int(gyro_device_id), "mag": int(mag_device_id)})
    if text:
        lines = [f"FMT, {tid}, {3 + struct.calcsize(fmts[name].msg_struct)}, {name}, {fmt}, "
                 f"{cols}" for name, (tid, fmt, cols) in _DF.items()]
        from pymavlink.DFReader import FORMAT_TO_STRUCT  # reason: heavy library, DataFlash only

        for name, values in rows:  # text logs hold the values with their multipliers applied
            muls = [FORMAT_TO_STRUCT[c][1] for c in _DF[name][1]]
            vals = [v * m if m is not None and not isinstance(v, str) else v
                    for v, m in zip(values, muls, strict=True)]
            lines.append(", ".join([name, *(repr(float(v)) if isinstance(v, float) else str(v)
                                             for v in vals)]))
        return ("\n".join(lines) + "\n").encode()
    out = []
    for name, (tid, fmt, cols) in _DF.items():
        size = 3 + struct.calcsize(fmts[name].msg_struct)
        out.append(b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", tid, size, name.encode(),
                                                 fmt.encode(), cols.encode()))
    packers = {name: struct.Struct(f.msg_struct) for name, f in fmts.items()}
    for name, values in rows:
        vals = [v.encode() if isinstance(v, str) else v for v in values]
        out.append(b"\xa3\x95" + bytes([_DF[name][0]]) + packers[name].pack(*vals))
    return b"".join(out)


def log_bytes(suffix: str, rec: Recording, **kw: object) -> bytes:
    """``rec`` as the log a file suffix names (:data:`LOG_SUFFIX_FORMATS`)."""
    kind = LOG_SUFFIX_FORMATS[suffix.lower()]
    if kind == "ulog":
        return ulog_bytes(rec, **kw)  # type: ignore[arg-type]
    return dataflash_bytes(rec, text=kind == "dataflash-text", **kw)  # type: ignore[arg-type]
