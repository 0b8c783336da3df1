"""Thermal fit benchmark: coverage of the 95 % intervals, RMSE against the Cramér–Rao bound, speed.

Over ``--units`` synthetic units (data_synth scenarios ``thermal-plateaus``,
7 plateaus × 26-pose rig, and ``thermal-ramp``, one ramp −40→85 °C with
18-pose tumbles repeated during it), each with its own truth and noise:

- coverage: how often the 95 % interval of C(T) contains the true C(T), at
  −40, −10, 25, 60, 85 °C (clipped to each unit's fitted range), per
  coefficient (pooled over the temperatures);
- RMSE of C(T) over the fitted range (7 temperatures spanning it) divided by
  the Cramér–Rao bound of C(T) from the full 48-term Fisher information
  (:func:`calibfit.fit.joint.thermal_fisher` at the truth, weighted by the true
  window-mean covariance ``sigma_raw²/n``, white noise and quantization);
  the noise is white (``bias_rw_mg=0``) so that bound is exact; the median
  over coefficients and temperatures is printed;
- two-stage (emcee on plateaus; weighted least squares on the ramp, to keep
  the run short) and joint (Laplace) side by side;
- speed: the whole ``calibfit fit`` command, MCMC on, on a 7-plateau × 26-pose
  file written by ``calibfit synth``, as a subprocess.

The Monte Carlo calls the library directly (:func:`calibfit.fit.thermal.fit_thermal`
on the windows of :func:`calibfit.app.pipeline.collect_windows`) with the default
MCMC settings of ``calibfit fit``. Run: ``nice python benchmarks/bench_thermal.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from calibfit.app.pipeline import collect_windows
from calibfit.core import model
from calibfit.core.errors import CalibfitWarning
from calibfit.fit.joint import free_terms, thermal_fisher
from calibfit.fit.thermal import ThermalOptions, fit_thermal
from data_synth.scenarios import make_scenario

COVER_T = (-40.0, -10.0, 25.0, 60.0, 85.0)
Z95 = 1.959963984540054


def _crlb_cov(truth: np.ndarray, windows, sigma) -> np.ndarray:
    var = np.asarray(sigma) ** 2  # white noise and quantization
    tw = [dataclasses.replace(w, cov_mean=np.diag(var / w.n)) for w in windows]
    F = thermal_fisher(truth, tw, known=True)
    free = free_terms([3] * 12, known=True)
    Ff = F[np.ix_(free, free)]
    d = np.sqrt(np.diag(Ff))
    cov = np.zeros_like(F)
    cov[np.ix_(free, free)] = np.linalg.inv(Ff / np.outer(d, d)) / np.outer(d, d)
    return cov


def _curve_sd(cov: np.ndarray, P: np.ndarray) -> np.ndarray:
    """sd of C(T) per coefficient: (12, nT)."""
    out = np.zeros((12, P.shape[0]))
    for c in range(12):
        b = cov[4 * c : 4 * c + 4, 4 * c : 4 * c + 4]
        out[c] = np.sqrt(np.clip(np.einsum("ti,ij,tj->t", P, b, P), 0, None))
    return out


def _intervals(fit, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """95 % intervals of C(T): posterior quantiles with MCMC, ±1.96 sd otherwise."""
    if fit.posteriors:
        lo = np.zeros((12, P.shape[0]))
        hi = np.zeros_like(lo)
        for c, name in enumerate(model.COEFF_NAMES):
            p = fit.posteriors[name]
            k = p.n_terms
            curve = p.samples[:, :k] @ P[:, :k].T
            lo[c], hi[c] = np.quantile(curve, [0.025, 0.975], axis=0)
        return lo, hi
    mid = fit.terms @ P.T
    sd = _curve_sd(fit.covariance, P)
    return mid - Z95 * sd, mid + Z95 * sd


def one_unit(scenario: str, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """Fit one unit both ways; errors, CRLB sd and coverage flags."""
    sc = make_scenario(scenario, seed=seed, bias_rw_mg=0.0)
    windows = collect_windows(sc.recordings)
    lo_t = min(w.temperature_c for w in windows)
    hi_t = max(w.temperature_c for w in windows)
    t_cov = np.unique(np.clip(COVER_T, lo_t, hi_t))
    t_rmse = np.linspace(lo_t, hi_t, 7)
    Pc = np.vander(t_cov - 25.0, 4, increasing=True)
    Pr = np.vander(t_rmse - 25.0, 4, increasing=True)
    truth = sc.truth.terms
    crlb = _crlb_cov(truth, windows, sc.sigma_raw)
    out = {}
    for est in ("two-stage", "joint"):
        mcmc = est == "two-stage" and scenario == "thermal-plateaus"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CalibfitWarning)
            fit = fit_thermal(windows, ThermalOptions(estimate=est), mcmc=mcmc,
                              rng=np.random.default_rng(seed + 10**6))
        lo, hi = _intervals(fit, Pc)
        true_c = truth @ Pc.T
        out[est] = {
            "cover": ((lo <= true_c) & (true_c <= hi)).astype(float),  # (12, nT)
            "err2": (fit.terms @ Pr.T - truth @ Pr.T) ** 2,
            "crlb2": _curve_sd(crlb, Pr) ** 2,
        }
    return out


def monte_carlo(scenario: str, units: int, seed0: int) -> dict[str, dict[str, np.ndarray]]:
    """Run ``units`` units; per estimator: coverage (12,), RMSE/CRLB (12, 7)."""
    acc: dict[str, dict[str, list]] = {}
    t0 = time.time()
    for u in range(units):
        r = one_unit(scenario, seed0 + u)
        for est, d in r.items():
            a = acc.setdefault(est, {"cover": [], "err2": [], "crlb2": []})
            for k, v in d.items():
                a[k].append(v)
        if (u + 1) % 10 == 0:
            print(f"  {scenario}: {u + 1}/{units} units, {time.time() - t0:.0f} s",
                  file=sys.stderr, flush=True)
    res = {}
    for est, a in acc.items():
        cover = np.array([c.mean(axis=1) for c in a["cover"]]).mean(axis=0)
        ratio = np.sqrt(np.mean(a["err2"], axis=0) / np.mean(a["crlb2"], axis=0))
        res[est] = {"cover": cover, "ratio": ratio}
    return res


def timing(seed: int) -> float:
    """Seconds of ``calibfit fit`` (MCMC on) on a 7-plateau × 26-pose file."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "plateaus.h5"
        cmd = [sys.executable, "-m", "calibfit.cli"]
        subprocess.run([*cmd, "synth", "--scenario", "thermal-plateaus", "--seed", str(seed),
                        "-o", str(src)], check=True, capture_output=True)
        t0 = time.perf_counter()
        subprocess.run([*cmd, "fit", str(src), "-o", str(Path(tmp) / "c.json"), "--seed", "1",
                        "--quiet"], check=True, capture_output=True)
        return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=100, help="synthetic units per scenario")
    ap.add_argument("--seed", type=int, default=1000, help="seed of the first unit")
    ap.add_argument("--no-ramp", action="store_true", help="skip the ramp scenario")
    ap.add_argument("--no-plateaus", action="store_true",
                    help="skip the plateaus scenario and the speed run")
    args = ap.parse_args(argv)
    scen = ([] if args.no_plateaus else ["thermal-plateaus"]) + (
        [] if args.no_ramp else ["thermal-ramp"])
    if not scen:
        ap.error("--no-ramp and --no-plateaus leave nothing to run")
    results = {s: monte_carlo(s, args.units, args.seed) for s in scen}
    secs = None if args.no_plateaus else timing(args.seed)

    cols = [(s, e) for s in scen for e in ("two-stage", "joint")]
    short = {"thermal-plateaus": "plateaus", "thermal-ramp": "ramp"}
    head = " | ".join(f"{short[s]} {e}" for s, e in cols)
    print(f"\nCoverage of the 95 % intervals of C(T), {args.units} units, "
          f"T = {', '.join(f'{t:g}' for t in COVER_T)} °C (clipped to the fitted range)\n")
    print(f"| coefficient | {head} |")
    print("|---|" + "---|" * len(cols))
    for c, name in enumerate(model.COEFF_NAMES):
        row = " | ".join(f"{100 * results[s][e]['cover'][c]:.1f} %" for s, e in cols)
        print(f"| {name} | {row} |")
    allrow = " | ".join(f"{100 * results[s][e]['cover'].mean():.1f} %" for s, e in cols)
    print(f"| all | {allrow} |")
    print("\nRMSE of C(T) / Cramér–Rao bound (48-term Fisher), 7 temperatures over the "
          "fitted range\n")
    print(f"| statistic | {head} |")
    print("|---|" + "---|" * len(cols))
    for label, fn in (("median", np.median), ("max", np.max), ("min", np.min)):
        row = " | ".join(f"{fn(results[s][e]['ratio']):.3f}" for s, e in cols)
        print(f"| {label} over coefficients × temperatures | {row} |")
    print("\nUncertainty method: plateaus two-stage = emcee (mcmc); ramp two-stage = weighted "
          "least squares; joint = Laplace.")
    if secs is not None:
        print(f"\nSpeed: `calibfit fit` (MCMC on) on a 7-plateau × 26-pose file: {secs:.1f} s")


if __name__ == "__main__":
    main()
