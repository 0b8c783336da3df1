"""``calibfit noise RECORDING... [--json] [-o NOISE.json] [--plot PNG]``: noise characterisation.

For each recording, the longest static window (or ``--stretch whole``) is
reduced to its overlapping Allan deviation per axis with confidence
intervals, and the IEEE 952/1293 noise terms are fitted (white noise N,
bias instability B and its τ, rate random walk K, quantisation Q; ``--ramp``
adds a drift), with their bootstrap uncertainty, the optimal averaging time,
and a check against the window covariance ``fit`` estimates on the same
samples (:mod:`calibfit.windows.soak`). See ``docs/noise.md``. Exit status
2 on bad input (no static stretch, an unreadable file).
"""

from __future__ import annotations

import argparse
import json

HELP = "noise characterisation of a static soak: Allan deviation and noise terms per axis"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``noise`` sub-parser."""
    from calibfit.cli.options import add_options  # reason: fast --help
    from calibfit.core.options import NoiseOptions  # reason: fast --help

    p = sub.add_parser("noise", help=HELP, description=HELP + " (docs/noise.md).")
    p.add_argument("inputs", nargs="+", metavar="RECORDING", help="recording files (HDF5 or CSV)")
    p.add_argument("--json", action="store_true", help="print the noise object on stdout")
    p.add_argument("-o", "--output", default=None, metavar="NOISE.json",
                   help="write the noise file (JSON, schema calibfit-noise/1), atomically")
    p.add_argument("--plot", default=None, metavar="PNG",
                   help="write the log-log Allan deviation figure with the fitted slopes")
    add_options(p, NoiseOptions, first=("sensor", "stretch", "bootstrap", "seed", "ramp"))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Characterise; print the table or the JSON object; write the requested files."""
    from calibfit.app.noise import noise_files, noise_outputs  # reason: fast --help
    from calibfit.cli.options import options_from_args  # reason: fast --help
    from calibfit.core.options import NoiseOptions  # reason: fast --help
    from calibfit.io.coefficients import jsonable  # reason: fast --help
    from calibfit.io.outputs import plan_outputs  # reason: fast --help
    from calibfit.windows.noise_report import format_noise  # reason: fast --help

    opts = options_from_args(NoiseOptions, args)
    plan = plan_outputs(inputs=[("RECORDING", p) for p in args.inputs],
                        outputs=[("-o", args.output), ("--plot", args.plot)])
    results = noise_files(args.inputs, opts)
    with plan.commit():  # the noise file and the figure appear together
        doc = noise_outputs(results, opts, output=args.output, plot=args.plot)
    if args.json:
        print(json.dumps(jsonable(doc), indent=2, allow_nan=False))
    else:
        print(format_noise(results))
        for role, path in (("noise file", args.output), ("figure", args.plot)):
            if path is not None:
                print(f"wrote {role} {path}")
    return 0
