"""``calibfit export COEFFS.json --format FORMAT -o FILE``: coefficients in another format.

The options are the fields of :class:`calibfit.core.options.ExportOptions`,
generated from the option table.
"""

from __future__ import annotations

import argparse

from calibfit.cli.commands._common import add_output

HELP = "write the coefficients in another format (json, hdf5, csv, c-header, px4, ardupilot, …)"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``export`` sub-parser."""
    from calibfit.cli.options import add_options  # reason: fast --help
    from calibfit.core.options import ExportOptions  # reason: fast --help
    from calibfit.outputs.export import FORMATS  # reason: fast --help

    p = sub.add_parser(
        "export",
        help=HELP,
        description=HELP + ". Lossy formats print on stderr the worst difference "
        "between the target firmware's own code path on the written file and the calibfit "
        "model (mg, deg/s or uT by sensor_type), and the dropped terms.",
    )
    p.add_argument("coeffs", metavar="COEFFS.json", help="contract coefficient file")
    p.add_argument(
        "--format", required=True, metavar="FORMAT", help=f"target format: {', '.join(FORMATS)}"
    )
    add_output(p, "output file (written atomically)")
    add_options(p, ExportOptions)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Read, convert, report the loss, write; see :func:`calibfit.app.jobs.export_file`."""
    from calibfit.app.jobs import export_file  # reason: fast --help
    from calibfit.cli.options import options_from_args  # reason: fast --help
    from calibfit.core.options import ExportOptions  # reason: fast --help

    export_file(args.coeffs, args.format, args.output, options_from_args(ExportOptions, args))
    return 0
