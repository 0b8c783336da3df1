"""Gather what a report shows: the calibration plus, optionally, data and held-out checks.

:func:`collect` is the only place that reads files for a report; the HTML
and PDF writers render the frozen :class:`ReportData` it returns.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibfit.checks.holdout import cross_validate_temperatures
from calibfit.checks.validate import validate_windows
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, recorded_warnings
from calibfit.core.options import FitOptions
from calibfit.core.recording import Recording
from calibfit.fit.sweep import tumble_score
from calibfit.io.readers import file_sha256, read_recordings
from calibfit.io.samples import Posterior, load_posterior, samples_path
from calibfit.outputs.report.tables import WindowResidual, stage1_points, window_residuals
from calibfit.windows.collect import collect_windows
from calibfit.windows.static import StaticWindow, WindowOptions

__all__ = ["ReportData", "collect", "validation_summary", "window_options_of"]


@dataclass(frozen=True)
class ReportData:
    """Everything one report shows.

    Attributes
    ----------
    cal : Calibration
    coeffs_path : str
        The coefficient file ('' for an in-memory calibration).
    coeffs_sha256 : str
    recordings : tuple of Recording
        The ``--data`` recordings (may be empty).
    windows : tuple of StaticWindow
        Their static windows, found as the fit found them.
    residuals : tuple of WindowResidual
        The calibration on those windows.
    heldout_windows, heldout_residuals : tuple
        The same for the ``--validate`` recordings.
    validation : dict or None
        ``calibfit.checks.validate``'s result as a dict (the ``validate --json``
        layout) when that module is available and held-out data was given.
    stage1 : dict
        Per-temperature stage-1 values by coefficient (may be empty).
    posterior : Posterior or None
        Samples named by ``fit`` (None when absent).
    inputs : tuple of (path, sha256)
        Files read for the report (``--data`` and ``--validate``).
    notes : tuple of str
        What could not be shown and why, and warnings raised while building.
    cross_validation : dict or None
        Leave-one-temperature-out cross-validation of the ``--data`` windows
        (:func:`calibfit.checks.holdout.cross_validate_temperatures`, ``to_dict``
        layout), when asked.
    """

    cal: Calibration
    coeffs_path: str = ""
    coeffs_sha256: str = ""
    recordings: tuple[Recording, ...] = ()
    windows: tuple[Any, ...] = ()
    residuals: tuple[WindowResidual, ...] = ()
    heldout: tuple[Recording, ...] = ()
    heldout_windows: tuple[Any, ...] = ()
    heldout_residuals: tuple[WindowResidual, ...] = ()
    validation: Mapping[str, Any] | None = None
    stage1: Mapping[str, Any] = field(default_factory=dict)
    posterior: Posterior | None = None
    inputs: tuple[tuple[str, str], ...] = ()
    notes: tuple[str, ...] = ()
    cross_validation: Mapping[str, Any] | None = None


def window_options_of(cal: Calibration) -> Any:
    """The :class:`~calibfit.windows.static.WindowOptions` the fit used (from its provenance).

    Unknown or missing keys fall back to the defaults, so the report finds
    the same static windows as the fit whenever the provenance says how.

    Parameters
    ----------
    cal : Calibration

    Returns
    -------
    WindowOptions
    """
    opts = cal.provenance.get("options")
    stored = opts.get("windows") if isinstance(opts, Mapping) else None
    if not isinstance(stored, Mapping):
        return WindowOptions()
    names = {f.name for f in dataclasses.fields(WindowOptions)}
    kw = {k: v for k, v in stored.items() if k in names}
    if isinstance(kw.get("detector"), Mapping):
        kw["detector"] = dict(kw["detector"])
    try:
        return WindowOptions(**kw)
    except TypeError:
        return WindowOptions()


def validation_summary(
    cal: Calibration, windows: Sequence[StaticWindow], recordings: Sequence[Recording] = ()
) -> Mapping[str, Any]:
    """The held-out check of windows, as the ``validate --json`` object.

    Parameters
    ----------
    cal : Calibration
    windows : sequence of StaticWindow
        Held-out windows.
    recordings : sequence of Recording
        Their recordings (for windows whose temperature varies).

    Returns
    -------
    dict
        :meth:`calibfit.checks.results.ValidationResult.to_dict`.
    """
    return validate_windows(cal, windows, recordings=recordings).to_dict()


def collect(
    cal: Calibration,
    *,
    coeffs_path: str | os.PathLike[str] | None = None,
    data: Sequence[str | os.PathLike[str]] = (),
    heldout: Sequence[str | os.PathLike[str]] = (),
    recordings: Sequence[Recording] = (),
    heldout_recordings: Sequence[Recording] = (),
    cross_validate: bool = False,
) -> ReportData:
    """Read the data a report needs and compute what it shows.

    Parameters
    ----------
    cal : Calibration
    coeffs_path : path, optional
        The coefficient file (for its hash and to find a samples file).
    data, heldout : sequence of path
        Recording files: the fit's data, and held-out data to validate on.
    recordings, heldout_recordings : sequence of Recording
        Recordings already in memory (added to those read from files).
    cross_validate : bool
        Also refit the ``data`` windows with each temperature plateau left
        out and predict it (Laplace uncertainty, no MCMC: one fit per plateau).

    Returns
    -------
    ReportData
    """
    notes: list[str] = []
    with recorded_warnings(passed_on=False) as caught:
        recs = tuple(read_recordings(list(data), sensor=cal.sensor_type)) + tuple(
            recordings) if data else tuple(
            recordings)  # fmt: skip
        held = (tuple(read_recordings(list(heldout), sensor=cal.sensor_type)) if heldout
                else ()) + tuple(
            heldout_recordings)  # fmt: skip
        wopts = window_options_of(cal)
        wins = collect_windows(recs, wopts, score=tumble_score) if recs else ()
        hwins = collect_windows(held, wopts, score=tumble_score) if held else ()
        res = window_residuals(cal, wins)
        hres = window_residuals(cal, hwins)
        validation = None
        if hwins:
            validation = validation_summary(cal, hwins, held)
        elif held:
            notes.append("the held-out recordings have no static window: nothing to validate")
        cv = _cross_validation(cal, wins, recs, wopts, notes) if cross_validate else None
    for w in caught:
        msg = str(w.message)
        if msg not in notes:
            notes.append(msg)
    base = Path(coeffs_path).parent if coeffs_path else None
    post = None
    sp = samples_path(cal.fit, base)
    if sp is not None:
        try:
            post = load_posterior(sp)
        except CalibfitError:  # not a samples file, or damaged: the report goes on without
            post = None
        if post is None:
            notes.append(f"posterior samples file {sp} is missing or unreadable: bands from the "
                         "covariance, no corner plot")  # fmt: skip
    stage1 = stage1_points(cal.fit)
    if cal.is_thermal and not stage1:
        notes.append("the fit stored no per-temperature (stage-1) values: the thermal plots show "
                     "the fitted cubics only")  # fmt: skip
    inputs = tuple((str(p), file_sha256(p)) for p in [*data, *heldout])
    return ReportData(
        cal=cal,
        coeffs_path="" if coeffs_path is None else str(coeffs_path),
        coeffs_sha256="" if coeffs_path is None else file_sha256(coeffs_path),
        recordings=recs,
        windows=tuple(wins),
        residuals=res,
        heldout=held,
        heldout_windows=tuple(hwins),
        heldout_residuals=hres,
        validation=validation,
        stage1=stage1,
        posterior=post,
        inputs=inputs,
        notes=tuple(notes),
        cross_validation=cv,
    )


def _cross_validation(
    cal: Calibration,
    wins: Sequence[Any],
    recs: Sequence[Recording],
    wopts: Any,
    notes: list[str],
) -> Mapping[str, Any] | None:

    if not wins:
        notes.append("cross-validation needs --data with static windows")
        return None
    try:
        cv = cross_validate_temperatures(
            wins, FitOptions(windows=wopts, mcmc=False, progress=False),
            sensor=recs[0], recordings=recs,
        )
    except CalibfitError as exc:
        notes.append(f"no cross-validation: {exc}")
        return None
    return cv.to_dict()
