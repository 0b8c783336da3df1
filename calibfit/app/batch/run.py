"""The batch front end: :func:`fit_fleet` plans the units, runs them on Dask, writes the fleet."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from calibfit.app.batch.cluster import dask_client, run_units
from calibfit.app.batch.scan import UnitSpec, scan_inputs
from calibfit.app.batch.unit import (
    REPORT_NAME,
    SAMPLES_NAME,
    fit_unit,
    unit_options,
    unit_seed,
    up_to_date,
)
from calibfit.core.errors import CalibfitError
from calibfit.core.options import FitOptions, as_record
from calibfit.io.outputs import plan_outputs
from calibfit.outputs.fleet import (
    COEFFS_NAME,
    DEFAULT_OUTLIER_Z,
    FLEET_NAMES,
    FleetResult,
    UnitResult,
    flag_outliers,
    write_fleet,
)

if TYPE_CHECKING:  # pragma: no cover
    from dask.distributed import Client

__all__ = ["fit_fleet"]


def _sweep_temporaries(folders: Sequence[Path]) -> None:
    """Remove atomic-write temporaries of our outputs left by interrupted workers."""
    names = (COEFFS_NAME, REPORT_NAME, SAMPLES_NAME, *FLEET_NAMES)
    for d in folders:
        for name in names:
            for tmp in d.glob(f".{name}.*.tmp"):
                with contextlib.suppress(OSError):
                    tmp.unlink()


def _check(outdir: str | os.PathLike[str], outlier_z: float) -> Path:
    """The absolute output folder, refused before any work when it cannot be one."""
    out = Path(os.path.abspath(outdir))
    if out.exists() and not out.is_dir():
        raise CalibfitError("output exists and is not a folder", file=outdir)
    if not (out.parent.is_dir() or out.is_dir()):
        raise CalibfitError(f"parent folder {out.parent} does not exist", file=outdir)
    if not outlier_z > 0:
        raise CalibfitError(f"must be a positive number, got {outlier_z}", field="--outlier-z")
    return out


def _plan(specs: Sequence[UnitSpec], opts: dict[str, FitOptions], keys: Sequence[str],
          out: Path, *, force: bool, report: bool
          ) -> tuple[dict[str, UnitResult], list[tuple[str, UnitSpec]]]:
    """Units already done (up to date, or failed at scanning) and those left to fit."""
    done: dict[str, UnitResult] = {}
    todo: list[tuple[str, UnitSpec]] = []
    for key, s in zip(keys, specs, strict=True):
        hit = None if force else up_to_date(s, opts[key], out, report=report)
        if hit is not None:
            done[key] = hit
        elif s.error is not None:
            done[key] = fit_unit(s, opts[key], str(out))
        else:
            todo.append((key, s))
    return done, todo


def fit_fleet(
    inputs: Sequence[str | os.PathLike[str]],
    outdir: str | os.PathLike[str],
    options: FitOptions | None = None,
    *,
    seed: int | None = None,
    force: bool = False,
    report: bool = True,
    samples: bool = True,
    outlier_z: float = DEFAULT_OUTLIER_Z,
    client: Client | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool | None = None,
    write: bool = True,
) -> FleetResult:
    """Fit every unit of ``inputs`` on Dask and write the per-unit and fleet outputs.

    Parameters
    ----------
    inputs : sequence of path
        Recording files or folders (:func:`~calibfit.app.batch.scan.scan_inputs`).
    outdir : path
        Output folder (created when missing, once there is something to write).
    options : FitOptions, optional
        The fit options of every unit; seed and progress are set per unit.
    seed : int, optional
        Batch seed; each unit's is :func:`~calibfit.app.batch.unit.unit_seed` of it.
    force : bool
        Refit units whose outputs are up to date.
    report : bool
        Write ``report.html`` per unit.
    samples : bool
        Write per-unit MCMC samples files (thermal fits).
    outlier_z : float
        Robust z-score threshold (:func:`calibfit.outputs.fleet.flag_outliers`).
    client : dask.distributed.Client, optional
        Use this client; otherwise one is made from ``scheduler`` or a local
        cluster of ``workers`` processes (default: one per core), one thread each.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``).
    workers : int, optional
    progress : bool, optional
        A tqdm bar over units on stderr; None: only when stderr is a terminal.
    write : bool
        Write ``fleet.csv``/``.json``/``.html``.

    Returns
    -------
    FleetResult

    Raises
    ------
    CalibfitError
        Bad inputs or outdir, or no scheduler at ``scheduler``.
    KeyboardInterrupt
        After cancelling the work and removing temporaries; units already
        finished keep their (whole) files, the fleet files are not written.
    """
    out = _check(outdir, outlier_z)
    specs = scan_inputs(inputs, exclude=out)
    plan_outputs(inputs=[("INPUT", p) for s in specs for p in s.inputs], outputs=[
        *((f"fleet file {n}", out / n) for n in FLEET_NAMES),
        *((f"unit '{s.sensor_id}'", out / s.folder / COEFFS_NAME) for s in specs if s.folder)],
        make_folders=True)  # fmt: skip
    base = options or FitOptions()
    keys = [s.folder or f"#{i}" for i, s in enumerate(specs)]
    opts = {k: unit_options(base, out / s.folder, unit_seed(seed, s.sensor_id), samples=samples)
            for k, s in zip(keys, specs, strict=True)}  # fmt: skip
    done, todo = _plan(specs, opts, keys, out, force=force, report=report)
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=len(specs), initial=len(done), unit="unit", disable=not show,
               file=sys.stderr, desc="calibfit batch")  # fmt: skip
    try:
        if todo:
            ctx = contextlib.nullcontext(client) if client is not None else dask_client(
                scheduler, workers)  # fmt: skip
            with ctx as cl:
                run_units(cl, todo, opts, str(out), seed, report, done, bar)
    except KeyboardInterrupt:
        bar.close()
        _sweep_temporaries([out, *(out / s.folder for _, s in todo)])
        raise
    bar.close()
    results = tuple(done[k] for k in keys)
    flags, notes = flag_outliers(results, outlier_z)
    fleet = FleetResult(out, results, flags, float(outlier_z), tuple(notes))
    if write:
        out.mkdir(exist_ok=True)
        meta = {"seed": seed, "options": as_record(base), "force": force,
                "inputs": [str(i) for i in inputs]}  # fmt: skip
        write_fleet(fleet, meta)
    return fleet
