"""``calibfit apply COEFFS.json INPUT -o OUTPUT.h5 [--also MORE.json]``: calibrated output."""

from __future__ import annotations

import argparse

from calibfit.cli.commands._common import add_output
from calibfit.io.outputs import plan_outputs

HELP = ("apply a coefficient file to every recording of INPUT (writes accel in m/s², or gyro "
        "in rad/s, mag in µT, by its sensor_type)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``apply`` sub-parser."""
    p = sub.add_parser("apply", help=HELP, description=HELP + ".")
    p.add_argument("coeffs", metavar="COEFFS.json", help="contract coefficient file")
    p.add_argument("input", metavar="INPUT", help="recording file (HDF5 or CSV)")
    add_output(p, "output HDF5: /recordings/<name>/accel [N,3] in m/s² (gyro in rad/s, mag in "
               "µT), with time and temperature")
    p.add_argument("--also", metavar="COEFFS.json", action="append", default=[],
                   help="the coefficient file of another sensor of the unit (repeatable): its "
                   "dataset (gyro, mag, accel) is written beside the first's")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Apply the calibration; see :func:`calibfit.app.pipeline.apply_file`."""
    from calibfit.app.pipeline import apply_file  # reason: fast --help

    plan = plan_outputs(inputs=[("COEFFS.json", args.coeffs), ("INPUT", args.input),
                                *(("--also", p) for p in args.also)],
                        outputs=[("-o", args.output)])
    with plan.commit():
        apply_file(args.coeffs, args.input, args.output, also=args.also)
    return 0
