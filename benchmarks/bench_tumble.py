"""Tumble-fit accuracy against the Cramér–Rao bound, and coverage of its intervals.

Monte Carlo over simulated units (``data_synth``) of three experiments:

(a) ``rig26``              26-pose rig (faces, edges, corners), known orientation
(b) ``rig6``               six faces on a rig, known orientation
(c) ``hand18-unlabelled``  18 hand-placed poses, no labels: automatic static
                           detection, unknown orientation (frame sensor-x-xy)

Every unit is a new draw of the sensor (``unit_seed``) and of the procedure
and noise (``seed``). Noise is white (``bias_rw_mg=0``), so the Cramér–Rao
bound of each unit is exact: the Fisher information of the window-mean model
at the truth with window-mean covariance ``diag(sigma_raw²)/n``. For (a) and
(b) the bound uses the windows the fit used; for (c) it uses the true holds
(the labelled twin of the same run, trimmed like any labelled window), so a
detector that finds shorter windows than the holds pays for it in the ratio.

Printed per coefficient: ``RMSE/CRLB`` = √(mean over units of (error/σ_CRLB)²)
(1 is efficient) and the coverage of the reported 95 % intervals
(estimate ± 1.96·std). On (b) the same data are also fitted with imucal's
Ferraris calibration (``imucal.FerrarisCalibration.compute``, the
accelerometer part, which uses only the six static faces; the gyroscope
regions it also requires are filled with a dummy rotation and do not affect
the accelerometer result); its ``K_a, R_a, b_a`` map exactly into calibfit's
coefficients (``K = −R_a⁻¹·K_a⁻¹``, ``B_D + B = b_a``).

Usage::

    python benchmarks/bench_tumble.py [--units 50] [--quick] [--seed 1000]
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import dataclass

import numpy as np

from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.core import model
from calibfit.fit.fisher import FREE_KNOWN, FREE_UNKNOWN, fisher

EXPERIMENTS = {
    "a": ("rig26", "26-pose rig, known orientation"),
    "b": ("rig6", "six faces on a rig, known orientation"),
    "c": ("hand18-unlabelled", "18 hand poses, no labels (detection), unknown orientation"),
}
#: Targets of issue 3: median and worst RMSE/CRLB per experiment, coverage range.
TARGETS = {"a": 1.05, "b": 1.05, "c": 1.1}
WORST, COVERAGE = 1.5, (0.93, 0.97)
Z95 = 1.959963984540054


@dataclass(frozen=True)
class UnitResult:
    """Errors of one unit in units of its CRLB, and interval coverage."""

    z: np.ndarray  # (12,) error / σ_CRLB (NaN for gauge-fixed)
    covered: np.ndarray  # (12,) |error| ≤ 1.96·reported std
    std_over_crlb: np.ndarray  # (12,)
    z_imucal: np.ndarray | None  # (12,) imucal's error / σ_CRLB
    n_windows: int
    n_warnings: int


def crlb(values, windows, sigma_raw, known):
    """Cramér–Rao std of the 12 coefficients (0 for gauge-fixed) for these windows."""
    means = np.array([w.mean for w in windows])
    covs = np.array([np.diag(sigma_raw**2) / w.n for w in windows])
    g_ref = np.array([w.g_local * w.reference for w in windows]) if known else None
    F = fisher(values, means, covs, g_ref=g_ref, b_d=windows[0].b_d)
    free = list(FREE_KNOWN if known else FREE_UNKNOWN)
    out = np.zeros(12)
    out[free] = np.sqrt(np.diag(np.linalg.inv(F[np.ix_(free, free)])))
    return out


def imucal_values(rec, windows, g: float) -> np.ndarray:
    """imucal's Ferraris accelerometer calibration of six rig faces, as calibfit coefficients."""
    from imucal import FerrarisCalibration, FerrarisSignalRegions

    face = {}
    for w in windows:
        axis = int(np.argmax(np.abs(w.reference)))
        tag = "xyz"[axis] + ("_p" if w.reference[axis] > 0 else "_a")
        face[tag] = rec.raw[w.start : w.stop]
    n = min(len(v) for v in face.values())
    still = np.zeros((n, 3))
    regions = {f"acc_{k}": v for k, v in face.items()}
    regions |= {f"gyr_{k}": still for k in face}
    rate = rec.sample_rate_hz
    for j, ax in enumerate("xyz"):  # dummy 360° turns: the gyro half of Ferraris needs them
        turn = np.zeros((n, 3))
        turn[:, j] = -360.0 * rate / n
        regions[f"acc_{ax}_rot"] = face[f"{ax}_p"][:n]
        regions[f"gyr_{ax}_rot"] = turn
    info = FerrarisCalibration(grav=g).compute(
        FerrarisSignalRegions(**regions), sampling_rate_hz=rate, from_acc_unit="a.u.",
        from_gyr_unit="a.u.",
    )  # fmt: skip
    K = -np.linalg.inv(np.asarray(info.R_a)) @ np.linalg.inv(np.asarray(info.K_a))
    M, S = model.ms_from_k(K)
    return model.pack(M, S, np.asarray(info.b_a) - rec.b_d)


def run_unit(key: str, seed: int) -> UnitResult:
    """Simulate, fit and score one unit of experiment ``key``."""
    from data_synth import make_scenario

    name = EXPERIMENTS[key][0]
    sc = make_scenario(name, seed=seed, unit_seed=seed, bias_rw_mg=0.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cal = fit_recordings(sc.recordings, FitOptions(progress=False))
    truth = sc.truth_at()
    known = cal.frame == "reference"
    if key == "c":  # the bound from the true holds: the labelled twin of the same run
        twin = make_scenario("hand18", seed=seed, unit_seed=seed, bias_rw_mg=0.0)
        assert np.array_equal(twin.recordings[0].raw, sc.recordings[0].raw)
        windows = collect_windows(twin.recordings)
    else:
        used = {(row["recording"], row["start"]) for row in cal.fit["windows"]}
        windows = [w for w in collect_windows(sc.recordings) if (w.recording, w.start) in used]
    bound = crlb(truth, windows, sc.sigma_raw, known)
    free = bound > 0
    est, std = cal.terms[:, 0], cal.std[:, 0]
    z = np.full(12, np.nan)
    z[free] = (est - truth)[free] / bound[free]
    covered = np.zeros(12, bool)
    covered[free] = np.abs(est - truth)[free] <= Z95 * std[free]
    ratio = np.full(12, np.nan)
    ratio[free] = std[free] / bound[free]
    z_im = None
    if key == "b":
        v = imucal_values(sc.recordings[0], windows, sc.recordings[0].g_local)
        z_im = (v - truth) / bound
    return UnitResult(z, covered, ratio, z_im, len(cal.fit["windows"]), len(caught))


def summarise(key: str, results: list[UnitResult]) -> tuple[str, dict]:
    """The table of one experiment and its summary numbers."""
    Z = np.array([r.z for r in results])
    C = np.array([r.covered for r in results])
    R = np.array([r.std_over_crlb for r in results])
    free = ~np.isnan(Z[0])
    rmse = np.full(12, np.nan)
    rmse[free] = np.sqrt(np.mean(Z[:, free] ** 2, axis=0))
    cover = C.mean(axis=0)
    im = None
    if results[0].z_imucal is not None:
        im = np.sqrt(np.mean(np.array([r.z_imucal for r in results]) ** 2, axis=0))
    lines = [f"({key}) {EXPERIMENTS[key][0]}: {EXPERIMENTS[key][1]}; {len(results)} units, "
             f"{np.mean([r.n_windows for r in results]):.1f} windows/unit, "
             f"{sum(r.n_warnings for r in results)} warnings"]  # fmt: skip
    head = f"    {'coefficient':<11} {'RMSE/CRLB':>9} {'std/CRLB':>9} {'cover95':>8}"
    if im is not None:
        head += f" {'imucal RMSE/CRLB':>17}"
    lines.append(head)
    for i, n in enumerate(model.COEFF_NAMES):
        if not free[i]:
            lines.append(f"    {n:<11} {'(gauge: fixed at 0)':>28}")
            continue
        row = f"    {n:<11} {rmse[i]:9.3f} {np.mean(R[:, i]):9.3f} {100 * cover[i]:7.1f}%"
        if im is not None:
            row += f" {im[i]:17.3f}"
        lines.append(row)
    med, worst = float(np.median(rmse[free])), float(np.max(rmse[free]))
    cov_all = float(C[:, free].mean())
    ok = med <= TARGETS[key] and worst <= WORST and COVERAGE[0] <= cov_all <= COVERAGE[1]
    verdict = "PASS" if ok else "FAIL"
    summ = (f"    median RMSE/CRLB {med:.3f} (target ≤ {TARGETS[key]}), worst {worst:.3f} "
            f"(≤ {WORST}), coverage {100 * cov_all:.1f}% (93–97%): {verdict}")  # fmt: skip
    lines.append(summ)
    if im is not None:
        lines.append(f"    imucal Ferraris: median RMSE/CRLB {np.median(im):.3f}, worst "
                     f"{np.max(im):.3f}; calibfit/imucal RMSE ratio per coefficient: median "
                     f"{np.median(rmse / im):.3f}, max {np.max(rmse / im):.3f}")  # fmt: skip
    return "\n".join(lines), {"median": med, "worst": worst, "coverage": cov_all, "pass": ok}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its table; exit status 1 when a target is missed."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--units", type=int, default=50, help="units per experiment (default 50)")
    p.add_argument("--quick", action="store_true", help="10 units per experiment (a smoke run)")
    p.add_argument("--seed", type=int, default=1000, help="first unit's seed (default 1000)")
    p.add_argument("--experiments", default="abc", help="which of a, b, c to run (default abc)")
    args = p.parse_args(argv)
    n = 10 if args.quick else args.units
    ok = True
    print(f"calibfit tumble benchmark: {n} units per experiment, white noise "
          "(bias_rw_mg=0), CRLB at the truth")  # fmt: skip
    for key in args.experiments:
        t0 = time.perf_counter()
        results = [run_unit(key, args.seed + u) for u in range(n)]
        text, summ = summarise(key, results)
        print()
        print(text)
        print(f"    ({time.perf_counter() - t0:.1f} s)")
        ok &= summ["pass"]
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
