"""The option table: one declaration per option, from which the command line and recipes come.

Every option field of :mod:`calibfit.core.options` carries its flag, recipe
key, converter and help text (:mod:`calibfit.core.options.table`). These tests
prove the generated parts agree with it and with each other: each verb's
parser has exactly the table's flags and help texts, the recipe schema exactly
its keys and kinds, every recipe key builds the same option object as the
command line the recipe prints for it, and a new option declared once (a toy
class) appears everywhere without another edit.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from calibfit.app.recipe import EXPORT_KEYS, KINDS, SCHEMA, RecipeError, parse_recipe, plan
from calibfit.app.recipe.document import Recipe
from calibfit.app.recipe.options import options_of, recipe_values
from calibfit.app.recipe.schema import _option_keys
from calibfit.cli import VERBS, build_parser
from calibfit.cli.commands import fit as fit_cmd
from calibfit.cli.options import add_options, options_from_args
from calibfit.core import model
from calibfit.core.options import (
    REFERENCE_TEMPERATURE_C,
    ExportOptions,
    FitOptions,
    HoldoutSpec,
    InspectOptions,
    LogOptions,
    MCMCOptions,
    NoiseOptions,
    ThermalOptions,
    ValidateOptions,
    as_record,
    leaves,
)
from calibfit.core.options.planning import PlanOptions
from calibfit.core.options.table import (
    Choice,
    Labels,
    Leaf,
    Number,
    Numbers,
    Pair,
    Switch,
    Table,
    Text,
    Whole,
    argv_of,
    opt,
)
from calibfit.core.options.values import positive

#: The option class behind each verb's generated arguments.
VERB_OPTIONS = {"fit": FitOptions, "validate": ValidateOptions, "export": ExportOptions,
                "batch": FitOptions, "inspect": InspectOptions, "apply": LogOptions,
                "noise": NoiseOptions, "plan": PlanOptions}
#: Each verb's own arguments (positional inputs, outputs, presentation), not options.
VERB_OWN = {
    "fit": {"-h", "-o", "--quiet"},
    "validate": {"-h", "--json", "--strict", "--windows", "--attitude", "--drift-times",
                 "--nominal", "--as-logged", "--params"},
    "export": {"-h", "-o", "--format"},
    "inspect": {"-h", "--json", "--params", "--strict"},
    "apply": {"-h", "-o", "--also"},
    "noise": {"-h", "-o", "--json", "--plot"},
    "plan": {"-h", "-o", "--json"},
    "batch": {"-h", "-o", "--quiet", "--scheduler", "--workers", "--force", "--no-report",
              "--outlier-z"},
}
#: Help texts batch rewords (its -o is a folder, its seed a batch seed).
BATCH_RETITLED = {"--samples", "--no-samples", "--seed"}
CLASSES = (FitOptions, ValidateOptions, ExportOptions, MCMCOptions, InspectOptions, LogOptions,
           NoiseOptions, PlanOptions)


def _spelled(cls: type) -> list[Leaf]:
    return [leaf for leaf in leaves(cls) if leaf.opt.conv is not None]


# ----------------------------------------------------------------------------- the table
@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_every_option_has_a_flag_a_key_and_help(cls: type) -> None:
    flags, keys = [], []
    for leaf in leaves(cls):
        o = leaf.opt
        if o.conv is None:  # a library option: neither spelling
            assert o.flag is None and o.key is None, leaf.path
            continue
        assert o.key is not None and o.key.count(".") >= 1, leaf.path
        keys.append(o.key)
        if isinstance(o.conv, Table):  # a table: recipes only, the command line has none
            assert o.flag is None, leaf.path
            continue
        assert o.flag is not None and o.flag.startswith("--"), leaf.path
        assert o.help and o.help.format(default=leaf.default), leaf.path
        flags += [o.flag, *([o.off_flag] if o.off_flag else [])]
        assert set(o.kinds) <= set(KINDS), leaf.path
    assert len(flags) == len(set(flags)), "a flag is declared twice"
    assert len(keys) == len(set(keys)), "a recipe key is declared twice"


def test_fit_options_are_typed() -> None:
    opts = FitOptions()
    assert isinstance(opts.thermal, ThermalOptions) and opts.holdout is None
    with pytest.raises(TypeError, match="ThermalOptions"):
        FitOptions(thermal={"bias_only": True})  # type: ignore[arg-type]
    assert FitOptions(holdout=HoldoutSpec(tolerance_c=3.0)).holdout is None  # holds nothing out
    assert FitOptions(holdout=HoldoutSpec(every=3)).holdout == HoldoutSpec(every=3)
    assert ThermalOptions(n_walkers=8).mcmc_options() == MCMCOptions(n_walkers=8)


def test_provenance_record_keeps_its_layout() -> None:
    """``provenance.options`` as before the typed options (coefficient files unchanged)."""
    rec = as_record(FitOptions())
    assert list(rec) == ["windows", "tumble", "thermal", "mcmc", "seed", "progress", "holdout",
                         "log"]  # flight logs (issue 15): appended, the rest unchanged
    assert list(rec["thermal"]) == [
        "enabled", "grouping", "temperature_bin_c", "plateau_gap_c", "plateau_span_c", "order",
        "estimate", "bias_only", "base", "samples", "n_walkers", "max_steps",
        "hysteresis"]  # thermal hysteresis modelled (issue 14): appended
    assert rec["tumble"]["extra_scatter"] == "auto"  # moved from thermal: every stage uses it
    full = dataclasses.asdict(FitOptions())
    assert set(full["thermal"]) - set(rec["thermal"]) == {"tau_factor", "band_points"}


def test_reference_temperature_is_the_model_s() -> None:
    assert REFERENCE_TEMPERATURE_C == model.REFERENCE_TEMPERATURE_C


# ----------------------------------------------------------------------------- the parsers
def _sub(verb: str) -> argparse.ArgumentParser:
    parser = build_parser([verb])
    return parser._subparsers._group_actions[0].choices[verb]  # type: ignore[union-attr]


@pytest.mark.parametrize("verb", sorted(VERB_OPTIONS))
def test_parser_has_exactly_the_table_s_flags(verb: str) -> None:
    actions = {s: a for a in _sub(verb)._actions for s in a.option_strings}
    table: set[str] = set()
    for leaf in _spelled(VERB_OPTIONS[verb]):
        o = leaf.opt
        if o.flag is None:
            continue
        table |= {o.flag, *([o.off_flag] if o.off_flag else [])}
        assert o.flag in actions, f"{verb}: {o.flag} missing"
        if not (verb == "batch" and o.flag in BATCH_RETITLED):
            assert actions[o.flag].help == o.help.format(default=leaf.default), o.flag
            if o.off_flag:
                assert actions[o.off_flag].help == o.off_help
        if o.metavar is not None:
            assert actions[o.flag].metavar == o.metavar
    shown = {s for s in actions if s.startswith("--") or s in ("-h", "-o")}
    shown -= {"--help", "--output"}
    assert shown == table | VERB_OWN[verb]


def test_verbs_help_is_light() -> None:
    """No numerical library for ``calibfit VERB --help``, nor the option table for ``--help``."""
    code = ("import sys, contextlib, io\nfrom calibfit.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try: main(sys.argv[1:])\n    except SystemExit: pass\n"
            "heavy = ('numpy', 'scipy', 'h5py', 'matplotlib', 'emcee', 'dask')\n"
            "print(','.join(m for m in (*heavy, 'calibfit.core.options.fitting') "
            "if m in sys.modules))\n")
    for verb in ("", *VERBS):
        args = [verb, "--help"] if verb else ["--help"]
        out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True,
                             text=True, check=True).stdout.strip()
        loaded = set(out.split(",")) - {""}
        if verb in VERB_OPTIONS:
            loaded.discard("calibfit.core.options.fitting")
        assert not loaded, f"calibfit {verb} --help imports {loaded}"


# ----------------------------------------------------------------------------- the schema
def test_schema_has_exactly_the_table_s_keys() -> None:
    table: dict[str, dict[str, tuple[str, ...]]] = {}
    for cls in (FitOptions, ValidateOptions, ExportOptions):
        for leaf in _spelled(cls):
            section, _, key = leaf.opt.key.rpartition(".")  # type: ignore[union-attr]
            spec = EXPORT_KEYS if section == "outputs.exports" else SCHEMA[section]
            assert spec[key] == leaf.opt.kinds, leaf.opt.key
            table.setdefault(section, {})[key] = leaf.opt.kinds
    for section in ("windows", "model", "mcmc", "holdout"):
        assert SCHEMA[section] == table[section], section
    assert set(SCHEMA["acceptance"]) == set(table["acceptance"]) | {"strict"}
    assert set(EXPORT_KEYS) == set(table["outputs.exports"]) | {"format", "path", "coefficients"}


# ----------------------------------------------------------------------------- round trips
MINIMAL = '[inputs]\nfit = "fit.h5"\nheldout = "held.h5"\n[outputs]\ncoefficients = "c.json"\n'


def _sample(leaf: Leaf) -> object:
    """A recipe value of the option that differs from its default."""
    conv = leaf.opt.conv
    if isinstance(conv, Switch):
        return bool(conv.on)
    if isinstance(conv, Choice):
        return next(c for c in conv.choices or () if conv.cast(c) != leaf.default)
    if isinstance(conv, Labels):
        return [3, 7]
    if isinstance(conv, Numbers):
        return [45.0, 85.0]
    if isinstance(conv, Pair):
        return [-10.0, 60.0]
    if isinstance(conv, Whole):
        return 4
    if isinstance(conv, Number):
        return 2.5 if leaf.default != 2.5 else 3.5
    assert isinstance(conv, Text)
    return "sub.h5"


def _recipe_case(cls: type, leaf: Leaf, value: object | None) -> str:
    """A recipe giving ``value`` for ``leaf`` (None: the same recipe without it)."""
    section, _, key = leaf.opt.key.rpartition(".")  # type: ignore[union-attr]
    line = "" if value is None else f"{key} = {json.dumps(value)}\n"
    if cls is ExportOptions:
        return MINIMAL + f'[[outputs.exports]]\nformat = "hdf5"\npath = "e.h5"\n{line}'
    if section == "holdout" and key != "every":  # a holdout that holds nothing out is None
        line = "every = 3\n" + line
    return MINIMAL + f"[{section}]\n{line}"


def _step_options(text: str, verb: str, base: Path) -> object:
    (step,) = (s for s in plan(parse_recipe(text, base_dir=base)) if s.verb == verb)
    return step.spec.options if verb == "export" else step.spec  # type: ignore[union-attr]


def _get(obj: object, path: str) -> object:
    for part in path.split("."):
        obj = None if obj is None else getattr(obj, part)
    return obj


def _cli_options(verb: str, argv: tuple[str, ...]) -> object:
    args = build_parser([verb]).parse_args([verb, *argv])
    if verb == "fit":
        return fit_cmd.build_options(args)
    return options_from_args(VERB_OPTIONS[verb], args)


_CASES = [(cls, leaf, _sample(leaf)) for cls in (FitOptions, ValidateOptions, ExportOptions)
          for leaf in _spelled(cls) if leaf.opt.flag is not None
          and not (cls is ValidateOptions and leaf.path.startswith("windows."))]
_CASES.append((FitOptions, next(lf for lf in leaves(FitOptions) if lf.opt.off_flag), False))


@pytest.mark.parametrize(("cls", "leaf", "value"), _CASES,
                         ids=[f"{c.__name__}.{lf.opt.key}={v}" for c, lf, v in _CASES])
def test_recipe_key_builds_what_its_command_line_builds(cls: type, leaf: Leaf, value: object,
                                                        tmp_path: Path) -> None:
    recipe = parse_recipe(_recipe_case(cls, leaf, value), base_dir=tmp_path)
    verb = {FitOptions: "fit", ValidateOptions: "validate", ExportOptions: "export"}[cls]
    (step,) = (s for s in plan(recipe) if s.verb == verb)
    from_recipe = _step_options(_recipe_case(cls, leaf, value), verb, tmp_path)
    without = _step_options(_recipe_case(cls, leaf, None), verb, tmp_path)
    assert _get(from_recipe, leaf.path) != _get(without, leaf.path), "the value changed nothing"
    assert from_recipe == _cli_options(verb, step.argv)
    if cls is FitOptions:  # the same value reaches validate's copy of the windows options
        (check,) = (s for s in plan(recipe) if s.verb == "validate")
        if leaf.path.startswith("windows."):
            assert check.spec.windows == from_recipe.windows  # type: ignore[union-attr]


def test_detector_table_reaches_both_steps(tmp_path: Path) -> None:
    recipe = parse_recipe(MINIMAL + "[windows.detector]\nwindow_s = 0.25\n", base_dir=tmp_path)
    fit_step, check = plan(recipe)
    assert fit_step.spec.windows.detector == {"window_s": 0.25}  # type: ignore[union-attr]
    assert check.spec.windows.detector == {"window_s": 0.25}  # type: ignore[union-attr]
    assert not any("window_s" in a for a in fit_step.argv)  # no flag: in memory only


# ----------------------------------------------------------------------------- one edit
@dataclasses.dataclass(frozen=True)
class Toy:
    """An option class with one new option, declared once."""

    width_c: float = dataclasses.field(default=1.0, metadata=opt(
        conv=Number(parse=positive), flag="--width", key="toy.width_c", metavar="C",
        help="a width, °C (default {default:g})"))
    library_only: int = 7


def test_adding_an_option_is_one_declaration(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="toy")
    add_options(parser, Toy)
    (action,) = (a for a in parser._actions if "--width" in a.option_strings)
    assert action.help == "a width, °C (default 1)" and action.metavar == "C"
    assert options_from_args(Toy, parser.parse_args(["--width", "2.5"])) == Toy(width_c=2.5)
    assert options_from_args(Toy, parser.parse_args([])) == Toy()
    assert _option_keys(Toy) == {"toy": {"width_c": ("number",)}}
    recipe = Recipe(path=Path(""), base_dir=tmp_path, text="", sha256="",
                    data={"toy": {"width_c": 2.5}})
    values = recipe_values(Toy, recipe, recipe.section, lambda s, k: f"{s}.{k}")
    assert options_of(Toy, values, recipe) == Toy(width_c=2.5)
    assert argv_of(Toy, values) == ["--width=2.5"]
    # a bad value is refused with the same words on both sides
    with pytest.raises(SystemExit):
        parser.parse_args(["--width", "-1"])
    bad = Recipe(path=Path(""), base_dir=tmp_path, text="", sha256="",
                 data={"toy": {"width_c": -1}})
    with pytest.raises(RecipeError, match="must be a positive number, got -1") as info:
        recipe_values(Toy, bad, bad.section, lambda s, k: f"{s}.{k}")
    assert info.value.field == "toy.width_c"
