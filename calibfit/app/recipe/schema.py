"""The recipe schema: every section and key with the TOML kinds it accepts.

The option keys (``[windows]``, ``[model]``, ``[mcmc]``, ``[holdout]``,
``[acceptance]``, ``[[outputs.exports]]``) come from the option table
(:mod:`calibfit.core.options`): each option field's recipe key and its
converter's kinds. The recipe's own keys (inputs, metadata, outputs, synth,
``acceptance.strict``) are listed here. :func:`validate_schema` checks a whole
document against it before anything runs.
"""

from __future__ import annotations

import inspect
import json
import math
from collections.abc import Callable, Mapping

from calibfit.core.errors import CalibfitError
from calibfit.core.options import ExportOptions, FitOptions, ValidateOptions, leaves
from calibfit.windows.detect import analyse_static
from data_synth import OPTIONS, SCENARIOS
from data_synth.imu_scenarios import IMU_SCENARIOS

__all__ = [
    "EXPORT_KEYS",
    "KINDS",
    "RECIPE_VERSION",
    "SCHEMA",
    "SYNTH_KEYS",
    "RecipeError",
    "type_name",
    "validate_schema",
]

#: The newest recipe format this calibfit reads (``recipe_version``).
RECIPE_VERSION = 1
#: TOML value of a recipe (what :func:`tomllib.loads` gives).
Value = str | int | float | bool | list | dict


class RecipeError(CalibfitError):
    """A recipe is malformed: unknown key, wrong type, bad value, missing input."""


def _num(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _array(pred: Callable[[object], bool], n: int | None = None) -> Callable[[object], bool]:
    return lambda v: isinstance(v, list) and (n is None or len(v) == n) and all(map(pred, v))


#: Value kinds: name used in messages → check.
KINDS: dict[str, Callable[[object], bool]] = {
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
    "array of [x, y, z]": _array(_array(_num, 3)),
}

#: The recipe's own sections and keys, in the order messages list them ("" is the top level).
_OWN: dict[str, dict[str, tuple[str, ...]]] = {
    "": {"name": ("string",), "description": ("string",), "recipe_version": ("integer",)},
    "inputs": {"fit": ("string", "array of strings"), "heldout": ("string", "array of strings")},
    "metadata": {
        "sensor_id": ("string",), "raw_units": ("string",), "g_local": ("number",),
        "latitude_deg": ("number",), "height_m": ("number",),
        "B_D": ("number", "array of 3 numbers"), "scale_sign": ("number", "array of 3 numbers"),
        "full_scale": ("number",),
    },
    "windows": {}, "model": {}, "mcmc": {}, "holdout": {}, "log": {},
    "acceptance": {"strict": ("boolean",)},
    "outputs": {"coefficients": ("string",), "validation": ("string",), "report": ("string",),
                "report_also": ("string", "array of strings"), "exports": ("array of tables",)},
    "magnetometer": {"coefficients": ("string",), "accel": ("string",), "report": ("string",)},
    "synth": {},  # tables of SYNTH_KEYS plus data_synth options, checked apart
    "procedure": {  # a planned procedure (calibfit plan -o): for the lab, checked for shape
        "orientation": ("string",), "rig": ("string",), "poses": ("array of [x, y, z]",),
        "hold_s": ("array of numbers",), "move_s": ("number",), "trim_s": ("number",),
        "plateaus_c": ("array of numbers",), "settle_s": ("number",),
        "chamber_rate_c_per_min": ("number",), "chamber_s": ("number",),
        "planned_with": ("string",), "predicted_std": ("table",),
    },
}
#: The section of one ``[[outputs.exports]]`` entry in option keys.
EXPORT_SECTION = "outputs.exports"


def _option_keys(*classes: type) -> dict[str, dict[str, tuple[str, ...]]]:
    """Section → key → kinds of every option field with a recipe key."""
    out: dict[str, dict[str, tuple[str, ...]]] = {}
    for cls in classes:
        for leaf in leaves(cls):
            if leaf.opt.key is not None:
                section, _, key = leaf.opt.key.rpartition(".")
                out.setdefault(section, {})[key] = leaf.opt.kinds
    return out


_OPTION_KEYS = _option_keys(FitOptions, ValidateOptions, ExportOptions)
#: Every section and key of a recipe with the kinds it accepts ("" is the top level).
SCHEMA: dict[str, dict[str, tuple[str, ...]]] = {
    section: {**own, **_OPTION_KEYS.get(section, {})} for section, own in _OWN.items()}
#: Keys of one ``[[outputs.exports]]`` entry.
EXPORT_KEYS: dict[str, tuple[str, ...]] = {
    "format": ("string",), "path": ("string",), "coefficients": ("string",),
    **_OPTION_KEYS[EXPORT_SECTION]}
#: Keys of one ``[synth.NAME]`` table besides the scenario options of data_synth.
SYNTH_KEYS: dict[str, tuple[str, ...]] = {
    "scenario": ("string",), "output": ("string",), "seed": ("integer",),
    "unit_seed": ("integer",), "csv": ("boolean",),
}
_REQUIRED = (("inputs", "fit"), ("outputs", "coefficients"))


def type_name(v: object) -> str:
    """A TOML value as recipe messages show it (``string 'many'``, ``number 1.5``)."""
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


def _check_value(value: object, kinds: tuple[str, ...], key: str, path: object) -> None:
    if not any(KINDS[k](value) for k in kinds):
        raise RecipeError(f"expected {' or '.join(kinds)}, got {type_name(value)}",
                          file=path, field=key)


def _check_table(table: Mapping[str, object], spec: Mapping[str, tuple[str, ...]], prefix: str,
                 path: object) -> None:
    for key, value in table.items():
        name = f"{prefix}.{key}" if prefix else key
        if key not in spec:
            known = ", ".join(sorted(spec)) or "none"
            raise RecipeError(f"unknown key (known keys here: {known})", file=path, field=name)
        _check_value(value, spec[key], name, path)


def _synth_kinds(default: object) -> tuple[str, ...]:
    """The kinds of a data_synth option, from its default (None: any; make_scenario checks)."""
    if isinstance(default, bool):
        return ("boolean",)
    if _num(default):
        return ("number",)
    if isinstance(default, tuple):
        return ("array of numbers",)
    return ("string",) if isinstance(default, str) else ()


def _check_synth(name: str, table: object, path: object) -> None:
    prefix = f"synth.{name}"
    if not isinstance(table, dict):
        raise RecipeError(f"expected table, got {type_name(table)}", file=path, field=prefix)
    for key, value in table.items():
        if key in SYNTH_KEYS:
            _check_value(value, SYNTH_KEYS[key], f"{prefix}.{key}", path)
        elif table.get("scenario") in IMU_SCENARIOS:
            continue  # the IMU scenarios check their own options when they run
        elif key not in OPTIONS:
            known = ", ".join([*SYNTH_KEYS, *sorted(OPTIONS)])
            raise RecipeError(f"unknown key: neither a synth key nor a data_synth option "
                              f"(known: {known})", file=path, field=f"{prefix}.{key}")
        elif kinds := _synth_kinds(OPTIONS[key][0]):
            _check_value(value, kinds, f"{prefix}.{key}", path)
    for key in ("scenario", "output"):
        if key not in table:
            raise RecipeError("is required", file=path, field=f"{prefix}.{key}")
    if table["scenario"] not in SCENARIOS and table["scenario"] not in IMU_SCENARIOS:
        raise RecipeError(f"unknown scenario {table['scenario']!r}; known: "
                          f"{', '.join([*SCENARIOS, *IMU_SCENARIOS])}", file=path,
                          field=f"{prefix}.scenario")


def _check_detector(table: Mapping[str, object], path: object) -> None:
    """``[windows.detector]``: the arguments of :func:`calibfit.windows.detect.analyse_static`."""
    known = [p for p in inspect.signature(analyse_static).parameters
             if p not in ("rec", "window_options", "score")]
    for key in table:
        if key not in known:
            raise RecipeError(f"unknown detector option (known: {', '.join(known)})",
                              file=path, field=f"windows.detector.{key}")


def _check_sections(doc: Mapping[str, Value], path: object) -> None:
    for key, value in doc.items():
        if isinstance(value, dict) and key not in SCHEMA:
            raise RecipeError(f"unknown section [{key}] (known sections: "
                              f"{', '.join(s for s in SCHEMA if s)})", file=path, field=key)
        if not isinstance(value, dict) and key and key in SCHEMA:
            raise RecipeError(f"expected table, got {type_name(value)}", file=path, field=key)
    _check_table({k: v for k, v in doc.items() if not isinstance(v, dict)}, SCHEMA[""], "", path)
    version = doc.get("recipe_version", RECIPE_VERSION)
    if version > RECIPE_VERSION or version < 1:
        raise RecipeError(f"recipe_version {version} is not one this calibfit reads "
                          f"(1 … {RECIPE_VERSION}); upgrade calibfit", file=path,
                          field="recipe_version")
    for section, spec in SCHEMA.items():
        if section and section != "synth" and section in doc:
            table = dict(doc[section])
            if section == "windows":
                detector = table.pop("detector", {})
                _check_value(detector, spec["detector"], "windows.detector", path)
                _check_detector(detector, path)
            _check_table(table, spec, section, path)


def _check_procedure(proc: Mapping[str, Value], path: object) -> None:
    """``[procedure]``: unit reference vectors, one positive hold per pose."""
    poses, holds = proc.get("poses"), proc.get("hold_s")
    for i, v in enumerate(poses or []):
        if abs(math.hypot(*v) - 1.0) > 1e-3:
            raise RecipeError(f"a reference must be a unit vector (in g), got {v}", file=path,
                              field=f"procedure.poses[{i}]")
    if holds is not None and (poses is None or len(holds) != len(poses)
                              or not all(h > 0 for h in holds)):
        raise RecipeError("needs one positive hold per pose of procedure.poses", file=path,
                          field="procedure.hold_s")


def validate_schema(doc: Mapping[str, Value], path: object = None) -> None:
    """Check a parsed recipe against :data:`SCHEMA`; raise :class:`RecipeError` on the first fault.

    Parameters
    ----------
    doc : mapping
        The recipe as :func:`tomllib.loads` returns it.
    path : path, optional
        Named in messages.
    """
    _check_sections(doc, path)
    for section, key in _REQUIRED:
        if key not in doc.get(section, {}):
            raise RecipeError("is required", file=path, field=f"{section}.{key}")
    if "magnetometer" in doc and "coefficients" not in doc["magnetometer"]:
        raise RecipeError("is required", file=path, field="magnetometer.coefficients")
    for i, entry in enumerate(doc.get("outputs", {}).get("exports", [])):
        _check_table(entry, EXPORT_KEYS, f"outputs.exports[{i}]", path)
        for key in ("format", "path"):
            if key not in entry:
                raise RecipeError("is required", file=path, field=f"outputs.exports[{i}].{key}")
    for name, table in doc.get("synth", {}).items():
        _check_synth(name, table, path)
    _check_procedure(doc.get("procedure", {}), path)
    md = doc.get("metadata", {})
    if "height_m" in md and "latitude_deg" not in md:
        raise RecipeError("needs metadata.latitude_deg (the site is latitude and height)",
                          file=path, field="metadata.height_m")
