"""``calibfit inspect FILE... [--json]``: what a flight log (or recording file) holds.

For a PX4 ULog or ArduPilot DataFlash log: every topic or message with its
instances, rates and durations; the accelerometer streams with device id,
temperature range, gaps and whether the vehicle's calibration is already
applied; the calibration parameters stored in the log, named in words; the
stream the other verbs read (``--instance``, ``--log-topic``) and its still
periods (static detection, as ``fit`` finds them). With ``--params FILE``
the log's stored parameters are compared with an exported ``.params`` /
``.parm`` file: is that calibration in effect on the vehicle? HDF5 and CSV
files list their recordings and still periods. See ``docs/flight-logs.md``.
"""

from __future__ import annotations

import argparse
import json

HELP = "list what a flight log (ULog, DataFlash) or recording file holds: streams, still periods"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``inspect`` sub-parser."""
    from calibfit.cli.options import add_options  # reason: fast --help
    from calibfit.core.options import InspectOptions  # reason: fast --help

    p = sub.add_parser("inspect", help=HELP, description=HELP + ".")
    p.add_argument("inputs", nargs="+", metavar="FILE",
                   help="flight logs (.ulg, .bin, .log) or recording files (HDF5, CSV)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout (key 'files', one entry per FILE)")
    p.add_argument("--params", metavar="FILE", default=None,
                   help="compare the log's stored parameters with this exported .params/.parm "
                   "file (exit 1 with --strict when they differ)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 1 when --params finds the calibration not in effect")
    add_options(p, InspectOptions, under="log.")
    add_options(p.add_argument_group("still periods (as fit finds them)"), InspectOptions,
                under="windows.", first=("windows.detect", "windows.trim_s",
                                         "windows.min_duration_s"))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print each file's summary (or the JSON object); status 1 per ``--strict``."""
    from calibfit.app.flightlogs import (  # reason: fast --help
        compare_params,
        format_inspection,
        inspect_file,
    )
    from calibfit.cli.options import options_from_args  # reason: fast --help
    from calibfit.core.errors import CalibfitError  # reason: fast --help
    from calibfit.core.options import InspectOptions  # reason: fast --help
    from calibfit.io.coefficients import jsonable  # reason: fast --help
    from calibfit.io.readers import is_flight_log, read_flight_log  # reason: fast --help

    opts = options_from_args(InspectOptions, args)
    log_opts, win_opts = opts.log, opts.windows
    docs = []
    ok = True
    for path in args.inputs:
        doc = inspect_file(path, log_opts, win_opts)
        if args.params is not None:
            if not is_flight_log(path):
                raise CalibfitError("--params compares a flight log's stored parameters; this "
                                    "is not a flight log", file=path, field="--params")
            cmp = compare_params(args.params, read_flight_log(path).params)
            doc["params_check"] = cmp.to_dict()
            doc["params_summary"] = cmp.summary()
            ok = ok and cmp.in_effect
        docs.append(doc)
    if args.json:
        print(json.dumps(jsonable({"files": docs}), indent=2, allow_nan=False))
    else:
        for doc in docs:
            print(format_inspection(doc))
            if "params_summary" in doc:
                print(doc["params_summary"])
    return 1 if args.strict and not ok else 0
