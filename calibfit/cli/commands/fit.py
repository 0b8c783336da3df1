"""``calibfit fit INPUT... -o COEFFS.json``: fit the calibration coefficients.

Every recording of every input file is used. Thermal terms are fitted when
the static windows span enough temperatures (:mod:`calibfit.fit.thermal`),
constant terms (``C1 = C2 = C3 = 0``) otherwise. The output is written
atomically: a failing fit writes nothing and leaves an existing output as it
was. Warnings go to stderr, one line each, and are recorded in the output's
``fit.warnings``.

The options are the fields of :class:`calibfit.core.options.FitOptions`:
:func:`add_arguments` generates them from the option table and
:func:`build_options` turns the parsed arguments back into ``FitOptions``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from calibfit.cli.commands._common import add_output
from calibfit.io.outputs import plan_outputs

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.core.options import FitOptions, HoldoutSpec

HELP = "fit calibration coefficients from tumble recordings (HDF5, CSV, PX4 or ArduPilot logs)"
#: Options listed first in ``--help`` (the others of the main group follow in field order).
MAIN_OPTIONS = ("mcmc", "seed", "tumble.orientation", "windows.detect", "windows.trim_s",
                "windows.min_duration_s", "tumble.drop_outliers", "tumble.bias_drift")
THERMAL_GROUP = "thermal fit (see docs/thermal.md)"
LOG_GROUP = "flight logs: .ulg, .bin, .log (see docs/flight-logs.md)"
HOLDOUT_GROUP = ("held-out check", "keep some static windows out of the fit and validate on "
                 "them (reported in the coefficient file's fit.holdout)")


def add_holdout_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the held-out options (:class:`~calibfit.core.options.HoldoutSpec`) as their group."""
    from calibfit.cli.options import add_options  # reason: fast --help
    from calibfit.core.options import HoldoutSpec  # reason: fast --help

    add_options(parser.add_argument_group(*HOLDOUT_GROUP), HoldoutSpec)


def holdout_from_args(args: argparse.Namespace) -> HoldoutSpec | None:
    """The :class:`~calibfit.core.options.HoldoutSpec` the parsed options ask for, or None."""
    from calibfit.cli.options import options_from_args  # reason: fast --help
    from calibfit.core.options import HoldoutSpec  # reason: fast --help

    spec = options_from_args(HoldoutSpec, args)
    return None if spec.empty else spec


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add every option of ``fit`` to ``p``.

    Parameters
    ----------
    p : argparse.ArgumentParser
    """
    from calibfit.cli.options import add_options  # reason: fast --help
    from calibfit.core.options import FitOptions  # reason: fast --help

    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="recording files (HDF5, CSV, PX4 ULog, ArduPilot DataFlash)")
    add_output(p, "output coefficient file (contract JSON), written atomically")
    add_options(p, FitOptions, first=MAIN_OPTIONS, exclude=("thermal.", "holdout.", "log."))
    p.add_argument("--quiet", action="store_true",
                   help="no summary line and no progress bars (warnings still go to stderr)")
    add_options(p.add_argument_group(LOG_GROUP), FitOptions, under="log.")
    add_options(p.add_argument_group(THERMAL_GROUP), FitOptions, under="thermal.")
    add_holdout_arguments(p)


def build_options(args: argparse.Namespace) -> FitOptions:
    """The :class:`~calibfit.core.options.FitOptions` that ``args`` ask for.

    The samples file defaults to ``<output stem>.samples.h5`` beside ``-o``
    (none without ``-o``), and its folder must exist; progress bars only on
    a terminal, without ``--quiet``.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed by a parser built with :func:`add_arguments`.

    Returns
    -------
    FitOptions

    Raises
    ------
    CalibfitError
        A value the options refuse, or a samples file whose folder is missing.
    """
    from calibfit.app.jobs import check_samples_folder, samples_beside  # reason: fast --help
    from calibfit.cli.options import values_from_args  # reason: fast --help
    from calibfit.core.options import FitOptions, build  # reason: fast --help

    values: dict[str, object] = {
        "progress": not args.quiet and sys.stderr.isatty(),
        "thermal.samples": samples_beside(args.output) if getattr(args, "output", None) else None,
        **values_from_args(FitOptions, args),
    }
    check_samples_folder(values["thermal.samples"])
    return build(FitOptions, values)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fit`` sub-parser."""
    p = sub.add_parser("fit", help=HELP, description=HELP + ".")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Fit and write the coefficient file; see :func:`calibfit.app.pipeline.fit_files`."""
    from calibfit.app.jobs import fit_summary  # reason: fast --help
    from calibfit.app.pipeline import fit_files  # reason: fast --help
    from calibfit.io.coefficients import (  # reason: fast --help
        read_coefficients,
        write_coefficients,
    )

    out = Path(args.output)
    options = build_options(args)
    samples = options.thermal.samples if options.mcmc else None
    named = ("--samples" if getattr(args, "samples", None)
             else "--samples (default OUT.samples.h5; set --samples FILE or --no-samples)")
    base = [("--base", options.thermal.base)] if options.thermal.base is not None else []
    if base:
        read_coefficients(options.thermal.base)  # a bad base file is refused before any work
    if options.accel_out is not None:
        return _run_imu(args, options, out)
    plan = plan_outputs(inputs=[("INPUT", p) for p in args.inputs] + base,
                        outputs=[("-o", out), (named, samples)])
    with plan.commit():  # the coefficient and samples files appear together
        cal = fit_files(args.inputs, options)
        write_coefficients(cal, out)
    if not args.quiet:
        print(fit_summary(cal, str(out)))
    return 0


def _run_imu(args: argparse.Namespace, options: FitOptions, out: Path) -> int:
    """``--sensor gyroscope --accel-out ACCEL.json``: both files of a hand tumble, as a set."""
    from calibfit.app.jobs import fit_summary  # reason: fast --help
    from calibfit.app.pipeline import fit_imu_files  # reason: fast --help
    from calibfit.core.errors import CalibfitError  # reason: fast --help
    from calibfit.io.coefficients import write_coefficients  # reason: fast --help

    if options.sensor != "gyroscope" or options.accel is not None:
        raise CalibfitError("--accel-out goes with --sensor gyroscope and without --accel (the "
                            "accelerometer is then fitted from the same recording)",
                            field="--accel-out")
    accel_out = Path(options.accel_out or "")
    plan = plan_outputs(inputs=[("INPUT", p) for p in args.inputs],
                        outputs=[("-o", out), ("--accel-out", accel_out)])
    with plan.commit():  # the two coefficient files appear together
        both = fit_imu_files(args.inputs, options)
        write_coefficients(both.gyro, out)
        write_coefficients(both.accel, accel_out)
    if not args.quiet:
        print(fit_summary(both.accel, str(accel_out)))
        print(fit_summary(both.gyro, str(out)))
    return 0
