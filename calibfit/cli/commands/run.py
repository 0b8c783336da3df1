"""``calibfit run RECIPE.toml``: run a declared calibration procedure (:mod:`calibfit.app.recipe`).

The recipe is checked in full (schema, then every step's option objects,
built from the option table as the verbs' flags are) before anything runs;
a bad recipe is exit status 2 with one line naming ``section.key``. Exit
status 1 when a held-out check fails and the recipe's ``acceptance.strict``
is true (the default). See docs/recipes.md.
"""

from __future__ import annotations

import argparse

HELP = "run a calibration recipe (TOML): synth, fit, validate, export, report"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``run`` sub-parser."""
    p = sub.add_parser(
        "run", help=HELP,
        description=HELP + ". Relative paths in the recipe resolve against its folder.",
    )
    p.add_argument("recipe", metavar="RECIPE.toml", help="the recipe file")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   dest="overrides",
                   help="override a recipe value (VALUE in TOML syntax: 3, 2.5, true, "
                   "[1, 2], \"text\"; bare text is a string); repeatable, recorded in the "
                   "coefficient file's provenance")
    p.add_argument("--base-dir", metavar="DIR", default=None,
                   help="resolve the recipe's relative paths against DIR instead of the "
                   "recipe's folder")
    p.add_argument("--no-synth", action="store_true",
                   help="skip the recipe's [synth] steps and use the files already there")
    p.add_argument("--check", action="store_true",
                   help="check the recipe and print the equivalent commands; run nothing")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check and run the recipe; see :func:`calibfit.app.recipe.run_recipe`."""
    from calibfit.app.recipe import check_recipe, load_recipe, run_recipe  # reason: fast --help

    recipe = load_recipe(args.recipe, base_dir=args.base_dir, overrides=args.overrides)
    if args.check:
        for step in check_recipe(recipe, synth=not args.no_synth):
            note = "  # + [metadata] overrides in memory" if (
                step.verb in ("fit", "validate", "report") and recipe.section("metadata")) else ""
            print(step.command() + note)
        print(f"recipe {recipe.path}: OK (sha256 {recipe.sha256[:12]}…)")
        return 0
    return run_recipe(recipe, synth=not args.no_synth).status
