"""Fleet calibration: fit many units on Dask, one coefficient file each, and a fleet summary.

:func:`fit_fleet` is the ``calibfit batch`` job:

1. :func:`scan_inputs` reads only metadata (HDF5 group attributes, CSV
   ``# key: value`` lines) and groups the recordings of every input by
   ``sensor_id`` across files: one :class:`UnitSpec` per unit.
2. A unit whose ``OUTDIR/<folder>/coefficients.json`` already matches its
   inputs (SHA-256), fit options and seed is skipped (``force`` refits).
3. The other units are fitted by :func:`fit_unit` on Dask distributed
   workers (a local cluster by default), each writing its own coefficient
   file (and report) atomically. A failing unit is recorded, never raised.
4. :func:`write_fleet` writes ``fleet.csv``, ``fleet.json`` and
   ``fleet.html`` (coefficient distributions, robust-z outliers, failures);
   (:mod:`calibfit.outputs.fleet`).

Dask is imported only inside :func:`fit_fleet` (``calibfit --help`` stays
fast). Every unit is fitted exactly as ``calibfit fit`` would fit its files
alone (:func:`calibfit.app.pipeline.fit_recordings`, with the unit's seed from
:func:`unit_seed`); only the provenance key ``batch`` is added.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import re
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from calibfit.core.errors import CalibfitError, RecordingError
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

__all__ = [
    "COEFFS_NAME",
    "REPORT_NAME",
    "SAMPLES_NAME",
    "FleetResult",
    "UnitResult",
    "UnitSpec",
    "fit_fleet",
    "fit_unit",
    "report_writer",
    "safe_folder",
    "scan_inputs",
    "unit_options",
    "unit_seed",
    "up_to_date",
]

REPORT_NAME: Final = "report.html"
SAMPLES_NAME: Final = "coefficients.samples.h5"
_MAX_FOLDER: Final = 96
_FLEET_FILES: Final = frozenset(n.casefold() for n in FLEET_NAMES)
_RESERVED: Final = frozenset(
    ["con", "prn", "aux", "nul"] + [f"com{i}" for i in range(1, 10)]
    + [f"lpt{i}" for i in range(1, 10)]
)  # fmt: skip

# ----------------------------------------------------------------------------- units
@dataclass(frozen=True)
class UnitSpec:
    """One unit to fit: its recordings, found by metadata only.

    Attributes
    ----------
    sensor_id : str
        The unit ('' for an input whose metadata could not be read).
    folder : str
        Its folder under OUTDIR (:func:`safe_folder`).
    inputs : tuple of str
        Absolute paths of the files holding its recordings, in input order.
    recordings : tuple of str
        Names of its recordings (``file: name``), for messages.
    error : str or None
        Why the metadata could not be read (the unit then fails at once).
    """

    sensor_id: str
    folder: str
    inputs: tuple[str, ...]
    recordings: tuple[str, ...] = ()
    error: str | None = None


def safe_folder(sensor_id: str) -> str:
    """The folder name of a unit: ``sensor_id`` itself when it is safe, else a sanitised form.

    Rule: characters other than ASCII letters, digits, ``.``, ``_`` and ``-``
    become ``_``; leading dots and dashes are dropped; the name is cut to 96
    characters. When any of that changed the id (or it is empty, or a
    reserved Windows device name such as ``CON``, or the name of a fleet file
    such as ``fleet.csv``), ``-`` and the first 8 hex
    digits of the id's SHA-256 are appended, so two ids never share a
    folder. (:func:`scan_inputs` also adds the hash when two ids differ only
    in letter case, for case-insensitive file systems.)

    Parameters
    ----------
    sensor_id : str

    Returns
    -------
    str
    """
    name = re.sub(r"[^A-Za-z0-9._-]", "_", sensor_id).lstrip(".-")[:_MAX_FOLDER]
    if name == sensor_id and name and name.split(".")[0].lower() not in _RESERVED \
            and name.casefold() not in _FLEET_FILES:
        return name
    return _hashed(name or "unit", sensor_id)


def _hashed(name: str, sensor_id: str) -> str:
    return f"{name}-{hashlib.sha256(sensor_id.encode('utf-8')).hexdigest()[:8]}"


def unit_seed(seed: int | None, sensor_id: str) -> int | None:
    """The seed of one unit, derived from the batch seed and the sensor id.

    ``SeedSequence([seed, *words])`` where ``words`` are the eight 32-bit
    words of SHA-256(sensor_id, UTF-8); the first 64-bit state word shifted
    right by 11 bits (so it fits a double exactly: JSON readers of any
    language keep it). The same unit gets the same seed in every batch and
    in any order; ``calibfit fit --seed <it>`` reproduces the unit alone.

    Parameters
    ----------
    seed : int or None
        ``--seed``; None gives None (fresh entropy for every unit, as ``fit``).
    sensor_id : str

    Returns
    -------
    int or None
    """
    if seed is None:
        return None
    import numpy as np

    words = np.frombuffer(hashlib.sha256(sensor_id.encode("utf-8")).digest(), dtype="<u4")
    ss = np.random.SeedSequence([int(seed), *(int(w) for w in words)])
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(11))


def unit_options(base: Any, folder: Path, seed: int | None, *, samples: bool = True) -> Any:
    """The :class:`~calibfit.app.pipeline.FitOptions` of one unit.

    ``base`` with the unit's seed, progress bars off and (when the thermal
    options have a ``samples`` entry and ``samples`` is true) the MCMC
    samples file ``<folder>/coefficients.samples.h5``.

    Parameters
    ----------
    base : FitOptions
    folder : Path
        The unit's output folder.
    seed : int or None
        :func:`unit_seed`.
    samples : bool
        Write the samples file (False: ``--no-samples``).

    Returns
    -------
    FitOptions
    """
    thermal = dict(base.thermal)
    if "samples" in thermal:
        thermal["samples"] = str(folder / SAMPLES_NAME) if samples else None
    return dataclasses.replace(base, seed=seed, progress=False, thermal=thermal)


# ----------------------------------------------------------------------------- scanning
def _csv_sensor_id(path: Path) -> str:
    """``sensor_id`` from a CSV file's ``# key: value`` lines; else its stem, as the reader."""
    from calibfit.io.csv import _stem_name  # the reader's own default, kept in step

    try:
        with open(path, encoding="utf-8-sig") as fh:
            for line in fh:
                line = line.strip()
                if line and not line.startswith("#"):
                    break
                body = line[1:].strip()
                if ":" in body:
                    key, value = (s.strip() for s in body.split(":", 1))
                    if key.lower() == "sensor_id" and value:
                        return value
    except UnicodeDecodeError:
        raise RecordingError("is not UTF-8 text; is it a CSV file?", file=path) from None
    except OSError as exc:
        raise RecordingError(f"cannot be read ({exc.strerror or exc})", file=path) from None
    return _stem_name(path)


def _hdf5_sensor_ids(path: Path) -> list[tuple[str, str]]:
    """``(recording, sensor_id)`` of every recording of an HDF5 file (attributes only)."""
    import h5py

    try:
        fh = h5py.File(path, "r")
    except (OSError, ValueError) as exc:
        reason = str(exc).split("(")[0].strip() or exc.__class__.__name__
        raise RecordingError(f"is not a readable HDF5 file ({reason})", file=path) from None
    out = []
    with fh:
        try:
            group = fh.get("recordings")
            if not isinstance(group, h5py.Group) or not len(group):
                raise RecordingError("has no recordings in /recordings", file=path)
            for name, g in group.items():
                sid = g.attrs.get("sensor_id") if isinstance(g, h5py.Group) else None
                if isinstance(sid, bytes):
                    sid = sid.decode("utf-8", errors="replace")
                if not isinstance(sid, str) or not sid:
                    raise RecordingError("has no string attribute sensor_id", file=path,
                                         recording=name, field="sensor_id")  # fmt: skip
                out.append((name, sid))
        except (OSError, KeyError, RuntimeError) as exc:
            raise RecordingError(f"is damaged ({exc.__class__.__name__})", file=path) from None
    return out


def _expand(inputs: Sequence[str | os.PathLike[str]], exclude: Path | None) -> list[Path]:
    """Files of ``inputs`` (folders searched recursively for recording suffixes), deduplicated."""
    from calibfit.io.readers import CSV_SUFFIXES, HDF5_SUFFIXES

    suffixes = (*HDF5_SUFFIXES, *CSV_SUFFIXES)
    out: list[Path] = []
    seen: set[Path] = set()
    for item in inputs:
        p = Path(os.path.abspath(item))
        if p.is_dir():
            found = sorted(
                f for f in p.rglob("*")
                if f.is_file() and f.suffix.lower() in suffixes and not f.name.startswith(".")
                and not (exclude is not None and f.is_relative_to(exclude))
            )  # fmt: skip
        elif p.exists():
            found = [p]
        else:
            raise CalibfitError("no such file or folder", file=item)
        for f in found:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                out.append(f)
    return out


def scan_inputs(
    inputs: Sequence[str | os.PathLike[str]], *, exclude: str | os.PathLike[str] | None = None
) -> tuple[UnitSpec, ...]:
    """Group the recordings of ``inputs`` by ``sensor_id``, reading metadata only.

    Parameters
    ----------
    inputs : sequence of path
        Recording files, or folders searched recursively for files with a
        recording suffix (``.h5``, ``.hdf5``, ``.hdf``, ``.he5``, ``.csv``,
        ``.txt``, ``.tsv``; hidden files skipped).
    exclude : path, optional
        A folder whose files are never inputs (the batch's OUTDIR).

    Returns
    -------
    tuple of UnitSpec
        One per sensor_id, sorted by it; then one per unreadable file
        (``sensor_id == ''``, ``error`` set).

    Raises
    ------
    CalibfitError
        An input does not exist, or no recording file was found.
    """
    from calibfit.io.readers import CSV_SUFFIXES, _is_hdf5

    excl = Path(os.path.abspath(exclude)) if exclude is not None else None
    files = _expand(inputs, excl)
    if not files:
        raise CalibfitError("no recording files found in the inputs",
                            file=", ".join(map(str, inputs)))
    units: dict[str, tuple[list[str], list[str]]] = {}
    bad: list[UnitSpec] = []
    for f in files:
        try:
            if f.suffix.lower() in CSV_SUFFIXES and not _is_hdf5(f):
                pairs = [(f.stem, _csv_sensor_id(f))]
            else:
                pairs = _hdf5_sensor_ids(f)
        except RecordingError as exc:
            bad.append(UnitSpec("", "", (str(f),), error=str(exc)))
            continue
        for rec, sid in pairs:
            paths, recs = units.setdefault(sid, ([], []))
            if str(f) not in paths:
                paths.append(str(f))
            recs.append(f"{f.name}: {rec}")
    folders = {sid: safe_folder(sid) for sid in units}
    lower: dict[str, list[str]] = {}
    for sid, name in folders.items():
        lower.setdefault(name.casefold(), []).append(sid)
    for sids in lower.values():
        if len(sids) > 1:
            for sid in sids:
                if not folders[sid].endswith(_hashed("", sid)):
                    folders[sid] = _hashed(folders[sid], sid)
    specs = [UnitSpec(sid, folders[sid], tuple(p), tuple(r)) for sid, (p, r) in
             sorted(units.items())]  # fmt: skip
    return (*specs, *bad)


# ----------------------------------------------------------------------------- one unit
def _first(*values: Any) -> Any:
    for v in values:
        if isinstance(v, int | float) and not isinstance(v, bool):
            return float(v)
    return None


def _summary(cal: Any) -> dict[str, Any]:
    """The fleet-table values of a calibration (plain JSON types)."""
    from calibfit.core import model

    fit = cal.fit
    joint = fit.get("joint") if isinstance(fit.get("joint"), Mapping) else {}
    return {
        "frame": cal.frame,
        "raw_units": cal.raw_units,
        "uncertainty_method": cal.uncertainty_method,
        "thermal": bool(cal.is_thermal),
        "valid_temperature_c": None if cal.valid_temperature_c is None
        else list(cal.valid_temperature_c),
        "terms": {n: [float(x) for x in cal.terms[i]] for i, n in enumerate(model.COEFF_NAMES)},
        "std": {n: [float(x) for x in cal.std[i]] for i, n in enumerate(model.COEFF_NAMES)},
        "norm_residual_mg_rms": _first(fit.get("norm_residual_mg_rms")),
        "reference_residual_mg_rms": _first(fit.get("reference_residual_mg_rms")),
        "chi2_per_dof": _first(fit.get("chi2_per_dof"), joint.get("chi2_per_dof")),
        "windows": fit.get("windows_used"),
        "n_temperatures": fit.get("n_temperatures"),
        "warnings": len(fit.get("warnings", ()) or ()),
    }  # fmt: skip


def _batch_provenance(spec: UnitSpec, batch_seed: int | None) -> dict[str, Any]:
    return {"batch": {"seed": batch_seed, "sensor_folder": spec.folder,
                      "unit_seed_rule": "SeedSequence([seed, *u32(sha256(sensor_id))]) "
                      "state[0] >> 11"}}  # fmt: skip


def fit_unit(
    spec: UnitSpec,
    options: Any,
    outdir: str,
    *,
    batch_seed: int | None = None,
    report: bool = True,
) -> UnitResult:
    """Fit one unit and write ``<outdir>/<folder>/coefficients.json`` (and ``report.html``).

    Runs on a Dask worker. Never raises for a bad unit: a
    :class:`~calibfit.core.errors.CalibfitError` or any other exception becomes
    a ``failed`` :class:`UnitResult` with a one-line message (an existing
    coefficient file is then left as it was). The fit is
    :func:`calibfit.app.pipeline.fit_recordings` on the unit's recordings with
    provenance ``inputs`` as :func:`calibfit.app.pipeline.fit_files` records
    them, plus the key ``batch``.

    Parameters
    ----------
    spec : UnitSpec
    options : FitOptions
        The unit's options (:func:`unit_options`).
    outdir : str
    batch_seed : int, optional
        ``--seed`` (recorded in provenance ``batch``).
    report : bool
        Also write the HTML report when :mod:`calibfit.outputs.report` is available.

    Returns
    -------
    UnitResult
    """
    t0 = time.perf_counter()
    folder = Path(outdir) / spec.folder
    base = {"sensor_id": spec.sensor_id, "folder": spec.folder, "seed": options.seed}
    if spec.error is not None:
        return UnitResult(status="failed", error=spec.error, **base,
                          inputs=tuple((p, _sha_or_empty(p)) for p in spec.inputs))  # fmt: skip
    inputs: tuple[tuple[str, str], ...] = ()
    try:
        from calibfit.app.pipeline import file_sha256, fit_recordings
        from calibfit.io.coefficients import write_coefficients
        from calibfit.io.readers import read_recordings

        folder.mkdir(parents=True, exist_ok=True)  # the fit may write the samples file
        with warnings.catch_warnings(record=True):  # they are recorded in fit.warnings
            warnings.simplefilter("always")
            recs = read_recordings(spec.inputs)
            inputs = tuple((p, file_sha256(p)) for p in spec.inputs)
            mine = tuple(r for r in recs if r.sensor_id == spec.sensor_id)
            prov: dict[str, Any] = {"inputs": [{"path": p, "sha256": h} for p, h in inputs]}
            cal = fit_recordings(mine, options, provenance=prov)
        cal = dataclasses.replace(
            cal, provenance={**cal.provenance, **_batch_provenance(spec, batch_seed)}
        )
        coeffs = folder / COEFFS_NAME
        write_coefficients(cal, coeffs)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # a unit's failure never stops the batch
        with contextlib.suppress(OSError):
            folder.rmdir()  # only when empty: a folder made for nothing
        return UnitResult(status="failed", error=_one_line(exc), inputs=inputs, **base,
                          seconds=time.perf_counter() - t0)  # fmt: skip
    state = _write_unit_report(cal, coeffs, mine) if report else "off"
    if state != "written":  # an older report describes other coefficients
        with contextlib.suppress(OSError):
            (folder / REPORT_NAME).unlink()
    return UnitResult(status="ok", inputs=inputs, summary=_summary(cal), report=state,
                      seconds=time.perf_counter() - t0, **base)  # fmt: skip


def _one_line(exc: BaseException) -> str:
    text = str(exc).replace("\n", " ").strip()
    if isinstance(exc, CalibfitError):
        return text
    return f"internal error: {exc.__class__.__name__}: {text}"


def _sha_or_empty(path: str) -> str:
    from calibfit.app.pipeline import file_sha256

    try:
        return file_sha256(path)
    except OSError:
        return ""


def report_writer() -> Callable[..., Any] | None:
    """``calibfit.outputs.report.write_report``, or None if not in this build."""
    import importlib

    try:
        mod = importlib.import_module("calibfit.outputs.report")
    except ImportError:
        return None
    return getattr(mod, "write_report", None)


def _write_unit_report(cal: Any, coeffs: Path, recordings: Sequence[Any]) -> str:
    """Write ``report.html`` beside ``coeffs``; say how it went (never raises but Ctrl-C)."""
    try:
        write = report_writer()
        if write is None:
            return "unavailable: calibfit.outputs.report.write_report is not part of this build"
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always")
            write(cal, coeffs.parent / REPORT_NAME, coeffs_path=coeffs, recordings=recordings)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # the coefficients stand without a report
        return f"failed: {_one_line(exc)}"
    return "written"


# ----------------------------------------------------------------------------- resume
def _json_roundtrip(obj: Any) -> Any:
    from calibfit.io.coefficients import jsonable  # the writer's own conversion

    return json.loads(json.dumps(jsonable(obj)))


def up_to_date(
    spec: UnitSpec, options: Any, outdir: str | Path, *, report: bool
) -> UnitResult | None:
    """A ``skipped`` result when the unit's coefficient file matches, else None.

    It matches when it reads as a valid coefficient file of the same
    sensor, its provenance lists the same input SHA-256 (in order), the same
    fit options (:func:`unit_options`) and seed, and the report (when asked
    and available) and the samples file it names exist.

    Parameters
    ----------
    spec : UnitSpec
    options : FitOptions
        The unit's options.
    outdir : path
    report : bool

    Returns
    -------
    UnitResult or None
    """
    from calibfit.app.pipeline import file_sha256
    from calibfit.io.coefficients import read_coefficients

    if spec.error is not None:
        return None
    folder = Path(outdir) / spec.folder
    coeffs = folder / COEFFS_NAME
    if not coeffs.is_file():
        return None
    try:
        cal = read_coefficients(coeffs)
        prov = cal.provenance
        stored = [(d["path"], d["sha256"]) for d in prov.get("inputs", [])]
        inputs = tuple((p, file_sha256(p)) for p in spec.inputs)
    except (CalibfitError, OSError, KeyError, TypeError):
        return None
    if (
        cal.sensor_id != spec.sensor_id
        or [h for _, h in stored] != [h for _, h in inputs]
        or prov.get("options") != _json_roundtrip(dataclasses.asdict(options))
        or prov.get("seed") != options.seed
    ):
        return None
    samples = cal.fit.get("samples_file")
    if isinstance(samples, str) and not (folder / samples).is_file():
        return None
    state = "off"
    try:
        available = report_writer() is not None
    except Exception:  # a broken report package: judge the coefficients alone
        available = False
    if report and available:
        if not (folder / REPORT_NAME).is_file():
            return None
        state = "kept"
    return UnitResult(spec.sensor_id, spec.folder, "skipped", inputs=inputs, seed=options.seed,
                      summary=_summary(cal), report=state)  # fmt: skip


# ----------------------------------------------------------------------------- the fleet
@contextlib.contextmanager
def _dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    import logging

    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise CalibfitError(f"cannot connect to the Dask scheduler ({exc})",
                                field="--scheduler") from None  # fmt: skip
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or _cores()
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
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _cores() -> int:
    """Cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def _sweep_temporaries(folders: Sequence[Path]) -> None:
    """Remove atomic-write temporaries of our outputs left by interrupted workers."""
    names = (COEFFS_NAME, REPORT_NAME, SAMPLES_NAME, *FLEET_NAMES)
    for d in folders:
        for name in names:
            for tmp in d.glob(f".{name}.*.tmp"):
                with contextlib.suppress(OSError):
                    tmp.unlink()


def fit_fleet(
    inputs: Sequence[str | os.PathLike[str]],
    outdir: str | os.PathLike[str],
    options: Any = None,
    *,
    seed: int | None = None,
    force: bool = False,
    report: bool = True,
    samples: bool = True,
    outlier_z: float = DEFAULT_OUTLIER_Z,
    client: Any = None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool | None = None,
    write: bool = True,
) -> FleetResult:
    """Fit every unit of ``inputs`` on Dask and write the per-unit and fleet outputs.

    Parameters
    ----------
    inputs : sequence of path
        Recording files or folders (:func:`scan_inputs`).
    outdir : path
        Output folder (created when missing, once there is something to write).
    options : FitOptions, optional
        The fit options of every unit; seed and progress are set per unit.
    seed : int, optional
        Batch seed; each unit's is :func:`unit_seed` of it.
    force : bool
        Refit units whose outputs are up to date.
    report : bool
        Write ``report.html`` per unit (when :mod:`calibfit.outputs.report` exists).
    samples : bool
        Write per-unit MCMC samples files (thermal fits).
    outlier_z : float
        Robust z-score threshold (:func:`flag_outliers`).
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
    from calibfit.app.pipeline import FitOptions

    out = Path(os.path.abspath(outdir))
    if out.exists() and not out.is_dir():
        raise CalibfitError("output exists and is not a folder", file=outdir)
    if not (out.parent.is_dir() or out.is_dir()):
        raise CalibfitError(f"parent folder {out.parent} does not exist", file=outdir)
    if not outlier_z > 0:
        raise CalibfitError(f"must be a positive number, got {outlier_z}", field="--outlier-z")
    specs = scan_inputs(inputs, exclude=out)
    plan_outputs(inputs=[("INPUT", p) for s in specs for p in s.inputs], outputs=[
        *((f"fleet file {n}", out / n) for n in FLEET_NAMES),
        *((f"unit '{s.sensor_id}'", out / s.folder / COEFFS_NAME) for s in specs if s.folder)],
        make_folders=True)  # fmt: skip
    base = options or FitOptions()
    opts = {s.folder or f"#{i}": unit_options(base, out / s.folder,
                                               unit_seed(seed, s.sensor_id), samples=samples)
            for i, s in enumerate(specs)}  # fmt: skip
    keys = [s.folder or f"#{i}" for i, s in enumerate(specs)]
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
    show = sys.stderr.isatty() if progress is None else progress
    from tqdm import tqdm

    bar = tqdm(total=len(specs), initial=len(done), unit="unit", disable=not show,
               file=sys.stderr, desc="calibfit batch")  # fmt: skip
    try:
        if todo:
            ctx = contextlib.nullcontext(client) if client is not None else _dask_client(
                scheduler, workers)  # fmt: skip
            with ctx as cl:
                _run_units(cl, todo, opts, str(out), seed, report, done, bar)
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
        meta = {"seed": seed, "options": dataclasses.asdict(base), "force": force,
                "inputs": [str(i) for i in inputs]}  # fmt: skip
        write_fleet(fleet, meta)
    return fleet


def _run_units(client: Any, todo: Sequence[tuple[str, UnitSpec]], opts: Mapping[str, Any],
               outdir: str, seed: int | None, report: bool, done: dict[str, UnitResult],
               bar: Any) -> None:  # fmt: skip
    from dask.distributed import as_completed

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
                                       error=_one_line(exc))  # fmt: skip
            bar.update(1)
    except BaseException:
        client.cancel(list(futures))
        raise
