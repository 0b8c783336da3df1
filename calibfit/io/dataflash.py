"""ArduPilot DataFlash logs (binary ``.bin``, text ``.log``) read with ``pymavlink.DFReader``.

Messages read (see ``docs/flight-logs.md``):

- ``ACC`` (instance field ``I``; older logs ``ACC1``…``ACC3``): each
  accelerometer sample in m/s², time ``SampleUS``;
- ``IMU`` (``I``; older ``IMU``, ``IMU2``, ``IMU3``): the filtered output at
  the logging rate, with the temperature ``T`` (°C); ``ACC`` samples take the
  temperature of the nearest earlier ``IMU`` of the same instance;
- ``GYR`` (``I``; older ``GYR1``…``GYR3``): each gyroscope sample in rad/s
  (time ``SampleUS``, temperature from ``IMU``); ``IMU``'s ``GyrX…`` the
  filtered rate; device ids ``INS_GYR_ID``, ``INS_GYR2_ID``, ``INS_GYR3_ID``;
- ``MAG`` (``I``; older ``MAG``, ``MAG2``, ``MAG3``): the compass field in
  milligauss, after ``COMPASS_OFS``/``DIA``/``ODI``/``SCALE``, no
  temperature; device ids ``COMPASS_DEV_ID``, ``COMPASS_DEV_ID2``, ``…3``;
- ``PARM``: the parameters (the value first logged is kept); the device ids
  are ``INS_ACC_ID``, ``INS_ACC2_ID``, ``INS_ACC3_ID``;
- ``GPS`` (``Status`` ≥ 3): the site for ``g_local``; ``MSG``: the firmware's name.

Both ``ACC`` and ``IMU`` are logged **after** ArduPilot's
``_rotate_and_correct_accel`` (offsets, scales, thermal correction, board
rotation): the values are already corrected by the stored calibration.
"""

from __future__ import annotations

import contextlib
import io
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from calibfit.core.errors import RecordingError
from calibfit.io.flightlog import AccelStream, FlightLog, TopicInfo

__all__ = ["DATAFLASH_MAGIC", "is_dataflash_text", "read_dataflash"]

#: The first two bytes of every binary DataFlash message.
DATAFLASH_MAGIC = b"\xa3\x95"
_ACC_IDS = ("INS_ACC_ID", "INS_ACC2_ID", "INS_ACC3_ID")
#: Device-id parameters per (message, sensor) family.
_IDS = {"accelerometer": _ACC_IDS, "gyroscope": ("INS_GYR_ID", "INS_GYR2_ID", "INS_GYR3_ID"),
        "magnetometer": ("COMPASS_DEV_ID", "COMPASS_DEV_ID2", "COMPASS_DEV_ID3")}
#: Sensor-sample message families (instance field ``I`` or a numeric suffix).
_FAMILIES = ("IMU", "ACC", "GYR", "MAG")


def is_dataflash_text(path: Path) -> bool:
    """True when the file looks like a text DataFlash log (a ``FMT,`` line near the start)."""
    with open(path, "rb") as fh:
        head = fh.read(8000)
    return head.startswith(b"FMT,") or b"\nFMT," in head


def _instance(m: Any, name: str) -> tuple[str, int]:
    """The message family (``IMU``, ``ACC``) and instance, new (``I`` field) or old style."""
    base = name.rstrip("0123456789")
    suffix = name[len(base):]
    if "I" in m.get_fieldnames():
        return base, int(m.I)
    if base in ("ACC", "GYR"):  # ACC1, ACC2, ACC3
        return base, max(int(suffix or 1) - 1, 0)
    return base, int(suffix) - 1 if suffix else 0  # IMU, IMU2, IMU3


def _open(path: Path, text: bool) -> Any:
    from pymavlink import DFReader  # reason: heavy library, only for DataFlash inputs

    sink = io.StringIO()
    with contextlib.redirect_stdout(sink):  # DFReader prints progress and skipped bytes
        return DFReader.DFReader_text(str(path)) if text else DFReader.DFReader_binary(
            str(path))


class _Collect:
    """One pass over the log's messages: sensor samples, parameters, sites, counts."""

    def __init__(self) -> None:
        self.samples: dict[tuple[str, int], list[tuple[float, ...]]] = defaultdict(list)
        self.params: dict[str, float] = {}
        self.counts: dict[tuple[str, int], list[float]] = {}
        self.fixes: list[tuple[float, float]] = []
        self.info: dict[str, str] = {}

    def add(self, m: Any) -> None:
        name = m.get_type()
        if name in ("FMT", "FMTU", "UNIT", "MULT", "FILE"):
            return
        base, inst = (_instance(m, name) if name.rstrip("0123456789") in _FAMILIES
                      else (name, int(getattr(m, "I", 0)) if "I" in m.get_fieldnames() else 0))
        t = float(getattr(m, "TimeUS", 0.0))
        c = self.counts.setdefault((base, inst), [0, t, t])
        c[0] += 1
        c[2] = t
        if base == "ACC":
            t_s = float(getattr(m, "SampleUS", 0) or t)
            self.samples[(base, inst)].append((t_s, m.AccX, m.AccY, m.AccZ))
        elif base == "GYR":
            t_s = float(getattr(m, "SampleUS", 0) or t)
            self.samples[(base, inst)].append((t_s, m.GyrX, m.GyrY, m.GyrZ))
        elif base == "MAG":
            self.samples[(base, inst)].append((t, m.MagX, m.MagY, m.MagZ))
        elif base == "IMU":
            self.samples[(base, inst)].append((t, m.AccX, m.AccY, m.AccZ,
                                               float(getattr(m, "T", np.nan)),
                                               float(getattr(m, "GyrX", np.nan)),
                                               float(getattr(m, "GyrY", np.nan)),
                                               float(getattr(m, "GyrZ", np.nan))))
        elif base == "PARM":
            self.params.setdefault(str(m.Name), float(m.Value))
        elif base == "GPS" and int(getattr(m, "Status", 0)) >= 3:
            self.fixes.append((float(m.Lat), float(m.Alt)))
        elif base == "MSG" and "firmware" not in self.info:
            text = str(getattr(m, "Message", ""))
            if text.startswith(("ArduCopter", "ArduPlane", "ArduRover", "ArduSub", "Blimp",
                                "AntennaTracker", "Rover", "APM:")):
                self.info["firmware"] = text


def _device(c: _Collect, sensor: str, inst: int) -> int | None:
    names = _IDS[sensor]
    name = names[inst] if inst < len(names) else None
    return (int(c.params[name]) & 0xFFFFFFFF or None) if name in c.params else None


def _streams(c: _Collect) -> tuple[AccelStream, ...]:
    """Every sensor stream: ``ACC``/``IMU`` accelerometer, ``GYR``/``IMU`` gyroscope, ``MAG``."""
    out = []
    kinds = {"ACC": "accelerometer", "GYR": "gyroscope", "MAG": "magnetometer"}
    imu_t: dict[int, np.ndarray] = {}
    imu_T: dict[int, np.ndarray] = {}
    for (base, inst), rows in sorted(c.samples.items()):
        if base == "IMU" and rows:
            a = np.array(rows, dtype=np.float64)
            imu_t[inst], imu_T[inst] = a[:, 0], a[:, 4]
    for (base, inst), rows in sorted(c.samples.items()):
        if not rows:
            continue
        a = np.array(rows, dtype=np.float64)
        temp = a[:, 4] if base == "IMU" else None
        if base in ("ACC", "GYR") and inst in imu_t:  # the nearest earlier IMU temperature
            k = np.clip(np.searchsorted(imu_t[inst], a[:, 0], side="right") - 1, 0, None)
            temp = imu_T[inst][k]
        t_us = a[:, 0].astype(np.int64)
        if base == "IMU":
            out.append(AccelStream(base, inst, t_us, a[:, 1:4], temp,
                                   _device(c, "accelerometer", inst), corrected=True))
            if np.isfinite(a[:, 5:8]).all():
                out.append(AccelStream(base, inst, t_us, a[:, 5:8], temp,
                                       _device(c, "gyroscope", inst), corrected=True,
                                       sensor="gyroscope"))
            continue
        out.append(AccelStream(base, inst, t_us, a[:, 1:4], temp, _device(c, kinds[base], inst),
                               corrected=True, sensor=kinds[base]))
    return tuple(out)


def read_dataflash(path: str | Path) -> FlightLog:
    """Read an ArduPilot DataFlash log, binary or text.

    Parameters
    ----------
    path : path

    Returns
    -------
    FlightLog

    Raises
    ------
    RecordingError
        Neither a binary nor a text DataFlash log, or one ``DFReader`` cannot parse.
    """
    p = Path(path)
    with open(p, "rb") as fh:
        head = fh.read(2)
    text = head != DATAFLASH_MAGIC
    if text and not is_dataflash_text(p):
        raise RecordingError("is not a DataFlash log (neither the binary header A3 95 nor "
                             "text FMT lines)", file=p)
    c = _Collect()
    reader = None
    try:
        reader = _open(p, text)
        with contextlib.redirect_stdout(io.StringIO()):
            while (m := reader.recv_msg()) is not None:
                if m.get_type() != "BAD_DATA":
                    c.add(m)
    except Exception as exc:  # DFReader raises bare exceptions of many kinds on damaged files
        raise RecordingError(f"cannot be read as a DataFlash log ({type(exc).__name__}: "
                             f"{exc})", file=p) from None
    finally:
        if reader is not None and hasattr(reader, "close"):
            with contextlib.suppress(Exception):  # the file and its map, not left to the GC
                reader.close()
    every = _streams(c)
    streams = tuple(s for s in every if s.sensor == "accelerometer")
    topics = []
    devs = {(s.topic, s.instance): s.device_id for s in every[::-1]}
    for (name, inst), (n, t0, t1) in sorted(c.counts.items()):
        dur = (t1 - t0) * 1e-6
        topics.append(TopicInfo(name, inst, int(n), (n - 1) / dur if dur > 0 else 0.0, dur,
                                devs.get((name, inst))))
    site = None
    if c.fixes:
        f = np.array(c.fixes)
        site = (float(np.median(f[:, 0])), float(np.median(f[:, 1])))
    return FlightLog(path=p, log_format="dataflash-text" if text else "dataflash",
                     firmware="ardupilot", streams=streams, topics=tuple(topics),
                     params=c.params, site=site, info=c.info,
                     triad_streams=tuple(s for s in every if s.sensor != "accelerometer"))
