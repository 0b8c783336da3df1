"""Validation of a gyroscope or a magnetometer: the contract's keys in the sensor's units.

The held-out check is the accelerometer's (:mod:`calibfit.checks.validate`):
each window's field (``g_local · reference``) against the calibrated mean.
Its residuals are kept internally in units of the field over
:data:`~calibfit.core.gravity.MG`; this module reports them as contract
section 5 names them:

- gyroscope on a rate table: ``rate_residual_dps_rms``, the RMS of
  ``|mean Ω − rate_reference|`` in °/s;
- magnetometer: ``norm_residual_ut_rms``, the RMS of ``|mean m| − field_ut``
  in µT, and ``dip_residual_deg_rms``, the RMS over the windows of the angle
  between the calibrated field and gravity (from the accelerometer
  calibration recorded in the file's ``fit.alignment``) minus the fitted
  angle, in °; null for a magnetometer not aligned to an accelerometer.

The accelerometer's ``*_mg`` keys are null for these sensors (they are not
in mg), and the absolute limits in mg do not apply: a gyroscope or
magnetometer passes when its residuals are within ``noise_factor`` times
what its noise and stated uncertainty explain (a gyroscope by its rate
residual alone: ``|Ω|`` against a magnitude means nothing for it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from calibfit.core.calibration import Calibration
from calibfit.core.gravity import MG
from calibfit.core.recording import Recording
from calibfit.io.readers import read_recordings
from calibfit.windows.calibrated import window_vectors

__all__ = ["dip_residuals", "for_sensor", "format_sensor_validation", "sensor_keys"]


def dip_residuals(cal: Calibration, windows: Sequence[Any],
                  mags: Mapping[str, Recording], accels: Mapping[str, Recording]
                  ) -> dict[str, float]:
    """Per recording (and ``''`` overall), the RMS dip residual of ``windows``, °.

    Parameters
    ----------
    cal : Calibration
        A magnetometer in frame ``accelerometer`` with ``fit.alignment``.
    windows : sequence of StaticWindow
    mags, accels : mapping of recording name to Recording
        The magnetometer's and the accelerometer's view of each recording.

    Returns
    -------
    dict of str to float
    """
    al = cal.fit["alignment"]
    acc = al["accelerometer"]
    accel = Calibration(sensor_id=acc["sensor_id"], raw_units="raw", frame=acc["frame"],
                        b_d=np.asarray(acc["B_D"]), terms=np.asarray(acc["terms"]),
                        std=np.zeros((12, 4)), uncertainty_method="laplace")
    expected = 90.0 + float(al["dip_deg"])  # angle from 'up' (specific force) to the field
    per: dict[str, list[float]] = {}
    for w in windows:
        if w.recording not in accels:
            continue
        a, _ = window_vectors(accel, accels[w.recording], w.start, w.stop)
        m, _ = window_vectors(cal, mags[w.recording], w.start, w.stop)
        cosang = float(a @ m / (np.linalg.norm(a) * np.linalg.norm(m)))
        angle = math.degrees(math.acos(max(-1.0, min(1.0, cosang))))
        per.setdefault(w.recording, []).append(angle - expected)
    out = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in per.items()}
    every = [x for v in per.values() for x in v]
    out[""] = float(np.sqrt(np.mean(np.square(every)))) if every else float("nan")
    return out


def for_sensor(cal: Calibration, result: Any, windows: Sequence[Any]) -> Any:
    """A validation result (``ValidationResult``) told its sensor: dip residuals and verdict.

    For a magnetometer aligned to an accelerometer, the held-out windows'
    accelerometer samples are read from their recording files (the same
    sample ranges) for :func:`dip_residuals`; windows of in-memory recordings
    have no file, and then no dip residual. A gyroscope's verdict is its rate
    residual's (:func:`sensor_keys`).

    Parameters
    ----------
    cal : Calibration
    result : ValidationResult
    windows : sequence of StaticWindow
        The windows validated.

    Returns
    -------
    ValidationResult
    """
    if cal.sensor_type == "accelerometer":
        return result
    dip = None
    files = sorted({w.source for w in windows if w.source})
    if cal.sensor_type == "magnetometer" and "alignment" in cal.fit and files:
        mags = {r.name: r for r in read_recordings(files, sensor="magnetometer")}
        accels = {r.name: r for r in read_recordings(files, sensor="accelerometer")}
        dip = dip_residuals(cal, [w for w in windows if w.source], mags, accels)
    out = replace(result, sensor=cal.sensor_type, dip_residual_deg=dip)
    return replace(out, passed=bool(out.to_dict()["overall"]["pass"]))


def _put(d: dict[str, Any], sensor: str, dip: float | None, factor: float) -> None:
    norm, ref = d.get("norm_residual_mg_rms"), d.get("reference_residual_mg_rms")
    if sensor == "gyroscope":
        d["rate_residual_dps_rms"] = None if ref is None else ref * MG / (math.pi / 180.0)
        d["expected_rate_residual_dps_rms"] = (
            None if d.get("expected_reference_residual_mg_rms") is None
            else d["expected_reference_residual_mg_rms"] * MG / (math.pi / 180.0))
        if "pass" in d:  # |Ω| against 1 means nothing: the rate residual alone decides
            rate, exp = d["rate_residual_dps_rms"], d["expected_rate_residual_dps_rms"]
            d["pass"] = rate is not None and exp is not None and (
                factor <= 0 or rate <= factor * exp)
    else:
        d["norm_residual_ut_rms"] = None if norm is None else norm * MG
        d["expected_norm_residual_ut_rms"] = (
            None if d.get("expected_norm_residual_mg_rms") is None
            else d["expected_norm_residual_mg_rms"] * MG)
        d["dip_residual_deg_rms"] = None if dip is None or math.isnan(dip) else dip
    for key in list(d):
        if key.endswith("_mg_rms") or key.endswith("_limit_mg"):
            d[key] = None


def sensor_keys(doc: dict[str, Any], sensor: str, dip: Mapping[str, float] | None) -> None:
    """Rewrite a ``validate --json`` object in place for a gyroscope or a magnetometer.

    Parameters
    ----------
    doc : dict
        :meth:`calibfit.checks.results.ValidationResult.to_dict`.
    sensor : str
    dip : mapping or None
        :func:`dip_residuals` (None: not aligned).
    """
    if sensor == "accelerometer":
        return
    doc["sensor_type"] = sensor
    k = float(doc.get("limits", {}).get("noise_factor", 3.0))
    for name, rec in doc["recordings"].items():
        _put(rec, sensor, None if dip is None else dip.get(name.split(":")[-1]), k)
    _put(doc["overall"], sensor, None if dip is None else dip.get(""), k)
    if sensor == "gyroscope":
        doc["overall"]["pass"] = all(r["pass"] for r in doc["recordings"].values())
    for t in doc.get("temperatures", []):
        _put(t, sensor, None, k)
    for w in doc.get("windows", []):
        _put_window(w, sensor)


def _put_window(w: dict[str, Any], sensor: str) -> None:
    """One ``windows[]`` entry: the residuals in the sensor's unit, the mean output by name."""
    def scaled(key: str, unit: float) -> float | None:
        x = w.get(key)
        return None if x is None else x * MG / unit

    if sensor == "gyroscope":
        w["rate_residual_dps"] = scaled("reference_residual_mg", math.pi / 180.0)
        w["expected_rate_residual_dps"] = scaled("expected_reference_mg", math.pi / 180.0)
        w["rate_rad_s"] = w.pop("accel_m_s2", None)
    else:
        w["norm_residual_ut"] = scaled("norm_residual_mg", 1.0)
        w["expected_norm_ut"] = scaled("expected_norm_mg", 1.0)
        w["field_ut"] = w.pop("accel_m_s2", None)
    for key in ("norm_residual_mg", "reference_residual_mg", "expected_norm_mg",
                "expected_reference_mg"):
        if key in w:
            w[key] = None


def format_sensor_validation(doc: Mapping[str, Any]) -> str:
    """The text table of a gyroscope's or magnetometer's ``validate`` (from :func:`sensor_keys`).

    Parameters
    ----------
    doc : mapping
        The ``validate --json`` object.

    Returns
    -------
    str
    """
    def f(x: float | None) -> str:
        return "—" if x is None else f"{x:.4g}"

    gyro = doc.get("sensor_type") == "gyroscope"
    head = ("recording  windows  poses  rate residual °/s RMS  expected" if gyro else
            "recording  windows  poses  norm residual µT RMS  expected  dip residual ° RMS")
    lines = [head]
    for name, r in {**doc["recordings"], "overall": doc["overall"]}.items():
        if gyro:
            cells = [f(r.get("rate_residual_dps_rms")), f(r.get("expected_rate_residual_dps_rms"))]
        else:
            cells = [f(r.get("norm_residual_ut_rms")), f(r.get("expected_norm_residual_ut_rms")),
                     f(r.get("dip_residual_deg_rms"))]
        lines.append(f"{name}  {r.get('windows', '')}  {r.get('poses', '')}  " + "  ".join(cells)
                     + f"  {'PASS' if r.get('pass') else 'FAIL'}")
    return "\n".join(lines)
