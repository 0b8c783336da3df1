"""Running a recipe: check every step, then synth, fit, validate, export, report.

Each step calls the library function its verb calls, with the option object
:func:`calibfit.app.recipe.steps.plan` built: :func:`calibfit.app.jobs.synthesize`,
:func:`calibfit.app.pipeline.fit_recordings`,
:func:`calibfit.checks.validate.validate_recordings`,
:func:`calibfit.app.jobs.export_file`, :func:`calibfit.outputs.report.write_report`;
a ``[magnetometer]`` table fits, validates and reports the same recordings'
magnetometer after the fit (:mod:`calibfit.app.recipe.magnetometer`).
"""

from __future__ import annotations

import glob
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibfit.app.align import aligned_if_asked, sensor_fit_options
from calibfit.app.hand_gyro import is_hand_tumble
from calibfit.app.jobs import check_samples_folder, export_file, fit_summary, synthesize
from calibfit.app.pipeline import collect_windows, file_sha256, fit_imu_files, fit_recordings
from calibfit.app.recipe.document import Recipe
from calibfit.app.recipe.inputs import apply_metadata, expand_inputs
from calibfit.app.recipe.magnetometer import MAG, mag_coefficients, mag_fit_values, mag_report
from calibfit.app.recipe.options import given_values, options_of
from calibfit.app.recipe.schema import RecipeError
from calibfit.app.recipe.steps import ExportSpec, Step, SynthSpec, as_list, plan
from calibfit.checks.hand_gyro import format_hand_gyro, is_hand_tumble_gyro, validate_hand_gyro
from calibfit.checks.holdout import split_windows
from calibfit.checks.sensors import format_sensor_validation
from calibfit.checks.validate import (
    ValidationResult,
    format_validation,
    validate_recordings,
    validate_windows,
)
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.options import AcceptanceLimits, FitOptions, ValidateOptions
from calibfit.core.recording import Recording
from calibfit.io.atomic import atomic_write_text
from calibfit.io.coefficients import jsonable, write_coefficients
from calibfit.io.outputs import plan_outputs
from calibfit.io.readers import read_recordings
from calibfit.io.unit_coefficients import read_unit_coefficients
from calibfit.outputs.export import format_module
from calibfit.outputs.report import ReportData, collect, write_report
from calibfit.outputs.report.unit import write_unit_report

__all__ = ["RunResult", "check_recipe", "run_recipe"]

Echo = Callable[[str], None]


@dataclass(frozen=True)
class RunResult:
    """What a recipe run did.

    Attributes
    ----------
    recipe : Recipe
    steps : tuple of Step
        The steps run, in order.
    calibration : Calibration
        As written to the coefficient file.
    validation : ValidationResult or None
        The held-out files' check (``inputs.heldout``).
    holdout : ValidationResult or None
        The check of windows held out of the fit (``[holdout]``), against
        the recipe's acceptance limits.
    written : tuple of Path
        Every file written (synth data, coefficients, samples, exports, …).
    passed : bool or None
        Every check passed; None when nothing was checked.
    status : int
        Exit status: 1 when a check failed and ``acceptance.strict`` (default
        true), else 0.
    magnetometer : Calibration or None
        The ``[magnetometer]`` fit, as written.
    mag_validation : ValidationResult or None
        Its check on the held-out files.
    """

    recipe: Recipe
    steps: tuple[Step, ...]
    calibration: Calibration
    validation: ValidationResult | None = None
    holdout: ValidationResult | None = None
    written: tuple[Path, ...] = field(default=())
    passed: bool | None = None
    status: int = 0
    magnetometer: Calibration | None = None
    mag_validation: ValidationResult | None = None


def _limits(recipe: Recipe) -> AcceptanceLimits:
    """``[acceptance]``'s limits (for the held-out files and the windows held out of the fit)."""
    return options_of(ValidateOptions, given_values(ValidateOptions, recipe), recipe).limits


def check_recipe(recipe: Recipe, *, synth: bool = True) -> tuple[Step, ...]:
    """Check every step's options; run nothing, write nothing.

    Parameters
    ----------
    recipe : Recipe
    synth : bool
        Include the ``[synth]`` steps.

    Returns
    -------
    tuple of Step
        :func:`plan`'s steps.

    Raises
    ------
    RecipeError
        Naming the recipe key of the first bad option.
    """
    steps = plan(recipe, synth=synth)  # builds (and so checks) every option object
    _limits(recipe)  # checked even when nothing is held out
    for s in steps:
        if isinstance(s.spec, ExportSpec):
            try:
                format_module(s.spec.format)
            except CalibfitError as exc:
                key = "outputs.exports" + s.name.removeprefix("export") + ".format"
                raise RecipeError(exc.reason, file=recipe.where, field=key) from None
    return steps


Named = tuple[str, Path]


def _planned_files(r: Recipe, synth: bool) -> tuple[list[Named], list[Named]]:
    """(inputs, outputs) of a whole run, each named by its recipe key, for :func:`plan_outputs`.

    Inputs are the files the recipe's patterns match now, except those a synth
    step of this run writes; outputs include the companions (truth files, the
    default samples file beside the coefficients).
    """
    outs, mc = r.section("outputs"), r.section("mcmc")
    made: list[Named] = []
    for name, t in (r.section("synth").items() if synth else ()):
        out = r.resolve(str(t["output"]))
        made.append((f"synth.{name}.output", out.with_suffix(".csv") if t.get("csv") else out))
        made.append((f"synth.{name}.output (truth)", out.with_name(out.stem + ".truth.json")))
    coeffs = r.resolve(str(outs["coefficients"]))
    written = [*made, ("outputs.coefficients", coeffs)]
    if mc.get("enabled") is not False and mc.get("samples") is not False:
        samples = mc.get("samples")
        written.append(("mcmc.samples", r.resolve(samples)) if isinstance(samples, str) else
                       ("mcmc.samples (default)", coeffs.with_name(coeffs.stem + ".samples.h5")))
    written += [(f"outputs.{k}", r.resolve(str(outs[k])))
                for k in ("validation", "report") if k in outs]
    if "accel_out" in r.section("model"):
        written.append(("model.accel_out", r.resolve(str(r.section("model")["accel_out"]))))
    mag = mag_coefficients(r)
    if mag is not None:
        written.append((f"{MAG}.coefficients", Path(mag)))
        samples = mag_fit_values(r)["thermal.samples"]
        if mc.get("enabled") is not False and samples is not None:
            written.append((f"{MAG}.coefficients (samples)", Path(str(samples))))
        if mag_report(r) is not None:
            written.append((f"{MAG}.report", Path(str(mag_report(r)))))
    exports = list(enumerate(outs.get("exports", [])))
    written += [(f"outputs.exports[{i}].path", r.resolve(str(e["path"]))) for i, e in exports]
    synthetic = {os.path.realpath(p) for _, p in made}
    read = [("RECIPE.toml", r.path)] if r.where is not None else []
    read += [(f"outputs.exports[{i}].samples", r.resolve(str(e["samples"])))
             for i, e in exports if "samples" in e]
    for key in ("fit", "heldout"):
        for i, pattern in enumerate(as_list(r.section("inputs").get(key))):
            p = str(r.resolve(pattern))
            hits = glob.glob(p, recursive=True) if glob.has_magic(p) else [p]
            read += [(f"inputs.{key}[{i}]", Path(h)) for h in sorted(hits) if Path(h).is_file()
                     and os.path.realpath(h) not in synthetic]
    return read, written


def _prepare(recipe: Recipe, synth: bool) -> None:
    if not (synth and recipe.section("synth")):
        # inputs that no synth step makes must exist before any folder is created,
        # so a refused recipe leaves nothing behind
        expand_inputs(recipe, "fit")
        if recipe.section("inputs").get("heldout"):
            expand_inputs(recipe, "heldout")
    read, written = _planned_files(recipe, synth)
    plan = plan_outputs(inputs=read, outputs=written, make_folders=True)
    for t in plan.outputs:  # outputs' folders are created; inputs' are not
        t.path.parent.mkdir(parents=True, exist_ok=True)


def _synth(step: Step, say: Echo) -> tuple[Path, ...]:
    spec = step.spec
    assert isinstance(spec, SynthSpec)
    say(f"calibfit run: {step.name}: {step.command()}")
    done = synthesize(spec.scenario, step.output, seed=spec.seed, unit_seed=spec.unit_seed,
                      options=spec.options, csv=spec.csv)
    say(done.summary)
    return done.written


def _fit(recipe: Recipe, step: Step, recs: Sequence[Recording], say: Echo) -> Calibration:
    options = step.spec
    assert isinstance(options, FitOptions)
    out = Path(step.output)
    check_samples_folder(options.thermal.samples)
    samples = options.thermal.samples if options.mcmc else None
    key = f"{MAG}.coefficients" if step.name == f"fit.{MAG}" else "outputs.coefficients"
    fit_plan = plan_outputs(inputs=[("inputs.fit", Path(p)) for p in step.inputs],
                            outputs=[(key, out), ("mcmc.samples", samples)])
    prov = {"inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in step.inputs],
            "recipe": {**recipe.provenance(), "metadata": recipe.section("metadata")}}
    if options.sensor == "gyroscope" and is_hand_tumble(step.inputs):
        return _fit_hand_gyro(step, options, out, say, prov)
    with fit_plan.commit():  # the coefficient and samples files appear together
        cal = fit_recordings(recs, sensor_fit_options(options), provenance=prov)
        cal = aligned_if_asked(cal, step.inputs, options)
        write_coefficients(cal, out)
    say(fit_summary(cal, str(out)))
    return cal


def _fit_hand_gyro(step: Step, options: FitOptions, out: Path, say: Echo,
                   prov: dict[str, Any]) -> Calibration:
    """A hand tumble's gyroscope (and, with ``model.accel_out``, its accelerometer file)."""
    accel_out = None if options.accel_out is None else Path(options.accel_out)
    fit_plan = plan_outputs(inputs=[("inputs.fit", Path(p)) for p in step.inputs],
                            outputs=[("outputs.coefficients", out), ("model.accel_out", accel_out)])
    with fit_plan.commit():  # the two coefficient files appear together
        both = fit_imu_files(step.inputs, options, provenance=prov)
        write_coefficients(both.gyro, out)
        if accel_out is not None:
            write_coefficients(both.accel, accel_out)
    if accel_out is not None:
        say(fit_summary(both.accel, str(accel_out)))
    say(fit_summary(both.gyro, str(out)))
    return both.gyro


def _holdout_check(cal: Calibration, recs: Sequence[Recording], options: FitOptions,
                   limits: AcceptanceLimits) -> ValidationResult | None:
    """The windows ``fit`` held out, validated against the recipe's limits."""
    if options.holdout is None:
        return None
    _, held = split_windows(collect_windows(recs, options.windows), options.holdout)
    return validate_windows(cal, held, recordings=recs, limits=limits,
                            temperature_tolerance_c=options.holdout.tolerance_c)


def _validation_json(result: ValidationResult | dict[str, Any] | None,
                     holdout: ValidationResult | None, cal: Calibration, coeffs: str,
                     mag: ValidationResult | None = None) -> str:
    doc: dict[str, object] = {"coefficients": {
        "path": coeffs, "sensor_id": cal.sensor_id, "frame": cal.frame,
        "valid_temperature_c": None if cal.valid_temperature_c is None
        else list(cal.valid_temperature_c)}}
    if result is not None:
        doc.update(result if isinstance(result, dict) else result.to_dict())
    if holdout is not None:
        doc["holdout"] = holdout.to_dict()
    if mag is not None:  # the [magnetometer] fit's check on the same held-out files
        doc[MAG] = mag.to_dict()
    return json.dumps(jsonable(doc), indent=2, allow_nan=False) + "\n"


def _table(result: ValidationResult) -> str:
    """The validation table, in the sensor's units."""
    if result.sensor == "accelerometer":
        return format_validation(result)
    return format_sensor_validation(result.to_dict())


@dataclass
class _Run:
    """The state of one run as its steps go (the recordings read, what was written)."""

    recipe: Recipe
    say: Echo
    files: list[str]
    held_files: list[str]
    recs: tuple[Recording, ...] = ()
    held_recs: tuple[Recording, ...] = ()
    written: list[Path] = field(default_factory=list)
    checks: list[bool] = field(default_factory=list)
    validation: ValidationResult | None = None
    motion_check: dict[str, Any] | None = None
    mag: Calibration | None = None
    mag_recs: tuple[Recording, ...] = ()
    mag_validation: ValidationResult | None = None

    @property
    def coeffs(self) -> str:
        return str(self.recipe.resolve(str(self.recipe.section("outputs")["coefficients"])))

    def fit_mag(self, step: Step) -> None:
        """The ``[magnetometer]`` fit of the same files, aligned to the accelerometer file."""
        opts = step.spec
        assert isinstance(opts, FitOptions)
        self.say(f"calibfit run: {step.name}: {step.command()}")
        self.mag_recs = apply_metadata(read_recordings(self.files, log=opts.log, sensor=MAG),
                                       self.recipe.section("metadata"), self.recipe.where)
        self.mag = _fit(self.recipe, step, self.mag_recs, self.say)
        self.written.append(Path(step.output))
        if self.mag.fit.get("samples_file"):
            self.written.append(Path(step.output).parent / str(self.mag.fit["samples_file"]))

    def validate_mag(self, step: Step) -> None:
        """The magnetometer's check on the held-out files (``calibfit validate``)."""
        opts = step.spec
        assert isinstance(opts, ValidateOptions) and self.mag is not None
        self.say(f"calibfit run: {step.name}: {step.command()}")
        self.mag_validation = validate_recordings(
            self.mag, self._held(opts, MAG), window_options=opts.windows, limits=opts.limits,
            coeffs_file=step.argv[0], temperature_tolerance_c=opts.temperature_tolerance_c)
        self.say(_table(self.mag_validation))
        self.checks.append(self.mag_validation.passed)

    def _held(self, opts: ValidateOptions, sensor: str) -> tuple[Recording, ...]:
        return apply_metadata(read_recordings(self.held_files, log=opts.log, sensor=sensor),
                              self.recipe.section("metadata"), self.recipe.where)

    def validate(self, step: Step, cal: Calibration) -> None:
        """The held-out files' check (``calibfit validate``), printed as its table."""
        opts = step.spec
        assert isinstance(opts, ValidateOptions)
        self.say(f"calibfit run: validate: {step.command()}")
        if is_hand_tumble_gyro(cal):  # held-out motions: checks.hand_gyro
            self.motion_check = validate_hand_gyro(cal, self.held_files, collect_windows,
                                                   opts.windows, opts.limits.noise_factor)
            self.say(format_hand_gyro(self.motion_check))
            self.checks.append(bool(self.motion_check["overall"]["pass"]))
            return
        self.held_recs = self._held(opts, cal.sensor_type)
        self.validation = validate_recordings(
            cal, self.held_recs, window_options=opts.windows, limits=opts.limits,
            coeffs_file=self.coeffs, temperature_tolerance_c=opts.temperature_tolerance_c)
        self.say(_table(self.validation))
        self.checks.append(self.validation.passed)

    def export(self, step: Step) -> None:
        """One export (``calibfit export``), from the coefficient file written."""
        spec = step.spec
        assert isinstance(spec, ExportSpec)
        self.say(f"calibfit run: {step.name}: {step.command()}")
        export_file(step.inputs[0] if step.inputs else self.coeffs, spec.format, step.output,
                    spec.options)
        self.written.append(Path(step.output))

    def report(self, step: Step, cal: Calibration) -> None:
        """The report (``calibfit report``) with the fit data and the held-out data.

        With ``outputs.report_also`` (``step.inputs``) one report of the unit: the
        other sensors' parts read the same recordings as their sensor (the
        ``[metadata]`` overrides are the fitted sensor's and are not applied).
        The ``[magnetometer]`` section's own report (step ``report.magnetometer``)
        is that sensor's alone.
        """
        self.say(f"calibfit run: {step.name}: {step.command()}")
        out, coeffs = Path(step.output), step.argv[0]
        mag = step.name == f"report.{MAG}"
        recs, held = (self.mag_recs, ()) if mag else (self.recs, self.held_recs)
        if mag and self.held_files:
            held = self._held(ValidateOptions(), MAG)
        plan = plan_outputs(inputs=[("outputs.coefficients", Path(coeffs)),
                                    *(("outputs.report_also", Path(p)) for p in step.inputs),
                                    *(("inputs", Path(p)) for p in (*self.files,
                                                                    *self.held_files))],
                            outputs=[(f"{MAG}.report" if mag else "outputs.report", out)])
        with plan.commit():
            if mag or not step.inputs:
                write_report(cal, out, coeffs_path=coeffs, recordings=recs,
                             heldout_recordings=held)
            else:
                write_unit_report(self._unit_data(cal, list(step.inputs)), out)
        self.written.append(out)

    def _unit_data(self, cal: Calibration, also: list[str]) -> list[ReportData]:
        """The parts of a unit's report: the fitted sensor's, then each ``report_also`` file's."""
        cals = read_unit_coefficients([self.coeffs, *also], field="outputs.report_also")
        ds = [collect(cal, coeffs_path=self.coeffs, recordings=self.recs,
                      heldout_recordings=self.held_recs)]
        for p, c in zip(also, cals[1:], strict=True):
            ds.append(collect(c, coeffs_path=p, data=self.files, heldout=self.held_files))
        return ds


def _fit_and_check(run: _Run, fit_step: Step, limits: AcceptanceLimits | None
                   ) -> tuple[Calibration, ValidationResult | None]:
    """The fit step, then the check of the windows it held out."""
    md = run.recipe.section("metadata")
    run.say(f"calibfit run: fit: {fit_step.command()}"
            + (f"  (metadata overrides: {', '.join(md)})" if md else ""))
    assert isinstance(fit_step.spec, FitOptions)
    run.recs = apply_metadata(read_recordings(run.files, log=fit_step.spec.log,
                                              sensor=fit_step.spec.sensor), md,
                              run.recipe.where)
    cal = _fit(run.recipe, fit_step, run.recs, run.say)
    run.written.append(Path(run.coeffs))
    if cal.fit.get("samples_file"):
        samples = run.recipe.section("mcmc").get("samples")
        run.written.append(run.recipe.resolve(samples) if isinstance(samples, str)
                           else Path(run.coeffs).parent / str(cal.fit["samples_file"]))
    assert isinstance(fit_step.spec, FitOptions)
    holdout = None if limits is None else _holdout_check(cal, run.recs, fit_step.spec, limits)
    if holdout is not None:
        run.say(f"calibfit run: holdout: {len(holdout.windows)} window(s) held out of the fit")
        run.say(_table(holdout))
        run.checks.append(holdout.passed)
    return cal, holdout


def run_recipe(recipe: Recipe, *, synth: bool = True, echo: Echo | None = print) -> RunResult:
    """Run every step of a recipe: synth, fit, validate, export, report.

    Parameters
    ----------
    recipe : Recipe
    synth : bool
        Run the ``[synth]`` steps (False: use the files already there).
    echo : callable, optional
        Where progress lines go (default ``print``; None: silent).

    Returns
    -------
    RunResult

    Raises
    ------
    RecipeError, CalibfitError
        Bad recipe or bad input; nothing after the failing step runs.
    """
    say: Echo = echo or (lambda s: None)
    steps = check_recipe(recipe, synth=synth)
    inputs = recipe.section("inputs")
    held = bool(inputs.get("heldout")) or bool(recipe.section("holdout"))
    limits = _limits(recipe) if held else None
    _prepare(recipe, synth)
    written = [p for s in steps if s.verb == "synth" for p in _synth(s, say)]
    done = [s for s in steps if s.verb == "synth"]
    run = _Run(recipe, say, expand_inputs(recipe, "fit"),
               expand_inputs(recipe, "heldout") if inputs.get("heldout") else [], written=written)
    steps = plan(recipe, synth=False, inputs=run.files, heldout=run.held_files)
    cal, holdout = _fit_and_check(run, steps[0], limits)
    done.append(steps[0])
    for s in steps[1:]:
        if s.name == f"fit.{MAG}":
            run.fit_mag(s)
        elif s.name == f"validate.{MAG}":
            run.validate_mag(s)
        elif s.verb == "validate":
            run.validate(s, cal)
        elif s.verb == "export":
            run.export(s)
        elif s.verb == "report":
            run.report(s, run.mag if s.name == f"report.{MAG}" and run.mag else cal)
        done.append(s)
    outs = recipe.section("outputs")
    check = run.validation if run.motion_check is None else run.motion_check
    if "validation" in outs and (check is not None or holdout is not None):
        vpath = recipe.resolve(str(outs["validation"]))
        plan_outputs(inputs=[("outputs.coefficients", Path(run.coeffs))],
                     outputs=[("outputs.validation", vpath)])
        atomic_write_text(vpath, _validation_json(check, holdout, cal, run.coeffs,
                                                  run.mag_validation))
        run.written.append(vpath)
    passed = all(run.checks) if run.checks else None
    status = 1 if passed is False and recipe.section("acceptance").get("strict", True) else 0
    verdict = {None: "no held-out check", True: "PASS", False: "FAIL"}[passed]
    say(f"calibfit run: done: {len(done)} step(s), {len(run.written)} file(s) written, "
        f"held-out check {verdict}")
    return RunResult(recipe=recipe, steps=tuple(done), calibration=cal,
                     validation=run.validation, holdout=holdout, written=tuple(run.written),
                     passed=passed, status=status, magnetometer=run.mag,
                     mag_validation=run.mag_validation)
