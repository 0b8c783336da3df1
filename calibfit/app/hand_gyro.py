"""A gyroscope from a hand tumble, referred to the accelerometer (contract §5).

One recording holds the tumble: ``raw`` (accelerometer) and ``gyro`` on one
``time`` base, no ``rate_reference``. The accelerometer's static windows are
the holds; its calibration (``--accel ACCEL.json``, or fitted here from the
same windows) turns each hold's mean into gravity's direction with a joint
covariance (:mod:`calibfit.fit.gravity_directions`); the gyroscope is fitted
to the holds and the motions between them (:mod:`calibfit.fit.gyro_motion`).

The accelerometer fit is passed in by :mod:`calibfit.app.pipeline` (the
one module that knows the whole chain), so this module does not import it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, IdentifiabilityError
from calibfit.core.options import FitOptions, LogOptions
from calibfit.core.recording import Recording
from calibfit.fit.gravity_directions import GravityDirections, gravity_directions
from calibfit.fit.gyro_motion import GyroMotionFit, fit_gyro_motion
from calibfit.io.coefficients import read_coefficients
from calibfit.io.readers import open_sources, read_recordings
from calibfit.windows.static import StaticWindow, WindowOptions

__all__ = ["HandTumbleFit", "accel_directions", "fit_hand_tumble", "is_hand_tumble"]

AccelFitter = Callable[[Sequence[Recording], FitOptions], Calibration]
WindowFinder = Callable[[Sequence[Recording], WindowOptions], tuple[StaticWindow, ...]]


@dataclass(frozen=True)
class HandTumbleFit:
    """The two calibrations of one hand tumble.

    Attributes
    ----------
    gyro : Calibration
        ``sensor_type`` gyroscope, frame ``accelerometer``.
    accel : Calibration
        The accelerometer calibration it is referred to.
    accel_fitted : bool
        The accelerometer was fitted from the same recording (else read from ``--accel``).
    """

    gyro: Calibration
    accel: Calibration
    accel_fitted: bool


def is_hand_tumble(inputs: Sequence[str | os.PathLike[str]]) -> bool:
    """True when no recording of ``inputs`` has a ``rate_reference`` (their gyroscope view)."""
    return all(src.header.reference is None for src in open_sources(inputs, sensor="gyroscope"))


def _temperature(windows: Sequence[StaticWindow]) -> float | None:
    t = np.array([w.temperature_c for w in windows])
    return None if np.all(np.isnan(t)) else float(np.nanmean(t))


def _c0_covariance(cal: Calibration, temperature_c: float | None) -> np.ndarray | None:
    """Covariance of the 12 coefficient values at ``temperature_c`` (from the 48 terms)."""
    if cal.covariance is None:
        return np.diag((cal.std[:, 0]) ** 2) if np.any(cal.std > 0) else None
    dt = 0.0 if temperature_c is None else temperature_c - model.REFERENCE_TEMPERATURE_C
    A = np.kron(np.eye(len(model.COEFF_NAMES)), dt ** np.arange(model.N_TERMS))
    return A @ cal.covariance @ A.T


def accel_directions(accel: Calibration, windows: Sequence[StaticWindow], *,
                     same_data: bool) -> GravityDirections:
    """Gravity's direction in each window through ``accel``, with the joint covariance.

    Parameters
    ----------
    accel : Calibration
    windows : sequence of StaticWindow
        The accelerometer's windows (raw means and their covariance).
    same_data : bool
        ``accel`` was fitted from these windows.

    Returns
    -------
    GravityDirections
    """
    temp = _temperature(windows)
    return gravity_directions(
        np.array([w.mean for w in windows]), np.array([w.cov_mean for w in windows]),
        accel.values_at(temp), accel.b_d, accel_cov=_c0_covariance(accel, temp),
        frame=accel.frame, same_data=same_data)


def _one_recording(inputs: Sequence[str | os.PathLike[str]], log: LogOptions | None = None
                   ) -> tuple[Recording, Recording]:
    gyros = read_recordings(inputs, sensor="gyroscope", log=log)
    if len(gyros) != 1:
        raise CalibfitError(
            f"a hand-tumble gyroscope fit takes one recording (one tumble); the inputs hold "
            f"{len(gyros)}: fit them one at a time", field="gyro")
    g = gyros[0]
    if "log_topic" not in g.attrs:
        accels = [a for a in read_recordings([g.source] if g.source else inputs)
                  if a.name == g.name]
        return g, accels[0]
    # a flight log: its accelerometer stream, from the same message when that holds both
    topic = g.attrs["log_topic"] if g.attrs["log_topic"] in ("IMU", "sensor_combined") else "auto"
    a = read_recordings([g.source], log=replace(log or LogOptions(), topic=topic))[0]
    t0g, t0a = g.attrs["log_time_offset_s"], a.attrs["log_time_offset_s"]
    if a.n_samples != g.n_samples or not np.allclose(g.time + t0g, a.time + t0a, rtol=0,
                                                     atol=0.5e-6):
        raise CalibfitError(
            f"{g.source}: the gyroscope stream {g.attrs['log_topic']} and the accelerometer "
            f"stream {a.attrs['log_topic']} are on different time bases; a hand-tumble "
            "gyroscope fit from a log needs them on one (ArduPilot: --log-topic IMU)",
            field="--log-topic")
    return g, a


def _diagnostics(fit: GyroMotionFit, g: Recording, windows: Sequence[StaticWindow],
                 accel: Calibration, accel_source: str) -> dict[str, Any]:
    used = set(fit.used)
    motions = [{"from_window": i, "to_window": j, "t_start": float(windows[i].t_stop),
                "duration_s": float(fit.motion_duration_s[k]),
                "peak_rate_dps": float(fit.motion_peak_dps[k]),
                "rotation_residual_deg": float(fit.motion_residual_deg[k]),
                "used": k in used}
               for k, (i, j) in enumerate(fit.motion_windows)]
    res = fit.motion_residual_deg[list(fit.used)]
    return {
        "method": "hand-tumble",
        "windows": [{"recording": w.recording, "start": w.start, "stop": w.stop, "n": w.n}
                    for w in windows],
        "motions": motions,
        "rotation_residual_deg_rms": float(np.sqrt(np.mean(res**2))),
        "temperature_c": _temperature(windows),
        "chi2": fit.chi2, "dof": fit.dof, "covariance_scale": fit.covariance_scale,
        "converged": fit.converged, "earth_rate": fit.earth_rate,
        "heading_deg": fit.heading_deg, "bias_std_deg_h": fit.bias_std_deg_h.tolist(),
        "accelerometer": {"source": accel_source, "sensor_id": accel.sensor_id,
                          "frame": accel.frame, "b_d": accel.b_d.tolist(),
                          "terms": accel.terms.tolist()},
        "warnings": list(fit.warnings),
    }


def fit_hand_tumble(inputs: Sequence[str | os.PathLike[str]], opts: FitOptions,
                    fit_accel: AccelFitter, find_windows: WindowFinder,
                    provenance: Mapping[str, Any]) -> HandTumbleFit:
    """Fit the gyroscope (and, without ``opts.accel``, the accelerometer) of one hand tumble.

    Parameters
    ----------
    inputs : sequence of path
    opts : FitOptions
        ``sensor == 'gyroscope'``; ``accel`` names an accelerometer file or is None.
    fit_accel : callable
        Fits the accelerometer to recordings (:func:`calibfit.app.pipeline.fit_recordings`).
    find_windows : callable
        The static windows of recordings (:func:`calibfit.app.pipeline.collect_windows`).
    provenance : mapping
        Recorded in both calibrations.

    Returns
    -------
    HandTumbleFit

    Raises
    ------
    CalibfitError
        Not one recording, an ``--accel`` file that is not an accelerometer's,
        too few holds or motions.
    """
    g, a = _one_recording(inputs, opts.log)
    if opts.accel is not None:
        accel = read_coefficients(opts.accel)
        if accel.sensor_type != "accelerometer":
            raise CalibfitError(f"{opts.accel}: holds a {accel.sensor_type} calibration, not an "
                                "accelerometer's", field="--accel")
        windows = find_windows([a], opts.windows)
        source, same = str(opts.accel), False
    else:
        accel = fit_accel([a], replace(opts, sensor="accelerometer", holdout=None))
        found = {(w.start, w.stop): w for w in find_windows([a], opts.windows)}
        windows = tuple(found[(r["start"], r["stop"])] for r in accel.fit["windows"]
                        if (r["start"], r["stop"]) in found)
        source, same = "fitted from the same recording", True
    windows = tuple(sorted(windows, key=lambda w: w.start))
    if len(windows) < 4:
        raise IdentifiabilityError(f"{g.label}: {len(windows)} static windows; a hand tumble "
                                   "needs 12 or more holds (18 recommended)")
    dirs = accel_directions(accel, windows, same_data=same)
    lat = g.attrs.get("latitude_deg")
    fit = fit_gyro_motion(g.time, g.raw, [(w.start, w.stop) for w in windows], dirs,
                          b_d=g.b_d, scale_sign=g.scale_sign,
                          latitude_deg=None if lat is None else float(lat),
                          full_scale=g.full_scale, where=g.label)
    terms = np.zeros((12, 4))
    terms[:, 0] = fit.values
    std = np.zeros((12, 4))
    std[:, 0] = fit.std
    cov = np.zeros((48, 48))
    idx = np.arange(12) * model.N_TERMS
    cov[np.ix_(idx, idx)] = fit.covariance
    temps = [w.temperature_c for w in windows if not np.isnan(w.temperature_c)]
    gyro = Calibration(
        sensor_id=g.sensor_id, raw_units=g.raw_units, frame="accelerometer", b_d=g.b_d,
        terms=terms, std=std, uncertainty_method="laplace", covariance=cov,
        valid_temperature_c=(min(temps), max(temps)) if temps else None,
        fit=_diagnostics(fit, g, windows, accel, source),
        provenance={**provenance, "calibfit_fit": "hand-tumble gyroscope"},
        sensor_type="gyroscope")
    return HandTumbleFit(gyro=gyro, accel=accel, accel_fitted=same)
