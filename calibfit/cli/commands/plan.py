"""``calibfit plan``: the procedure that meets the targets in the least time (docs/planning.md).

The options are the fields of :class:`calibfit.core.options.planning.PlanOptions`,
generated from the option table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "plan a calibration: poses, hold times and plateaus that meet targets in the least time"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``plan`` sub-parser."""
    from calibfit.cli.options import add_options  # reason: fast --help
    from calibfit.core.options.planning import PlanOptions  # reason: fast --help

    p = sub.add_parser(
        "plan", help=HELP,
        description=HELP + ". From the noise (a noise file of a soak, or the white-noise "
        "coefficient), the nominal scale, the targets or a time budget and the rig, it finds "
        "the orientations (D-optimal or target-weighted, casadi/IPOPT), the hold of each, "
        "the plateaus of a thermal plan, and prints the predicted standard deviation of every "
        "coefficient against the standard procedures. See docs/planning.md.",
    )
    p.add_argument("-o", "--output", metavar="PLAN.toml",
                   help="write the procedure as a recipe (with its simulated version)")
    p.add_argument("--json", action="store_true", help="print the plan as one JSON object")
    add_options(p, PlanOptions)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Plan, print, and write the recipe (:func:`calibfit.app.plan.make_plan`)."""
    from calibfit.app.plan import make_plan, plan_json  # reason: fast --help (numpy, casadi)
    from calibfit.app.plan_recipe import plan_recipe  # reason: fast --help
    from calibfit.app.plan_text import plan_text  # reason: fast --help
    from calibfit.cli.options import options_from_args  # reason: fast --help
    from calibfit.core.errors import CalibfitError  # reason: fast --help
    from calibfit.core.options.planning import PlanOptions  # reason: fast --help
    from calibfit.core.options.values import OptionValueError  # reason: fast --help
    from calibfit.io.atomic import atomic_write_text  # reason: fast --help
    from calibfit.io.outputs import plan_outputs  # reason: fast --help

    try:
        options = options_from_args(PlanOptions, args)
    except OptionValueError as e:
        raise CalibfitError(str(e)) from None
    outputs = plan_outputs(inputs=[("--noise", options.noise)], outputs=[("-o", args.output)])
    plan = make_plan(options)
    if args.json:
        print(json.dumps(plan_json(plan), indent=2, ensure_ascii=False))
    else:
        print(plan_text(plan))
    if args.output:
        with outputs.commit():
            name = Path(args.output).stem
            atomic_write_text(args.output, plan_recipe(plan, name=name))
    return 0
