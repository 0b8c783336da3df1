"""The jobs a verb and a recipe step share: write synthetic data, export a file, the fit's rules.

``calibfit synth`` and a recipe's ``[synth.NAME]`` both call :func:`synthesize`;
``calibfit export`` and ``[[outputs.exports]]`` both call :func:`export_file`;
``calibfit fit`` and a recipe's fit step share :func:`samples_beside`,
:func:`check_samples_folder` and :func:`fit_summary`. Numerical libraries are
imported at the top: the verbs import this module in ``run`` only.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from calibfit.app.flightlogs import read_param_file
from calibfit.core.errors import CalibfitError
from calibfit.io.atomic import atomic_write_bytes, atomic_write_text
from calibfit.io.coefficients import read_coefficients, write_coefficients
from calibfit.io.outputs import plan_outputs
from calibfit.outputs.export import ExportResult, export_calibration, export_reads, format_module
from data_synth import SCENARIOS, make_scenario, truth_path, write_scenario
from data_synth.csv_out import recording_csv
from data_synth.flightlog_out import LOG_SUFFIX_FORMATS, log_bytes
from data_synth.imu import imu_truth_paths, write_imu
from data_synth.imu_scenarios import IMU_SCENARIOS, make_imu_scenario

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.core.calibration import Calibration
    from calibfit.core.options import ExportOptions

__all__ = [
    "Synthesized",
    "check_samples_folder",
    "export_file",
    "fit_summary",
    "samples_beside",
    "synthesize",
]


# ----------------------------------------------------------------------------- fit
def samples_beside(output: str | os.PathLike[str]) -> str:
    """The MCMC samples file of a coefficient file: ``<output stem>.samples.h5`` beside it."""
    out = Path(output)
    return str(out.with_name(out.stem + ".samples.h5"))


def check_samples_folder(samples: str | None) -> None:
    """Refuse a samples file whose folder does not exist (before any work).

    Raises
    ------
    CalibfitError
        Naming the file and ``--samples``.
    """
    if samples is None:
        return
    folder = Path(samples).parent if str(Path(samples).parent) else Path(".")
    if not folder.is_dir():
        raise CalibfitError(f"folder {folder} of the samples file does not exist",
                            file=samples, field="--samples")


def fit_summary(cal: Calibration, output: str) -> str:
    """One line saying what a fit wrote: frame, windows, residual, warnings.

    Parameters
    ----------
    cal : Calibration
    output : str
        The output path.

    Returns
    -------
    str
    """
    fit = cal.fit
    parts = [f"wrote {output}", f"frame {cal.frame}"]
    if "windows_used" in fit:
        parts.append(f"{fit['windows_used']} static windows")
    if fit.get("n_temperatures") is not None:
        parts.append(f"{fit['n_temperatures']} temperature(s)")
    rms = fit.get("norm_residual_mg_rms")
    if fit.get("method") == "hand-tumble":
        used = sum(1 for m in fit.get("motions", ()) if m.get("used"))
        parts.append(f"{len(fit.get('windows', ()))} holds, {used} motions, rotation residual "
                     f"{fit['rotation_residual_deg_rms']:.3g}° RMS")
    elif cal.sensor_type == "gyroscope" and isinstance(fit.get("rate_residual_dps_rms"),
                                                     int | float):
        parts.append(f"rate residual {fit['rate_residual_dps_rms']:.3g} °/s RMS")
    elif cal.sensor_type == "magnetometer" and isinstance(fit.get("norm_residual_ut_rms"),
                                                          int | float):
        parts.append(f"norm residual {fit['norm_residual_ut_rms']:.3g} µT RMS")
        if "alignment" in fit:
            al = fit["alignment"]
            parts.append(f"dip {al['dip_deg']:.3f}° (residual {al['dip_residual_deg_rms']:.3g}° "
                         "RMS)")
    elif isinstance(rms, int | float):
        parts.append(f"norm residual {rms:.3g} mg RMS")
    n_warn = len(fit.get("warnings", ()) or ())
    if n_warn:
        parts.append(f"{n_warn} warning(s)")
    return ", ".join(parts)


# ----------------------------------------------------------------------------- synth
@dataclass(frozen=True)
class Synthesized:
    """What :func:`synthesize` wrote.

    Attributes
    ----------
    written : tuple of Path
        The recording files (one HDF5 file, or one CSV file per recording).
    truth : Path
        The true coefficients (``OUT.truth.json``).
    summary : str
        One line: scenario, recordings, samples, unit and files.
    """

    written: tuple[Path, ...]
    truth: Path
    summary: str


def synthesize(scenario: str, output: str | os.PathLike[str], *, seed: int = 0,
               unit_seed: int | None = None, options: Mapping[str, object] | None = None,
               csv: bool = False, truth_datasets: bool = False,
               vehicle_params: str | os.PathLike[str] | None = None) -> Synthesized:
    """Simulate a :mod:`data_synth` scenario and write its recordings and truth, each atomically.

    Parameters
    ----------
    scenario : str
        A name of ``data_synth.SCENARIOS``.
    output : path
        ``OUT.h5``; with ``csv``, ``OUT.csv`` for one recording and
        ``OUT.<name>.csv`` for each of several. A suffix ``.ulg`` (PX4 ULog),
        ``.bin`` or ``.log`` (ArduPilot DataFlash, binary or text) writes a
        flight log per recording (``OUT.<name>.ulg`` for several; the
        scenario needs ``raw_units = "m/s^2"``, the driver's output; see
        :mod:`data_synth.flightlog_out`). The truth goes to ``OUT.truth.json``.
    seed, unit_seed : int
        Procedure and noise seed; unit seed (default: ``seed``).
    options : mapping, optional
        Scenario options by name (``data_synth.OPTIONS``).
    csv : bool
        Write CSV (calibfit dialect) instead of HDF5.
    truth_datasets : bool
        HDF5: also write the ``specific_force`` and ``true_temperature`` datasets.
    vehicle_params : path, optional
        Flight logs: a ``.params``/``.parm`` file (e.g. an export) the simulated
        vehicle has loaded: stored in the log and applied to its corrected
        streams (``sensor_combined``, ``IMU``), as after loading a calibration.

    Returns
    -------
    Synthesized

    Raises
    ------
    CalibfitError
        An unknown scenario (field ``--scenario``), a bad scenario option
        (``--scenario options``) or an output folder that does not exist.
    """
    out = Path(output)
    if scenario in IMU_SCENARIOS:
        return _synthesize_imu(scenario, out, seed, unit_seed, options, csv)
    truth_file = ("companion OUT.truth.json", truth_path(out))
    plan = plan_outputs(outputs=[("-o", out), truth_file])
    if scenario not in SCENARIOS:
        known = ", ".join([*SCENARIOS, *IMU_SCENARIOS])
        raise CalibfitError(f"unknown scenario {scenario!r}; known: {known}",
                            field="--scenario")
    try:
        scen = make_scenario(scenario, seed=seed, unit_seed=unit_seed, **dict(options or {}))
    except ValueError as exc:
        raise CalibfitError(str(exc), field="--scenario options") from None
    if vehicle_params is not None and out.suffix.lower() not in LOG_SUFFIX_FORMATS:
        raise CalibfitError("--vehicle-params is for flight logs (-o OUT.ulg, .bin, .log)",
                            field="--vehicle-params")
    if out.suffix.lower() in LOG_SUFFIX_FORMATS:
        paths = [out] if len(scen.recordings) == 1 else [
            out.with_name(f"{out.with_suffix('').name}.{r.name}{out.suffix}")
            for r in scen.recordings]
        plan = plan_outputs(outputs=[*(("-o (as a flight log)", p) for p in paths), truth_file])
        params = read_param_file(vehicle_params) if vehicle_params is not None else None
        with plan.commit():
            for rec, path in zip(scen.recordings, paths, strict=True):
                atomic_write_bytes(path, log_bytes(path.suffix, rec, params=params))
            truth = truth_path(out)
            write_coefficients(scen.truth, truth)
    elif csv:
        paths = [out.with_suffix(".csv")] if len(scen.recordings) == 1 else [
            out.with_name(f"{out.with_suffix('').name}.{r.name}.csv") for r in scen.recordings]
        plan = plan_outputs(outputs=[*(("-o (as CSV)", p) for p in paths), truth_file])
        with plan.commit():
            for rec, path in zip(scen.recordings, paths, strict=True):
                atomic_write_text(path, recording_csv(rec))
            truth = truth_path(out)
            write_coefficients(scen.truth, truth)
    else:
        with plan.commit():
            truth = Path(write_scenario(scen, out, truth_datasets=truth_datasets))
        paths = [out]
    n = sum(r.n_samples for r in scen.recordings)
    summary = (f"{scenario}: {len(scen.recordings)} recording(s), {n} samples, unit "
               f"{scen.truth.sensor_id} -> {', '.join(map(str, paths))}, {truth}")
    return Synthesized(written=tuple(paths), truth=truth, summary=summary)


def _synthesize_imu(scenario: str, out: Path, seed: int, unit_seed: int | None,
                    options: Mapping[str, object] | None, csv: bool) -> Synthesized:
    """An IMU scenario (:mod:`data_synth.imu_scenarios`): one HDF5 file, four truth files."""
    if csv:
        raise CalibfitError(f"{scenario} records a gyroscope or a magnetometer, which CSV does "
                            "not carry: write HDF5", field="--csv")
    truths = imu_truth_paths(out)
    plan = plan_outputs(outputs=[("-o", out), ("companion OUT.truth.json", truth_path(out)),
                                 *((f"companion OUT.{s}.truth.json", p)
                                   for s, p in truths.items())])
    try:
        rec, truth, primary = make_imu_scenario(scenario, seed=seed, unit_seed=unit_seed,
                                                options=options)
    except ValueError as exc:
        raise CalibfitError(str(exc), field="--scenario options") from None
    with plan.commit():
        write_imu(out, [rec], truth)
        write_coefficients(truth.of(primary), truth_path(out))
    n = int(rec.datasets["time"].shape[0])
    summary = (f"{scenario}: 1 recording, {n} samples, unit {truth.accel.sensor_id} -> {out}, "
               f"{truth_path(out)} ({primary}), " + ", ".join(str(p) for p in truths.values()))
    return Synthesized(written=(out,), truth=truth_path(out), summary=summary)


# ----------------------------------------------------------------------------- export
def export_file(coeffs: str | os.PathLike[str], fmt: str, output: str | os.PathLike[str],
                options: ExportOptions) -> ExportResult:
    """Read a coefficient file and write it in another format, atomically.

    A lossy format's loss is written to stderr, one line
    (``calibfit: export FORMAT: ...``).

    Parameters
    ----------
    coeffs : path
        The contract coefficient file.
    fmt : str
        A format of :data:`calibfit.outputs.export.FORMATS`.
    output : path
    options : ExportOptions

    Returns
    -------
    ExportResult

    Raises
    ------
    CalibfitError
        An unknown format (before any file is touched), a bad output path,
        an option the format does not use.
    """
    format_module(fmt)  # refuse an unknown format before touching files
    cal = read_coefficients(coeffs)
    plan = plan_outputs(inputs=[("COEFFS.json", coeffs),
                                *export_reads(cal, fmt, options, coeffs)],
                        outputs=[("-o", output)])
    with plan.commit():
        result = export_calibration(cal, fmt, output, options, coeffs_path=coeffs)
    if result.loss is not None:
        sys.stderr.write(f"calibfit: export {fmt}: {result.loss.summary()}\n")
    return result
