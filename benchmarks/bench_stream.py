"""Streaming a long thermal ramp: wall time, peak memory and accuracy, as whole processes.

The recording is ``data_synth.write_long_ramp`` (800 Hz, 26-pose rig cycles
while the chamber ramps −40 → 85 °C, the sensor lagging by τ = 300 s),
generated once and cached in ``/tmp``. Three processes are timed, each under
``/usr/bin/time -v`` (wall clock and maximum resident set size):

(a) ``read``  a tiny ``python -c`` script that reads every dataset of the
              file once with h5py (the floor any reader pays: decompression);
(b) ``fit``   ``calibfit fit FILE --no-mcmc -o c.json`` (streams on its own
              above ``calibfit.io.readers.STREAM_THRESHOLD`` samples);
(c) ``apply`` ``calibfit apply c.json FILE -o out.h5``.

Accuracy is of the fitted model against the true one on a grid: the 26
rig directions (faces, edges, corners) times 26 temperatures spread over the
fitted range. For each, the true raw output ``V = inverse(g·u, truth, T)``
is corrected with the fitted coefficients and compared with ``g·u``; the
table gives the RMS and the maximum of ``|A_fit − g·u|`` in mg. The apply
output is checked against the in-process correction of the same samples on
a few slices (they must agree to rounding).

Usage::

    nice python benchmarks/bench_stream.py [--samples 20000000] [--seed 1] [--bias-rw-mg 0]
                                           [--repeat 3]

Wall and CPU (user + system) seconds are both printed; ``--repeat N`` keeps
the fastest of N runs of read and of fit (a shared machine only ever slows a
run down).

The simulated sensor's bias random walk (data_synth default 5e-4 mg/√s)
wanders by about 0.08 mg over the 6.9 h recording; no cubic in temperature
follows it, so against the truth's polynomials it sets an accuracy floor of
that order whatever the estimator. ``--bias-rw-mg 0`` removes it, leaving
the white noise and the temperature lag.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MG = 9.80665e-3
READ_SCRIPT = (
    "import h5py,sys\n"
    "def visit(name, obj):\n"
    "    if isinstance(obj, h5py.Dataset): obj[()]\n"
    "with h5py.File(sys.argv[1], 'r') as fh: fh.visititems(visit)\n"
)


def _timed(cmd: list[str]) -> tuple[float, float, float]:
    """Run ``cmd`` under /usr/bin/time -v; (wall s, CPU s = user + system, peak RSS MB)."""
    t0 = time.perf_counter()
    proc = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr)
    rss = int(m.group(1)) / 1024 if m else float("nan")
    cpu = sum(float(x) for x in re.findall(r"(?:User|System) time \(seconds\): ([\d.]+)",
                                            proc.stderr))
    return wall, cpu, rss


def _best(cmd: list[str], repeat: int) -> tuple[float, float, float]:
    """The fastest of ``repeat`` runs (wall, CPU) and the largest peak RSS."""
    runs = [_timed(cmd) for _ in range(repeat)]
    return min(r[0] for r in runs), min(r[1] for r in runs), max(r[2] for r in runs)


def _grid_error_mg(fit_path: Path, truth_path: Path) -> tuple[float, float, tuple[float, float]]:
    from calibfit.core import model
    from calibfit.io.coefficients import read_coefficients
    from data_synth.schedules import schedule

    fit, truth = read_coefficients(fit_path), read_coefficients(truth_path)
    lo, hi = fit.valid_temperature_c or (25.0, 25.0)
    dirs = np.asarray(schedule("faces26"), dtype=float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    g = 9.80665
    errs = []
    for temp in np.linspace(lo, hi, 26):
        a_true = g * dirs
        v = model.inverse(a_true, truth.terms, temp, truth.b_d)
        a_fit = model.forward(v, fit.terms, temp, fit.b_d)
        errs.append(np.linalg.norm(a_fit - a_true, axis=1) / MG)
    e = np.concatenate(errs)
    return float(np.sqrt(np.mean(e**2))), float(e.max()), (lo, hi)


def _check_apply(coeffs: Path, src: Path, out: Path) -> float:
    """Max |accel − correct(raw)| over a few slices of the apply output, m/s²."""
    import h5py

    from calibfit.io.coefficients import read_coefficients

    cal = read_coefficients(coeffs)
    worst = 0.0
    with h5py.File(src, "r") as fi, h5py.File(out, "r") as fo:
        for name, g in fi["recordings"].items():
            n = g["time"].shape[0]
            for a in np.linspace(0, n - 10_000, 5).astype(int):
                raw = g["raw"][a:a + 10_000].astype(float)
                temp = g["temperature"][a:a + 10_000]
                ref = cal.correct(raw, temp)
                got = fo["recordings"][name]["accel"][a:a + 10_000]
                worst = max(worst, float(np.max(np.abs(got - ref))))
    return worst


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", default="/tmp/calibfit_bench_stream")
    ap.add_argument("--bias-rw-mg", type=float, default=None,
                    help="bias random walk of the simulated sensor, mg/√s (default: "
                         "data_synth's; its drift is no cubic in T, so it bounds the accuracy)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="run read and fit this many times each and keep the fastest (on a "
                         "shared machine the minimum is the least disturbed figure)")
    args = ap.parse_args(argv)

    import data_synth
    from data_synth.output import truth_path

    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    over = {} if args.bias_rw_mg is None else {"bias_rw_mg": args.bias_rw_mg}
    tag = "" if args.bias_rw_mg is None else f"_rw{args.bias_rw_mg:g}"
    src = cache / f"ramp_{args.samples}_s{args.seed}{tag}.h5"
    if not src.exists() or not truth_path(src).exists():
        t0 = time.perf_counter()
        data_synth.write_long_ramp(src, n_samples=args.samples, seed=args.seed,
                                   unit_seed=args.seed, **over)
        print(f"generated {src} in {time.perf_counter() - t0:.0f} s")
    size_mb = src.stat().st_size / 2**20
    calibfit = str(Path(sys.executable).with_name("calibfit"))
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        coeffs, out = Path(tmp) / "c.json", Path(tmp) / "out.h5"
        t_read, c_read, rss_read = _best([sys.executable, "-c", READ_SCRIPT, str(src)],
                                         args.repeat)
        t_fit, c_fit, rss_fit = _best([calibfit, "fit", str(src), "--no-mcmc", "--quiet",
                                       "-o", str(coeffs)], args.repeat)
        t_apply, c_apply, rss_apply = _timed([calibfit, "apply", str(coeffs), str(src),
                                              "-o", str(out)])
        rms, worst, rng = _grid_error_mg(coeffs, truth_path(src))
        apply_err = _check_apply(coeffs, src, out)
        import json

        fit_info = json.loads(coeffs.read_text())["fit"]
    print(f"\n{args.samples:,} samples at 800 Hz, {size_mb:.0f} MB on disk (gzip), "
          f"fit estimate '{fit_info.get('estimate')}', "
          f"{fit_info.get('windows_used', '?')} windows, fitted range "
          f"{rng[0]:.1f} … {rng[1]:.1f} °C\n")
    print(f"{'process':<8} {'wall s':>8} {'× read':>7} {'CPU s':>7} {'× read':>7} "
          f"{'peak RSS MB':>12}")
    for name, t, c, r in (("read", t_read, c_read, rss_read), ("fit", t_fit, c_fit, rss_fit),
                          ("apply", t_apply, c_apply, rss_apply)):
        print(f"{name:<8} {t:8.1f} {t / t_read:7.2f} {c:7.1f} {c / c_read:7.2f} {r:12.0f}")
    print(f"\naccuracy of the fitted model vs truth, 26 directions × 26 temperatures over the "
          f"fitted range: RMS {rms:.4f} mg, max {worst:.4f} mg (target ≤ 0.02 mg)")
    print(f"apply output vs in-process correction: max {apply_err:.2e} m/s²")
    ok = t_fit <= 2 * t_read and rss_fit <= 400 and rss_apply <= 400 and worst <= 0.02
    print(f"targets (fit ≤ 2× read, RSS ≤ 400 MB, max error ≤ 0.02 mg): "
          f"{'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
