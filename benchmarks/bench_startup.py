"""Start-up time of ``calibfit --help`` against ``python -c pass``.

Each command runs as a fresh subprocess ``--runs`` times (default 15, after
one unmeasured warm-up run that fills the file cache); the median wall time
is printed side by side, with the difference (calibfit's own cost). Target:
``calibfit --help`` ≤ 0.3 s. Also lists which heavy packages
``calibfit --help`` imports (none of dask, scipy, h5py, matplotlib, casadi,
emcee should be).

Usage::

    nice python benchmarks/bench_startup.py [--runs 15]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HEAVY = ("dask", "distributed", "scipy", "h5py", "matplotlib", "casadi", "emcee", "numpy")


def median_time(cmd: list[str], runs: int) -> tuple[float, float]:
    """Median and minimum wall time of ``cmd`` over ``runs`` runs (s)."""
    subprocess.run(cmd, capture_output=True, check=True)
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True)
        t.append(time.perf_counter() - t0)
    return statistics.median(t), min(t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    args = ap.parse_args()
    runs = max(10, args.runs)
    py = sys.executable
    print(f"{runs} runs each; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    base, base_min = median_time([py, "-c", "pass"], runs)
    script = Path(py).with_name("calibfit")  # the installed console script, as users run it
    cmd = [str(script)] if script.exists() else [py, "-m", "calibfit.cli"]
    help_, help_min = median_time([*cmd, "--help"], runs)
    print(f"  python -c pass        median {base:.3f} s  (min {base_min:.3f})")
    print(f"  calibfit --help       median {help_:.3f} s  (min {help_min:.3f})  "
          f"{'OK' if help_ <= 0.3 else 'ABOVE'} target 0.3 s")
    print(f"  calibfit's own cost   median {help_ - base:.3f} s")
    code = ("import sys; from calibfit.cli import build_parser; build_parser(['--help']); "
            f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([py, "-c", code], capture_output=True, text=True, check=True).stdout
    print(f"  heavy packages imported by --help: {out.strip() or 'none'}")


if __name__ == "__main__":
    main()
