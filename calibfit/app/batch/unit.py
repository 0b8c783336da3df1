"""One unit of a batch: its seed and options, its fit (on a worker), and the resume check.

Every unit is fitted exactly as ``calibfit fit`` would fit its files alone
(:func:`calibfit.app.pipeline.fit_recordings`, with the unit's seed from
:func:`unit_seed`); only the provenance key ``batch`` is added. A unit whose
``OUTDIR/<folder>/coefficients.json`` already matches its inputs, options and
seed is skipped (:func:`up_to_date`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

from calibfit.app.batch.scan import UnitSpec
from calibfit.app.pipeline import file_sha256, fit_recordings
from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, recorded_warnings
from calibfit.core.options import FitOptions, as_record
from calibfit.core.recording import Recording
from calibfit.io.coefficients import jsonable, read_coefficients, write_coefficients
from calibfit.io.readers import read_recordings
from calibfit.outputs.fleet import COEFFS_NAME, UnitResult
from calibfit.outputs.report import write_report

__all__ = [
    "REPORT_NAME",
    "SAMPLES_NAME",
    "fit_unit",
    "one_line",
    "unit_options",
    "unit_seed",
    "up_to_date",
]

REPORT_NAME: Final = "report.html"
SAMPLES_NAME: Final = "coefficients.samples.h5"


def unit_seed(seed: int | None, sensor_id: str) -> int | None:
    """The seed of one unit, derived from the batch seed and the sensor id.

    ``SeedSequence([seed, *words])`` where ``words`` are the eight 32-bit
    words of SHA-256(sensor_id, UTF-8); the first 64-bit state word shifted
    right by 11 bits (so it fits a double exactly: JSON readers of any
    language keep it). The same unit gets the same seed in every batch and
    in any order; ``calibfit fit --seed <it>`` reproduces the unit alone.

    Parameters
    ----------
    seed : int or None
        ``--seed``; None gives None (fresh entropy for every unit, as ``fit``).
    sensor_id : str

    Returns
    -------
    int or None
    """
    if seed is None:
        return None
    words = np.frombuffer(hashlib.sha256(sensor_id.encode("utf-8")).digest(), dtype="<u4")
    ss = np.random.SeedSequence([int(seed), *(int(w) for w in words)])
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(11))


def unit_options(base: FitOptions, folder: Path, seed: int | None, *,
                 samples: bool = True) -> FitOptions:
    """The :class:`~calibfit.core.options.FitOptions` of one unit.

    ``base`` with the unit's seed, progress bars off and (when the thermal
    options have a ``samples`` entry and ``samples`` is true) the MCMC
    samples file ``<folder>/coefficients.samples.h5``.

    Parameters
    ----------
    base : FitOptions
    folder : Path
        The unit's output folder.
    seed : int or None
        :func:`unit_seed`.
    samples : bool
        Write the samples file (False: ``--no-samples``).

    Returns
    -------
    FitOptions
    """
    thermal = dataclasses.replace(base.thermal,
                                  samples=str(folder / SAMPLES_NAME) if samples else None)
    return dataclasses.replace(base, seed=seed, progress=False, thermal=thermal)


def _first(*values: object) -> float | None:
    for v in values:
        if isinstance(v, int | float) and not isinstance(v, bool):
            return float(v)
    return None


def _summary(cal: Calibration) -> dict[str, Any]:
    """The fleet-table values of a calibration (plain JSON types)."""
    fit = cal.fit
    joint = fit.get("joint") if isinstance(fit.get("joint"), Mapping) else {}
    return {
        "frame": cal.frame,
        "raw_units": cal.raw_units,
        "uncertainty_method": cal.uncertainty_method,
        "thermal": bool(cal.is_thermal),
        "valid_temperature_c": None if cal.valid_temperature_c is None
        else list(cal.valid_temperature_c),
        "terms": {n: [float(x) for x in cal.terms[i]] for i, n in enumerate(model.COEFF_NAMES)},
        "std": {n: [float(x) for x in cal.std[i]] for i, n in enumerate(model.COEFF_NAMES)},
        "norm_residual_mg_rms": _first(fit.get("norm_residual_mg_rms")),
        "reference_residual_mg_rms": _first(fit.get("reference_residual_mg_rms")),
        "chi2_per_dof": _first(fit.get("chi2_per_dof"), joint.get("chi2_per_dof")),
        "windows": fit.get("windows_used"),
        "n_temperatures": fit.get("n_temperatures"),
        "warnings": len(fit.get("warnings", ()) or ()),
    }  # fmt: skip


def _batch_provenance(spec: UnitSpec, batch_seed: int | None) -> dict[str, Any]:
    return {"batch": {"seed": batch_seed, "sensor_folder": spec.folder,
                      "unit_seed_rule": "SeedSequence([seed, *u32(sha256(sensor_id))]) "
                      "state[0] >> 11"}}  # fmt: skip


def one_line(exc: BaseException) -> str:
    """The one-line message of a unit's failure (``internal error: …`` for a bug)."""
    text = str(exc).replace("\n", " ").strip()
    if isinstance(exc, CalibfitError):
        return text
    return f"internal error: {exc.__class__.__name__}: {text}"


def _sha_or_empty(path: str) -> str:
    try:
        return file_sha256(path)
    except OSError:
        return ""


def _write_report(cal: Calibration, coeffs: Path, recordings: Sequence[Recording]) -> str:
    """Write ``report.html`` beside ``coeffs``; say how it went (never raises but Ctrl-C)."""
    try:
        with recorded_warnings(passed_on=False):  # the report's notes say it all
            write_report(cal, coeffs.parent / REPORT_NAME, coeffs_path=coeffs,
                         recordings=recordings)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # the coefficients stand without a report
        return f"failed: {one_line(exc)}"
    return "written"


def _fit(spec: UnitSpec, recordings: Sequence[Recording], inputs: tuple[tuple[str, str], ...],
         options: FitOptions, batch_seed: int | None) -> Calibration:
    """The unit's calibration, with the inputs and the batch in its provenance."""
    prov: dict[str, Any] = {"inputs": [{"path": p, "sha256": h} for p, h in inputs]}
    cal = fit_recordings(recordings, options, provenance=prov)
    return dataclasses.replace(
        cal, provenance={**cal.provenance, **_batch_provenance(spec, batch_seed)}
    )


def fit_unit(
    spec: UnitSpec,
    options: FitOptions,
    outdir: str,
    *,
    batch_seed: int | None = None,
    report: bool = True,
) -> UnitResult:
    """Fit one unit and write ``<outdir>/<folder>/coefficients.json`` (and ``report.html``).

    Runs on a Dask worker. Never raises for a bad unit: a
    :class:`~calibfit.core.errors.CalibfitError` or any other exception becomes
    a ``failed`` :class:`UnitResult` with a one-line message (an existing
    coefficient file is then left as it was). The fit is
    :func:`calibfit.app.pipeline.fit_recordings` on the unit's recordings with
    provenance ``inputs`` as :func:`calibfit.app.pipeline.fit_files` records
    them, plus the key ``batch``.

    Parameters
    ----------
    spec : UnitSpec
    options : FitOptions
        The unit's options (:func:`unit_options`).
    outdir : str
    batch_seed : int, optional
        ``--seed`` (recorded in provenance ``batch``).
    report : bool
        Also write the HTML report (:func:`calibfit.outputs.report.write_report`).

    Returns
    -------
    UnitResult
    """
    t0 = time.perf_counter()
    folder = Path(outdir) / spec.folder
    base = {"sensor_id": spec.sensor_id, "folder": spec.folder, "seed": options.seed}
    if spec.error is not None:
        return UnitResult(status="failed", error=spec.error, **base,
                          inputs=tuple((p, _sha_or_empty(p)) for p in spec.inputs))  # fmt: skip
    inputs: tuple[tuple[str, str], ...] = ()
    try:
        folder.mkdir(parents=True, exist_ok=True)  # the fit may write the samples file
        with recorded_warnings(passed_on=False):  # they are recorded in fit.warnings
            recs = read_recordings(spec.inputs, sensor=options.sensor)
            inputs = tuple((p, file_sha256(p)) for p in spec.inputs)
            mine = tuple(r for r in recs if r.sensor_id == spec.sensor_id)
            cal = _fit(spec, mine, inputs, options, batch_seed)
        coeffs = folder / COEFFS_NAME
        write_coefficients(cal, coeffs)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # a unit's failure never stops the batch
        with contextlib.suppress(OSError):
            folder.rmdir()  # only when empty: a folder made for nothing
        return UnitResult(status="failed", error=one_line(exc), inputs=inputs, **base,
                          seconds=time.perf_counter() - t0)  # fmt: skip
    state = _write_report(cal, coeffs, mine) if report else "off"
    if state != "written":  # an older report describes other coefficients
        with contextlib.suppress(OSError):
            (folder / REPORT_NAME).unlink()
    return UnitResult(status="ok", inputs=inputs, summary=_summary(cal), report=state,
                      seconds=time.perf_counter() - t0, **base)  # fmt: skip


def _json_roundtrip(obj: object) -> Any:
    return json.loads(json.dumps(jsonable(obj)))  # the writer's own conversion


def _matches(cal: Calibration, stored: list[tuple[str, str]], spec: UnitSpec,
             options: FitOptions, inputs: tuple[tuple[str, str], ...]) -> bool:
    """Same sensor, input hashes (in order), fit options and seed as the stored file."""
    prov = cal.provenance
    return (
        cal.sensor_id == spec.sensor_id
        and [h for _, h in stored] == [h for _, h in inputs]
        and prov.get("options") == _json_roundtrip(as_record(options))
        and prov.get("seed") == options.seed
    )


def up_to_date(
    spec: UnitSpec, options: FitOptions, outdir: str | Path, *, report: bool
) -> UnitResult | None:
    """A ``skipped`` result when the unit's coefficient file matches, else None.

    It matches when it reads as a valid coefficient file of the same
    sensor, its provenance lists the same input SHA-256 (in order), the same
    fit options (:func:`unit_options`) and seed, and the report (when asked)
    and the samples file it names exist.

    Parameters
    ----------
    spec : UnitSpec
    options : FitOptions
        The unit's options.
    outdir : path
    report : bool

    Returns
    -------
    UnitResult or None
    """
    if spec.error is not None:
        return None
    folder = Path(outdir) / spec.folder
    coeffs = folder / COEFFS_NAME
    if not coeffs.is_file():
        return None
    try:
        cal = read_coefficients(coeffs)
        stored = [(d["path"], d["sha256"]) for d in cal.provenance.get("inputs", [])]
        inputs = tuple((p, file_sha256(p)) for p in spec.inputs)
    except (CalibfitError, OSError, KeyError, TypeError):
        return None
    if not _matches(cal, stored, spec, options, inputs):
        return None
    samples = cal.fit.get("samples_file")
    if isinstance(samples, str) and not (folder / samples).is_file():
        return None
    if report and not (folder / REPORT_NAME).is_file():
        return None
    return UnitResult(spec.sensor_id, spec.folder, "skipped", inputs=inputs, seed=options.seed,
                      summary=_summary(cal), report="kept" if report else "off")  # fmt: skip
