"""Held-out check of a hand-tumble gyroscope: the rotation residual of motions it did not see.

For every held-out recording (``raw`` and ``gyro`` on one time base) the
static windows are found in the accelerometer's data exactly as ``fit`` finds
them; gravity's direction in each comes from the accelerometer calibration
the gyroscope was referred to (recorded in the coefficient file's
``fit.accelerometer``); the calibrated rate is integrated over each motion
between consecutive windows (:func:`calibfit.fit.gyro_motion.held_out_residuals`,
the Earth's rate removed when the recording gives ``latitude_deg``). Reported
per recording, as contract §5 names them:

- ``rotation_residual_deg_rms``: RMS over the motions of the angle between
  the integrated rotation applied to gravity's first direction and the
  second, in degrees;
- ``rate_residual_dps_rms``: RMS over the static windows of
  ``|mean ω − Earth's rate|``, in °/s.

The check passes when the held-out rotation residual is within
``noise_factor`` (``--noise-factor``, default 3) times the fit's own
(``fit.rotation_residual_deg_rms``): the same noise on other motions gives
about the same RMS, a wrong scale or misalignment gives more.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.recording import Recording
from calibfit.fit.gravity_directions import gravity_directions
from calibfit.fit.gyro_motion import held_out_residuals
from calibfit.io.readers import read_recordings
from calibfit.windows.static import StaticWindow, WindowOptions

__all__ = ["format_hand_gyro", "is_hand_tumble_gyro", "validate_hand_gyro"]

WindowFinder = Callable[[Sequence[Recording], WindowOptions], tuple[StaticWindow, ...]]


def is_hand_tumble_gyro(cal: Calibration) -> bool:
    """A gyroscope calibration fitted from a hand tumble (``fit.method == 'hand-tumble'``)."""
    return cal.sensor_type == "gyroscope" and cal.fit.get("method") == "hand-tumble"


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


def _one(cal: Calibration, g: Recording, a: Recording, windows: Sequence[StaticWindow]
         ) -> dict[str, Any]:
    acc = cal.fit["accelerometer"]
    windows = sorted(windows, key=lambda w: w.start)
    if len(windows) < 2:
        raise CalibfitError("fewer than two static windows: no motion to check",
                            file=g.source, recording=g.name)
    temps = np.array([w.temperature_c for w in windows])
    temp = None if np.all(np.isnan(temps)) else float(np.nanmean(temps))
    values = model.coefficients_at(np.asarray(acc["terms"]), temp)
    dirs = gravity_directions(np.array([w.mean for w in windows]),
                              np.array([w.cov_mean for w in windows]), values,
                              np.asarray(acc["b_d"]), frame=acc["frame"])
    lat = g.attrs.get("latitude_deg")
    rot, rate = held_out_residuals(g.time, g.raw, [(w.start, w.stop) for w in windows], dirs,
                                   cal.values_at(temp), cal.b_d,
                                   latitude_deg=None if lat is None else float(lat),
                                   full_scale=g.full_scale)
    return {
        "poses": len(windows), "motions": len(rot),
        "temperature_c": None if temp is None else [float(np.nanmin(temps)),
                                                    float(np.nanmax(temps))],
        "extrapolated": bool(cal.extrapolated(temps[~np.isnan(temps)]))
        if temp is not None else False,
        "rotation_residual_deg_rms": _rms(rot),
        "rate_residual_dps_rms": _rms(rate),
        "rotation_residual_deg": [float(x) for x in rot],
        "norm_residual_mg_rms": None, "reference_residual_mg_rms": None,
    }


def validate_hand_gyro(cal: Calibration, inputs: Sequence[str | os.PathLike[str]],
                       find_windows: WindowFinder, window_options: WindowOptions,
                       noise_factor: float = 3.0) -> dict[str, Any]:
    """The ``validate --json`` object of a hand-tumble gyroscope on held-out recordings.

    Parameters
    ----------
    cal : Calibration
        :func:`is_hand_tumble_gyro`.
    inputs : sequence of path
        Held-out recordings with ``raw`` and ``gyro``.
    find_windows : callable
        How ``fit`` finds static windows (:func:`calibfit.app.pipeline.collect_windows`).
    window_options : WindowOptions
    noise_factor : float
        Pass when the overall held-out RMS is within this times the fit's own.

    Returns
    -------
    dict
        ``recordings`` (per name) and ``overall`` with the contract §5 keys and ``pass``.
    """
    gyros = read_recordings(inputs, sensor="gyroscope")
    accels = {(r.source, r.name): r for r in read_recordings(inputs)}
    recs: dict[str, Any] = {}
    rot_all: list[float] = []
    rate_all: list[float] = []
    for g in gyros:
        a = accels[(g.source, g.name)]
        d = _one(cal, g, a, find_windows([a], window_options))
        recs[g.name if g.name not in recs else f"{g.source}:{g.name}"] = d
        rot_all += d["rotation_residual_deg"]
        rate_all.append(d["rate_residual_dps_rms"] or 0.0)
    fitted = float(cal.fit.get("rotation_residual_deg_rms", float("nan")))
    limit = noise_factor * fitted
    overall_rot = _rms(np.array(rot_all))
    return {
        "sensor_type": "gyroscope",
        "recordings": recs,
        "overall": {"rotation_residual_deg_rms": overall_rot,
                    "rate_residual_dps_rms": _rms(np.array(rate_all)),
                    "fit_rotation_residual_deg_rms": fitted, "limit_deg": limit,
                    "norm_residual_mg_rms": None, "reference_residual_mg_rms": None,
                    "pass": bool(overall_rot is not None and overall_rot <= limit)},
    }


def _f(x: float | None, fmt: str) -> str:
    return "—" if x is None else format(x, fmt)


def format_hand_gyro(doc: dict[str, Any]) -> str:
    """The text table of :func:`validate_hand_gyro`."""
    lines = [f"{'recording':20s} {'poses':>5s} {'motions':>7s} {'rotation °':>11s} "
             f"{'rate °/s':>9s}"]
    for name, d in doc["recordings"].items():
        lines.append(f"{name:20s} {d['poses']:5d} {d['motions']:7d} "
                     f"{_f(d['rotation_residual_deg_rms'], '11.4f')} "
                     f"{_f(d['rate_residual_dps_rms'], '9.5f')}")
    o = doc["overall"]
    lines.append(f"overall rotation residual {_f(o['rotation_residual_deg_rms'], '.4f')}° RMS "
                 f"(fit {o['fit_rotation_residual_deg_rms']:.4f}°, limit {o['limit_deg']:.4f}°): "
                 + ("pass" if o["pass"] else "FAIL"))
    return "\n".join(lines)
