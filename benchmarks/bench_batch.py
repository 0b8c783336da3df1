"""Speed-up of ``calibfit batch`` with 2 Dask workers against 1.

40 synthetic ``rig26`` units (one file per unit, written once to
``/tmp/calibfit-bench-batch/units``; reused when present) are fitted with
:func:`calibfit.app.batch.fit_fleet` (per-unit report included unless
``--no-report``) on a local cluster of 1 and of 2 single-threaded worker
processes, every run refitting everything (``force``) into a fresh folder.

Two wall times per cluster size:

- ``warm``: the cluster already started and its workers' imports done
  (what a long batch sees per unit);
- ``cold``: ``fit_fleet(workers=N)`` end to end, cluster start included
  (what one ``calibfit batch`` command costs).

The machine may be shared: run it with ``nice``; the script prints the load
average before and after, and the CPU time the workers got, so a disturbed
measurement shows (speed-up limited by the cores actually free).

Usage::

    nice python benchmarks/bench_batch.py [--units 40] [--repeat 2] [--no-report] [--quick]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(tempfile.gettempdir()) / "calibfit-bench-batch"


def make_units(folder: Path, n: int, scenario: str) -> list[Path]:
    """Write ``n`` units once (seeds fixed: the same files every run)."""
    import data_synth as ds

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"unit{i:03d}.h5"
        if not p.exists():
            ds.write_scenario(ds.make_scenario(scenario, seed=1000 + i, unit_seed=i), p)
        paths.append(p)
    return paths


def _warm(client) -> None:
    """Import the fit, report and plotting code on every worker before timing."""

    def imports() -> None:
        import importlib

        for mod in ("calibfit.app.pipeline", "calibfit.outputs.report", "matplotlib.figure"):
            importlib.import_module(mod)

    client.run(imports)


def run_once(paths, workers: int, report: bool, cold: bool) -> tuple[float, float]:
    """Wall time of one forced batch into a fresh folder, and the workers' busy time (s).

    Busy time is the sum over units of the wall time each took on its worker;
    on an otherwise idle machine it is the same for 1 and 2 workers, so a
    larger value with 2 workers measures how much other work took the cores.
    """
    import logging

    from dask.distributed import Client, LocalCluster

    from calibfit.app.batch import fit_fleet

    out = Path(tempfile.mkdtemp(prefix="out-", dir=ROOT))
    try:
        if cold:
            t0 = time.perf_counter()
            res = fit_fleet(paths, out, force=True, report=report, workers=workers,
                            progress=False)  # fmt: skip
            wall = time.perf_counter() - t0
        else:
            with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                              dashboard_address=None, silence_logs=logging.ERROR) as cluster, \
                    Client(cluster) as client:  # fmt: skip
                _warm(client)
                t0 = time.perf_counter()
                res = fit_fleet(paths, out, force=True, report=report, client=client,
                                progress=False)  # fmt: skip
                wall = time.perf_counter() - t0
        assert res.count("ok") == len(paths), [u.error for u in res.units if u.error]
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return wall, sum(u.seconds for u in res.units)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=40)
    ap.add_argument("--scenario", default="rig26")
    ap.add_argument("--repeat", type=int, default=2, help="runs per setting (best is kept)")
    ap.add_argument("--no-report", action="store_true", help="coefficients only, no report.html")
    ap.add_argument("--quick", action="store_true", help="8 units, 1 repeat, warm only")
    args = ap.parse_args()
    n = 8 if args.quick else args.units
    repeat = 1 if args.quick else args.repeat
    paths = make_units(ROOT / f"units-{args.scenario}", n, args.scenario)
    report = not args.no_report
    print(f"{n} {args.scenario} units, report {'on' if report else 'off'}, {os.cpu_count()} "
          f"cores; load average before {os.getloadavg()[0]:.2f}")  # fmt: skip
    modes = ("warm",) if args.quick else ("warm", "cold")
    best: dict[tuple[str, int], tuple[float, float]] = {}
    for mode in modes:
        for _ in range(repeat):
            for workers in (1, 2):  # interleaved, so a burst of other work hits both sizes
                wall, busy = run_once(paths, workers, report, cold=mode == "cold")
                print(f"  {mode:4s} {workers} worker(s): {wall:6.2f} s wall "
                      f"({wall / n * 1e3:5.0f} ms/unit; workers busy {busy:6.2f} s)")  # fmt: skip
                if (mode, workers) not in best or wall < best[(mode, workers)][0]:
                    best[(mode, workers)] = (wall, busy)
    for mode in modes:
        (w1, b1), (w2, b2) = best[(mode, 1)], best[(mode, 2)]
        print(f"speed-up 2 vs 1 worker ({mode}): {w1 / w2:.2f}× (target ≥ 1.7×); busy time "
              f"2 vs 1 worker {b2 / b1:.2f}× (1.0 on an idle machine; above: the cores were "
              "shared)")  # fmt: skip
    print(f"load average after {os.getloadavg()[0]:.2f} (above ~2 on 2 cores: other work "
          "competed, the speed-up is a lower bound)")


if __name__ == "__main__":
    main()
