"""What the autopilot and VectorNav exports lose, through each firmware's own code path.

For ``--units`` simulated VN-100-class accelerometers (|S| ≈ 208.8 counts per
m/s², misalignment σ = 1e-3, scale tempco σ = 150 ppm/°C, bias tempco ≈ 0.1
mg/°C, fitted over −40…85 °C) this prints, per export, the median and range
of the stated loss (the written file parsed back and run through
:mod:`calibfit.core.firmware`) and, side by side in the same run, what the
format's bare equation would give (no thresholds, ids, enable flags or
republish rule): the difference is what the firmware's rules cost. Then the
three special cases of issue 15: a unit whose corrections are below PX4's 0.01
threshold, the PX4 file without a device id, and a bias-only unit fitted to
85 °C on ArduPilot.

    python benchmarks/bench_export_loss.py --units 20
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.firmware import px4 as fw_px4
from calibfit.outputs.export import ExportOptions, render_checked
from calibfit.outputs.export._common import driver_input
from calibfit.outputs.export._loss import compute_loss

K = 208.8


def unit(seed: int, *, misalignment: bool = True, scale_tempco: bool = True) -> Calibration:
    """One simulated unit (the distribution of tests/test_export_common.make_terms)."""
    rng = np.random.default_rng(seed)
    t = np.zeros((12, 4))
    if misalignment:
        t[0:6, 0] = rng.normal(0, 1e-3, 6)
        t[0:6, 1] = rng.normal(0, 2e-6, 6)
    s0 = -K * (1 + rng.normal(0, 0.01, 3))
    t[6:9, 0] = s0
    if scale_tempco:
        t[6:9, 1] = s0 * rng.normal(0, 150e-6, 3)
        t[6:9, 2] = s0 * rng.normal(0, 1e-6, 3)
    t[9:12, 0] = rng.normal(0, 30, 3)
    t[9:12, 1] = rng.normal(0, 0.2, 3)
    t[9:12, 2] = rng.normal(0, 2e-3, 3)
    t[9:12, 3] = rng.normal(0, 2e-5, 3)
    return Calibration(f"U{seed}", "counts", "reference", np.full(3, 32768.0), t,
                       np.abs(t) * 1e-3 + 1e-12, "laplace", valid_temperature_c=(-40.0, 85.0))


def bare_px4(cal: Calibration) -> float:
    """PX4's equation on the fitted numbers, every firmware rule off (what the loss used to be).

    ``(x − o_T(T) − o) ⊙ s`` with ``o = B0/k``, ``s = −k/S(25 °C)`` and the bias
    cubic ``o_T`` held at the ends of the fitted range, at the sample's own
    temperature: no ids, no enable flag, no 0.01 threshold, no republish rule.
    """
    lo, hi = cal.valid_temperature_c
    o = cal.terms[9:12, 0] / K
    s = -K / cal.terms[6:9, 0]

    def correct(raw, t):
        d = min(max(t, lo), hi) - 25.0
        th = (cal.terms[9:12, 1] * d + cal.terms[9:12, 2] * d**2 + cal.terms[9:12, 3] * d**3) / K
        return (driver_input(raw, cal, K) - th - o) * s

    return compute_loss(cal, correct).worst_mg


def stats(v: list[float]) -> str:
    a = np.array(v)
    return f"{np.median(a):8.3f} mg  ({a.min():.3f}–{a.max():.3f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=20, help="simulated units (default 20)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    full = ExportOptions(nominal_scale=K, device_id=2490378, tc_enable=True)
    plain = ExportOptions(nominal_scale=K)
    rows: dict[str, list[float]] = {k: [] for k in (
        "px4 (ids, --tc-enable)", "px4 bare equation (old claim)", "px4 no ids",
        "px4 no ids: if ids match", "ardupilot", "vectornav", "px4 at 25 °C", "ardupilot at 25 °C")}
    for s in range(args.units):
        cal = unit(s)
        _, _, loss = render_checked(cal, "px4", full)
        rows["px4 (ids, --tc-enable)"].append(loss.worst_mg)
        rows["px4 at 25 °C"].append(loss.reference_mg)
        rows["px4 bare equation (old claim)"].append(bare_px4(cal))
        _, _, loss = render_checked(cal, "px4", plain)
        rows["px4 no ids"].append(loss.worst_mg)
        rows["px4 no ids: if ids match"].append(loss.scenarios[0][1])
        _, _, loss = render_checked(cal, "ardupilot", plain)
        rows["ardupilot"].append(loss.worst_mg)
        rows["ardupilot at 25 °C"].append(loss.reference_mg)
        rows["vectornav"].append(render_checked(cal, "vectornav", plain)[2].worst_mg)
    print(f"{args.units} simulated units, fitted over -40…85 °C; stated loss, median (range)")
    for name, v in rows.items():
        print(f"  {name:30s} {stats(v)}")

    print("special cases")
    small = model.identity_terms(scale=-K)
    small[6:9, 0] = -K / (1 + np.array([0.004, -0.005, 0.003]))
    small[9:12, 0] = np.array([0.004, -0.003, 0.005]) * K
    cal = Calibration("SMALL", "counts", "reference", np.zeros(3), small, np.zeros((12, 4)),
                      "truth", valid_temperature_c=(15.0, 35.0))
    _, _, loss = render_checked(cal, "px4", ExportOptions(nominal_scale=K, device_id=1))
    print(f"  px4, offsets 0.7 mg and scales 0.7 % (under 0.01): stated {loss.worst_mg:.3f} mg, "
          f"bare equation {bare_px4(cal):.2e} mg")
    _, _, loss = render_checked(cal, "px4", ExportOptions(nominal_scale=K, device_id=1,
                                                           tc_enable=True))
    print(f"    the same with --tc-enable (offsets carried in TC_A0_X0): {loss.worst_mg:.3f} mg")
    cal = unit(101, misalignment=False, scale_tempco=False)
    _, _, loss = render_checked(cal, "ardupilot", plain)
    print(f"  ardupilot, bias-only unit to 85 °C (TMAX 85 kept): {loss.worst_mg:.2e} mg")
    scale_ignored = sum(not fw_px4.change_taken(np.ones(3), -K / unit(s).terms[6:9, 0])
                        for s in range(args.units))
    print(f"  units whose scales PX4 ignores (|s - 1| <= 0.01): {scale_ignored} of {args.units}")
    print(f"total {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
