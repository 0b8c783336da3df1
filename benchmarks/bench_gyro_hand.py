"""Hand-tumble gyroscope: accuracy against the Cramér–Rao bound, coverage, and imu_tk side by side.

Experiment "hand tumble (18 holds, motions between them)": every unit is a
new draw of the accelerometer and the gyroscope (``data_synth.motions``), held
by hand in 18 orientations (faces and edges of a cube, random heading; the
first hold 10 s, the others 2–4 s) and turned between them in 1–3 s at up to
a few hundred °/s. MEMS-class noise: angle random walk 0.3 °/√h, bias
instability 5 °/h (Gauss–Markov, 100 s), accelerometer 0.14 mg/√Hz, 200 Hz,
the Earth's rate at the site (latitude 45°).

Both estimators see the same data and the same accelerometer calibration
(calibfit's norm fit of the same holds):

- **calibfit**: :func:`calibfit.fit.gyro_motion.fit_gyro_motion` (static
  windows and motions, exponential map at the recorded sample times, full
  residual covariance with the accelerometer's direction uncertainty
  propagated, bias refined, the Earth's rate removed).
- **imu_tk as published** (Tedaldi, Pretto, Menegatti, ICRA 2014): the bias
  is the mean of the first (initial) static interval; the 9 terms of
  ``T·K`` by unweighted Levenberg–Marquardt on ``u_j − Rᵀ·u_i`` with
  the calibrated accelerometer's normalised window means, ``R`` by fixed-step
  RK4 quaternion integration at the nominal period (rate linear between
  samples, renormalised each step). Written here as a reference, not in the
  package; started from calibfit's start values (which can only help it).

The truth of ``B`` is the bias this tumble sees: the unit's long-run bias
offset by the bias instability's state averaged over the tumble (no fit of
one tumble can tell them apart; the turn-on and run-to-run spread is the
Allan floor's business, not the fit's). The bound (CRLB) of each unit is
``(JᵀΣ⁻¹J)⁻¹`` of the motion-integration model at the truth, with the
accelerometer's direction covariance propagated
(:func:`calibfit.fit.gyro_motion.crlb`), the window-to-window bias wander
``τ²`` from the simulated path and the true Earth's rate in each window.
Printed per coefficient:
RMSE/CRLB = √(mean over units of (error/σ_CRLB)²), the coverage of calibfit's
95 % intervals, and imu_tk's RMSE over calibfit's.

Usage::

    python benchmarks/bench_gyro_hand.py [--units 100] [--seed 5000] [--clock-ppm 0]
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np
from scipy import optimize

from calibfit.core import model
from calibfit.core.recording import Recording
from calibfit.fit import gyro_model as gm
from calibfit.fit.gravity_directions import gravity_directions
from calibfit.fit.gyro_motion import build_problem, crlb, fit_gyro_motion, start_values
from calibfit.fit.tumble import fit_tumble
from calibfit.windows.collect import collect_windows
from data_synth.motions import MotionSpec, draw_gyro_terms, hand_tumble
from data_synth.truth import draw_truth

Z95 = 1.959963984540054
TARGET, COVERAGE = 1.1, (0.93, 0.97)


# --------------------------------------------------------------- imu_tk reference
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    w2, x2, y2, z2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2],
                    axis=-1)


def _qmat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return np.stack([np.stack(r, -1) for r in rows], axis=-2)


def rk4_rotations(rates: np.ndarray, dt: float) -> np.ndarray:
    """imu_tk's ``quatIntegrationStepRK4`` over padded rate sequences.

    rates: (..., n, 3), zero-padded after each motion's end (a zero rate leaves
    ``q`` unchanged). Returns the rotation matrices (..., 3, 3).
    """
    q = np.zeros((*rates.shape[:-2], 4))
    q[..., 0] = 1.0

    def omega(w: np.ndarray) -> np.ndarray:
        return np.concatenate([np.zeros((*w.shape[:-1], 1)), w], axis=-1)

    for k in range(rates.shape[-2] - 1):
        w0, w1 = rates[..., k, :], rates[..., k + 1, :]
        w01 = omega(0.5 * (w0 + w1))
        k1 = 0.5 * _qmul(q, omega(w0))
        k2 = 0.5 * _qmul(q + 0.5 * dt * k1, w01)
        k3 = 0.5 * _qmul(q + 0.5 * dt * k2, w01)
        k4 = 0.5 * _qmul(q + dt * k3, omega(w1))
        q = q + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return _qmat(q)


def imu_tk_gyro(prob: gm.GyroProblem, first: np.ndarray, p_start: np.ndarray, rate_hz: float
                ) -> np.ndarray:
    """The published method: bias of the first static interval, then 9 terms by unweighted LM."""
    u = prob.dirs.u
    n = max(len(m.raw) for m in prob.motions)
    raw = np.zeros((len(prob.motions), n, 3))
    mask = np.zeros((len(prob.motions), n, 1))
    for k, m in enumerate(prob.motions):
        raw[k, :len(m.raw)] = m.raw
        mask[k, :len(m.raw)] = 1.0
    ui = np.array([u[m.i] for m in prob.motions])
    uj = np.array([u[m.j] for m in prob.motions])
    bias = first

    def res_many(ks: np.ndarray) -> np.ndarray:  # ks (P, 9) -> (P, 3M)
        K = ks.reshape(-1, 1, 1, 3, 3)
        rates = np.einsum("pmnij,mnj->pmni", K, bias - raw) * mask
        R = rk4_rotations(rates, 1.0 / rate_hz)
        return (uj - np.einsum("pmji,mj->pmi", R, ui)).reshape(len(ks), -1)

    def jac(k: np.ndarray) -> np.ndarray:
        h = 1e-7 * np.max(np.abs(k))
        batch = np.vstack([k, k + h * np.eye(9)])
        r = res_many(batch)
        return ((r[1:] - r[0]) / h).T

    sol = optimize.least_squares(lambda k: res_many(k[None])[0], p_start[:9], jac=jac, method="lm")
    return np.concatenate([sol.x, bias])


# --------------------------------------------------------------- one unit
def default_spec(**kw: object) -> MotionSpec:
    """The experiment's procedure: 18 holds, MEMS noise, the Earth's rate at 45°."""
    return MotionSpec(**{"latitude_deg": 45.0, **kw})  # type: ignore[arg-type]


def run_unit(seed: int, spec: MotionSpec, *, imu_tk: bool = True) -> dict[str, np.ndarray]:
    """Simulate one unit and fit it (both ways); errors, calibfit std and the CRLB std."""
    rng = np.random.default_rng(seed)
    acc = draw_truth(rng, frame="sensor-x-xy", thermal=False, sensor_id=f"HG-{seed}")
    gt = draw_gyro_terms(rng)
    ht = hand_tumble(spec, acc.terms, gt, rng)
    rec = Recording(name="tumble", sensor_id=acc.sensor_id, sample_rate_hz=spec.rate_hz,
                    raw_units="counts", time=ht.time, raw=ht.accel_raw, pose=ht.pose,
                    g_local=spec.g_local)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        afit = fit_tumble(collect_windows([rec]))
        wins = afit.windows
        dirs = gravity_directions(np.array([w.mean for w in wins]),
                                  np.array([w.cov_mean for w in wins]), afit.values,
                                  acc.b_d, frame="sensor-x-xy", same_data=True)
        ranges = [(w.start, w.stop) for w in wins]
        fit = fit_gyro_motion(ht.time, ht.gyro_raw, ranges, dirs, latitude_deg=spec.latitude_deg)
    M, S, _ = model.unpack(gt[:, 0])
    B = ht.bias_during(gt)  # the bias this tumble sees (bias instability's offset included)
    truth = model.pack(M, S, B)
    p_true = np.concatenate([model.k_from_ms(M, S).ravel(), B])
    prob, _ = build_problem(ht.time, ht.gyro_raw, ranges, dirs)
    wander = np.array([ht.rate_bias[a:b].mean(axis=0) for a, b in ranges])
    wander = -S * np.linalg.solve(M, (wander - ht.rate_bias.mean(axis=0)).T).T
    prob = replace(prob, tau2=np.mean(wander**2, axis=0))
    if spec.latitude_deg is not None:  # the true Earth's rate in each window
        lat = np.radians(spec.latitude_deg)
        w_e = 7.292115e-5 * np.array([np.cos(lat), 0.0, -np.sin(lat)])
        prob = replace(prob, earth=np.array([ht.attitude[(a + b) // 2].T @ w_e for a, b in ranges]))
    bound = np.sqrt(np.diag(crlb(p_true, prob, np.zeros(3))))
    imu = np.full(12, np.nan)
    if imu_tk:
        first = prob.static_mean[0]
        p_imu = imu_tk_gyro(prob, first, start_values(prob, -np.ones(3)), spec.rate_hz)
        imu = gm.values_from_p(p_imu, np.zeros(3))
    return {"err": fit.values - truth, "std": fit.std, "crlb": bound, "err_imu": imu - truth,
            "S": S, "dropped": np.array([len(fit.dropped)])}


def _units(name: str, S: np.ndarray) -> tuple[str, float]:
    i = model.COEFF_NAMES.index(name)
    if i < 6:
        return "mrad", 1e3
    if i < 9:
        return "ppm", 1e6 / float(np.sqrt(np.mean(S[:, i - 6] ** 2)))
    return "°/h", 180 / np.pi * 3600 / float(np.sqrt(np.mean(S[:, i - 9] ** 2)))


def main() -> int:
    """Run the experiment and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--units", type=int, default=100, help="simulated units (default 100)")
    ap.add_argument("--seed", type=int, default=5000, help="first unit's seed (default 5000)")
    ap.add_argument("--clock-ppm", type=float, default=0.0,
                    help="sensor clock error against the nominal rate (default 0)")
    ap.add_argument("--jitter-us", type=float, default=0.0,
                    help="sample-time jitter, µs (default 0)")
    ap.add_argument("--bias-instability", type=float, default=5.0,
                    help="gyroscope bias instability, °/h (default 5)")
    ap.add_argument("--latitude", type=float, default=45.0,
                    help="site latitude (default 45; nan: no Earth rate)")
    args = ap.parse_args()
    spec = default_spec(bias_instability_deg_h=args.bias_instability, clock_ppm=args.clock_ppm,
                        jitter_s=args.jitter_us * 1e-6,
                        latitude_deg=None if np.isnan(args.latitude) else args.latitude)
    t0 = time.perf_counter()
    rows = [run_unit(args.seed + k, spec) for k in range(args.units)]
    el = time.perf_counter() - t0
    err = np.array([r["err"] for r in rows])
    std = np.array([r["std"] for r in rows])
    bound = np.array([r["crlb"] for r in rows])
    err_imu = np.array([r["err_imu"] for r in rows])
    S = np.array([r["S"] for r in rows])
    ratio = np.sqrt(np.mean((err / bound) ** 2, axis=0))
    ratio_imu = np.sqrt(np.mean((err_imu / bound) ** 2, axis=0))
    cover = np.mean(np.abs(err) <= Z95 * std, axis=0)
    print(f"hand tumble (18 holds, motions between them): {args.units} units, "
          f"clock {args.clock_ppm:g} ppm, jitter {args.jitter_us:g} µs, latitude {args.latitude:g}°"
          f", {el:.0f} s")
    print(f"{'coef':6s} {'unit':5s} {'CRLB':>9s} {'calibfit':>9s} {'imu_tk':>9s} "
          f"{'cf/CRLB':>8s} {'tk/CRLB':>8s} {'tk/cf':>6s} {'cover':>6s}")
    for i, name in enumerate(model.COEFF_NAMES):
        unit, f = _units(name, S)
        rc = np.sqrt(np.mean(err[:, i] ** 2)) * f
        rt = np.sqrt(np.mean(err_imu[:, i] ** 2)) * f
        cb = np.sqrt(np.mean(bound[:, i] ** 2)) * f
        print(f"{name:6s} {unit:5s} {cb:9.4g} {rc:9.4g} {rt:9.4g} {ratio[i]:8.3f} "
              f"{ratio_imu[i]:8.3f} {rt / rc:6.2f} {cover[i]:6.3f}")
    med = float(np.median(ratio))
    print(f"median RMSE/CRLB: calibfit {med:.3f} (target ≤ {TARGET}), imu_tk "
          f"{np.median(ratio_imu):.3f}; coverage {cover.min():.3f}–{cover.max():.3f} "
          f"(mean {cover.mean():.3f}; target {COVERAGE[0]}–{COVERAGE[1]}); motions dropped: "
          f"{int(sum(r['dropped'][0] for r in rows))}")
    ok = med <= TARGET and COVERAGE[0] <= cover.mean() <= COVERAGE[1] and np.all(
        ratio <= ratio_imu * 1.02)
    print("targets met" if ok else "TARGETS NOT MET")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
