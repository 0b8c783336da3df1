"""``calibfit batch INPUT... -o OUTDIR``: fit a fleet of units on Dask.

Recordings are grouped by ``sensor_id`` across the inputs (files or folders);
each unit is fitted as ``calibfit fit`` would fit it alone, on a local Dask
cluster (one single-threaded worker process per core) or on an existing one
(``--scheduler``). Writes ``OUTDIR/<unit>/coefficients.json`` (and
``report.html``) per unit and ``OUTDIR/fleet.csv``, ``fleet.json``,
``fleet.html`` for the fleet. Units already up to date are skipped unless
``--force``. See ``docs/batch.md``.

Exit status: 0 every unit fitted (or up to date); 3 some unit failed (the
fleet files list them; the others are written); 2 bad arguments or no input;
130 interrupted (finished units keep their whole files; no partial file).
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from calibfit.cli.commands import fit as fit_verb
from calibfit.cli.commands._common import int_at_least, positive_float
from calibfit.core.errors import CalibfitError, Terminated
from calibfit.io.safe_text import escape_controls

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.core.options import FitOptions

HELP = "fit many units (grouped by sensor_id) on Dask, with fleet statistics"
#: Exit status when at least one unit failed.
EXIT_UNIT_FAILED = 3


def _retitle(p: argparse.ArgumentParser) -> None:
    """Say what INPUT and -o mean for batch (the options themselves are ``fit``'s)."""
    for action in p._actions:
        if action.dest == "inputs":
            action.help = "recording files (HDF5 or CSV), or folders searched recursively"
        elif action.dest == "output":
            action.metavar = "OUTDIR"
            action.help = ("output folder: <unit>/coefficients.json (+ report.html) per unit, "
                           "fleet.csv, fleet.json, fleet.html")  # fmt: skip
        elif action.dest == "quiet":
            action.help = "no summary line and no progress bar (failures still go to stderr)"
        elif action.dest == "samples":
            action.help = argparse.SUPPRESS  # one file for every unit: refused in run()
        elif action.dest == "no_samples":
            action.help = "no per-unit MCMC samples file <unit>/coefficients.samples.h5"
        elif action.dest == "seed":
            action.help = ("batch seed: each unit's seed is derived from it and the sensor_id "
                           "(see docs/batch.md), for reproducible output")  # fmt: skip


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``batch`` sub-parser (every ``fit`` option, plus the batch ones)."""
    p = sub.add_parser("batch", help=HELP, description=HELP + ". Exit status 0: all units "
                       "fitted; 3: some unit failed; 2: bad arguments; 130: interrupted.")
    fit_verb.add_arguments(p)
    _retitle(p)
    g = p.add_argument_group("batch")
    g.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="address of an existing Dask scheduler (e.g. tcp://host:8786); "
                   "default: a local cluster")  # fmt: skip
    g.add_argument("--workers", type=int_at_least(1), default=None, metavar="N",
                   help="worker processes of the local cluster (default: one per core)")
    g.add_argument("--force", action="store_true",
                   help="refit every unit, even those whose outputs match their inputs")
    g.add_argument("--no-report", action="store_true", help="no per-unit report.html")
    g.add_argument("--outlier-z", type=positive_float, default=3.5, metavar="Z",
                   help="flag a unit when a coefficient's robust z-score |z| > Z (default 3.5)")
    p.set_defaults(func=run)


def options_from_args(args: argparse.Namespace) -> FitOptions:
    """The base :class:`~calibfit.app.pipeline.FitOptions` of every unit (``fit``'s own rules).

    ``-o`` names a folder here, so it is hidden from ``fit``'s option building
    (which would derive a samples file from it); :func:`calibfit.app.batch.unit_options`
    sets the per-unit seed and samples file.
    """
    return fit_verb.build_options(argparse.Namespace(**{**vars(args), "output": None}))


def run(args: argparse.Namespace) -> int:
    """Run the batch; see :func:`calibfit.app.batch.fit_fleet`."""
    from calibfit.app.batch import fit_fleet  # reason: fast --help

    if args.scheduler is not None and args.workers is not None:
        raise CalibfitError("--workers sizes the local cluster; with --scheduler the "
                            "cluster's own workers are used", field="--workers")  # fmt: skip
    if getattr(args, "samples", None) is not None:
        raise CalibfitError("--samples names one file; batch writes "
                            "<unit>/coefficients.samples.h5 per unit (use --no-samples to skip)",
                            field="--samples")  # fmt: skip
    options = options_from_args(args)
    if options.accel is not None:
        raise CalibfitError("--accel names one unit's accelerometer calibration; batch fits many "
                            "units: align each unit's magnetometer with 'calibfit fit --sensor "
                            "magnetometer --accel' (batch fits it in frame sensor-x-xy)",
                            field="--accel")  # fmt: skip
    try:
        fleet = fit_fleet(
            args.inputs, args.output, options, seed=args.seed, force=args.force,
            report=not args.no_report, samples=not getattr(args, "no_samples", False),
            outlier_z=args.outlier_z, scheduler=args.scheduler, workers=args.workers,
            progress=False if args.quiet else None,
        )  # fmt: skip
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (Terminated): 130 or 143
        word = "terminated" if isinstance(exc, Terminated) else "interrupted"
        sys.stderr.write(f"calibfit: error: {word}; units already finished keep their "
                         "coefficient files, no partial file and no fleet summary was "
                         "written\n")  # fmt: skip
        return 143 if isinstance(exc, Terminated) else 130
    for u in fleet.units:
        if u.status == "failed":
            who = f"unit '{u.sensor_id}'" if u.sensor_id else "input"
            sys.stderr.write(escape_controls(f"calibfit: {who} failed: {u.error}") + "\n")
    if not args.quiet:
        print(f"{len(fleet.units)} unit(s): {fleet.count('ok')} fitted, "
              f"{fleet.count('skipped')} up to date, {fleet.n_failed} failed, "
              f"{len(fleet.outliers)} outlier(s); wrote {fleet.outdir / 'fleet.html'}")
    return EXIT_UNIT_FAILED if fleet.n_failed else 0
