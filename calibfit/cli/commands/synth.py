"""``calibfit synth -o OUT.h5``: synthetic recordings and their true coefficients (data_synth)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from calibfit.core.errors import CalibfitError

HELP = "write synthetic recordings (OUT.h5) and their true coefficients (OUT.truth.json)"

# CLI flag → (option name, type, help)
_FLAGS: tuple[tuple[str, str, Any, str], ...] = (
    ("--poses", "poses", int, "number of poses: 6, 18, 26 pick the face schedules, others random"),
    ("--schedule", "schedule", str, "pose schedule: faces6, faces18, faces26, random"),
    ("--rate", "rate_hz", float, "sample rate, Hz (default 200)"),
    ("--hold", "hold_s", float, "seconds per static hold (default 3)"),
    ("--transition", "transition_s", float, "mean seconds per move between holds (default 1.5)"),
    ("--shake", "shake_ms2", float, "linear acceleration while moving, m/s² (default 0.5)"),
    ("--noise-density", "noise_density_mg", float, "white noise density, mg/√Hz (default 0.14)"),
    ("--bias-rw", "bias_rw_mg", float, "bias random walk, mg/√s (default 5e-4; 0 for none)"),
    ("--bias-instability", "bias_instability_mg", float,
     "bias instability B (flicker; ADEV plateau 0.664·B), mg (default 0: none)"),
    ("--raw-units", "raw_units", str, "'counts' (default, 2048 counts/g) or 'm/s^2'"),
    ("--b-d", "b_d", float, "fixed device offset B_D, raw units (e.g. 32768)"),
    ("--scale-sign", "scale_sign", float, "sign of S: -1 (default, raw rises with force) or 1"),
    ("--lsb", "lsb", float, "quantization step, raw units"),
    ("--full-scale-g", "full_scale_g", float, "saturate at B_D ± this many g (writes full_scale)"),
    ("--bumped-hold", "bumped_hold", int, "index of one outlier (bumped) hold over all holds"),
    ("--bump-deg", "bump_deg", float, "orientation error of the bumped hold, degrees (3)"),
    ("--bump-mg", "bump_mg", float, "extra specific force of the bumped hold, mg (5)"),
    ("--g-local", "g_local", float, "local gravity, m/s² (default: a random site's)"),
    ("--temperature", "temperature_c", float, "constant tumble temperature, °C (25 ± 0.5)"),
    ("--temperature-noise", "temperature_noise_c", float, "temperature read-out noise, °C"),
    ("--placement-deg", "placement_deg", float, "hand placement RMS tilt error, degrees"),
    ("--rig-error-deg", "rig_error_deg", float, "rig RMS tilt error, degrees (default 0)"),
    ("--tau", "tau_s", float, "sensor temperature lag time constant, s (default 20)"),
    ("--soak", "soak_s", float, "soak per plateau before the tumble, s (default 5·tau)"),
    ("--chamber-rate", "chamber_rate_c_per_min", float, "chamber rate between plateaus, °C/min"),
    ("--ramp-rate", "ramp_rate_c_per_min", float, "thermal-ramp rate, °C/min"),
    ("--tumbles", "n_tumbles", int, "thermal-ramp: number of tumbles during the ramp (6)"),
    ("--duration", "duration_s", float, "static-soak / trajectory duration, s (60)"),
    ("--sensor-id", "sensor_id", str, "sensor id (default SYN-<unit seed>)"),
)


def _temperatures(text: str) -> list[float]:
    try:
        vals = [float(x) for x in text.replace(";", ",").split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be numbers separated by commas, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("needs at least one temperature")
    return vals


def _setting(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"must be KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return key.strip(), parsed


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``synth`` sub-parser."""
    p = sub.add_parser(
        "synth", help=HELP,
        description=HELP + ". Two seeds: --unit-seed picks the unit (its truth), --seed the "
        "procedure and noise; a held-out recording of the same unit uses the same --unit-seed "
        "with another --seed. See docs/synthetic-data.md.",
    )
    p.add_argument("-o", "--output", metavar="OUT.h5",
                   help="output recording file; the truth goes to OUT.truth.json beside it")
    p.add_argument("--list", action="store_true", help="list the scenarios and exit")
    p.add_argument("--scenario", default="rig26", metavar="NAME",
                   help="scenario name (default rig26; see --list)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="procedure and noise seed")
    p.add_argument("--unit-seed", type=int, default=None, metavar="N",
                   help="unit seed (default: --seed)")
    p.add_argument("--temperatures", type=_temperatures, metavar="LIST",
                   help="chamber plateaus, °C, comma separated (default -40,-20,0,25,45,65,85)")
    p.add_argument("--ramp", type=_temperatures, metavar="START,END",
                   help="thermal-ramp chamber start and end, °C (default -40,85)")
    for flag, _key, typ, help_ in _FLAGS:
        p.add_argument(flag, type=typ, default=None, help=help_)
    p.add_argument("--no-quantize", action="store_true", help="do not round raw to integer counts")
    p.add_argument("--no-temperature", action="store_true",
                   help="record no temperature at all (simulated at exactly 25 °C)")
    p.add_argument("--constant-truth", action="store_true",
                   help="a unit without temperature dependence (C1 = C2 = C3 = 0)")
    p.add_argument("--record-soak", action="store_true",
                   help="thermal-plateaus: keep the ramp and soak in each recording")
    p.add_argument("--truth-datasets", action="store_true",
                   help="also write specific_force and true_temperature datasets (large)")
    p.add_argument("--set", type=_setting, action="append", default=[], metavar="KEY=VALUE",
                   help="any scenario option by name (VALUE parsed as JSON, else text)")
    p.add_argument("--csv", action="store_true",
                   help="write CSV (calibfit dialect) instead of HDF5: OUT.csv for one "
                   "recording, OUT.<name>.csv for each of several")
    p.set_defaults(func=run)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for flag, key, _typ, _h in _FLAGS:
        value = getattr(args, flag.lstrip("-").replace("-", "_"))
        if value is not None:
            out[key] = value
    if args.temperatures is not None:
        out["temperatures"] = args.temperatures
    if args.ramp is not None:
        out["ramp_c"] = args.ramp
    if args.no_quantize:
        out["quantize"] = False
    if args.no_temperature:
        out["record_temperature"] = False
    if args.constant_truth:
        out["thermal_truth"] = False
    if args.record_soak:
        out["record_soak"] = True
    out.update(dict(args.set))
    return out


def listing() -> str:
    """One line per scenario: name and description."""
    from data_synth import SCENARIOS  # reason: fast --help

    width = max(len(n) for n in SCENARIOS)
    return "\n".join(f"{n:<{width}}  {s.description}" for n, s in SCENARIOS.items())


def run(args: argparse.Namespace) -> int:
    """Simulate and write the scenario (:func:`calibfit.app.jobs.synthesize`)."""
    from calibfit.app.jobs import synthesize  # reason: fast --help

    if args.list:
        print(listing())
        return 0
    if not args.output:
        raise CalibfitError("-o OUT.h5 is required (or --list)", field="--output")
    done = synthesize(args.scenario, args.output, seed=args.seed, unit_seed=args.unit_seed,
                      options=_overrides(args), csv=args.csv, truth_datasets=args.truth_datasets)
    print(done.summary)
    return 0
