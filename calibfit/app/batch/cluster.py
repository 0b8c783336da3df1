"""Running the units of a batch on Dask: the client, worker signals and the futures."""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import signal
import threading
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING

from tqdm import tqdm

from calibfit.app.batch.scan import UnitSpec
from calibfit.app.batch.unit import fit_unit, one_line
from calibfit.core.errors import CalibfitError
from calibfit.core.options import FitOptions
from calibfit.outputs.fleet import UnitResult

if TYPE_CHECKING:  # pragma: no cover
    from dask.distributed import Client

__all__ = ["cores", "dask_client", "run_units"]


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Client]:
    """A client of the scheduler at ``scheduler``, or of a local cluster of ``workers`` processes.

    Raises
    ------
    CalibfitError
        No scheduler answers at ``scheduler``.
    """
    from dask.distributed import Client, LocalCluster  # heavy (~1 s): only a batch needs it

    if scheduler is not None:
        problem: CalibfitError | None = None
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            problem = CalibfitError(f"cannot connect to the Dask scheduler ({exc})",
                                    field="--scheduler")
        except (ValueError, TypeError) as exc:  # 'not a url', http://…: not a Dask address
            problem = CalibfitError(f"{scheduler!r} is not a Dask scheduler address, e.g. "
                                    f"tcp://host:8786 ({exc})", field="--scheduler")
        if problem is not None:
            # The half-built Client is freed with the traceback: collect it now. Left to a
            # later collection, its __del__ can run inside the next Client() and deadlock
            # stopping the event loop that Client is starting (seen in the test suite).
            gc.collect()
            raise problem
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or cores()
    with _workers_ignore_sigint(), warnings.catch_warnings():
        # the scheduler's HTTP endpoint moves to a free port when another cluster holds 8787
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)  # fmt: skip
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


@contextlib.contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """Spawn worker processes with SIGINT ignored (inherited through exec).

    Ctrl-C at a terminal reaches the whole process group; the workers then
    leave it to this process, which cancels the work and closes the cluster
    cleanly (instead of each worker dying with a traceback mid-task).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def cores() -> int:
    """Cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def run_units(client: Client, todo: Sequence[tuple[str, UnitSpec]],
              opts: Mapping[str, FitOptions], outdir: str, seed: int | None, report: bool,
              done: dict[str, UnitResult], bar: tqdm) -> None:  # fmt: skip
    """Submit :func:`fit_unit` for every unit of ``todo``; collect the results into ``done``.

    A lost worker fails its unit, not the batch; an interrupt cancels the rest.
    """
    from dask.distributed import as_completed  # heavy (~1 s): only a batch needs it

    futures = {}
    for key, s in todo:
        fut = client.submit(fit_unit, s, opts[key], outdir, batch_seed=seed, report=report,
                            pure=False, key=f"calibfit-unit-{s.folder}-{time.time_ns()}",
                            )  # fmt: skip
        futures[fut] = (key, s)
    try:
        for fut in as_completed(futures):
            key, s = futures[fut]
            try:
                done[key] = fut.result()
            except Exception as exc:  # a lost worker fails the unit, not the batch
                done[key] = UnitResult(s.sensor_id, s.folder, "failed", seed=opts[key].seed,
                                       error=one_line(exc))  # fmt: skip
            bar.update(1)
    except BaseException:
        client.cancel(list(futures))
        raise
