"""Flight logs in the chain: what a log holds (``calibfit inspect``), what it cannot calibrate,
and whether a vehicle's stored parameters are the ones exported.

- :func:`inspect_log` summarises a log (or any recording file): streams,
  instances, device ids, rates, durations, temperature range, the still
  periods found by static detection and the vehicle's active calibration.
- :func:`check_poses` refuses, before the fit, a set of flight-log windows
  that holds too few orientations, naming what is missing (poses) and the
  paths that remain (a hand tumble; ``--bias-only`` for a warm-up).
- :func:`compare_params` compares the parameters stored in a log with an
  exported ``.params``/``.parm`` file: is the calibration in effect?
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, IdentifiabilityError
from calibfit.core.options import FitOptions, LogOptions, WindowOptions
from calibfit.core.recording import RecordingHeader
from calibfit.fit.sweep import tumble_score
from calibfit.io.flightlog import FlightLog, choose_stream, gaps_of, log_recording, vehicle_cal
from calibfit.io.readers import is_flight_log, read_flight_log, read_recordings
from calibfit.outputs.export import ardupilot, px4
from calibfit.windows.collect import collect_windows
from calibfit.windows.static import StaticWindow

__all__ = ["ParamComparison", "check_poses", "compare_params", "distinct_orientations",
           "format_inspection", "identity_calibration", "inspect_file", "inspect_log",
           "read_param_file"]

#: Two static windows whose mean directions are closer than this hold one orientation.
SAME_ORIENTATION_DEG = 10.0
#: Fewer orientations than this in flight-log windows: refused before the fit, by name.
MIN_ORIENTATIONS = 6


def distinct_orientations(windows: Sequence[StaticWindow],
                          tolerance_deg: float = SAME_ORIENTATION_DEG) -> int:
    """How many orientations the windows hold (mean directions over ``tolerance_deg`` apart)."""
    seen: list[np.ndarray] = []
    cos_tol = math.cos(math.radians(tolerance_deg))
    for w in windows:
        v = np.asarray(w.mean, dtype=float) - np.asarray(w.b_d, dtype=float)
        norm = float(np.linalg.norm(v))
        if norm == 0.0:
            continue
        u = v / norm
        if not any(float(u @ s) > cos_tol for s in seen):
            seen.append(u)
    return len(seen)


def check_poses(windows: Sequence[StaticWindow], sensors: Sequence[RecordingHeader],
                options: FitOptions) -> None:
    """Refuse flight-log windows that cannot calibrate scale and misalignment, by name.

    Only when an input is a flight log and the fit is not ``--bias-only``
    (where one orientation of a warm-up, with a tumble, is the point).

    Raises
    ------
    IdentifiabilityError
        Fewer than :data:`MIN_ORIENTATIONS` orientations.
    """
    logs = [s for s in sensors if "log_format" in s.attrs]
    if not logs or options.thermal.bias_only or not windows:
        return
    k = distinct_orientations(windows)
    if k >= MIN_ORIENTATIONS:
        return
    first = logs[0]
    raise IdentifiabilityError(
        f"the flight log's {len(windows)} still period(s) hold {k} orientation(s) (within "
        f"{SAME_ORIENTATION_DEG:g}°): missing poses. Scale and misalignment need a tumble "
        "(12–40 orientations by hand, each held 3–5 s; docs/flight-logs.md); a log lying "
        "still through a warm-up gives only the biases' temperature terms: fit it together "
        "with a tumble using --bias-only", file=first.source, recording=first.name,
        field="poses")


# ----------------------------------------------------------------------------- inspect
def _still_periods(rec: Any, options: WindowOptions) -> list[dict[str, float]]:
    wins = collect_windows([rec], options, score=tumble_score)
    return [{"start_s": float(w.t_start), "stop_s": float(w.t_stop),
             "duration_s": float(w.t_stop - w.t_start),
             "temperature_c": float(w.temperature_c) if math.isfinite(w.temperature_c)
             else None,
             "mean_ms2": [float(x) for x in w.mean]} for w in wins]


def inspect_log(log: FlightLog, options: LogOptions | None = None,
                windows: WindowOptions | None = None) -> dict[str, Any]:
    """What a flight log holds, as one JSON-ready dict (the ``inspect --json`` object)."""
    opts = options or LogOptions()
    streams = []
    for s in log.streams:
        steps = np.diff(s.time_us.astype(np.float64)) * 1e-6
        rate = 1.0 / float(np.median(steps)) if steps.size else 0.0
        temp = None if s.temperature is None else s.temperature[np.isfinite(s.temperature)]
        try:
            cal = vehicle_cal(log, s).describe()
        except CalibfitError as exc:
            cal = f"unknown: {exc.field}: {exc.reason}"
        streams.append({
            "topic": s.topic, "instance": s.instance, "device_id": s.device_id,
            "samples": int(s.time_us.size), "rate_hz": rate,
            "duration_s": float(s.time_us[-1] - s.time_us[0]) * 1e-6 if s.time_us.size else 0.0,
            "gaps": int(gaps_of(s.time_us, rate).size) if rate else 0,
            "temperature_c": None if temp is None or not temp.size
            else [float(temp.min()), float(temp.max())],
            "corrected_by_vehicle": s.corrected, "active_calibration": cal})
    doc: dict[str, Any] = {
        "file": str(log.path), "format": log.log_format, "firmware": log.firmware,
        "info": dict(log.info), "site": None if log.site is None else
        {"latitude_deg": log.site[0], "height_m": log.site[1]},
        "dropouts": [{"at_s": a, "duration_s": d} for a, d in log.dropouts_s],
        "accelerometers": streams,
        "topics": [{"name": t.name, "instance": t.instance, "messages": t.n,
                    "rate_hz": t.rate_hz, "duration_s": t.duration_s,
                    "device_id": t.device_id} for t in log.topics],
        "calibration_parameters": {k: v for k, v in sorted(log.params.items())
                                   if k.startswith(("CAL_ACC", "TC_A", "SENS_BOARD",
                                                    "INS_ACC", "INS_TCAL",
                                                    "AHRS_ORIENTATION"))},
    }
    if log.streams:
        chosen = choose_stream(log, opts, quiet=True)
        rec = log_recording(log, opts)
        doc["chosen"] = {"topic": chosen.topic, "instance": chosen.instance,
                         "recording": rec.name, "sensor_id": rec.sensor_id,
                         "g_local": rec.g_local, "calibration": rec.attrs["log_calibration"]}
        doc["still_periods"] = _still_periods(rec, windows or WindowOptions())
    return doc


def inspect_file(path: str | os.PathLike[str], options: LogOptions | None = None,
                 windows: WindowOptions | None = None) -> dict[str, Any]:
    """:func:`inspect_log` of a flight log; recordings and still periods of HDF5 or CSV."""
    if is_flight_log(path):
        return inspect_log(read_flight_log(path), options, windows)
    recs = read_recordings([path])
    out = []
    for r in recs:
        temp = r.temperature
        out.append({"recording": r.name, "sensor_id": r.sensor_id, "samples": r.n_samples,
                    "rate_hz": r.sample_rate_hz, "raw_units": r.raw_units,
                    "duration_s": float(r.time[-1] - r.time[0]),
                    "temperature_c": None if temp is None else [float(temp.min()),
                                                                float(temp.max())],
                    "pose_labels": r.pose is not None, "reference": r.has_reference,
                    "still_periods": _still_periods(r, windows or WindowOptions())})
    return {"file": str(path), "format": "hdf5 or csv", "recordings": out}


def _row(*cells: object) -> str:
    return "  " + "  ".join(str(c) for c in cells)


def format_inspection(doc: Mapping[str, Any]) -> str:
    """The ``inspect`` table of one file."""
    lines = [f"{doc['file']}: {doc['format']}" + (f" ({doc['firmware']})" if "firmware" in doc
                                                   else "")]
    for key, value in dict(doc.get("info", {})).items():
        lines.append(_row(f"{key}:", value))
    if "accelerometers" in doc:
        if doc["site"]:
            lines.append(_row("GPS site:", f"{doc['site']['latitude_deg']:.5f}°, "
                              f"{doc['site']['height_m']:.1f} m"))
        if doc["dropouts"]:
            lines.append(_row("logger dropouts:", len(doc["dropouts"]), "totalling",
                              f"{sum(d['duration_s'] for d in doc['dropouts']):.3f} s"))
        lines.append("accelerometer streams:")
        for s in doc["accelerometers"]:
            t = s["temperature_c"]
            lines.append(_row(f"{s['topic']}[{s['instance']}]", f"device {s['device_id']}",
                              f"{s['samples']} samples", f"{s['rate_hz']:.4g} Hz",
                              f"{s['duration_s']:.1f} s", f"{s['gaps']} gap(s)",
                              "no temperature" if t is None else f"{t[0]:.1f}…{t[1]:.1f} °C",
                              "corrected by the vehicle" if s["corrected_by_vehicle"]
                              else "driver output"))
            lines.append(_row("  active calibration:", s["active_calibration"]))
        if "chosen" in doc:
            c = doc["chosen"]
            lines.append(f"read as: {c['topic']}[{c['instance']}] -> recording {c['recording']}"
                         f" (sensor {c['sensor_id']}, g_local {c['g_local']:.6f}, "
                         f"{c['calibration']})")
            lines.extend(_still_lines(doc["still_periods"]))
        lines.append(f"topics ({len(doc['topics'])}):")
        for t in doc["topics"]:
            lines.append(_row(f"{t['name']}[{t['instance']}]", f"{t['messages']} msgs",
                              f"{t['rate_hz']:.4g} Hz") + (
                f"  device {t['device_id']}" if t["device_id"] else ""))
    for r in doc.get("recordings", []):
        t = r["temperature_c"]
        lines.append(_row(f"recording {r['recording']}", f"sensor {r['sensor_id']}",
                          f"{r['samples']} samples", f"{r['rate_hz']:.4g} Hz",
                          f"{r['duration_s']:.1f} s",
                          "no temperature" if t is None else f"{t[0]:.1f}…{t[1]:.1f} °C"))
        lines.extend(_still_lines(r["still_periods"]))
    return "\n".join(lines)


def _still_lines(periods: Sequence[Mapping[str, Any]]) -> list[str]:
    total = sum(p["duration_s"] for p in periods)
    out = [f"still periods: {len(periods)} ({total:.1f} s)"]
    out += [_row(f"{p['start_s']:.2f}…{p['stop_s']:.2f} s",
                 "-" if p["temperature_c"] is None else f"{p['temperature_c']:.1f} °C",
                 "mean [" + ", ".join(f"{x:.3f}" for x in p["mean_ms2"]) + "] m/s²")
            for p in periods[:40]]
    if len(periods) > 40:
        out.append(_row(f"… {len(periods) - 40} more (--json lists all)"))
    return out


# ----------------------------------------------------------------------------- params check
@dataclass(frozen=True)
class ParamComparison:
    """The log's stored parameters against an exported parameter file.

    Attributes
    ----------
    file : str
    matching : tuple of str
        Parameters whose stored value equals the file's (as float32).
    differing : tuple of (str, float, float or None)
        Name, the file's value, the log's (None: not in the log).
    """

    file: str
    matching: tuple[str, ...]
    differing: tuple[tuple[str, float, float | None], ...]

    @property
    def in_effect(self) -> bool:
        """True when every parameter of the file is stored in the log with its value."""
        return not self.differing

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"file": self.file, "in_effect": self.in_effect, "matching": list(self.matching),
                "differing": [{"name": n, "file": f, "log": g} for n, f, g in self.differing]}

    def summary(self) -> str:
        """One or a few lines for the terminal."""
        if self.in_effect:
            return (f"parameters of {self.file}: all {len(self.matching)} stored in the log with "
                    "the file's values: the calibration is in effect")
        shown = "; ".join(f"{n}: file {f:.7g}, log {'absent' if g is None else f'{g:.7g}'}"
                          for n, f, g in self.differing[:8])
        return (f"parameters of {self.file}: {len(self.differing)} of "
                f"{len(self.differing) + len(self.matching)} differ from the log's: the "
                f"calibration is NOT in effect ({shown})")


def read_param_file(path: str | os.PathLike[str]) -> dict[str, float]:
    """Name → value of a QGroundControl ``.params`` (tab-separated) or ArduPilot ``.parm`` file.

    Raises
    ------
    CalibfitError
        The file cannot be read or parsed.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
        return px4.parse(text) if "\t" in text else ardupilot.parse(text)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise CalibfitError(f"cannot be read as a parameter file ({exc})", file=p,
                            field="--params") from None


def compare_params(path: str | os.PathLike[str], stored: Mapping[str, float]) -> ParamComparison:
    """Compare a ``.params`` (PX4) or ``.parm`` (ArduPilot) file with a log's parameters.

    Raises
    ------
    CalibfitError
        The file cannot be read or parsed.
    """
    p = Path(path)
    values = read_param_file(p)
    same, diff = [], []
    for name, value in values.items():
        got = stored.get(name)
        if got is not None and np.float32(got) == np.float32(value):
            same.append(name)
        elif got is not None and float(value).is_integer() and int(got) & 0xFFFFFFFF == int(
                value) & 0xFFFFFFFF:
            same.append(name)  # an id in its signed or unsigned form
        else:
            diff.append((name, float(value), None if got is None else float(got)))
    return ParamComparison(str(p), tuple(same), tuple(diff))


def identity_calibration(sensor_id: str, raw_units: str = "m/s^2") -> Calibration:
    """The model that changes nothing (``A = V``): to check output already corrected.

    ``M = 0``, ``S = −1``, ``B = 0``, no uncertainty; ``validate --as-logged``
    runs it on a log read with the vehicle's calibration applied.
    """
    n = len(model.COEFF_NAMES)
    terms = np.zeros((n, model.N_TERMS))
    terms[[model.COEFF_NAMES.index(f"S_{a}") for a in "XYZ"], 0] = -1.0
    return Calibration(sensor_id=sensor_id, raw_units=raw_units, frame="sensor-x-xy",
                       b_d=np.zeros(3), terms=terms, std=np.zeros((n, model.N_TERMS)),
                       uncertainty_method="none",
                       fit={"as_logged": "identity: the output as the vehicle corrected it"})
