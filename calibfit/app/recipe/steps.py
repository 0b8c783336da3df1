"""The steps of a recipe: what each runs, with its option objects and the equivalent command.

:func:`plan` turns a recipe into its steps, in order: ``[synth]`` tables,
the fit, the magnetometer's fit (``[magnetometer]``,
:mod:`calibfit.app.recipe.magnetometer`), the held-out files' checks, the
exports, the reports. Each step holds
the option object its library call takes (built from the option table,
:mod:`calibfit.app.recipe.options`) and, for ``--check`` and the progress
lines, the ``calibfit`` command line that would do the same
(:func:`calibfit.core.options.table.argv_of`).
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from calibfit.app.recipe.document import Recipe
from calibfit.app.recipe.magnetometer import MAG, mag_coefficients, mag_fit_values, mag_report
from calibfit.app.recipe.options import (
    export_key,
    export_values,
    fit_defaults,
    given_values,
    options_of,
)
from calibfit.app.recipe.schema import SYNTH_KEYS, RecipeError, Value
from calibfit.core.options import ExportOptions, FitOptions, ValidateOptions
from calibfit.core.options.table import argv_of

__all__ = ["ExportSpec", "Step", "SynthSpec", "as_list", "plan"]


@dataclass(frozen=True)
class SynthSpec:
    """One ``[synth.NAME]`` table (:func:`calibfit.app.jobs.synthesize`'s arguments).

    Attributes
    ----------
    scenario : str
    seed : int
    unit_seed : int or None
    csv : bool
    options : dict
        The data_synth scenario options of the table.
    """

    scenario: str
    seed: int = 0
    unit_seed: int | None = None
    csv: bool = False
    options: dict[str, Value] = field(default_factory=dict)


@dataclass(frozen=True)
class ExportSpec:
    """One ``[[outputs.exports]]`` entry: the format and its :class:`ExportOptions`."""

    format: str
    options: ExportOptions


#: What a step's library call is given.
StepSpec = SynthSpec | FitOptions | ValidateOptions | ExportSpec | None


@dataclass(frozen=True)
class Step:
    """One step of a recipe.

    Attributes
    ----------
    name : str
        ``synth.NAME``, ``fit``, ``validate``, ``export[i]``, ``report``, and
        ``fit.magnetometer``, ``validate.magnetometer``, ``report.magnetometer``.
    verb : str
        The ``calibfit`` verb that does the same.
    argv : tuple of str
        Its arguments (the equivalent command line; for ``fit``, ``validate``
        and ``report`` the recipe's metadata overrides are applied to the
        recordings in memory on top of it).
    spec : SynthSpec, FitOptions, ValidateOptions, ExportSpec or None
        What the step's library call is given.
    inputs : tuple of str
        The files it reads (besides the coefficient file).
    output : str
        The file it writes.
    """

    name: str
    verb: str
    argv: tuple[str, ...]
    spec: StepSpec = None
    inputs: tuple[str, ...] = ()
    output: str = ""

    def command(self) -> str:
        """The equivalent command line, shell-quoted."""
        return shlex.join(["calibfit", self.verb, *self.argv])


def as_list(v: Value | None) -> list[str]:
    """A recipe's path or list of paths as a list."""
    return [] if v is None else [v] if isinstance(v, str) else [str(x) for x in v]


def _synth_step(r: Recipe, name: str, t: Mapping[str, Value]) -> Step:
    spec = SynthSpec(scenario=str(t["scenario"]), seed=int(t.get("seed", 0)),
                     unit_seed=None if "unit_seed" not in t else int(t["unit_seed"]),
                     csv=bool(t.get("csv", False)),
                     options={k: v for k, v in t.items() if k not in SYNTH_KEYS})
    out = str(r.resolve(str(t["output"])))
    argv = ["-o", out, f"--scenario={spec.scenario}"]
    argv += [f"--seed={spec.seed}"] if "seed" in t else []
    argv += [f"--unit-seed={spec.unit_seed}"] if "unit_seed" in t else []
    argv += ["--csv"] if spec.csv else []
    for key, value in spec.options.items():
        argv += ["--set", f"{key}={json.dumps(value)}"]
    return Step(f"synth.{name}", "synth", tuple(argv), spec, output=out)


def _report_also(r: Recipe, which: str) -> str:
    """A file of ``outputs.report_also``: ``"accel"`` (``model.accel_out``), ``"mag"``
    (``magnetometer.coefficients``) or a path."""
    if which == "mag":
        mag = mag_coefficients(r)
        if mag is None:
            raise RecipeError("'mag' names magnetometer.coefficients, and this recipe has no "
                              "[magnetometer] section", file=r.where, field="outputs.report_also")
        return mag
    if which != "accel":
        return str(r.resolve(which))
    accel_out = r.section("model").get("accel_out")
    if accel_out is None:
        raise RecipeError("'accel' names model.accel_out, which this recipe does not set",
                          file=r.where, field="outputs.report_also")
    return str(r.resolve(str(accel_out)))


def _coefficients(r: Recipe) -> str:
    return str(r.resolve(str(r.section("outputs")["coefficients"])))


def _fit_step(r: Recipe, inputs: Sequence[str]) -> Step:
    given = given_values(FitOptions, r)
    out = _coefficients(r)
    argv = (*inputs, "-o", out, "--quiet", *argv_of(FitOptions, given))
    options = options_of(FitOptions, {**fit_defaults(r), **given}, r)
    return Step("fit", "fit", argv, options, tuple(inputs), out)


def _validate_step(r: Recipe, heldout: Sequence[str]) -> Step:
    given = given_values(ValidateOptions, r)
    argv = (_coefficients(r), *heldout, *argv_of(ValidateOptions, given))
    return Step("validate", "validate", argv, options_of(ValidateOptions, given, r),
                tuple(heldout))


def _export_source(r: Recipe, i: int, e: Mapping[str, Value]) -> str:
    """The coefficient file an export reads: the fit's, (``coefficients = "accel"``) the
    accelerometer file a hand-tumble gyroscope fit also wrote (``model.accel_out``), or
    (``"mag"``) the magnetometer's (``[magnetometer]``)."""
    which = e.get("coefficients", "fit")
    if which == "fit":
        return _coefficients(r)
    accel_out = r.section("model").get("accel_out")
    mag = mag_coefficients(r)
    if which == "mag" and mag is not None:
        return mag
    if which != "accel" or accel_out is None:
        raise RecipeError("must be 'fit' (default), 'accel' (with model.accel_out) or 'mag' "
                          "(with [magnetometer])", file=r.where,
                          field=f"outputs.exports[{i}].coefficients")
    return str(r.resolve(str(accel_out)))


def _mag_steps(r: Recipe, inputs: Sequence[str], heldout: Sequence[str]
               ) -> tuple[list[Step], list[Step], list[Step]]:
    """The magnetometer's (fit, validate, report) steps, each a list of zero or one step."""
    out = mag_coefficients(r)
    if out is None:
        return [], [], []
    values = mag_fit_values(r)
    options = options_of(FitOptions, {**values, "progress": False}, r)
    shown = {k: v for k, v in values.items() if k != "thermal.samples" or v is None}
    argv = (*inputs, "-o", out, "--quiet", *argv_of(FitOptions, shown))
    fit = [Step(f"fit.{MAG}", "fit", argv, options, tuple(inputs), out)]
    val = []
    if heldout:
        given = given_values(ValidateOptions, r)
        val = [Step(f"validate.{MAG}", "validate",
                    (out, *heldout, *argv_of(ValidateOptions, given)),
                    options_of(ValidateOptions, given, r), tuple(heldout))]
    report = mag_report(r)
    rep = [] if report is None else [Step(f"report.{MAG}", "report", (out, "-o", report),
                                          output=report)]
    return fit, val, rep


def _export_step(r: Recipe, i: int, e: Mapping[str, Value]) -> Step:
    given = export_values(r, i, e)
    opts = options_of(ExportOptions, given, r, export_key(i))
    out = str(r.resolve(str(e["path"])))
    src = _export_source(r, i, e)
    argv = (src, "-o", out, f"--format={e['format']}", *argv_of(ExportOptions, given))
    return Step(f"export[{i}]", "export", argv, ExportSpec(str(e["format"]), opts),
                inputs=(src,), output=out)


def plan(recipe: Recipe, *, synth: bool = True,
         inputs: Sequence[str] | None = None,
         heldout: Sequence[str] | None = None) -> tuple[Step, ...]:
    """The steps a recipe runs, in order, each with its options and equivalent command.

    Parameters
    ----------
    recipe : Recipe
    synth : bool
        Include the ``[synth]`` steps.
    inputs, heldout : sequence of str, optional
        Resolved input files; default: the recipe's patterns, resolved
        against its folder but not expanded (for a dry run).

    Returns
    -------
    tuple of Step

    Raises
    ------
    RecipeError
        An option value refused, naming its recipe key.
    """
    ins = recipe.section("inputs")
    fit_in = list(inputs) if inputs is not None else [
        str(recipe.resolve(p)) for p in as_list(ins.get("fit"))]
    held = list(heldout) if heldout is not None else [
        str(recipe.resolve(p)) for p in as_list(ins.get("heldout"))]
    steps: list[Step] = []
    if synth:
        steps += [_synth_step(recipe, n, t) for n, t in recipe.section("synth").items()]
    steps.append(_fit_step(recipe, fit_in))
    mag_fit, mag_validate, mag_rep = _mag_steps(recipe, fit_in, held)
    steps += mag_fit
    if held:
        steps.append(_validate_step(recipe, held))
    steps += mag_validate
    outs = recipe.section("outputs")
    steps += [_export_step(recipe, i, e) for i, e in enumerate(outs.get("exports", []))]
    if "report" in outs:
        coeffs, report = _coefficients(recipe), str(recipe.resolve(str(outs["report"])))
        also = [_report_also(recipe, x) for x in as_list(outs.get("report_also"))]
        argv = (coeffs, *(a for x in also for a in ("--also", x)), "-o", report)
        steps.append(Step("report", "report", argv, inputs=tuple(also), output=report))
    return (*steps, *mag_rep)
