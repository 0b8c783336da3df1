"""From static windows to a :class:`~calibfit.core.calibration.Calibration`: thermal or constant.

:func:`fit_windows` is the fit step of the pipeline: the thermal fit
(:mod:`calibfit.fit.thermal`) when the windows span enough temperatures,
else one tumble fit (:mod:`calibfit.fit.tumble`) with constant terms. The
pipeline, the held-out options and the cross-validation all call it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import IdentifiabilityError, recorded_warnings
from calibfit.core.options import FitOptions
from calibfit.core.rules import RecordingHeader
from calibfit.core.sensor import residual_aliases
from calibfit.fit import soak, thermal
from calibfit.fit.tumble import TumbleFit, fit_tumble
from calibfit.io.coefficients import read_coefficients
from calibfit.windows.static import StaticWindow

__all__ = ["SCALE_SIGMAS", "calibration_from_tumble", "fit_windows", "noise_pooling"]


def _temperature_range(windows: Sequence[StaticWindow]) -> tuple[float, float] | None:
    t = np.array([w.temperature_c for w in windows])
    if not np.all(np.isfinite(t)):
        return None
    span = np.array([w.temperature_span_c for w in windows])
    return float(np.min(t - span / 2)), float(np.max(t + span / 2))


def calibration_from_tumble(
    fit: TumbleFit, sensor: RecordingHeader, *, fit_info: dict[str, Any],
    provenance: dict[str, Any]
) -> Calibration:
    """A constant-coefficient :class:`Calibration` (C1 = C2 = C3 = 0) from one tumble fit.

    Parameters
    ----------
    fit : TumbleFit
    sensor : RecordingHeader
        Any recording of the sensor (for sensor_id, raw_units, B_D).
    fit_info, provenance : dict
        Diagnostics and provenance to store.

    Returns
    -------
    Calibration
    """
    n = len(model.COEFF_NAMES)
    terms = np.zeros((n, model.N_TERMS))
    terms[:, 0] = fit.values
    std = np.zeros_like(terms)
    std[:, 0] = fit.std
    cov = np.zeros((n * model.N_TERMS, n * model.N_TERMS))
    idx = np.arange(n) * model.N_TERMS
    cov[np.ix_(idx, idx)] = fit.covariance
    return Calibration(
        sensor_id=sensor.sensor_id,
        raw_units=sensor.raw_units,
        frame=fit.frame,  # type: ignore[arg-type]
        b_d=sensor.b_d,
        terms=terms,
        std=std,
        uncertainty_method="laplace",
        covariance=cov,
        valid_temperature_c=_temperature_range(fit.windows),
        fit=fit_info,
        provenance=provenance,
        sensor_type=sensor.sensor,
    )


def fit_windows(
    windows: Sequence[StaticWindow],
    sensor: RecordingHeader,
    options: FitOptions,
    *,
    provenance: dict[str, Any] | None = None,
    n_recordings: int = 1,
) -> Calibration:
    """Fit a calibration to static windows already found.

    Thermal terms when the windows span enough temperatures (see
    :mod:`calibfit.fit.thermal`), constant terms otherwise.

    Parameters
    ----------
    windows : sequence of StaticWindow
    sensor : RecordingHeader
        Any recording of the sensor (sensor_id, raw_units, B_D); a
        :class:`~calibfit.core.recording.Recording` will do.
    options : FitOptions
        Uses ``thermal``, ``tumble``, ``mcmc``, ``seed``, ``progress``.
    provenance : dict, optional
    n_recordings : int
        Recorded in the diagnostics.

    Returns
    -------
    Calibration
    """
    cal = _fit(windows, sensor, options, dict(provenance or {}), n_recordings)
    pooling = noise_pooling(windows)
    return cal if pooling is None else dataclasses.replace(
        cal, fit={**cal.fit, "noise_pooling": pooling})


def noise_pooling(windows: Sequence[StaticWindow]) -> dict[str, Any] | None:
    """``fit.noise_pooling``: per recording, how many windows share its pooled noise covariance.

    Parameters
    ----------
    windows : sequence of StaticWindow

    Returns
    -------
    dict or None
        None when no window was tested (pooling off).
    """
    recs: dict[str, dict[str, Any]] = {}
    for w in windows:
        if w.pool is None:
            continue
        row = recs.setdefault(w.recording, {**w.pool.to_dict(), "windows_fitted": 0,
                                            "pooled_fitted": 0})
        row["windows_fitted"] += 1
        row["pooled_fitted"] += int(w.pooled)
    if not recs:
        return None
    return {"rule": "windows whose sample covariances are consistent with one covariance "
                    "(Box's M and the largest single-window likelihood ratio, both at alpha) "
                    "use the recording's pooled covariance; the others their own",
            "recordings": recs}


def _fit(windows: Sequence[StaticWindow], sensor: RecordingHeader, options: FitOptions,
         prov: dict[str, Any], n_recordings: int) -> Calibration:
    """:func:`fit_windows` without the pooling diagnostics."""
    way = soak.route(windows, options.thermal, sensor.raw_units)
    if way == "soak":
        return _soak_calibration(windows, sensor, options, prov)
    if way == "bias-only" or thermal.wants_thermal(windows, options.thermal):
        # --bias-only with a soak and a base tumble is a thermal fit even when the soak's
        # windows form a single plateau group (a ramp the plain grouping cannot bin)
        return _scale_determined(thermal.calibration_from_windows(
            windows, sensor, options, provenance=prov), windows)  # type: ignore[arg-type]
    with recorded_warnings() as caught:
        fit = fit_tumble(windows, options.tumble, sensor=sensor.kind)
    info = {
        "estimate": "tumble",
        "n_recordings": n_recordings,
        "n_temperatures": 1,
        **fit.diagnostics(),
        "windows": [_window_row(i, w, fit) for i, w in enumerate(fit.windows)],
        "warnings": [str(w.message) for w in caught],
    }
    info = residual_aliases(info, sensor.sensor)
    return _scale_determined(calibration_from_tumble(fit, sensor, fit_info=info,
                                                     provenance=prov), windows)


def _soak_calibration(windows: Sequence[StaticWindow], sensor: RecordingHeader,
                      options: FitOptions, provenance: dict[str, Any]) -> Calibration:
    """The soak-only calibration (:mod:`calibfit.fit.soak`), against ``--base`` or nominal."""
    base = None
    path = options.thermal.base
    if path is not None:
        base = soak.base_from_file(read_coefficients(path), Path(path).name, windows,
                                   sensor.raw_units)
    fitter = partial(soak.fit_soak, base=base, raw_units=sensor.raw_units)
    return thermal.calibration_from_windows(windows, sensor, options,  # type: ignore[arg-type]
                                            provenance=provenance, fitter=fitter,
                                            mode="soak-only")


#: A scale factor whose standard deviation exceeds ``|S|`` divided by this is not determined.
SCALE_SIGMAS = 3.0


def _scale_determined(cal: Calibration, windows: Sequence[StaticWindow]) -> Calibration:
    """``cal``, unless a scale factor is not even told from 0 at 3σ: noise far above the signal.

    With window means far noisier than the field's signal the fit still
    converges, to an ``S`` of either sign with a standard deviation larger
    than itself (``S_X = +945 ± 10053`` where the truth is −214): refused.
    """
    s, sd = cal.terms[6:9, 0], cal.std[6:9, 0]
    bad = np.flatnonzero(SCALE_SIGMAS * sd >= np.abs(s))
    if bad.size:
        i = int(bad[0])
        w = windows[0]
        raise IdentifiabilityError(
            f"the noise is far above the signal: {model.COEFF_NAMES[6 + i]} = {s[i]:.4g} ± "
            f"{sd[i]:.3g} is not told from 0 (its sign is not determined); longer static "
            "holds, more poses or a quieter sensor are needed", file=w.source or None,
            recording=w.recording, field="raw")
    return cal


def _window_row(i: int, w: StaticWindow, fit: TumbleFit) -> dict[str, Any]:
    return {
        "recording": w.recording,
        "start": w.start,
        "stop": w.stop,
        "label": w.label,
        "n": w.n,
        "temperature_c": None if np.isnan(w.temperature_c) else w.temperature_c,
        "noise": "pooled" if w.pooled else "own",
        "norm_residual_mg": float(fit.norm_residual_mg[i]),
        "reference_residual_mg": (
            None if fit.reference_residual_mg is None else float(fit.reference_residual_mg[i])
        ),
    }
