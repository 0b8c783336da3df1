"""Gyroscope and magnetometer accuracy against the Cramér–Rao bound, and interval coverage.

Monte Carlo over simulated units (``data_synth.imu``): every unit is a new
draw of the sensor (``unit_seed``) and of the procedure and noise (``seed``).
Experiments (the :data:`EXPERIMENTS` dict; each entry is a function of one
unit's seed returning that unit's errors in CRLB units and its coverage):

``rate-table``
    The gyroscope on a single-axis rate table: each axis up and down, ±30,
    ±90, ±180 °/s and at rest (19 holds of 10 s at 100 Hz), Earth's rate in
    ``rate_reference``; the known-reference fit, frame ``reference``. The
    bound: the Fisher information of the window means (white noise, the
    true per-sample σ plus the 1/12 count² of rounding, over the samples
    each window used) at the truth, 12 coefficients.
``mag-aligned``
    A static tumble of the whole unit (24 holds of 5 s): the accelerometer
    fitted first (frame ``sensor-x-xy``), then the magnetometer's magnitude
    fit, its rotation by the dip constraint and the joint magnitude-and-dip
    refinement (``--accel``), frame ``accelerometer``. The bound: the Fisher
    information of the whole experiment — the accelerometer's and the
    magnetometer's window means as functions of the 12 magnetometer
    coefficients, the 9 free accelerometer coefficients, the dip and the
    orientation of every hold (3 each) — so the accelerometer's uncertainty
    is in it.
``hand-tumble``
    A hand tumble (18 holds, hand motions between them; see
    ``bench_gyro_hand.py``, which prints this experiment with imu_tk's
    published method side by side): the accelerometer fitted first, the
    gyroscope from the holds and motions, frame ``accelerometer``. The
    bound: the motion-integration model's Fisher information with the
    accelerometer's direction uncertainty propagated.

Printed per coefficient: ``RMSE/CRLB`` = √(mean over units of (error/σ_CRLB)²)
(1 is efficient) and the coverage of the reported 95 % intervals
(estimate ± 1.96·std). Targets: median RMSE/CRLB ≤ 1.1, coverage 93–97 %.

Usage::

    python benchmarks/bench_gyro_mag.py [--units 100] [--quick] [--seed 5000] [--only rate-table]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

import data_synth.imu as imu
from calibfit.app.pipeline import FitOptions, fit_files
from calibfit.core import model
from calibfit.io.coefficients import write_coefficients

Z95 = 1.959963984540054
MEDIAN_TARGET, COVERAGE = 1.1, (0.93, 0.97)
_FREE_XY = [2, 4, 5, 6, 7, 8, 9, 10, 11]  # the accelerometer's sensor-x-xy gauge


@dataclass(frozen=True)
class UnitResult:
    """One unit: error / σ_CRLB and whether the 95 % interval covered the truth, per coefficient."""

    z: np.ndarray
    covered: np.ndarray
    std_over_crlb: np.ndarray


def _window_cov(sigma: np.ndarray, n: int) -> np.ndarray:
    return np.diag(sigma**2 + 1.0 / 12.0) / n


def _fisher(jac: np.ndarray, covs: list[np.ndarray]) -> np.ndarray:
    """``Jᵀ·Σ⁻¹·J`` over blocks of 3 rows with covariances ``covs``."""
    F = np.zeros((jac.shape[1], jac.shape[1]))
    for i, c in enumerate(covs):
        Ji = jac[3 * i:3 * i + 3]
        F += Ji.T @ np.linalg.solve(c, Ji)
    return F


def _numeric_jac(f: Callable[[np.ndarray], np.ndarray], x0: np.ndarray,
                 steps: np.ndarray) -> np.ndarray:
    cols = []
    for k in range(x0.size):
        up, dn = x0.copy(), x0.copy()
        up[k] += steps[k]
        dn[k] -= steps[k]
        cols.append((f(up) - f(dn)) / (2 * steps[k]))
    return np.column_stack(cols)


def _scales(values: np.ndarray) -> np.ndarray:
    s = float(np.mean(np.abs(values[6:9])))
    return np.concatenate([np.full(6, 1e-4), np.full(3, 1e-4 * s), np.full(3, 1e-2 * s)])


def _result(est: np.ndarray, std: np.ndarray, truth: np.ndarray, crlb: np.ndarray,
            free: np.ndarray) -> UnitResult:
    z = np.full(12, np.nan)
    cov = np.full(12, np.nan)
    ratio = np.full(12, np.nan)
    z[free] = (est[free] - truth[free]) / crlb[free]
    cov[free] = np.abs(est[free] - truth[free]) <= Z95 * std[free]
    ratio[free] = std[free] / crlb[free]
    return UnitResult(z, cov, ratio)


def rate_table(seed: int, work: Path) -> UnitResult:
    """One unit on the rate table (see the module docstring)."""
    truth = imu.draw_imu(seed)
    rec = imu.rate_table(truth, seed + 1)
    path = work / f"rt{seed}.h5"
    imu.write_imu(path, [rec], truth)
    cal = fit_files([path], FitOptions(sensor="gyroscope", mcmc=False))
    t = truth.gyro.terms[:, 0]
    rates = rec.datasets["rate_reference"]
    rows = cal.fit["windows"]
    covs = [_window_cov(truth.sigma["gyroscope"], r["n"]) for r in rows]
    ref = np.array([rates[r["label"]] for r in rows])

    def means(v: np.ndarray) -> np.ndarray:
        terms = np.zeros((12, 4))
        terms[:, 0] = v
        return model.inverse(ref, terms, None, np.zeros(3)).ravel()

    F = _fisher(_numeric_jac(means, t.copy(), _scales(t)), covs)
    crlb = np.sqrt(np.diag(np.linalg.inv(F)))
    return _result(cal.terms[:, 0], cal.std[:, 0], t, crlb, np.arange(12))


def _mag_bound(truth: imu.ImuTruth, rec: imu.Recorded, rows: list[dict]) -> np.ndarray:
    """σ_CRLB of the 12 magnetometer coefficients for the whole tumble (module docstring)."""
    g = float(rec.attrs["g_local"])
    F_ut, dip = float(rec.attrs["field_ut"]), np.radians(float(rec.attrs["dip_deg"]))
    holds = [int(r["label"]) for r in rows]
    assert rec.orientations is not None
    C0 = [rec.orientations[lab] for lab in holds]
    m_t, a_t = truth.mag.terms[:, 0], truth.accel.terms[:, 0]
    x0 = np.concatenate([m_t, a_t[_FREE_XY], [dip], np.zeros(3 * len(holds))])

    def means(x: np.ndarray) -> np.ndarray:
        m_terms, a_terms = np.zeros((12, 4)), np.zeros((12, 4))
        m_terms[:, 0] = x[:12]
        a_terms[:, 0] = a_t
        a_terms[_FREE_XY, 0] = x[12:21]
        f_ned = F_ut * np.array([np.cos(x[21]), 0.0, np.sin(x[21])])
        out = []
        for k, C in enumerate(C0):
            Ck = Rotation.from_rotvec(x[22 + 3 * k:25 + 3 * k]).as_matrix() @ C
            out.append(model.inverse(Ck @ np.array([0.0, 0.0, -g]), a_terms, None, np.zeros(3)))
            out.append(model.inverse(Ck @ f_ned, m_terms, None, np.zeros(3)))
        return np.concatenate(out)

    steps = np.concatenate([_scales(m_t), _scales(a_t)[_FREE_XY], [1e-5],
                            np.full(3 * len(holds), 1e-5)])
    covs = []
    for r in rows:
        covs += [_window_cov(truth.sigma["accelerometer"], r["n"]),
                 _window_cov(truth.sigma["magnetometer"], r["n"])]
    F = _fisher(_numeric_jac(means, x0, steps), covs)
    return np.sqrt(np.diag(np.linalg.inv(F))[:12])


def mag_aligned(seed: int, work: Path) -> UnitResult:
    """One unit's tumble: accelerometer, then the magnetometer aligned to it."""
    truth = imu.draw_imu(seed)
    rec = imu.static_tumble(truth, seed + 1)
    path = work / f"tb{seed}.h5"
    imu.write_imu(path, [rec], truth)
    accel = fit_files([path], FitOptions(mcmc=False))
    a_path = work / f"a{seed}.json"
    write_coefficients(accel, a_path)
    cal = fit_files([path], FitOptions(sensor="magnetometer", mcmc=False, accel=str(a_path)))
    crlb = _mag_bound(truth, rec, list(cal.fit["windows"]))
    return _result(cal.terms[:, 0], cal.std[:, 0], truth.mag.terms[:, 0], crlb, np.arange(12))


#: The experiments: name → (one unit's result from its seed and a work folder, description).
#: ``handgyro`` adds the hand-tumble gyroscope here.
def hand_tumble(seed: int, work: Path) -> UnitResult:
    """The hand-tumble gyroscope of ``bench_gyro_hand.py`` (its unit, without imu_tk's fit)."""
    import bench_gyro_hand

    r = bench_gyro_hand.run_unit(seed, bench_gyro_hand.default_spec(), imu_tk=False)
    return _result(r["err"], r["std"], np.zeros(12), r["crlb"], np.ones(12, dtype=bool))


EXPERIMENTS: dict[str, tuple[Callable[[int, Path], UnitResult], str]] = {
    "rate-table": (rate_table, "gyroscope on a rate table, 19 holds, known rates"),
    "mag-aligned": (mag_aligned, "magnetometer tumble (24 holds), aligned to the accelerometer"),
    "hand-tumble": (hand_tumble, "hand tumble (18 holds, motions between them): gyroscope "
                    "referred to the accelerometer (imu_tk side by side: bench_gyro_hand.py)"),
}


def summarise(name: str, results: list[UnitResult]) -> tuple[str, bool]:
    """The table of one experiment, and whether it met the targets."""
    Z = np.array([r.z for r in results])
    C = np.array([r.covered for r in results])
    R = np.array([r.std_over_crlb for r in results])
    rmse = np.sqrt(np.nanmean(Z**2, axis=0))
    cover = np.nanmean(C, axis=0)
    ratio = np.nanmedian(R, axis=0)
    lines = [f"{name}: {len(results)} units — {EXPERIMENTS[name][1]}",
             f"  {'coef':6s} {'RMSE/CRLB':>10s} {'coverage':>9s} {'std/CRLB':>9s}"]
    for k, n in enumerate(model.COEFF_NAMES):
        lines.append(f"  {n:6s} {rmse[k]:10.3f} {100 * cover[k]:8.1f}% {ratio[k]:9.3f}")
    med, lo, hi = float(np.median(rmse)), float(np.min(cover)), float(np.max(cover))
    pooled = float(np.mean(C))
    ok = med <= MEDIAN_TARGET and COVERAGE[0] <= pooled <= COVERAGE[1]
    lines.append(f"  median RMSE/CRLB {med:.3f} (target ≤ {MEDIAN_TARGET}); coverage pooled "
                 f"{100 * pooled:.1f}% (per coefficient {100 * lo:.1f}–{100 * hi:.1f}%, target "
                 f"93–97%): {'MET' if ok else 'NOT MET'}")
    return "\n".join(lines), ok


def main(argv: list[str] | None = None) -> int:
    """Run the experiments and print their tables."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--units", type=int, default=100, help="simulated units per experiment")
    p.add_argument("--quick", action="store_true", help="smoke run: 5 units per experiment")
    p.add_argument("--seed", type=int, default=5000, help="first unit seed")
    p.add_argument("--only", choices=sorted(EXPERIMENTS), action="append",
                   help="run only these experiments")
    args = p.parse_args(argv)
    if args.quick:
        args.units = 5
    names = args.only or list(EXPERIMENTS)
    all_ok = True
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name in names:
            run, _ = EXPERIMENTS[name]
            t0 = time.perf_counter()
            results = [run(args.seed + 2 * u, Path(tmp)) for u in range(args.units)]
            table, ok = summarise(name, results)
            all_ok &= ok
            print(table)
            print(f"  ({time.perf_counter() - t0:.0f} s)\n")
    return 0 if all_ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
