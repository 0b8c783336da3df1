"""The one module that knows the whole chain; the CLI, recipes and batch call it.

recording ─▶ static windows ─▶ per-temperature tumble fits ─▶ thermal fit
  ─▶ posterior ─▶ Calibration ─▶ validation ─▶ export and report
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, CalibfitWarning
from calibfit.core.options import FitOptions, as_record
from calibfit.core.recording import Recording
from calibfit.fit.tumble import TumbleFit, fit_tumble
from calibfit.io.coefficients import read_coefficients
from calibfit.io.readers import read_recordings
from calibfit.windows.static import StaticWindow, WindowOptions, find_windows

__all__ = [
    "FitOptions",
    "apply_file",
    "calibration_from_tumble",
    "collect_windows",
    "file_sha256",
    "fit_files",
    "fit_found_windows",
    "fit_recordings",
    "fit_windows",
]  # fmt: skip


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _sensor_of(recs: Sequence[Recording]) -> Recording:
    first = recs[0]
    for r in recs[1:]:
        for key in ("sensor_id", "raw_units"):
            if getattr(r, key) != getattr(first, key):
                raise CalibfitError(
                    f"{key} is {getattr(r, key)!r} but {first.label} has "
                    f"{getattr(first, key)!r}; fit one sensor at a time",
                    file=r.source,
                    recording=r.name,
                    field=key,
                )
        if not np.array_equal(r.b_d, first.b_d):
            raise CalibfitError(
                f"B_D differs from {first.label}; one calibration has one fixed offset",
                file=r.source,
                recording=r.name,
                field="B_D",
            )
    return first


def collect_windows(
    recordings: Sequence[Recording], options: WindowOptions | None = None
) -> tuple[StaticWindow, ...]:
    """Static windows of every recording; windows with saturated samples dropped.

    A window that holds any saturated sample is dropped whole (with a
    warning): dropping only the clipped samples would leave a truncated,
    biased mean on that axis.

    Parameters
    ----------
    recordings : sequence of Recording
    options : WindowOptions, optional

    Returns
    -------
    tuple of StaticWindow
    """
    from calibfit.core.recording import saturated_mask

    out: list[StaticWindow] = []
    for rec in recordings:
        mask = saturated_mask(rec)
        found = find_windows(rec, options)
        if mask.any():
            kept = tuple(w for w in found if not mask[w.start : w.stop].any())
            warnings.warn(
                f"{rec.label}: {int(mask.sum())} saturated sample(s); "
                f"{len(found) - len(kept)} static window(s) holding them dropped from the fit",
                CalibfitWarning,
                stacklevel=2,
            )
            found = kept
        out.extend(found)
    return tuple(out)


def _temperature_range(windows: Sequence[StaticWindow]) -> tuple[float, float] | None:
    t = np.array([w.temperature_c for w in windows])
    if not np.all(np.isfinite(t)):
        return None
    span = np.array([w.temperature_span_c for w in windows])
    return float(np.min(t - span / 2)), float(np.max(t + span / 2))


def calibration_from_tumble(
    fit: TumbleFit, rec: Recording, *, fit_info: dict[str, Any], provenance: dict[str, Any]
) -> Calibration:
    """A constant-coefficient :class:`Calibration` (C1 = C2 = C3 = 0) from one tumble fit.

    Parameters
    ----------
    fit : TumbleFit
    rec : Recording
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
        sensor_id=rec.sensor_id,
        raw_units=rec.raw_units,
        frame=fit.frame,  # type: ignore[arg-type]
        b_d=rec.b_d,
        terms=terms,
        std=std,
        uncertainty_method="laplace",
        covariance=cov,
        valid_temperature_c=_temperature_range(fit.windows),
        fit=fit_info,
        provenance=provenance,
    )


def fit_recordings(
    recordings: Sequence[Recording],
    options: FitOptions | None = None,
    *,
    provenance: dict[str, Any] | None = None,
) -> Calibration:
    """Fit a calibration to recordings of one sensor.

    Thermal terms when the windows span enough temperatures (see
    :mod:`calibfit.fit.thermal`), constant terms otherwise.

    Parameters
    ----------
    recordings : sequence of Recording
    options : FitOptions, optional
    provenance : dict, optional
        Merged into the result's provenance.

    Returns
    -------
    Calibration
    """

    opts = options or FitOptions()
    if not recordings:
        raise CalibfitError("no recordings to fit")
    _sensor_of(recordings)  # one sensor, before any work
    with warnings.catch_warnings(record=True) as early:  # saturation, detection: record them too
        warnings.simplefilter("always")
        windows = collect_windows(recordings, opts.windows)
    return fit_found_windows(windows, recordings, opts, early=early, provenance=provenance,
                             recordings=recordings)


def fit_found_windows(
    windows: Sequence[StaticWindow],
    sensors: Sequence[Recording],
    options: FitOptions | None = None,
    *,
    early: Sequence[warnings.WarningMessage] = (),
    provenance: dict[str, Any] | None = None,
    recordings: Sequence[Recording] = (),
) -> Calibration:
    """Fit the windows of recordings already read (in memory or streamed).

    Splits off the held-out windows (``options.holdout``), fits the rest
    (:func:`fit_windows`), records the warnings met while finding the windows
    and validates the held-out ones.

    Parameters
    ----------
    windows : sequence of StaticWindow
    sensors : sequence of Recording
        The recordings the windows came from (or their metadata-only stubs):
        sensor, raw units, ``B_D`` and names.
    options : FitOptions, optional
    early : sequence of warnings.WarningMessage
        Warnings caught while finding the windows: re-issued and recorded
        first in ``fit.warnings``.
    provenance : dict, optional
        Merged into the result's provenance.
    recordings : sequence of Recording
        The full recordings, when in memory (per-sample averaging of held-out
        windows whose temperature varies).

    Returns
    -------
    Calibration
    """
    from calibfit import __version__

    opts = options or FitOptions()
    rec0 = _sensor_of(sensors)
    for w in early:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if not windows:
        raise CalibfitError(
            "no static windows found (is the sensor ever held still? see --min-duration)",
            file=rec0.source,
            recording=rec0.name,
        )
    fit_ws: tuple[StaticWindow, ...] = tuple(windows)
    held: tuple[StaticWindow, ...] = ()
    if opts.holdout is not None:
        from calibfit.checks.holdout import split_windows

        fit_ws, held = split_windows(fit_ws, opts.holdout)
    prov = {
        "calibfit_version": __version__,
        "options": as_record(opts),
        "seed": opts.seed,
        "recordings": [r.name for r in sensors],
        **(provenance or {}),
    }
    cal = fit_windows(fit_ws, rec0, opts, provenance=prov, n_recordings=len(sensors))
    if early:
        import dataclasses

        notes = [str(w.message) for w in early] + list(cal.fit.get("warnings", []))
        cal = dataclasses.replace(cal, fit={**cal.fit, "warnings": notes})
    if held:
        from calibfit.checks.holdout import attach_holdout

        cal = attach_holdout(cal, held, opts.holdout, recordings=recordings, n_fit=len(fit_ws))
    return cal


def fit_windows(
    windows: Sequence[StaticWindow],
    rec0: Recording,
    options: FitOptions | None = None,
    *,
    provenance: dict[str, Any] | None = None,
    n_recordings: int = 1,
) -> Calibration:
    """Fit a calibration to static windows already found (the tail of :func:`fit_recordings`).

    Thermal terms when the windows span enough temperatures (see
    :mod:`calibfit.fit.thermal`), constant terms otherwise. Used by the held-out
    options and the leave-one-temperature-out cross-validation.

    Parameters
    ----------
    windows : sequence of StaticWindow
    rec0 : Recording
        Any recording of the sensor (sensor_id, raw_units, B_D).
    options : FitOptions, optional
    provenance : dict, optional
    n_recordings : int
        Recorded in the diagnostics.

    Returns
    -------
    Calibration
    """
    from calibfit.fit import thermal

    opts = options or FitOptions()
    prov = dict(provenance or {})
    if thermal.wants_thermal(windows, opts.thermal):
        return thermal.calibration_from_windows(windows, rec0, opts, provenance=prov)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_tumble(windows, opts.tumble)
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    info = {
        "estimate": "tumble",
        "n_recordings": n_recordings,
        "n_temperatures": 1,
        **fit.diagnostics(),
        "windows": [_window_row(i, w, fit) for i, w in enumerate(fit.windows)],
        "warnings": [str(w.message) for w in caught],
    }
    return calibration_from_tumble(fit, rec0, fit_info=info, provenance=prov)


def _window_row(i: int, w: StaticWindow, fit: TumbleFit) -> dict[str, Any]:
    return {
        "recording": w.recording,
        "start": w.start,
        "stop": w.stop,
        "label": w.label,
        "n": w.n,
        "temperature_c": None if np.isnan(w.temperature_c) else w.temperature_c,
        "norm_residual_mg": float(fit.norm_residual_mg[i]),
        "reference_residual_mg": (
            None if fit.reference_residual_mg is None else float(fit.reference_residual_mg[i])
        ),
    }


def fit_files(
    inputs: Sequence[str | os.PathLike[str]],
    options: FitOptions | None = None,
    *,
    streaming: bool | None = None,
) -> Calibration:
    """Read recording files and fit them (the ``calibfit fit`` job).

    Parameters
    ----------
    inputs : sequence of path
        Recording files (HDF5 or CSV); every recording in them is used.
    options : FitOptions, optional
    streaming : bool or None
        Read HDF5 recordings chunk by chunk (:func:`calibfit.app.stream.fit_files`);
        None: when a recording has more than ``calibfit.app.stream.STREAM_THRESHOLD`` samples.

    Returns
    -------
    Calibration
        With provenance naming the inputs and their SHA-256.
    """
    from calibfit.app import stream

    if stream.should_stream(inputs, streaming):
        return stream.fit_files(inputs, options)
    recs = read_recordings(inputs)
    prov = {"inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in inputs]}
    return fit_recordings(recs, options, provenance=prov)


def apply_file(
    coeffs: str | os.PathLike[str],
    input_path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    streaming: bool | None = None,
) -> None:
    """Write calibrated ``accel`` for every recording of ``input_path``.

    Parameters
    ----------
    coeffs
        Contract coefficient file.
    input_path
        Recording file (HDF5 or CSV).
    output
        HDF5 file with ``/recordings/<name>/accel`` [N, 3] float64 in m/s²,
        plus ``time`` and (when present) ``temperature``; written atomically.
    streaming : bool or None
        Read, correct and write chunk by chunk (:func:`calibfit.app.stream.apply_file`,
        HDF5 input); None: when a recording has more than
        ``calibfit.app.stream.STREAM_THRESHOLD`` samples.
    """
    from calibfit.app import stream
    from calibfit.io.atomic import atomic_hdf5

    if stream.should_stream([input_path], streaming):
        return stream.apply_file(coeffs, input_path, output)

    from calibfit.checks.validate import check_units

    cal = read_coefficients(coeffs)
    recs = read_recordings(input_path)
    accel = {}
    for rec in recs:
        check_units(cal, rec)  # other raw units: refused; other unit or B_D: warned
        accel[rec.name] = cal.correct(rec.raw, rec.temperature, context=rec.label)
    with atomic_hdf5(output) as fh:
        fh.attrs["calibfit_coefficients"] = str(Path(coeffs))
        fh.attrs["calibfit_coefficients_sha256"] = file_sha256(coeffs)
        root = fh.create_group("recordings")
        for rec in recs:
            g = root.create_group(rec.name)
            g.attrs["sensor_id"] = rec.sensor_id
            g.attrs["sample_rate_hz"] = rec.sample_rate_hz
            g.attrs["units"] = "m/s^2"
            g.attrs["g_local"] = rec.g_local
            kw = {"compression": "gzip"} if rec.n_samples > 1000 else {}
            g.create_dataset("accel", data=accel[rec.name], **kw)
            g.create_dataset("time", data=rec.time, **kw)
            if rec.temperature is not None:
                g.create_dataset("temperature", data=rec.temperature, **kw)
            if rec.pose is not None:
                g.create_dataset("pose", data=rec.pose.astype(np.int32), **kw)
            if rec.reference is not None:
                g.create_dataset("reference", data=rec.reference)
