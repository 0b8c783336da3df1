"""``calibfit fit INPUT... -o COEFFS.json``: fit the calibration coefficients.

Every recording of every input file is used. Thermal terms are fitted when
the static windows span enough temperatures (:mod:`calibfit.fit.thermal`),
constant terms (``C1 = C2 = C3 = 0``) otherwise. The output is written
atomically: a failing fit writes nothing and leaves an existing output as it
was. Warnings go to stderr, one line each, and are recorded in the output's
``fit.warnings``.

The argument set is built in one place (:func:`add_arguments`) and turned
into :class:`calibfit.app.pipeline.FitOptions` in one place
(:func:`build_options`). The thermal fit adds its own options when
:mod:`calibfit.fit.thermal` provides ``add_thermal_arguments(parser)``, and
turns them into ``FitOptions.thermal`` with ``thermal_options(args) -> dict``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

from calibfit.cli.commands._common import add_output, non_negative_float
from calibfit.io.outputs import plan_outputs

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.app.pipeline import FitOptions
    from calibfit.core.calibration import Calibration

HELP = "fit calibration coefficients from tumble recordings (HDF5 or CSV)"
ORIENTATIONS = ("auto", "known", "unknown")


def _thermal_module() -> ModuleType | None:
    """:mod:`calibfit.fit.thermal` when it is part of this build, else None."""
    if importlib.util.find_spec("calibfit.fit.thermal") is None:
        return None
    return importlib.import_module("calibfit.fit.thermal")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add every option of ``fit`` to ``p`` (the thermal ones too, when available).

    Parameters
    ----------
    p : argparse.ArgumentParser
    """
    from calibfit.core.options import WindowOptions

    wd = WindowOptions()
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="recording files (HDF5 or CSV)")
    add_output(p, "output coefficient file (contract JSON), written atomically")
    p.add_argument("--no-mcmc", action="store_true",
                   help="thermal uncertainty by the Laplace approximation instead of emcee")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="seed of every random draw (MCMC), for reproducible output")
    p.add_argument("--orientation", choices=ORIENTATIONS, default="auto",
                   help="'known': use the reference rows of a rig (all 12 coefficients); "
                   "'unknown': gravity's magnitude only (frame sensor-x-xy, "
                   "M_XY = M_XZ = M_YZ = 0); 'auto' (default): known when every static "
                   "window has a reference")
    p.add_argument("--detect", action="store_true",
                   help="detect static windows from the data even when pose labels exist")
    p.add_argument("--trim", type=non_negative_float, default=wd.trim_s, metavar="SECONDS",
                   help=f"seconds cut from each end of every static window (default {wd.trim_s})")
    p.add_argument("--min-duration", type=non_negative_float, default=wd.min_duration_s,
                   metavar="SECONDS",
                   help="static windows shorter than this after trimming are dropped "
                   f"(default {wd.min_duration_s})")
    p.add_argument("--no-drop-outliers", action="store_true",
                   help="keep every static window, even a clear outlier (a bumped hold)")
    p.add_argument("--bias-drift", choices=("none", "linear"), default="none",
                   help="'linear': fit a bias drifting linearly in time in each recording "
                   "(3 nuisance rates per recording; B is then the bias at the recording's "
                   "first window); 'none' (default): a constant bias")
    p.add_argument("--quiet", action="store_true",
                   help="no summary line and no progress bars (warnings still go to stderr)")
    thermal = _thermal_module()
    if thermal is not None and hasattr(thermal, "add_thermal_arguments"):
        thermal.add_thermal_arguments(p)
    from calibfit.checks.holdout import add_holdout_arguments

    add_holdout_arguments(p)


def build_options(args: argparse.Namespace) -> FitOptions:
    """The :class:`~calibfit.app.pipeline.FitOptions` that ``args`` ask for.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed by a parser built with :func:`add_arguments`.

    Returns
    -------
    FitOptions
    """
    from calibfit.app.pipeline import FitOptions
    from calibfit.checks.holdout import holdout_from_args
    from calibfit.core.options import TumbleOptions, WindowOptions

    thermal_opts: dict = {}
    thermal = _thermal_module()
    if thermal is not None and hasattr(thermal, "thermal_options"):
        thermal_opts = dict(thermal.thermal_options(args))
    return FitOptions(
        windows=WindowOptions(
            trim_s=args.trim,
            min_duration_s=args.min_duration,
            detect=True if args.detect else None,
        ),
        tumble=TumbleOptions(orientation=args.orientation, drop_outliers=not args.no_drop_outliers,
                             bias_drift=getattr(args, "bias_drift", "none")),
        thermal=thermal_opts,
        mcmc=not args.no_mcmc,
        seed=args.seed,
        progress=not args.quiet and sys.stderr.isatty(),
        holdout=holdout_from_args(args),
    )


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fit`` sub-parser."""
    p = sub.add_parser("fit", help=HELP, description=HELP + ".")
    add_arguments(p)
    p.set_defaults(func=run)


def summary(cal: Calibration, output: str) -> str:
    """One line saying what was written: frame, windows, residual, warnings.

    Parameters
    ----------
    cal : Calibration
    output : str
        The output path.

    Returns
    -------
    str
    """
    fit = cal.fit
    parts = [f"wrote {output}", f"frame {cal.frame}"]
    if "windows_used" in fit:
        parts.append(f"{fit['windows_used']} static windows")
    if fit.get("n_temperatures") is not None:
        parts.append(f"{fit['n_temperatures']} temperature(s)")
    rms = fit.get("norm_residual_mg_rms")
    if isinstance(rms, int | float):
        parts.append(f"norm residual {rms:.3g} mg RMS")
    n_warn = len(fit.get("warnings", ()) or ())
    if n_warn:
        parts.append(f"{n_warn} warning(s)")
    return ", ".join(parts)


def run(args: argparse.Namespace) -> int:
    """Fit and write the coefficient file; see :func:`calibfit.app.pipeline.fit_files`."""
    from calibfit.app.pipeline import fit_files
    from calibfit.io.coefficients import write_coefficients

    out = Path(args.output)
    options = build_options(args)
    samples = options.thermal.get("samples") if options.mcmc else None
    named = ("--samples" if getattr(args, "samples", None)
             else "--samples (default OUT.samples.h5; set --samples FILE or --no-samples)")
    plan = plan_outputs(inputs=[("INPUT", p) for p in args.inputs],
                        outputs=[("-o", out), (named, samples)])
    with plan.commit():  # the coefficient and samples files appear together
        cal = fit_files(args.inputs, options)
        write_coefficients(cal, out)
    if not args.quiet:
        print(summary(cal, str(out)))
    return 0
