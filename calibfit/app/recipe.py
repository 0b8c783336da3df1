"""Recipes: one calibration procedure declared in a TOML file, run by ``calibfit run``.

A recipe names its inputs, the metadata the lab knows better than the files,
the fit's options, what to hold out, the acceptance limits and the outputs::

    [inputs]
    fit = ["data/plateau*.h5"]          # paths and globs, relative to the recipe
    heldout = ["data/check.h5"]
    [metadata]
    latitude_deg = 48.14                # applied in memory, never to the files
    [mcmc]
    seed = 1
    [outputs]
    coefficients = "out/unit.json"

The schema (:data:`SCHEMA`) is checked in full before anything runs: an
unknown section or key, or a value of the wrong type, is a
:class:`RecipeError` naming ``section.key`` with the expected and the actual
type. Each step then goes through the verbs' own option parsers
(:mod:`calibfit.cli.commands`), so an option is validated in one place whether it
comes from the command line or from a recipe:

- ``synth`` and ``export`` (no recordings involved) are run as the verbs
  themselves: their argv is built and given to the verb's parser and ``run``;
- ``fit``, ``validate`` and ``report`` parse their argv with the verb's
  parser too (:func:`calibfit.cli.commands.fit.build_options` turns it into
  :class:`~calibfit.app.pipeline.FitOptions`), then call the library functions
  the verbs call (:func:`calibfit.app.pipeline.fit_recordings`,
  :func:`calibfit.checks.validate.validate_recordings`,
  :func:`calibfit.outputs.report.write_report`) on recordings whose metadata the
  recipe overrode in memory (``dataclasses.replace``).

The coefficient file's ``provenance["recipe"]`` holds the recipe's path, text,
SHA-256 and any ``--set`` overrides. See ``docs/recipes.md``.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import io
import json
import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from calibfit.core.errors import CalibfitError

__all__ = [
    "RECIPE_VERSION",
    "SCHEMA",
    "Recipe",
    "RecipeError",
    "RunResult",
    "Step",
    "apply_metadata",
    "check_recipe",
    "load_recipe",
    "parse_recipe",
    "plan",
    "run_recipe",
]

#: The newest recipe format this calibfit reads (``recipe_version``).
RECIPE_VERSION = 1


class RecipeError(CalibfitError):
    """A recipe is malformed: unknown key, wrong type, bad value, missing input."""


# ----------------------------------------------------------------------------- schema
def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _array(pred: Callable[[Any], bool], n: int | None = None) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, list) and (n is None or len(v) == n) and all(map(pred, v))


#: Value kinds: name used in messages → check.
KINDS: dict[str, Callable[[Any], bool]] = {
    "string": lambda v: isinstance(v, str),
    "integer": _int,
    "number": _num,
    "boolean": lambda v: isinstance(v, bool),
    "false": lambda v: v is False,
    "table": lambda v: isinstance(v, dict),
    "array of strings": _array(lambda x: isinstance(x, str)),
    "array of integers": _array(_int),
    "array of numbers": _array(_num),
    "array of 2 numbers": _array(_num, 2),
    "array of 3 numbers": _array(_num, 3),
    "array of tables": _array(lambda x: isinstance(x, dict)),
}

#: Every section and key of a recipe with the kinds it accepts ("" is the top level).
SCHEMA: dict[str, dict[str, tuple[str, ...]]] = {
    "": {"name": ("string",), "description": ("string",), "recipe_version": ("integer",)},
    "inputs": {"fit": ("string", "array of strings"), "heldout": ("string", "array of strings")},
    "metadata": {
        "sensor_id": ("string",), "raw_units": ("string",), "g_local": ("number",),
        "latitude_deg": ("number",), "height_m": ("number",),
        "B_D": ("number", "array of 3 numbers"), "scale_sign": ("number", "array of 3 numbers"),
        "full_scale": ("number",),
    },
    "windows": {"detect": ("boolean",), "trim_s": ("number",), "min_duration_s": ("number",),
                "detector": ("table",)},
    "model": {
        "orientation": ("string",), "thermal": ("boolean",), "order": ("string", "integer"),
        "estimate": ("string",), "bias_only": ("boolean",), "grouping": ("string",),
        "temperature_bin_c": ("number",), "plateau_gap_c": ("number",),
        "plateau_span_c": ("number",), "extra_scatter": ("boolean",),
        "drop_outliers": ("boolean",),
    },
    "mcmc": {"enabled": ("boolean",), "seed": ("integer",), "walkers": ("integer",),
             "max_steps": ("integer",), "samples": ("string", "false")},
    "holdout": {"every": ("integer",), "labels": ("array of integers",),
                "temperatures": ("array of numbers",), "tolerance_c": ("number",)},
    "acceptance": {"max_norm_mg": ("number",), "max_reference_mg": ("number",),
                   "noise_factor": ("number",), "temperature_tolerance_c": ("number",),
                   "strict": ("boolean",)},
    "outputs": {"coefficients": ("string",), "validation": ("string",), "report": ("string",),
                "exports": ("array of tables",)},
    "synth": {},  # tables of SYNTH_KEYS plus data_synth options, checked apart
}
#: Keys of one ``[[outputs.exports]]`` entry.
EXPORT_KEYS: dict[str, tuple[str, ...]] = {
    "format": ("string",), "path": ("string",), "nominal_scale": ("number",),
    "temperature_c": ("number",), "temperature_range_c": ("array of 2 numbers",),
    "instance": ("integer",), "device_id": ("integer",), "samples": ("string",),
}
#: Keys of one ``[synth.NAME]`` table besides the scenario options of data_synth.
SYNTH_KEYS: dict[str, tuple[str, ...]] = {
    "scenario": ("string",), "output": ("string",), "seed": ("integer",),
    "unit_seed": ("integer",), "csv": ("boolean",),
}
_REQUIRED = (("inputs", "fit"), ("outputs", "coefficients"))


def _type_name(v: Any) -> str:
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, int):
        return f"integer {v}"
    if isinstance(v, float):
        return f"number {v!r}"
    if isinstance(v, str):
        return f"string {v!r}"
    if isinstance(v, list):
        return f"array {json.dumps(v, default=str)[:60]}"
    if isinstance(v, dict):
        return "table"
    return f"{type(v).__name__} {v!s}"


def _check_value(value: Any, kinds: tuple[str, ...], key: str, path: object) -> None:
    if not any(KINDS[k](value) for k in kinds):
        raise RecipeError(f"expected {' or '.join(kinds)}, got {_type_name(value)}",
                          file=path, field=key)


def _check_table(table: Mapping[str, Any], spec: Mapping[str, tuple[str, ...]], prefix: str,
                 path: object) -> None:
    for key, value in table.items():
        name = f"{prefix}.{key}" if prefix else key
        if key not in spec:
            known = ", ".join(sorted(spec)) or "none"
            raise RecipeError(f"unknown key (known keys here: {known})", file=path, field=name)
        _check_value(value, spec[key], name, path)


def _check_synth(name: str, table: Any, path: object) -> None:
    prefix = f"synth.{name}"
    if not isinstance(table, dict):
        raise RecipeError(f"expected table, got {_type_name(table)}", file=path, field=prefix)
    from data_synth import OPTIONS, SCENARIOS

    for key, value in table.items():
        if key in SYNTH_KEYS:
            _check_value(value, SYNTH_KEYS[key], f"{prefix}.{key}", path)
        elif key not in OPTIONS:
            known = ", ".join([*SYNTH_KEYS, *sorted(OPTIONS)])
            raise RecipeError(f"unknown key: neither a synth key nor a data_synth option "
                              f"(known: {known})", file=path, field=f"{prefix}.{key}")
        else:
            default = OPTIONS[key][0]  # None: any type; make_scenario checks the value
            kinds = (("boolean",) if isinstance(default, bool) else ("number",) if _num(default)
                     else ("array of numbers",) if isinstance(default, tuple)
                     else ("string",) if isinstance(default, str) else ())
            if kinds:
                _check_value(value, kinds, f"{prefix}.{key}", path)
    for key in ("scenario", "output"):
        if key not in table:
            raise RecipeError("is required", file=path, field=f"{prefix}.{key}")
    if table["scenario"] not in SCENARIOS:
        raise RecipeError(f"unknown scenario {table['scenario']!r}; known: "
                          f"{', '.join(SCENARIOS)}", file=path, field=f"{prefix}.scenario")


def validate_schema(doc: Mapping[str, Any], path: object = None) -> None:
    """Check a parsed recipe against :data:`SCHEMA`; raise :class:`RecipeError` on the first fault.

    Parameters
    ----------
    doc : mapping
        The recipe as :func:`tomllib.loads` returns it.
    path : path, optional
        Named in messages.
    """
    top = {k: v for k, v in doc.items() if not isinstance(v, dict)}
    for key, value in doc.items():
        if isinstance(value, dict) and key not in SCHEMA:
            raise RecipeError(f"unknown section [{key}] (known sections: "
                              f"{', '.join(s for s in SCHEMA if s)})", file=path, field=key)
        if not isinstance(value, dict) and key and key in SCHEMA:
            raise RecipeError(f"expected table, got {_type_name(value)}", file=path, field=key)
    _check_table(top, SCHEMA[""], "", path)
    version = doc.get("recipe_version", RECIPE_VERSION)
    if version > RECIPE_VERSION or version < 1:
        raise RecipeError(f"recipe_version {version} is not one this calibfit reads "
                          f"(1 … {RECIPE_VERSION}); upgrade calibfit", file=path,
                          field="recipe_version")
    for section, spec in SCHEMA.items():
        if section and section != "synth" and section in doc:
            table = dict(doc[section])
            if section == "windows":
                table.pop("detector", None)
                _check_detector(doc[section].get("detector", {}), path)
            _check_table(table, spec, section, path)
    for section, key in _REQUIRED:
        if key not in doc.get(section, {}):
            raise RecipeError("is required", file=path, field=f"{section}.{key}")
    for i, entry in enumerate(doc.get("outputs", {}).get("exports", [])):
        _check_table(entry, EXPORT_KEYS, f"outputs.exports[{i}]", path)
        for key in ("format", "path"):
            if key not in entry:
                raise RecipeError("is required", file=path, field=f"outputs.exports[{i}].{key}")
    for name, table in doc.get("synth", {}).items():
        _check_synth(name, table, path)
    md = doc.get("metadata", {})
    if "height_m" in md and "latitude_deg" not in md:
        raise RecipeError("needs metadata.latitude_deg (the site is latitude and height)",
                          file=path, field="metadata.height_m")


def _check_detector(table: Any, path: object) -> None:
    import inspect

    from calibfit.windows.detect import analyse_static

    known = [p for p in inspect.signature(analyse_static).parameters
             if p not in ("rec", "window_options", "score")]
    for key in table:
        if key not in known:
            raise RecipeError(f"unknown detector option (known: {', '.join(known)})",
                              file=path, field=f"windows.detector.{key}")


# ----------------------------------------------------------------------------- the recipe
@dataclass(frozen=True)
class Recipe:
    """A parsed, schema-checked recipe.

    Attributes
    ----------
    path : Path
        The recipe file ('' for a recipe given as text).
    base_dir : Path
        Relative paths (inputs, synth outputs, outputs) resolve against this
        folder: the recipe's own unless told otherwise.
    text : str
        The file's text, as recorded in the coefficient file.
    sha256 : str
        SHA-256 of ``text`` (UTF-8).
    data : dict
        The recipe's tables after the overrides.
    overrides : tuple of str
        ``KEY=VALUE`` overrides applied on top of the file (``--set``).
    """

    path: Path
    base_dir: Path
    text: str
    sha256: str
    data: dict[str, Any]
    overrides: tuple[str, ...] = ()

    def section(self, name: str) -> dict[str, Any]:
        """One section (an empty dict when absent)."""
        return dict(self.data.get(name, {}))

    def resolve(self, p: str) -> Path:
        """A recipe path: absolute as given, else relative to :attr:`base_dir`."""
        q = Path(os.path.expanduser(p))
        return q if q.is_absolute() else self.base_dir / q

    def provenance(self) -> dict[str, Any]:
        """What the coefficient file records as ``provenance["recipe"]``."""
        return {"path": str(self.path), "sha256": self.sha256, "text": self.text,
                "overrides": list(self.overrides)}


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _apply_override(doc: dict[str, Any], item: str, path: object) -> None:
    if "=" not in item:
        raise RecipeError(f"override must be SECTION.KEY=VALUE, got {item!r}", file=path,
                          field="--set")
    key, value = item.split("=", 1)
    parts = [p.strip() for p in key.strip().split(".")]
    if not all(parts) or len(parts) < 1:
        raise RecipeError(f"bad key {key!r}", file=path, field="--set")
    node = doc
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise RecipeError(f"{p} is not a table", file=path, field=f"--set {key}")
    node[parts[-1]] = _parse_value(value.strip())


def parse_recipe(text: str, *, path: str | os.PathLike[str] = "",
                 base_dir: str | os.PathLike[str] | None = None,
                 overrides: Sequence[str] = ()) -> Recipe:
    """Parse and check a recipe given as TOML text.

    Parameters
    ----------
    text : str
    path : path, optional
        Where it came from (messages, provenance).
    base_dir : path, optional
        Folder relative paths resolve against (default: the recipe's folder,
        or the current folder for text without a path).
    overrides : sequence of str
        ``SECTION.KEY=VALUE`` (VALUE a TOML value; bare text is a string),
        applied before the check.

    Returns
    -------
    Recipe

    Raises
    ------
    RecipeError
    """
    where = path or None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RecipeError(f"not valid TOML: {exc}", file=where) from None
    for item in overrides:
        _apply_override(doc, item, where)
    validate_schema(doc, where)
    base = Path(base_dir) if base_dir is not None else (Path(path).parent if path else Path())
    return Recipe(path=Path(path), base_dir=base, text=text,
                  sha256=hashlib.sha256(text.encode()).hexdigest(), data=doc,
                  overrides=tuple(overrides))


def load_recipe(path: str | os.PathLike[str], *, base_dir: str | os.PathLike[str] | None = None,
                overrides: Sequence[str] = ()) -> Recipe:
    """Read, parse and check a recipe file (see :func:`parse_recipe`).

    Raises
    ------
    RecipeError
        The file is missing, not UTF-8, not TOML, or breaks the schema.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RecipeError("no such recipe file", file=p) from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise RecipeError(f"cannot read the recipe: {exc.__class__.__name__}", file=p) from None
    return parse_recipe(text, path=p, base_dir=base_dir, overrides=overrides)


# ----------------------------------------------------------------------------- steps
@dataclass(frozen=True)
class Step:
    """One step of a recipe: a verb and the argv its parser is given.

    Attributes
    ----------
    name : str
        ``synth.NAME``, ``fit``, ``validate``, ``export[i]``, ``report``.
    verb : str
    argv : tuple of str
        Arguments of the verb (the equivalent ``calibfit`` command line; for
        ``fit``/``validate``/``report`` the recipe's metadata overrides are
        applied to the recordings in memory on top of it).
    keys : tuple of (str, str)
        Recipe key → command-line flag, to name the key in a parser's error.
    """

    name: str
    verb: str
    argv: tuple[str, ...]
    keys: tuple[tuple[str, str], ...] = ()

    def command(self) -> str:
        """The equivalent command line, shell-quoted."""
        import shlex

        return shlex.join(["calibfit", self.verb, *self.argv])


def _flags(pairs: list[tuple[str, str, Any]]) -> tuple[list[str], list[tuple[str, str]]]:
    argv: list[str] = []
    keys: list[tuple[str, str]] = []
    for key, flag, value in pairs:
        keys.append((key, flag))
        if value is True:
            argv.append(flag)
        elif isinstance(value, list | tuple):
            argv += [flag, *map(str, value)]
        else:
            argv.append(f"{flag}={value}")
    return argv, keys


def _csv(values: Sequence[Any]) -> str:
    return ",".join(str(v) for v in values)


def _window_pairs(r: Recipe) -> list[tuple[str, str, Any]]:
    w = r.section("windows")
    pairs = []
    if w.get("detect"):
        pairs.append(("windows.detect", "--detect", True))
    if "trim_s" in w:
        pairs.append(("windows.trim_s", "--trim", w["trim_s"]))
    if "min_duration_s" in w:
        pairs.append(("windows.min_duration_s", "--min-duration", w["min_duration_s"]))
    return pairs


def _fit_step(r: Recipe, inputs: Sequence[str]) -> Step:
    m, mc, h = r.section("model"), r.section("mcmc"), r.section("holdout")
    pairs = _window_pairs(r)
    simple = {"orientation": "--orientation", "order": "--order", "estimate": "--estimate",
              "grouping": "--grouping", "temperature_bin_c": "--temperature-bin",
              "plateau_gap_c": "--plateau-gap", "plateau_span_c": "--plateau-span"}
    for key, flag in simple.items():
        if key in m:
            pairs.append((f"model.{key}", flag, m[key]))
    for key, flag, when in (("thermal", "--no-thermal", False), ("bias_only", "--bias-only", True),
                            ("extra_scatter", "--extra-scatter", True),
                            ("drop_outliers", "--no-drop-outliers", False)):
        if key in m and m[key] is when:
            pairs.append((f"model.{key}", flag, True))
    if mc.get("enabled") is False:
        pairs.append(("mcmc.enabled", "--no-mcmc", True))
    for key, flag in (("seed", "--seed"), ("walkers", "--walkers"), ("max_steps", "--max-steps")):
        if key in mc:
            pairs.append((f"mcmc.{key}", flag, mc[key]))
    if mc.get("samples") is False:
        pairs.append(("mcmc.samples", "--no-samples", True))
    elif "samples" in mc:
        pairs.append(("mcmc.samples", "--samples", str(r.resolve(mc["samples"]))))
    if "every" in h:
        pairs.append(("holdout.every", "--holdout-every", h["every"]))
    if "labels" in h:
        pairs.append(("holdout.labels", "--holdout-labels", _csv(h["labels"])))
    if "temperatures" in h:
        pairs.append(("holdout.temperatures", "--holdout-temperatures", _csv(h["temperatures"])))
    if "tolerance_c" in h:
        pairs.append(("holdout.tolerance_c", "--holdout-tolerance", h["tolerance_c"]))
    argv, keys = _flags(pairs)
    out = str(r.resolve(r.section("outputs")["coefficients"]))
    return Step("fit", "fit", (*inputs, "-o", out, "--quiet", *argv), tuple(keys))


def _validate_step(r: Recipe, heldout: Sequence[str]) -> Step:
    a = r.section("acceptance")
    pairs = _window_pairs(r)
    for key, flag in (("max_norm_mg", "--max-norm-mg"), ("max_reference_mg", "--max-reference-mg"),
                      ("noise_factor", "--noise-factor"),
                      ("temperature_tolerance_c", "--temperature-tolerance")):
        if key in a:
            pairs.append((f"acceptance.{key}", flag, a[key]))
    argv, keys = _flags(pairs)
    coeffs = str(r.resolve(r.section("outputs")["coefficients"]))
    return Step("validate", "validate", (coeffs, *heldout, *argv), tuple(keys))


def _export_step(r: Recipe, i: int, e: Mapping[str, Any]) -> Step:
    pre = f"outputs.exports[{i}]"
    pairs: list[tuple[str, str, Any]] = [(f"{pre}.format", "--format", e["format"])]
    for key, flag in (("nominal_scale", "--nominal-scale"), ("temperature_c", "--temperature"),
                      ("instance", "--instance"), ("device_id", "--device-id")):
        if key in e:
            pairs.append((f"{pre}.{key}", flag, e[key]))
    if "temperature_range_c" in e:
        pairs.append((f"{pre}.temperature_range_c", "--temperature-range",
                      e["temperature_range_c"]))
    if "samples" in e:
        pairs.append((f"{pre}.samples", "--samples", str(r.resolve(e["samples"]))))
    argv, keys = _flags(pairs)
    coeffs = str(r.resolve(r.section("outputs")["coefficients"]))
    return Step(f"export[{i}]", "export",
                (coeffs, "-o", str(r.resolve(e["path"])), *argv), tuple(keys))


def _synth_step(r: Recipe, name: str, t: Mapping[str, Any]) -> Step:
    pre = f"synth.{name}"
    pairs: list[tuple[str, str, Any]] = [(f"{pre}.scenario", "--scenario", t["scenario"])]
    for key, flag in (("seed", "--seed"), ("unit_seed", "--unit-seed")):
        if key in t:
            pairs.append((f"{pre}.{key}", flag, t[key]))
    if t.get("csv"):
        pairs.append((f"{pre}.csv", "--csv", True))
    argv, keys = _flags(pairs)
    for key, value in t.items():
        if key not in SYNTH_KEYS:
            argv += ["--set", f"{key}={json.dumps(value)}"]
            keys.append((f"{pre}.{key}", "--set"))
    return Step(pre, "synth", ("-o", str(r.resolve(t["output"])), *argv), tuple(keys))


def _as_list(v: str | list[str] | None) -> list[str]:
    return [] if v is None else [v] if isinstance(v, str) else list(v)


def plan(recipe: Recipe, *, synth: bool = True,
         inputs: Sequence[str] | None = None,
         heldout: Sequence[str] | None = None) -> tuple[Step, ...]:
    """The steps a recipe runs, in order, with each verb's argv.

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
    """
    ins = recipe.section("inputs")
    fit_in = list(inputs) if inputs is not None else [
        str(recipe.resolve(p)) for p in _as_list(ins.get("fit"))]
    held = list(heldout) if heldout is not None else [
        str(recipe.resolve(p)) for p in _as_list(ins.get("heldout"))]
    steps: list[Step] = []
    if synth:
        steps += [_synth_step(recipe, n, t) for n, t in recipe.section("synth").items()]
    steps.append(_fit_step(recipe, fit_in))
    if held:
        steps.append(_validate_step(recipe, held))
    outs = recipe.section("outputs")
    steps += [_export_step(recipe, i, e) for i, e in enumerate(outs.get("exports", []))]
    if "report" in outs:
        coeffs = str(recipe.resolve(outs["coefficients"]))
        steps.append(Step("report", "report", (coeffs, "-o", str(recipe.resolve(outs["report"])))))
    return tuple(steps)


_PARSERS: dict[str, Any] = {}


def _verb(verb: str) -> Any:
    import importlib

    try:
        return importlib.import_module(f"calibfit.cli.commands.{verb}")
    except ModuleNotFoundError as exc:
        if exc.name == f"calibfit.cli.commands.{verb}":
            raise RecipeError(f"this build of calibfit has no '{verb}' verb") from None
        raise


def parse_step(step: Step, path: object = None) -> Any:
    """Parse a step's argv with its verb's own parser; a bad option names the recipe key.

    Returns
    -------
    argparse.Namespace
    """
    if step.verb not in _PARSERS:
        from calibfit.cli import _Parser

        root = _Parser(prog="calibfit")
        _verb(step.verb).register(root.add_subparsers(dest="verb", parser_class=_Parser))
        _PARSERS[step.verb] = root
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return _PARSERS[step.verb].parse_args([step.verb, *step.argv])
    except SystemExit:
        msg = err.getvalue().strip().replace(f"calibfit: error: calibfit {step.verb}: ", "")
        msg = re.sub(r" \(see calibfit \w+ --help\)$", "", msg)
        key = next((k for k, f in step.keys if re.search(rf"{re.escape(f)}\b", msg)), step.name)
        raise RecipeError(f"{msg} (step {step.name}: calibfit {step.verb})", file=path,
                          field=key) from None


# ----------------------------------------------------------------------------- metadata
def apply_metadata(recordings: Sequence[Any], metadata: Mapping[str, Any],
                   path: object = None) -> tuple[Any, ...]:
    """The recordings with the recipe's ``[metadata]`` overrides (in memory only).

    ``g_local`` wins over the site (``latitude_deg``, ``height_m``), and both
    win over the files' own values. The overridden keys are listed in each
    recording's ``attrs["recipe_overrides"]``.

    Parameters
    ----------
    recordings : sequence of Recording
    metadata : mapping
        The ``[metadata]`` section.
    path : path, optional
        The recipe, for messages.

    Returns
    -------
    tuple of Recording

    Raises
    ------
    RecipeError
        A value the Recording refuses (e.g. ``g_local`` outside 9.7 … 9.9).
    """
    from calibfit.core.errors import RecordingError
    from calibfit.core.recording import resolve_g_local

    if not metadata:
        return tuple(recordings)
    change: dict[str, Any] = {}
    for key, attr in (("sensor_id", "sensor_id"), ("raw_units", "raw_units"), ("B_D", "b_d"),
                      ("scale_sign", "scale_sign"), ("full_scale", "full_scale")):
        if key in metadata:
            change[attr] = metadata[key]
    if "g_local" in metadata or "latitude_deg" in metadata:
        try:
            change["g_local"] = resolve_g_local(metadata.get("g_local"),
                                                metadata.get("latitude_deg"),
                                                metadata.get("height_m"))
        except (ValueError, CalibfitError) as exc:
            raise RecipeError(str(exc), file=path, field="metadata.latitude_deg") from None
    out = []
    for rec in recordings:
        attrs = {**rec.attrs, "recipe_overrides": sorted(metadata)}
        for key in ("latitude_deg", "height_m"):
            if key in metadata:
                attrs[key] = metadata[key]
        try:
            out.append(replace(rec, **change, attrs=attrs))
        except RecordingError as exc:
            fld = "B_D" if exc.field == "b_d" else exc.field
            raise RecipeError(f"{exc.reason} (applied to {rec.label})", file=path,
                              field=f"metadata.{fld}") from None
    return tuple(out)


def _expand(r: Recipe, key: str) -> list[str]:
    out: list[str] = []
    for i, pattern in enumerate(_as_list(r.section("inputs").get(key))):
        p = str(r.resolve(pattern))
        hits = sorted(glob.glob(p, recursive=True)) if glob.has_magic(p) else (
            [p] if Path(p).exists() else [])
        if not hits:
            what = "matches no file" if glob.has_magic(p) else "no such file"
            raise RecipeError(f"{pattern!r} {what} (looked in {r.base_dir or '.'})",
                              file=r.path or None, field=f"inputs.{key}[{i}]")
        out += [h for h in hits if h not in out]
    return out


# ----------------------------------------------------------------------------- running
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
    """

    recipe: Recipe
    steps: tuple[Step, ...]
    calibration: Any
    validation: Any = None
    holdout: Any = None
    written: tuple[Path, ...] = field(default=())
    passed: bool | None = None
    status: int = 0


def _window_options(r: Recipe, args: Any) -> Any:
    from calibfit.windows.static import WindowOptions

    det = r.section("windows").get("detector")
    return WindowOptions(trim_s=args.trim, min_duration_s=args.min_duration,
                         detect=True if args.detect else None, detector=dict(det or {}))


def _limits(args: Any) -> Any:
    from calibfit.checks.validate import AcceptanceLimits

    return AcceptanceLimits(max_norm_mg=args.max_norm_mg, max_reference_mg=args.max_reference_mg,
                            noise_factor=args.noise_factor)


def _limit_args(r: Recipe) -> Any:
    step = _validate_step(r, ["-"])
    return parse_step(step, r.path or None)


def check_recipe(recipe: Recipe, *, synth: bool = True) -> tuple[Step, ...]:
    """Check every step's options through its verb's parser; run nothing, write nothing.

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
    from calibfit.outputs.export import format_module

    where = recipe.path if str(recipe.path) not in ("", ".") else None
    steps = plan(recipe, synth=synth)
    for s in steps:
        args = parse_step(s, where)
        if s.verb == "export":
            try:
                format_module(args.format)
            except CalibfitError as exc:
                key = "outputs.exports" + s.name.removeprefix("export") + ".format"
                raise RecipeError(exc.reason, file=where, field=key) from None
        elif s.verb == "fit":
            _check_fit_options(s, where)
    return steps


def _check_fit_options(step: Step, where: object) -> None:
    """Turn the fit's argv into FitOptions once (thermal, holdout rules); nothing is written."""
    from calibfit.cli.commands import fit as fit_cmd

    probe = replace(step, argv=(*step.argv, "--no-samples"))  # no folder check yet
    try:
        fit_cmd.build_options(parse_step(probe, where))
    except CalibfitError as exc:
        flag = str(exc.field or "")
        key = next((k for k, f in step.keys if f == flag or f.lstrip("-").replace("-", "_")
                    in flag), "fit")
        raise RecipeError(f"{exc.reason} (step fit: calibfit fit {flag})".replace(" )", ")"),
                          file=where, field=key) from None


def _fit(r: Recipe, step: Step, recs: Sequence[Any], files: Sequence[str],
         echo: Callable[[str], None]) -> tuple[Any, Any]:
    from calibfit.app.pipeline import file_sha256, fit_recordings
    from calibfit.cli.commands import fit as fit_cmd
    from calibfit.cli.commands._common import check_output_path
    from calibfit.io.coefficients import write_coefficients

    args = parse_step(step, r.path or None)
    out = check_output_path(args.output, list(files))
    options = fit_cmd.build_options(args)
    det = r.section("windows").get("detector")
    if det:
        options = replace(options, windows=replace(options.windows, detector=dict(det)))
    prov = {"inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in files],
            "recipe": {**r.provenance(), "metadata": r.section("metadata")}}
    cal = fit_recordings(recs, options, provenance=prov)
    write_coefficients(cal, out)
    echo(fit_cmd.summary(cal, str(out)))
    return cal, options


def _holdout_check(cal: Any, recs: Sequence[Any], options: Any, limits: Any) -> Any:
    """The windows ``fit`` held out, validated against the recipe's limits."""
    from calibfit.app.pipeline import collect_windows
    from calibfit.checks.holdout import split_windows
    from calibfit.checks.validate import validate_windows

    if options.holdout is None:
        return None
    _, held = split_windows(collect_windows(recs, options.windows), options.holdout)
    return validate_windows(cal, held, recordings=recs, limits=limits,
                            temperature_tolerance_c=options.holdout.tolerance_c)


def _validation_json(result: Any, holdout: Any, cal: Any, coeffs: str) -> str:
    from calibfit.io.coefficients import jsonable

    doc: dict[str, Any] = {"coefficients": {
        "path": coeffs, "sensor_id": cal.sensor_id, "frame": cal.frame,
        "valid_temperature_c": None if cal.valid_temperature_c is None
        else list(cal.valid_temperature_c)}}
    if result is not None:
        doc.update(result.to_dict())
    if holdout is not None:
        doc["holdout"] = holdout.to_dict()
    return json.dumps(jsonable(doc), indent=2, allow_nan=False) + "\n"


def run_recipe(recipe: Recipe, *, synth: bool = True,
               echo: Callable[[str], None] | None = print) -> RunResult:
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
    from calibfit.io.readers import read_recordings

    say: Callable[[str], None] = echo or (lambda s: None)
    where = recipe.path if str(recipe.path) not in ("", ".") else None
    steps = check_recipe(recipe, synth=synth)
    has_held = bool(recipe.section("inputs").get("heldout")) or bool(recipe.section("holdout"))
    limit_args = _limit_args(recipe) if has_held else None
    outs = recipe.section("outputs")
    targets = [recipe.resolve(t["output"]) for t in recipe.section("synth").values()] if synth \
        else []
    targets += [recipe.resolve(outs["coefficients"])]
    targets += [recipe.resolve(outs[k]) for k in ("validation", "report") if k in outs]
    targets += [recipe.resolve(e["path"]) for e in outs.get("exports", [])]
    mc = recipe.section("mcmc")
    if isinstance(mc.get("samples"), str):
        targets.append(recipe.resolve(mc["samples"]))
    if not (synth and recipe.section("synth")):
        # inputs that no synth step makes must exist before any folder is created,
        # so a refused recipe leaves nothing behind
        _expand(recipe, "fit")
        if recipe.section("inputs").get("heldout"):
            _expand(recipe, "heldout")
    for t in targets:  # outputs' folders are created; inputs' are not
        t.parent.mkdir(parents=True, exist_ok=True)

    written: list[Path] = []
    done: list[Step] = []
    md = recipe.section("metadata")
    for s in steps:
        if s.verb == "synth":
            say(f"calibfit run: {s.name}: {s.command()}")
            args = parse_step(s, where)
            args.func(args)
            written.append(Path(args.output))
            done.append(s)
    files = _expand(recipe, "fit")
    held_files = _expand(recipe, "heldout") if recipe.section("inputs").get("heldout") else []
    steps = plan(recipe, synth=False, inputs=files, heldout=held_files)
    fit_step = steps[0]
    say(f"calibfit run: fit: {fit_step.command()}"
        + (f"  (metadata overrides: {', '.join(md)})" if md else ""))
    recs = apply_metadata(read_recordings(files), md, where)
    cal, options = _fit(recipe, fit_step, recs, files, say)
    coeffs = str(recipe.resolve(outs["coefficients"]))
    written.append(Path(coeffs))
    if cal.fit.get("samples_file"):
        mc_samples = recipe.section("mcmc").get("samples")
        written.append(recipe.resolve(mc_samples) if isinstance(mc_samples, str)
                       else Path(coeffs).parent / cal.fit["samples_file"])
    done.append(fit_step)

    validation = held_recs = None
    checks: list[bool] = []
    limits = _limits(limit_args) if limit_args is not None else None
    holdout = _holdout_check(cal, recs, options, limits) if limits is not None else None
    if holdout is not None:
        from calibfit.checks.validate import format_validation

        say(f"calibfit run: holdout: {len(holdout.windows)} window(s) held out of the fit")
        say(format_validation(holdout))
        checks.append(holdout.passed)
    for s in steps[1:]:
        if s.verb == "validate":
            from calibfit.checks.validate import format_validation, validate_recordings

            say(f"calibfit run: validate: {s.command()}")
            args = parse_step(s, where)
            held_recs = apply_metadata(read_recordings(held_files), md, where)
            validation = validate_recordings(
                cal, held_recs, window_options=_window_options(recipe, args),
                limits=_limits(args), coeffs_file=coeffs,
                temperature_tolerance_c=args.temperature_tolerance)
            say(format_validation(validation))
            checks.append(validation.passed)
        elif s.verb == "export":
            say(f"calibfit run: {s.name}: {s.command()}")
            args = parse_step(s, where)
            args.func(args)
            written.append(Path(args.output))
        elif s.verb == "report":
            from calibfit.cli.commands._common import check_output_path
            from calibfit.outputs.report import write_report

            say(f"calibfit run: report: {s.command()}")
            args = parse_step(s, where)
            out = check_output_path(args.output, [coeffs, *files, *held_files])
            write_report(cal, out, coeffs_path=coeffs, recordings=recs,
                         heldout_recordings=held_recs or (), min_correl=args.min_correl,
                         corner=tuple(args.corner))
            written.append(out)
        done.append(s)
    if "validation" in outs and (validation is not None or holdout is not None):
        from calibfit.cli.commands._common import check_output_path
        from calibfit.io.atomic import atomic_write_text

        vpath = check_output_path(str(recipe.resolve(outs["validation"])), [coeffs])
        atomic_write_text(vpath, _validation_json(validation, holdout, cal, coeffs))
        written.append(vpath)
    passed = all(checks) if checks else None
    strict = recipe.section("acceptance").get("strict", True)
    status = 1 if passed is False and strict else 0
    verdict = {None: "no held-out check", True: "PASS", False: "FAIL"}[passed]
    say(f"calibfit run: done: {len(done)} step(s), {len(written)} file(s) written, "
        f"held-out check {verdict}")
    return RunResult(recipe=recipe, steps=tuple(done), calibration=cal, validation=validation,
                     holdout=holdout, written=tuple(written), passed=passed, status=status)
