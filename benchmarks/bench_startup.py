"""Start-up time of ``calibfit --help`` and ``calibfit VERB --help`` against ``python -c pass``.

Each command runs as a fresh subprocess ``--runs`` times (default 15, after
one unmeasured warm-up run that fills the file cache); the median wall time
is printed side by side, with the difference (calibfit's own cost). Target:
every ``--help`` ≤ 0.1 s. Also lists which heavy packages each ``--help``
imports (none of dask, scipy, h5py, matplotlib, casadi, emcee, numpy should
be). ``--verbs ''`` measures ``calibfit --help`` alone.

Usage::

    nice python benchmarks/bench_startup.py [--runs 15] [--verbs fit,export]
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
#: Seconds every ``--help`` must stay under.
TARGET_S = 0.1


def median_time(cmd: list[str], runs: int) -> tuple[float, float]:
    """Median and minimum wall time of ``cmd`` over ``runs`` runs (s)."""
    subprocess.run(cmd, capture_output=True, check=True)
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True)
        t.append(time.perf_counter() - t0)
    return statistics.median(t), min(t)


def heavy_imports(py: str, args: list[str]) -> str:
    """The heavy packages ``calibfit ARGS`` imports (space-separated), or 'none'."""
    code = ("import contextlib, io, sys\nfrom calibfit.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(sys.argv[1:])\n    except SystemExit:\n        pass\n"
            f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([py, "-c", code, *args], capture_output=True, text=True, check=True)
    return out.stdout.strip() or "none"


def main() -> None:
    from calibfit.cli import VERBS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--verbs", default=",".join(VERBS),
                    help="comma-separated verbs whose --help is timed too (default: all)")
    args = ap.parse_args()
    runs = max(10, args.runs)
    py = sys.executable
    print(f"{runs} runs each; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    base, base_min = median_time([py, "-c", "pass"], runs)
    script = Path(py).with_name("calibfit")  # the installed console script, as users run it
    cmd = [str(script)] if script.exists() else [py, "-m", "calibfit.cli"]
    print(f"  {'python -c pass':24s} median {base:.3f} s  (min {base_min:.3f})")
    worst = 0.0
    for verb in ["", *filter(None, args.verbs.split(","))]:
        help_args = [verb, "--help"] if verb else ["--help"]
        med, low = median_time([*cmd, *help_args], runs)
        worst = max(worst, med)
        name = " ".join(["calibfit", *help_args])
        print(f"  {name:24s} median {med:.3f} s  (min {low:.3f})  own {med - base:.3f} s  "
              f"{'OK' if med <= TARGET_S else 'ABOVE'}  heavy: {heavy_imports(py, help_args)}")
    print(f"  slowest --help: median {worst:.3f} s against the {TARGET_S} s target")


if __name__ == "__main__":
    main()
