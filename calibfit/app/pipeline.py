"""The one module that knows the whole chain; the CLI, recipes and batch call it.

recording ─▶ static windows ─▶ per-temperature tumble fits ─▶ thermal fit
  ─▶ posterior ─▶ Calibration ─▶ validation ─▶ export and report

A recording file is read whole or, when long, chunk by chunk
(:func:`calibfit.io.readers.open_sources`); either way each verb has one body
over the recordings as sources (:mod:`calibfit.io.chunks`), so the windows,
the numbers and the messages are the same.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from calibfit import __version__
from calibfit.app.align import aligned_if_asked, sensor_fit_options
from calibfit.app.apply import APPLY_CHUNK_SAMPLES, apply_file
from calibfit.app.flightlogs import check_poses
from calibfit.app.hand_gyro import HandTumbleFit, fit_hand_tumble, is_hand_tumble
from calibfit.checks.holdout import attach_holdout, split_windows
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, recorded_warnings, reissue
from calibfit.core.options import FitOptions, as_record
from calibfit.core.recording import Recording, RecordingHeader
from calibfit.fit.calibrate import calibration_from_tumble
from calibfit.fit.calibrate import fit_windows as _fit_windows
from calibfit.fit.rate_table import check_sensor_plan
from calibfit.fit.sweep import tumble_score
from calibfit.io.chunks import MemorySource, RecordingSource, drain
from calibfit.io.readers import file_sha256, open_sources, should_stream
from calibfit.windows import collect
from calibfit.windows.static import StaticWindow, WindowOptions

if TYPE_CHECKING:  # pragma: no cover
    pass

__all__ = [
    "APPLY_CHUNK_SAMPLES",
    "FitOptions",
    "apply_file",
    "calibration_from_tumble",
    "collect_windows",
    "device_id_of",
    "file_sha256",
    "fit_files",
    "fit_found_windows",
    "fit_imu_files",
    "fit_recordings",
    "fit_windows",
]  # fmt: skip



def _sensor_problem(first: RecordingHeader, rec: RecordingHeader) -> CalibfitError | None:
    """Why ``rec`` is not the same sensor as ``first`` (None when it is)."""
    if rec.sensor != first.sensor:
        return CalibfitError(f"holds a {rec.sensor} but {first.label} a {first.sensor}; fit "
                             "one triad at a time", file=rec.source, recording=rec.name,
                             field="sensor")
    for key in ("sensor_id", "raw_units"):
        if getattr(rec, key) != getattr(first, key):
            return CalibfitError(
                f"{key} is {getattr(rec, key)!r} but {first.label} has "
                f"{getattr(first, key)!r}; fit one sensor at a time",
                file=rec.source, recording=rec.name, field=key)
    if not np.array_equal(rec.b_d, first.b_d):
        return CalibfitError(f"B_D differs from {first.label}; one calibration has one fixed "
                             "offset", file=rec.source, recording=rec.name, field="B_D")
    return None


def _sensor_of(recs: Sequence[RecordingHeader]) -> RecordingHeader:
    for r in recs[1:]:
        problem = _sensor_problem(recs[0], r)
        if problem is not None:
            raise problem
    return recs[0]


def device_id_of(sensors: Sequence[RecordingHeader]) -> int | None:
    """The device id every recording names (flight logs: ``attrs["device_id"]``), else None.

    None when a recording has none or two recordings disagree: the exporters
    then take ``--device-id`` from the user (``fit.device_id`` in the
    coefficient file, docs/flight-logs.md).
    """
    ids = {s.attrs.get("device_id") for s in sensors}
    if len(ids) != 1:
        return None
    dev = ids.pop()
    return None if dev is None else int(dev) & 0xFFFFFFFF


def collect_windows(
    recordings: Sequence[Recording], options: WindowOptions | None = None
) -> tuple[StaticWindow, ...]:
    """Static windows of every recording; windows with saturated samples dropped.

    :func:`calibfit.windows.collect.collect_windows`, with the sweep of
    static detection scored by :func:`calibfit.fit.sweep.tumble_score`.

    Parameters
    ----------
    recordings : sequence of Recording
    options : WindowOptions, optional

    Returns
    -------
    tuple of StaticWindow
    """
    return collect.collect_windows(recordings, options, score=tumble_score)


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
    _sensor_of([r.header for r in recordings])  # one sensor, before any work
    return _fit_sources([MemorySource(r) for r in recordings], opts,
                        lambda: dict(provenance or {}))


def _fit_sources(sources: Iterable[RecordingSource], opts: FitOptions,
                 provenance: Callable[[], dict[str, Any]], *,
                 buffer_samples: int | None = None) -> Calibration:
    """The fit's one body: each recording's windows found as it is read, then the fit.

    A recording of another sensor is refused once every recording's samples
    have been checked (a broken rule in any of them is reported first).
    ``provenance`` is asked once every input has been read.
    """
    used: list[RecordingSource] = []
    windows: list[StaticWindow] = []
    it = iter(sources)
    with recorded_warnings(passed_on=False) as early:  # saturation, detection: passed on below
        for src in it:
            problem = _sensor_problem(used[0].header, src.header) if used else None
            if problem is not None:
                drain([src])
                drain(it)
                raise problem
            windows.extend(collect.source_windows(src, opts.windows, score=tumble_score,
                                                  buffer_samples=buffer_samples,
                                                  progress=opts.progress))
            used.append(src)
    if not used:
        raise CalibfitError("no recordings to fit")
    return fit_found_windows(windows, [s.header for s in used], opts, early=early,
                             provenance=provenance(), recordings=used)


def fit_found_windows(
    windows: Sequence[StaticWindow],
    sensors: Sequence[RecordingHeader],
    options: FitOptions | None = None,
    *,
    early: Sequence[warnings.WarningMessage] = (),
    provenance: dict[str, Any] | None = None,
    recordings: Sequence[Recording | RecordingSource] = (),
) -> Calibration:
    """Fit the windows of recordings already read.

    Splits off the held-out windows (``options.holdout``), fits the rest
    (:func:`fit_windows`), records the warnings met while finding the windows
    and validates the held-out ones.

    Parameters
    ----------
    windows : sequence of StaticWindow
    sensors : sequence of RecordingHeader
        The recordings the windows came from (their headers; a
        :class:`~calibfit.core.recording.Recording` will do): sensor, raw
        units, ``B_D`` and names.
    options : FitOptions, optional
    early : sequence of warnings.WarningMessage
        Warnings caught while finding the windows: re-issued and recorded
        first in ``fit.warnings``.
    provenance : dict, optional
        Merged into the result's provenance.
    recordings : sequence of Recording or RecordingSource
        Where to read the samples of held-out windows whose temperature
        varies (they are averaged per sample).

    Returns
    -------
    Calibration
    """
    opts = options or FitOptions()
    rec0 = _sensor_of(sensors)
    reissue(early)
    if not windows:
        raise CalibfitError(
            "no static windows found (is the sensor ever held still? see --min-duration)",
            file=rec0.source,
            recording=rec0.name,
        )
    check_sensor_plan(windows, rec0)
    check_poses(windows, sensors, opts)  # a flight log on the ground: refused by name
    fit_ws: tuple[StaticWindow, ...] = tuple(windows)
    held: tuple[StaticWindow, ...] = ()
    if opts.holdout is not None:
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
        notes = [str(w.message) for w in early] + list(cal.fit.get("warnings", []))
        cal = replace(cal, fit={**cal.fit, "warnings": notes})
    cal = replace(cal, fit={**cal.fit, "device_id": device_id_of(sensors)})
    if held:
        cal = attach_holdout(cal, held, opts.holdout, recordings=recordings,  # type: ignore[arg-type]
                             n_fit=len(fit_ws))
    return cal


def fit_windows(
    windows: Sequence[StaticWindow],
    rec0: RecordingHeader | Recording,
    options: FitOptions | None = None,
    *,
    provenance: dict[str, Any] | None = None,
    n_recordings: int = 1,
) -> Calibration:
    """Fit a calibration to static windows already found.

    :func:`calibfit.fit.calibrate.fit_windows` with the default options.

    Parameters
    ----------
    windows : sequence of StaticWindow
    rec0 : RecordingHeader or Recording
        Any recording of the sensor (sensor_id, raw_units, B_D).
    options : FitOptions, optional
    provenance : dict, optional
    n_recordings : int
        Recorded in the diagnostics.

    Returns
    -------
    Calibration
    """
    return _fit_windows(windows, rec0, options or FitOptions(),
                        provenance=provenance, n_recordings=n_recordings)


def fit_files(
    inputs: Sequence[str | os.PathLike[str]],
    options: FitOptions | None = None,
    *,
    streaming: bool | None = None,
    chunk_samples: int | None = None,
    buffer_samples: int | None = None,
) -> Calibration:
    """Read recording files and fit them (the ``calibfit fit`` job).

    Parameters
    ----------
    inputs : sequence of path
        Recording files (HDF5 or CSV); every recording in them is used.
    options : FitOptions, optional
    streaming : bool or None
        Read HDF5 recordings chunk by chunk; None: when a recording has more
        than :data:`calibfit.io.readers.STREAM_THRESHOLD` samples
        (:func:`calibfit.io.readers.should_stream`).
    chunk_samples, buffer_samples : int, optional
        Samples per chunk read (:class:`calibfit.io.chunks.Hdf5Source`) and
        longest static piece held in memory (:class:`calibfit.windows.pieces.Pieces`).

    Returns
    -------
    Calibration
        With provenance naming the inputs and their SHA-256 (and
        ``reader: streaming`` when read in chunks).
    """
    stream = should_stream(inputs, streaming)

    def provenance() -> dict[str, Any]:
        prov = {"inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in inputs]}
        return {**prov, "reader": "streaming"} if stream else prov

    opts = sensor_fit_options(options or FitOptions())
    if opts.sensor == "gyroscope" and is_hand_tumble(inputs):
        return fit_imu_files(inputs, opts).gyro
    sources = open_sources(inputs, streaming=stream, chunk_samples=chunk_samples,
                           sensor=opts.sensor, log=opts.log)
    cal = _fit_sources(sources, opts, provenance, buffer_samples=buffer_samples)
    return aligned_if_asked(cal, inputs, opts)


def fit_imu_files(inputs: Sequence[str | os.PathLike[str]],
                  options: FitOptions | None = None, *,
                  provenance: dict[str, Any] | None = None) -> HandTumbleFit:
    """A hand tumble's gyroscope, and the accelerometer it is referred to (``fit --accel-out``).

    Parameters
    ----------
    inputs : sequence of path
        One recording with ``raw`` and ``gyro`` (no ``rate_reference``).
    options : FitOptions, optional
        With ``accel``, that accelerometer file is used; else the
        accelerometer is fitted from the same recording first.
    provenance : dict, optional
        Merged into both calibrations' provenance (a recipe's).

    Returns
    -------
    HandTumbleFit
    """
    opts = replace(options or FitOptions(), sensor="gyroscope")
    prov = {"calibfit_version": __version__, "options": as_record(opts), "seed": opts.seed,
            "inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in inputs],
            **(provenance or {})}
    return fit_hand_tumble(inputs, opts, lambda recs, o: fit_recordings(recs, o, provenance=prov),
                           collect_windows, prov)
