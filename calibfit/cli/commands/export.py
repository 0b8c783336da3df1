"""``calibfit export COEFFS.json --format FORMAT -o FILE``: coefficients in another format."""

from __future__ import annotations

import argparse
import sys

from calibfit.cli.commands._common import add_output
from calibfit.io.outputs import plan_outputs

HELP = "write the coefficients in another format (json, hdf5, csv, c-header, px4, ardupilot, …)"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``export`` sub-parser."""
    from calibfit.outputs.export import FORMATS

    p = sub.add_parser(
        "export",
        help=HELP,
        description=HELP + ". Lossy formats print on stderr "
        "the worst difference from the calibfit model, in mg, and the dropped terms.",
    )
    p.add_argument("coeffs", metavar="COEFFS.json", help="contract coefficient file")
    p.add_argument(
        "--format", required=True, metavar="FORMAT", help=f"target format: {', '.join(FORMATS)}"
    )
    add_output(p, "output file (written atomically)")
    p.add_argument(
        "--nominal-scale",
        type=float,
        metavar="K",
        help="px4/ardupilot/vectornav: raw units per m/s² of the vector the target "
        "corrects (x = (raw − B_D)/K); default 1 when raw_units is m/s^2",
    )
    p.add_argument(
        "--temperature",
        type=float,
        metavar="T",
        dest="temperature_c",
        help="°C at which terms the target cannot make temperature dependent are "
        "evaluated (default 25)",
    )
    p.add_argument(
        "--temperature-range",
        type=float,
        nargs=2,
        metavar=("LOW", "HIGH"),
        help="px4/ardupilot: the range the thermal parameters declare "
        "(default the file's valid_temperature_c)",
    )
    p.add_argument(
        "--instance",
        type=int,
        metavar="N",
        help="px4: CAL_ACCn/TC_An slot 0–3 (default 0); ardupilot: IMU 1–3 (default 1)",
    )
    p.add_argument(
        "--device-id", type=int, metavar="ID", help="px4: device id for CAL_ACCn_ID and TC_An_ID"
    )
    p.add_argument("--samples", metavar="FILE.h5", help="hdf5: posterior samples file to copy in")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Read, convert, report the loss, write."""
    from calibfit.io.coefficients import read_coefficients
    from calibfit.outputs.export import (
        ExportOptions,
        export_calibration,
        export_reads,
        format_module,
    )

    format_module(args.format)  # refuse an unknown format before touching files
    out = args.output
    cal = read_coefficients(args.coeffs)
    kw = {}
    if args.temperature_c is not None:
        kw["temperature_c"] = args.temperature_c
    opts = ExportOptions(
        nominal_scale=args.nominal_scale,
        temperature_range_c=tuple(args.temperature_range) if args.temperature_range else None,
        instance=args.instance,
        device_id=args.device_id,
        samples=args.samples,
        **kw,
    )
    plan = plan_outputs(inputs=[("COEFFS.json", args.coeffs),
                                *export_reads(cal, args.format, opts, args.coeffs)],
                        outputs=[("-o", out)])
    with plan.commit():
        result = export_calibration(cal, args.format, out, opts, coeffs_path=args.coeffs)
    if result.loss is not None:
        sys.stderr.write(f"calibfit: export {args.format}: {result.loss.summary()}\n")
    return 0
