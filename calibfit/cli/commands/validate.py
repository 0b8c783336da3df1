"""``calibfit validate COEFFS.json INPUT... [--json]``: residuals on held-out recordings.

Static windows are found exactly as ``fit`` finds them (same ``--detect``,
``--trim``, ``--min-duration``), the forward model is run on each, and the
norm and reference residuals are reported in mg per recording, per
temperature and per window against acceptance limits
(:mod:`calibfit.checks.validate`). With ``--attitude`` the navigation drift check
(:mod:`calibfit.checks.navigation`) is added. Exit status 1 with ``--strict`` when
the check fails; 2 on bad input (other raw units, no static window, …).
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from calibfit.cli.commands._common import float_list
from calibfit.core.errors import CalibfitError

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.core.calibration import Calibration

HELP = "check coefficients on held-out recordings: residuals in mg, acceptance, drift"
#: ``--detect``, ``--trim``, ``--min-duration`` first in ``--help``, as in ``fit``.
WINDOW_OPTIONS = ("windows.detect", "windows.trim_s", "windows.min_duration_s")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``validate`` sub-parser."""
    from calibfit.cli.options import add_options  # reason: fast --help
    from calibfit.core.options import ValidateOptions  # reason: fast --help

    p = sub.add_parser("validate", help=HELP, description=HELP + ".")
    p.add_argument("coeffs", metavar="COEFFS.json",
                   help="contract coefficient file (with --as-logged: the first INPUT)")
    p.add_argument("inputs", nargs="*", metavar="INPUT", help="held-out recording files")
    p.add_argument("--as-logged", action="store_true",
                   help="flight logs: check the output as the vehicle corrects it with its "
                   "stored parameters (no coefficient file: every argument is a log)")
    p.add_argument("--params", metavar="FILE", default=None,
                   help="with --as-logged: compare each log's stored parameters with this "
                   "exported .params/.parm file (is it in effect?)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--strict", action="store_true", help="exit with status 1 when the check fails")
    p.add_argument("--windows", action="store_true", help="also list every window in the table")
    add_options(p, ValidateOptions, first=WINDOW_OPTIONS)
    p.add_argument("--attitude", choices=("dataset", "level", "window"), default=None,
                   help="add the drift check: orientation from the recording's attitude "
                   "dataset, a level attitude, or levelled from each static window")
    p.add_argument("--drift-times", type=float_list(positive=True), default=(10.0, 60.0),
                   metavar="T1,T2,...",
                   help="seconds after the start at which drift is reported (default 10,60)")
    p.add_argument("--nominal", metavar="NOMINAL.json", default=None,
                   help="coefficients for the 'before' drift (e.g. datasheet values)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate; print the table or the JSON object; status 1 on failure with ``--strict``."""
    from calibfit.checks.navigation import (  # reason: fast --help
        drift_check,
        format_drift,
        read_navigation_truth,
    )
    from calibfit.checks.sensors import format_sensor_validation  # reason: fast --help
    from calibfit.checks.validate import (  # reason: fast --help
        check_units,
        format_validation,
        validate_files,
        validate_recordings,
    )
    from calibfit.cli.options import options_from_args  # reason: fast --help
    from calibfit.core.options import ValidateOptions  # reason: fast --help
    from calibfit.io.coefficients import jsonable, read_coefficients  # reason: fast --help
    from calibfit.io.readers import read_recordings  # reason: fast --help

    if args.as_logged:
        return _as_logged(args)
    if not args.inputs:
        raise CalibfitError("needs at least one INPUT after COEFFS.json (or --as-logged LOG...)",
                            field="INPUT")
    if args.params is not None:
        raise CalibfitError("--params is used with --as-logged", field="--params")
    if args.nominal is not None and args.attitude is None:
        raise CalibfitError("--nominal is used by the drift check; give --attitude too",
                            field="--nominal")
    cal = read_coefficients(args.coeffs)
    if cal.fit.get("method") == "hand-tumble":
        return _run_hand_gyro(cal, args)
    nominal = read_coefficients(args.nominal) if args.nominal else None
    # the drift check needs the samples in memory; validation alone reads long files in chunks
    opts = options_from_args(ValidateOptions, args)
    recs = read_recordings(args.inputs, log=opts.log) if args.attitude is not None else ()
    kw = {"window_options": opts.windows, "limits": opts.limits, "coeffs_file": args.coeffs,
          "temperature_tolerance_c": opts.temperature_tolerance_c}
    result = (validate_recordings(cal, recs, **kw) if args.attitude is not None
              else validate_files(cal, args.inputs, log=opts.log, **kw))
    drifts = {}
    if args.attitude is not None:
        for rec in recs:
            if nominal is not None:
                check_units(nominal, rec, args.nominal)
            rows = [w for w in result.windows if w.recording == rec.name and w.source == rec.source]
            truth = read_navigation_truth(rec.source, rec.name) if rec.source else None
            drifts[(rec.source, rec.name)] = drift_check(
                cal, rec, attitude=args.attitude, times=args.drift_times, nominal=nominal,
                truth=truth, windows=rows)
    if args.json:
        doc = result.to_dict()
        doc["coefficients"] = {"path": str(args.coeffs), "sensor_id": cal.sensor_id,
                               "frame": cal.frame,
                               "valid_temperature_c": (None if cal.valid_temperature_c is None
                                                       else list(cal.valid_temperature_c))}
        if args.nominal:
            doc["nominal"] = str(args.nominal)
        keys = dict(zip(((r.source, r.name) for r in result.recordings), doc["recordings"],
                        strict=True))
        for k, d in drifts.items():
            doc["recordings"][keys[k]]["drift"] = d.to_dict()
        print(json.dumps(jsonable(doc), indent=2, allow_nan=False))
    else:
        valid = ("" if cal.valid_temperature_c is None else
                 f", fitted {cal.valid_temperature_c[0]:.1f}…{cal.valid_temperature_c[1]:.1f} °C")
        print(f"coefficients {args.coeffs} (sensor {cal.sensor_id}, frame {cal.frame}{valid})")
        if cal.sensor_type == "accelerometer":
            print(format_validation(result, windows=args.windows))
        else:
            print(format_sensor_validation(result.to_dict()))
        for d in drifts.values():
            print()
            print(format_drift(d))
    return 1 if args.strict and not result.passed else 0


def _as_logged(args: argparse.Namespace) -> int:
    """``validate --as-logged LOG...``: the vehicle's own output against gravity."""
    from dataclasses import replace  # reason: fast --help

    from calibfit.app.flightlogs import compare_params, identity_calibration  # reason: fast --help
    from calibfit.checks.validate import (  # reason: fast --help
        format_validation,
        validate_recordings,
    )
    from calibfit.cli.options import options_from_args  # reason: fast --help
    from calibfit.core.options import ValidateOptions  # reason: fast --help
    from calibfit.io.coefficients import jsonable  # reason: fast --help
    from calibfit.io.readers import (  # reason: fast --help
        is_flight_log,
        read_flight_log,
        read_recordings,
    )

    inputs = [args.coeffs, *args.inputs]
    for path in inputs:
        if not is_flight_log(path):
            raise CalibfitError("--as-logged checks flight logs (.ulg, .bin, .log); this is "
                                "not one", file=path, field="--as-logged")
    opts = options_from_args(ValidateOptions, args)
    if opts.log.calibration == "undo":
        raise CalibfitError("--as-logged checks the vehicle's output; it cannot be combined "
                            "with --log-calibration undo", field="--log-calibration")
    log = replace(opts.log, calibration="vehicle")
    recs = read_recordings(inputs, log=log)
    cal = identity_calibration(recs[0].sensor_id)
    result = validate_recordings(cal, recs, window_options=opts.windows, limits=opts.limits,
                                 coeffs_file="as logged",
                                 temperature_tolerance_c=opts.temperature_tolerance_c)
    checks = ([compare_params(args.params, read_flight_log(p).params) for p in inputs]
              if args.params else [])
    if args.json:
        doc = result.to_dict()
        doc["coefficients"] = {"path": None, "as_logged": True,
                               "calibration": {r.name: r.attrs.get("log_calibration")
                                               for r in recs}}
        if checks:
            doc["params_check"] = {str(p): c.to_dict() for p, c in zip(inputs, checks,
                                                                      strict=True)}
        print(json.dumps(jsonable(doc), indent=2, allow_nan=False))
    else:
        for r in recs:
            print(f"{r.label}: {r.attrs.get('log_calibration')}")
        print(format_validation(result, windows=args.windows))
        for c in checks:
            print(c.summary())
    ok = result.passed and all(c.in_effect for c in checks)
    return 1 if args.strict and not ok else 0


def _run_hand_gyro(cal: Calibration, args: argparse.Namespace) -> int:
    """A hand-tumble gyroscope: rotation residuals of held-out motions (checks.hand_gyro)."""
    from calibfit.app.pipeline import collect_windows  # reason: fast --help
    from calibfit.checks import hand_gyro  # reason: fast --help
    from calibfit.cli.options import options_from_args  # reason: fast --help
    from calibfit.core.options import ValidateOptions  # reason: fast --help
    from calibfit.io.coefficients import jsonable  # reason: fast --help

    if args.attitude is not None:
        raise CalibfitError("--attitude (the drift check) is for accelerometers",
                            field="--attitude")
    opts = options_from_args(ValidateOptions, args)
    doc = hand_gyro.validate_hand_gyro(cal, args.inputs, collect_windows, opts.windows,
                             opts.limits.noise_factor)
    doc["coefficients"] = {"path": str(args.coeffs), "sensor_id": cal.sensor_id,
                           "frame": cal.frame, "sensor_type": cal.sensor_type}
    if args.json:
        print(json.dumps(jsonable(doc), indent=2, allow_nan=False))
    else:
        print(f"coefficients {args.coeffs} (gyroscope {cal.sensor_id}, frame {cal.frame}, "
              "hand tumble)")
        print(hand_gyro.format_hand_gyro(doc))
    return 1 if args.strict and not doc["overall"]["pass"] else 0
