"""Long recordings, chunk by chunk: validate, find static windows, fit and apply.

A day-long thermal ramp at 800 Hz is tens of millions of samples; reading it
whole costs gigabytes. This module reads a contract HDF5 recording in chunks
aligned with the file's own HDF5 chunking (each stored chunk is decompressed
once), checks every rule :func:`calibfit.io.hdf5.read_hdf5` checks with the
same messages, and produces the same :class:`~calibfit.windows.static.StaticWindow`
tuple as :func:`calibfit.app.pipeline.collect_windows`, so the fit downstream
(tumble or thermal) is unchanged. Memory stays bounded by the chunk size and
by :data:`BUFFER_SAMPLES`, not by the recording's length.

Static windows are summarised exactly as :func:`calibfit.windows.static.window_stats`
does. A window's batch size (``n // n_batches``) is only known once the
window has ended and been trimmed, so the samples of the piece in progress
are buffered (one static hold: seconds to minutes) and summarised by the
same numpy calls when it closes. A piece longer than :data:`BUFFER_SAMPLES`
(a soak in one orientation) is not buffered: its range is remembered and,
after the pass, read again alone and summarised by streaming sums whose batch
size is then known (a second pass over that range only).
"""

from __future__ import annotations

import itertools
import math
import os
import sys
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import CalibfitError, CalibfitWarning, RecordingError
from calibfit.core.recording import NAME_PATTERN, RAW_DTYPES, Recording, resolve_g_local
from calibfit.windows.static import StaticWindow, WindowOptions

__all__ = [
    "BUFFER_SAMPLES",
    "DEFAULT_CHUNK_SAMPLES",
    "STREAM_THRESHOLD",
    "Chunk",
    "RecordingHeader",
    "apply_file",
    "fit_files",
    "iter_chunks",
    "read_header",
    "recording_names",
    "should_stream",
    "stream_windows",
]

#: Samples per chunk read (rounded to a multiple of the file's HDF5 chunk length).
DEFAULT_CHUNK_SAMPLES = 1 << 20
#: ``fit_files`` / ``apply_file`` stream on their own above this many samples in a recording.
STREAM_THRESHOLD = 4_000_000
#: Pieces (labelled runs, detected runs) longer than this are summarised by a second pass.
BUFFER_SAMPLES = 1 << 21
_VALIDATED = ("time", "raw", "temperature", "pose", "attitude")
# apply's model evaluation makes (n, 3, 3) temporaries: smaller chunks keep them small
_APPLY_CHUNK_SAMPLES = 1 << 18


@dataclass(frozen=True)
class RecordingHeader:
    """What a recording group says about itself, checked, without its samples.

    Attributes
    ----------
    path : Path
        The file.
    name : str
        The recording.
    n_samples : int
    stub : Recording
        A one-sample :class:`Recording` with the group's metadata (sensor_id,
        raw_units, B_D, g_local, scale_sign, reference, full_scale,
        raw_dtype, attrs, source): what the fits need of ``rec0``.
    temperature_c : float or None
        The constant ``temperature_c`` attribute (no ``temperature`` dataset).
    datasets : tuple of str
        The validated datasets present (of time, raw, temperature, pose, attitude).
    deferred : tuple of (int, RecordingError)
        Metadata problems whose report waits for the data checks that the
        in-memory reader makes first (rank, error).
    chunk_samples : int
        The file's HDF5 chunk length along the samples (lcm over datasets), or 1.
    """

    path: Path
    name: str
    n_samples: int
    stub: Recording
    temperature_c: float | None
    datasets: tuple[str, ...]
    deferred: tuple[tuple[int, RecordingError], ...]
    chunk_samples: int

    @property
    def has_temperature(self) -> bool:
        """A temperature dataset or attribute exists."""
        return "temperature" in self.datasets or self.temperature_c is not None

    @property
    def has_pose(self) -> bool:
        """The recording has ``pose`` labels."""
        return "pose" in self.datasets

    @property
    def label(self) -> str:
        """``file: recording 'name'``."""
        return self.stub.label


@dataclass(frozen=True)
class Chunk:
    """Samples ``start … start + n − 1`` of a recording, validated.

    Attributes
    ----------
    start : int
        Index of the first sample in the recording.
    data : mapping of str to ndarray
        ``time`` (float64), ``raw`` (float64, (n, 3)), ``temperature`` (float64,
        also from a constant attribute), ``pose`` (int64), others as stored.
    """

    start: int
    data: Mapping[str, NDArray[Any]]

    @property
    def n(self) -> int:
        """Samples in the chunk."""
        return int(self.data["time"].shape[0])


# ----------------------------------------------------------------------------- header
def _open(path: Path) -> Any:
    """``h5py.File(path, 'r')`` with read_hdf5's messages for unreadable files."""
    import h5py

    if not path.exists():
        raise RecordingError("no such file", file=path)
    if path.is_dir():
        raise RecordingError("is a folder, not a recording file", file=path)
    try:
        return h5py.File(path, "r", rdcc_nbytes=4 << 20, rdcc_nslots=10_007)
    except (OSError, ValueError):
        from calibfit.io.hdf5 import read_hdf5

        read_hdf5(path)  # raises the reader's own message
        raise


def recording_names(path: str | os.PathLike[str]) -> tuple[str, ...]:
    """Names of the recordings of a contract HDF5 file, with read_hdf5's file-level checks.

    Parameters
    ----------
    path

    Returns
    -------
    tuple of str
    """
    import h5py

    p = Path(path)
    with _open(p) as fh:
        recs = fh.get("recordings")
        if recs is None or not isinstance(recs, h5py.Group):
            raise RecordingError("has no /recordings group", file=p)
        names = list(recs.keys())
        if not names:
            raise RecordingError("has no recordings in /recordings", file=p)
        return tuple(names)


def _lcm_chunks(dsets: Sequence[Any], cap: int) -> int:
    lengths = [int(d.chunks[0]) for d in dsets if d.chunks]
    if not lengths:
        return 1
    lcm = math.lcm(*lengths)
    return lcm if lcm <= cap else max(lengths)


def _header(path: Path, name: str, group: Any) -> RecordingHeader:
    """read_hdf5's group checks that come before any sample is looked at."""
    import h5py

    from calibfit.io.hdf5 import _attr_float, _attr_str, _checked_dataset, _printable

    def fail(fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=path, recording=name, field=fld)

    if not isinstance(group, h5py.Group):
        raise RecordingError("must be a group", file=path, recording=_printable(name))
    if not NAME_PATTERN.match(name):
        raise RecordingError("must be letters, digits, '_', '-' or '.'", file=path,
                             recording=_printable(name), field="name")
    attrs = dict(group.attrs)
    for key in ("sensor_id", "sample_rate_hz", "raw_units"):
        if key not in attrs:
            raise fail(key, "required attribute is missing")
    for key in ("time", "raw"):
        if key not in group:
            raise fail(key, "required dataset is missing")
    sensor_id, raw_units = _attr_str(attrs["sensor_id"]), _attr_str(attrs["raw_units"])
    if sensor_id is None:
        raise fail("sensor_id", "must be a string")
    if raw_units is None:
        raise fail("raw_units", "must be a string")
    rate = _attr_float(attrs["sample_rate_hz"], fail, "sample_rate_hz")
    kinds = {"time": "fiu", "raw": "fiub", "temperature": "fiu", "pose": "iuf",
             "reference": "fiu", "attitude": "f"}
    dsets: dict[str, Any] = {}
    for key, kind in kinds.items():
        if key not in group:
            continue
        dsets[key] = _checked_dataset(group, key, fail, kind)
    reference = None
    if "reference" in dsets:
        try:
            reference = np.asarray(dsets["reference"][()])
        except (OSError, ValueError, TypeError) as exc:
            raise fail("reference", f"cannot be read ({str(exc).split('(')[0].strip()})") from None
    temp_c = None
    if "temperature" not in dsets and "temperature_c" in attrs:
        temp_c = _attr_float(attrs["temperature_c"], fail, "temperature_c")
    b_d = _attr_float(attrs.get("B_D", 0.0), fail, "B_D", allow_vector=True)
    sign = _attr_float(attrs.get("scale_sign", -1.0), fail, "scale_sign", allow_vector=True)
    opt = {k: _attr_float(attrs[k], fail, k)
           for k in ("g_local", "latitude_deg", "height_m", "full_scale") if k in attrs}
    if "latitude_deg" in opt and not -90 <= opt["latitude_deg"] <= 90:
        raise fail("latitude_deg", f"must lie in [-90, 90], got {opt['latitude_deg']}")
    g_local = resolve_g_local(opt.get("g_local"), opt.get("latitude_deg"), opt.get("height_m"))
    raw_ds = dsets["raw"]
    if raw_ds.dtype.kind == "b":
        raise fail("raw", "must be numeric, found booleans")
    raw_dtype = raw_ds.dtype.name if raw_ds.dtype.name in RAW_DTYPES else None
    extra = {k: (_attr_str(v) if _attr_str(v) is not None else np.asarray(v).tolist())
             for k, v in attrs.items()
             if k not in ("sensor_id", "sample_rate_hz", "raw_units", "B_D", "scale_sign",
                          "temperature_c")}
    # Recording._check, in its order: name, sensor_id, rate come before any data
    base = dict(name=name, sensor_id=sensor_id, sample_rate_hz=rate, raw_units=raw_units,
                time=np.zeros(1), raw=np.zeros((1, 3)), source=str(path))
    Recording(**base)  # raises name / sensor_id / sample_rate_hz problems now
    t_shape = dsets["time"].shape
    if len(t_shape) != 1:
        raise fail("time", f"must have shape [N], got {list(t_shape)}")
    n = int(t_shape[0])
    if n == 0:
        raise fail("time", "is empty: the recording has no samples")
    deferred: list[tuple[int, RecordingError]] = []
    if tuple(raw_ds.shape) != (n, 3):
        deferred.append((5, fail("raw", f"must have shape [{n}, 3], got {list(raw_ds.shape)}")))
    if "temperature" in dsets and dsets["temperature"].shape not in ((), (n,)):
        deferred.append((7, fail("temperature", f"must have shape [{n}], got "
                                 f"{list(dsets['temperature'].shape)}")))
    if "pose" in dsets and dsets["pose"].shape != (n,):
        deferred.append((13, fail("pose", f"must have shape [{n}], got "
                                  f"{list(dsets['pose'].shape)}")))
    if "attitude" in dsets and dsets["attitude"].shape != (n, 3, 3):
        deferred.append((22, fail("attitude", f"must be finite with shape [{n}, 3, 3]")))
    stub = None
    try:
        stub = Recording(**base, temperature=None if temp_c is None else np.array([temp_c]),
                         pose=np.array([-1]) if "pose" in dsets else None, reference=reference,
                         b_d=b_d, g_local=g_local, scale_sign=sign,
                         full_scale=opt.get("full_scale"), attrs=extra, raw_dtype=raw_dtype)
    except RecordingError as exc:
        deferred.append((_rank_of(exc), exc))
    if stub is None:  # a metadata error is reported (after the data checks); keep a plain stub
        stub = Recording(**base)
    chunk = _lcm_chunks([d for k, d in dsets.items() if k in _VALIDATED], 1 << 22)
    return RecordingHeader(path, name, n, stub, temp_c,
                           tuple(k for k in _VALIDATED if k in dsets),
                           tuple(sorted(deferred, key=lambda e: e[0])), chunk)


def _rank_of(exc: RecordingError) -> int:
    """Where a metadata check sits in Recording._check's order (see _diagnose)."""
    if exc.field == "reference":
        return 18 if "needs a pose" in exc.reason else 11
    return {"temperature": 9, "pose": 17, "B_D": 19, "g_local": 20, "scale_sign": 21,
            "full_scale": 23, "raw_dtype": 24}.get(str(exc.field), 30)


def read_header(path: str | os.PathLike[str], name: str) -> RecordingHeader:
    """Check a recording's attributes and dataset shapes (no samples are read).

    Parameters
    ----------
    path
        Contract HDF5 file.
    name
        Recording name.

    Returns
    -------
    RecordingHeader

    Raises
    ------
    RecordingError
        As :func:`calibfit.io.hdf5.read_hdf5` would, for the checks it makes
        before looking at samples. Problems it reports after the data checks
        are kept in ``deferred`` and raised by :func:`iter_chunks`.
    """
    p = Path(path)
    with _open(p) as fh:
        recs = fh.get("recordings")
        if recs is None or name not in recs:
            raise RecordingError("no such recording", file=p, recording=name)
        return _header(p, name, recs[name])


# ----------------------------------------------------------------------------- chunks
def _read(ds: Any, a: int, b: int, hdr: RecordingHeader, key: str) -> NDArray[Any]:
    try:
        return np.asarray(ds[()] if ds.shape == () else ds[a:b])
    except (OSError, ValueError, TypeError) as exc:
        msg = str(exc).split("(")[0].strip() or exc.__class__.__name__
        raise RecordingError(f"cannot be read ({msg})", file=hdr.path, recording=hdr.name,
                             field=key) from None


def _suspect(hdr: RecordingHeader, c: dict[str, NDArray[Any]], prev_t: float) -> bool:
    """Cheap test of one chunk against every data rule (the exact report is _diagnose's)."""
    with np.errstate(all="ignore"):
        t = c["time"]
        if not np.all(np.isfinite(t)) or not t[0] > prev_t or np.any(np.diff(t) <= 0):
            return True
        raw = c["raw"]
        int_raw = hdr.stub.raw_dtype is not None and np.dtype(hdr.stub.raw_dtype).kind in "iu"
        if not int_raw and not np.all(np.isfinite(raw)):  # stored integers are finite
            return True
        if "temperature" in c:
            temp = c["temperature"]
            if not np.all(np.isfinite(temp)) or np.any(temp < -273.15):
                return True
        if "pose" in c and _pose_problem(c["pose"], hdr) is not None:
            return True
        if "attitude" in c and not np.all(np.isfinite(c["attitude"])):
            return True
        return _int_problem(raw, hdr.stub.raw_dtype)


def _pose_problem(p: NDArray[Any], hdr: RecordingHeader) -> int | None:
    if p.dtype.kind == "f" and (not np.all(np.isfinite(p)) or np.any(p != np.round(p))):
        return 15
    if np.any(p < -1):
        return 16
    ref = hdr.stub.reference
    if ref is not None and p.size and p.max() >= ref.shape[0]:
        return 17
    return None


def _int_problem(raw: NDArray[np.float64], raw_dtype: str | None) -> bool:
    if raw_dtype is None or np.dtype(raw_dtype).kind not in "iu":
        return False
    if np.dtype(raw_dtype).itemsize <= 4:  # exact in float64, within range by construction
        return False
    info = np.iinfo(np.dtype(raw_dtype))
    return bool(np.any(raw != np.round(raw)) or raw.min() < info.min or raw.max() > info.max)


def _spans(n: int, step: int) -> Iterator[tuple[int, int]]:
    for a in range(0, n, step):
        yield a, min(a + step, n)


def _diagnose(fh: Any, hdr: RecordingHeader, step: int) -> RecordingError | None:
    """The first problem in Recording._check's order, by one streaming scan per dataset."""
    g = fh["recordings"][hdr.name]
    n = hdr.n_samples

    def fail(fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=hdr.path, recording=hdr.name, field=fld)

    bound = hdr.deferred[0][0] if hdr.deferred else 99
    found: RecordingError | None = None

    def scan(key: str) -> Iterator[tuple[int, NDArray[np.float64]]]:
        for a, b in _spans(n, step):
            yield a, _read(g[key], a, b, hdr, key)

    with np.errstate(all="ignore"):
        # 3, 4: time finite, strictly increasing (first offending pair)
        bad, first, prev = 0, None, None
        for a, t in scan("time"):
            t = t.astype(np.float64)
            bad += int(np.sum(~np.isfinite(t)))
            ext = t if prev is None else np.concatenate([[prev], t])
            k = np.flatnonzero(np.diff(ext) <= 0)
            if first is None and k.size:
                i = int(k[0]) + (a if prev is None else a - 1)
                first = fail("time", f"is not strictly increasing (sample {i + 1}: "
                             f"{float(ext[k[0] + 1])!r} after {float(ext[k[0]])!r})")
            prev = float(t[-1])
        if bad:
            return fail("time", f"has {bad} NaN or infinite value(s)")
        if first is not None:
            return first
        if bound <= 5:
            return hdr.deferred[0][1]
        bad = sum(int(np.sum(~np.isfinite(r.astype(np.float64)))) for _, r in scan("raw"))
        if bad:
            return fail("raw", f"has {bad} NaN or infinite value(s)")
        if bound <= 7:
            return hdr.deferred[0][1]
        if "temperature" in hdr.datasets:
            fin, cold = True, False
            for _, t in scan("temperature"):
                t = t.astype(np.float64)
                fin &= bool(np.all(np.isfinite(t)))
                cold |= bool(np.any(t < -273.15))
            if not fin:
                return fail("temperature", "has NaN or infinite values")
            if cold:
                return fail("temperature", "is below absolute zero: is it in °C?")
        if bound <= 13:
            return hdr.deferred[0][1]
        if "pose" in hdr.datasets:
            ranks, top = set(), -1
            for _, p in scan("pose"):
                r = _pose_problem(p, hdr)
                if r is not None:
                    ranks.add(r)
                if p.dtype.kind != "f" or np.all(np.isfinite(p)):
                    top = max(top, int(p.max(initial=-1)))
            if 15 in ranks:
                return fail("pose", "must hold integer labels")
            if 16 in ranks:
                return fail("pose", "labels must be ≥ 0, or −1 while moving")
            if 17 in ranks and bound > 17:
                ref = hdr.stub.reference
                return fail("pose", f"label {top} has no reference row (reference has "
                            f"{ref.shape[0]} rows)")  # type: ignore[union-attr]
        if bound <= 22:
            return hdr.deferred[0][1]
        if "attitude" in hdr.datasets:
            if not all(np.all(np.isfinite(x)) for _, x in scan("attitude")):
                return fail("attitude", f"must be finite with shape [{n}, 3, 3]")
        if bound < 25:
            return hdr.deferred[0][1]
        dt = hdr.stub.raw_dtype
        if any(_int_problem(r.astype(np.float64), dt) for _, r in scan("raw")):
            info = np.iinfo(np.dtype(dt))
            return fail("raw", f"has values that are not {np.dtype(dt)} integers "
                        f"({info.min} … {info.max})")
        return hdr.deferred[0][1] if hdr.deferred else found


def _chunk_step(hdr: RecordingHeader, chunk_samples: int | None) -> int:
    want = int(chunk_samples or DEFAULT_CHUNK_SAMPLES)
    if want < 1:
        raise ValueError(f"chunk_samples must be positive, got {chunk_samples}")
    c = hdr.chunk_samples
    return max(c, (want // c) * c)


def _with_progress(chunks: Iterator[Chunk], hdr: RecordingHeader, what: str,
                   enabled: bool) -> Iterator[Chunk]:
    """Pass chunks through, with a progress bar over the samples on a terminal."""
    if not enabled or not sys.stderr.isatty():
        yield from chunks
        return
    from tqdm import tqdm

    with tqdm(total=hdr.n_samples, desc=f"calibfit {what} {hdr.name}", unit="sample",
              unit_scale=True, file=sys.stderr, leave=False) as bar:
        for c in chunks:
            yield c
            bar.update(c.n)


def _iter(fh: Any, hdr: RecordingHeader, datasets: Sequence[str],
          chunk_samples: int | None) -> Iterator[Chunk]:
    step = _chunk_step(hdr, chunk_samples)
    if hdr.deferred:
        raise _diagnose(fh, hdr, step) or hdr.deferred[0][1]
    g = fh["recordings"][hdr.name]
    want = set(datasets)
    keys = [k for k in hdr.datasets] + [k for k in datasets if k not in hdr.datasets]
    prev_t = -np.inf
    for a, b in _spans(hdr.n_samples, step):
        c: dict[str, NDArray[Any]] = {}
        for key in keys:
            if key not in g:
                if key == "temperature" and hdr.temperature_c is not None:
                    c[key] = np.full(b - a, hdr.temperature_c)
                continue
            arr = _read(g[key], a, b, hdr, key)
            if key == "temperature" and arr.ndim == 0:
                arr = np.full(b - a, float(arr))
            if key in ("time", "raw", "temperature"):
                arr = arr.astype(np.float64, copy=False)
            c[key] = arr
        if _suspect(hdr, c, prev_t):
            raise _diagnose(fh, hdr, step) or RecordingError(
                "failed validation", file=hdr.path, recording=hdr.name)
        prev_t = float(c["time"][-1])
        if "pose" in c:
            c["pose"] = c["pose"].astype(np.int64)
        if hdr.temperature_c is not None and "temperature" not in c:
            c["temperature"] = np.full(b - a, hdr.temperature_c)
        yield Chunk(a, {k: v for k, v in c.items() if k in want})


def iter_chunks(
    path: str | os.PathLike[str],
    recording: str,
    datasets: Sequence[str] = ("time", "raw", "temperature", "pose"),
    chunk_samples: int | None = None,
) -> Iterator[Chunk]:
    """Validated chunks of one recording, in order, each sample read once.

    Every dataset the contract's rules concern (time, raw, temperature, pose,
    attitude) is read and checked whatever ``datasets`` asks, with the
    messages of :func:`calibfit.io.hdf5.read_hdf5`: a problem found in any
    chunk is diagnosed by a scan in the in-memory reader's order, so the
    message (counts, first bad sample, largest label) is the same as if the
    whole recording had been read.

    Parameters
    ----------
    path
        Contract HDF5 file.
    recording
        Name of the recording.
    datasets
        Arrays to put in each chunk (``temperature`` also from a constant
        ``temperature_c`` attribute); other stored datasets by name.
    chunk_samples : int, optional
        Samples per chunk (default :data:`DEFAULT_CHUNK_SAMPLES`), rounded
        down to a multiple of the file's HDF5 chunk length (at least one).

    Yields
    ------
    Chunk

    Raises
    ------
    RecordingError
        The recording breaks a rule of the contract.
    """
    p = Path(path)
    with _open(p) as fh:
        recs = fh.get("recordings")
        if recs is None or recording not in recs:
            raise RecordingError("no such recording", file=p, recording=recording)
        hdr = _header(p, recording, recs[recording])
        yield from _iter(fh, hdr, datasets, chunk_samples)


# ----------------------------------------------------------------------------- windows
def _saturated(raw: NDArray[np.float64], stub: Recording) -> NDArray[np.bool_]:
    """:func:`calibfit.core.recording.saturated_mask` of one chunk."""
    integer = stub.raw_dtype is not None and np.dtype(stub.raw_dtype).kind in "iu"
    if stub.full_scale is None and not integer:
        return np.zeros(raw.shape[0], dtype=bool)
    if raw.size:  # most chunks hold no saturated sample: rule that out from the extremes
        lo, hi = float(raw.min()), float(raw.max())
        bd = np.asarray(stub.b_d, dtype=float)
        clear = stub.full_scale is None or (hi - float(bd.min()) < stub.full_scale
                                            and float(bd.max()) - lo < stub.full_scale)
        if integer:
            info = np.iinfo(np.dtype(stub.raw_dtype))
            clear = clear and info.min < lo and hi < info.max
        if clear:
            return np.zeros(raw.shape[0], dtype=bool)
    mask = np.zeros(raw.shape, dtype=bool)
    if stub.full_scale is not None:
        mask |= np.abs(raw - stub.b_d) >= stub.full_scale
    if integer:
        info = np.iinfo(np.dtype(stub.raw_dtype))
        mask |= (raw <= info.min) | (raw >= info.max)
    return mask.any(axis=1)


@dataclass(frozen=True)
class _Summary:
    """window_stats' per-window numbers, before the pooled inflation is known."""

    label: int
    start: int
    stop: int
    n: int
    mean: NDArray[np.float64]
    sample_cov: NDArray[np.float64]
    ratio: NDArray[np.float64] | None
    temperature_c: float
    temperature_span_c: float
    t_start: float
    t_stop: float
    saturated: bool  # holds a saturated sample: dropped after the pooled inflation


def _trim_local(time: NDArray[np.float64], trim_s: float) -> tuple[int, int]:
    """windows._trim on one piece's own times (equal on strictly increasing time)."""
    s = int(np.searchsorted(time, time[0] + trim_s, side="left"))
    e = int(np.searchsorted(time, time[-1] - trim_s, side="right"))
    return s, e


def _summarise(label: int, offset: int, time: NDArray[np.float64], raw: NDArray[np.float64],
               temp: NDArray[np.float64] | None, excl: NDArray[np.bool_],
               opts: WindowOptions, int_bound: float | None = None) -> _Summary | None:
    """One buffered piece: trimmed and summarised by window_stats' arithmetic (bit for bit).

    ``int_bound``: the raw values are integers of at most this magnitude (an
    integer raw dtype). A sum of ``n`` of them below 2⁵³ is exact in float64
    whatever the order of the additions, so the sums of the mean and the batch
    means are taken by a matrix product (about 15× faster than numpy's
    reduction over the sample axis) and are still equal to window_stats' bit
    for bit.
    """
    s, e = _trim_local(time, opts.trim_s)
    if not (e - s >= 2 and time[e - 1] - time[s] >= opts.min_duration_s):
        return None
    x = raw[s:e]  # a view: the same numbers as window_stats' raw[arange(s, e)]
    if temp is not None:
        temps = temp[s:e]
        t_mean, t_span = float(temps.mean()), float(np.ptp(temps))
    else:
        t_mean, t_span = float("nan"), 0.0
    exact = int_bound is not None and x.shape[0] * int_bound < 2.0**53
    mean = (np.ones(x.shape[0]) @ x) / x.shape[0] if exact else x.mean(axis=0)
    d = x - mean
    return _Summary(int(label), offset + s, offset + e, int(x.shape[0]), mean,
                    _sample_cov(d), _ratio(x, d, opts.n_batches, exact),
                    t_mean, t_span, float(time[s]), float(time[e - 1]),
                    bool(excl[s:e].any()))


def _sample_cov(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.cov(x, rowvar=False, ddof=1)`` from the centred samples ``d = x − x.mean(axis=0)``.

    np.cov copies ``x``, recomputes its mean (the same reduction), centres it
    and multiplies ``dᵀ·d`` by ``1/(n − 1)``; the same steps on ``d`` give the
    same result bit for bit, without the copy and the second pass.
    """
    dt = d.T
    c = np.dot(dt, dt.T.conj())
    c *= np.true_divide(1, d.shape[0] - 1)
    return c


def _ratio(x: NDArray[np.float64], d: NDArray[np.float64], n_batches: int,
           exact: bool = False) -> NDArray[np.float64] | None:
    """windows._batch_ratio(x, n_batches), with x.var(axis=0, ddof=1) from the centred ``d``.

    numpy's var is ``Σ (x − mean)²`` over axis 0 divided by ``n − ddof``; with
    ``d`` already at hand that is one reduction instead of three passes, the
    same numbers bit for bit. ``exact``: see :func:`_summarise`.
    """
    from calibfit.windows.static import _ratio_from_batch_means

    b = x.shape[0] // n_batches
    if b < 4:
        return None
    xb = x[: b * n_batches].reshape(n_batches, b, 3)
    xb = (np.ones(b) @ xb) / b if exact else xb.mean(axis=1)
    var = np.add.reduce(np.square(d), axis=0)
    var /= x.shape[0] - 1
    return _ratio_from_batch_means(xb, b, var)


def _summarise_long(fh: Any, hdr: RecordingHeader, label: int, start: int, stop: int,
                    opts: WindowOptions, step: int, min_raw_s: float | None) -> _Summary | None:
    """A piece too long to buffer: trimmed and summarised by streaming reads of its range.

    The first read of its times finds the trimmed range, so the batch size
    ``n // n_batches`` is known; the second accumulates the mean and
    covariance (merged chunk by chunk, Chan et al.), the batch sums, the
    temperature and whether any sample is saturated.
    """
    g = fh["recordings"][hdr.name]
    t_first = float(_read(g["time"], start, start + 1, hdr, "time")[0])
    t_last = float(_read(g["time"], stop - 1, stop, hdr, "time")[0])
    if min_raw_s is not None and not t_last - t_first >= min_raw_s:
        return None
    t0, t1 = t_first + opts.trim_s, t_last - opts.trim_s
    s = e = None
    for a, b in _spans(stop - start, step):
        a, b = a + start, b + start
        t = _read(g["time"], a, b, hdr, "time").astype(np.float64)
        if s is None and t[-1] >= t0:
            s = a + int(np.searchsorted(t, t0, side="left"))
        if t[0] <= t1:
            e = a + int(np.searchsorted(t, t1, side="right"))
    if s is None or e is None or not (e - s >= 2):
        return None
    t_s = float(_read(g["time"], s, s + 1, hdr, "time")[0])
    t_e = float(_read(g["time"], e - 1, e, hdr, "time")[0])
    if not t_e - t_s >= opts.min_duration_s:
        return None
    n = e - s
    nb = opts.n_batches
    bsize = n // nb
    count, mean, m2 = 0, np.zeros(3), np.zeros((3, 3))
    bsum = np.zeros((nb, 3))
    sat = False
    t_sum, t_lo, t_hi = 0.0, np.inf, -np.inf
    for a, b in _spans(e - s, step):
        a, b = a + s, b + s
        x = _read(g["raw"], a, b, hdr, "raw").astype(np.float64)
        sat = sat or bool(_saturated(x, hdr.stub).any())
        m = x.shape[0]
        if hdr.has_temperature:
            temp = (np.full(b - a, hdr.temperature_c) if hdr.temperature_c is not None else
                    _read(g["temperature"], a, b, hdr, "temperature").astype(np.float64))
            if temp.ndim == 0:
                temp = np.full(b - a, float(temp))
            t_sum += float(temp.sum())
            t_lo, t_hi = min(t_lo, float(temp.min())), max(t_hi, float(temp.max()))
        cm = x.mean(axis=0)
        d = x - cm
        cm2 = d.T @ d
        delta = cm - mean
        tot = count + m
        mean = mean + delta * (m / tot)
        m2 = m2 + cm2 + np.outer(delta, delta) * (count * m / tot)
        if bsize >= 4:
            pos = count + np.arange(m)
            sel = pos < bsize * nb
            k = pos[sel] // bsize
            for j in range(3):
                bsum[:, j] += np.bincount(k, weights=x[sel, j], minlength=nb)
        count = tot
    sc = m2 / (n - 1)
    ratio = None
    if bsize >= 4:  # the same numbers as windows._batch_ratio, from the batch sums
        from calibfit.windows.static import _ratio_from_batch_means

        ratio = _ratio_from_batch_means(bsum / bsize, bsize, np.diag(sc))
    if hdr.has_temperature:
        t_mean, t_span = t_sum / n, t_hi - t_lo
    else:
        t_mean, t_span = float("nan"), 0.0
    return _Summary(int(label), s, e, n, mean, sc, ratio, t_mean, t_span, t_s, t_e, sat)


class _Pieces:
    """The piece in progress (a labelled run, or a detected run), buffered until it closes."""

    def __init__(self, opts: WindowOptions, cap: int) -> None:
        self.opts, self.cap = opts, cap
        self.done: list[_Summary] = []
        self.long: list[tuple[int, int, int, float | None]] = []
        self.label = -1
        self.start = 0
        self.parts: list[tuple[NDArray[Any], ...]] = []
        self.count = 0
        self.is_long = False
        self.active = False
        self.min_raw_s: float | None = None  # detector's duration rule, before trimming
        self.int_bound: float | None = None  # largest |raw| when raw is stored as integers

    def open(self, label: int, start: int) -> None:
        self.label, self.start, self.parts, self.count = label, start, [], 0
        self.is_long, self.active = False, True

    def feed(self, time: NDArray[Any], raw: NDArray[Any], temp: NDArray[Any] | None,
             excl: NDArray[Any]) -> None:
        if not self.active or self.is_long:
            return
        self.count += time.shape[0]
        if self.count > self.cap:
            self.is_long, self.parts = True, []
            return
        self.parts.append((time, raw, temp, excl))

    def close(self, stop: int) -> None:
        if not self.active or stop <= self.start:
            self.active = False
            return
        if self.is_long:
            self.long.append((self.label, self.start, stop, self.min_raw_s))
        else:
            cols = list(zip(*self.parts, strict=True))
            cat = [None if c[0] is None else c[0] if len(c) == 1 else np.concatenate(c)
                   for c in cols]
            t = cat[0]
            if self.min_raw_s is None or t[-1] - t[0] >= self.min_raw_s:
                summ = _summarise(self.label, self.start, t, cat[1], cat[2], cat[3], self.opts,
                                  self.int_bound)
                if summ is not None:
                    self.done.append(summ)
        self.active, self.parts = False, []


def _feed_labels(pieces: _Pieces, c: Chunk, excl: NDArray[np.bool_], state: dict[str, Any],
                 rate: float) -> None:
    """Split one chunk at label changes and time gaps; feed or close pieces."""
    t, pose = c.data["time"], c.data["pose"]
    raw, temp = c.data["raw"], c.data.get("temperature")
    m = t.shape[0]
    brk = np.flatnonzero((np.diff(pose) != 0) | (np.diff(t) > 1.5 / rate)) + 1
    if state.get("prev_t") is None or pose[0] != state["prev_label"] \
            or t[0] - state["prev_t"] > 1.5 / rate:
        brk = np.concatenate([[0], brk])
    pos = 0
    for j in [*brk.tolist(), m]:
        if j > pos:
            pieces.feed(t[pos:j], raw[pos:j], None if temp is None else temp[pos:j], excl[pos:j])
        if j < m:
            pieces.close(c.start + j)
            if pose[j] >= 0:
                pieces.open(int(pose[j]), c.start + j)
        pos = j
    state["prev_t"], state["prev_label"] = float(t[-1]), int(pose[-1])


def _windows_of(summaries: Sequence[_Summary], hdr: RecordingHeader,
                opts: WindowOptions) -> tuple[StaticWindow, ...]:
    """window_stats' pooled inflation and StaticWindow objects, in time order."""
    rec = hdr.stub
    picked = sorted(summaries, key=lambda s: s.start)
    from calibfit.windows.static import inflation_factors

    factors = inflation_factors([s.ratio for s in picked], opts.n_batches)
    out = []
    for s, inflation in zip(picked, factors, strict=True):
        if s.saturated:
            continue
        ref = None
        if rec.reference is not None and s.label >= 0:
            ref = np.array(rec.reference[s.label], dtype=float)
            ref /= np.linalg.norm(ref)
        out.append(StaticWindow(
            recording=rec.name, source=rec.source, start=s.start, stop=s.stop, label=s.label,
            n=s.n, mean=s.mean, cov_mean=s.sample_cov * inflation / s.n,
            sample_cov=s.sample_cov, inflation=float(inflation),
            temperature_c=s.temperature_c, temperature_span_c=s.temperature_span_c,
            t_start=s.t_start, t_stop=s.t_stop, reference=ref, g_local=rec.g_local,
            b_d=np.array(rec.b_d), scale_sign=np.array(rec.scale_sign)))
    return tuple(out)


def stream_windows(
    header: RecordingHeader,
    options: WindowOptions | None = None,
    *,
    chunk_samples: int | None = None,
    buffer_samples: int | None = None,
    progress: bool = False,
) -> tuple[StaticWindow, ...]:
    """The static windows of one recording, as :func:`calibfit.app.pipeline.collect_windows` finds.

    Windows holding a saturated sample are dropped (with the same warning),
    after the pooled noise-correlation inflation is estimated; labelled runs
    that cross chunk boundaries are joined; without labels (or with
    ``options.detect``) windows are detected with state carried from chunk
    to chunk (:func:`calibfit.windows.detect.analyse_static`'s rules).

    Parameters
    ----------
    header : RecordingHeader
        From :func:`read_header`.
    options : WindowOptions, optional
    chunk_samples : int, optional
        See :func:`iter_chunks`.
    buffer_samples : int, optional
        Longest piece held in memory (default :data:`BUFFER_SAMPLES`).
    progress : bool
        A progress bar over the samples of the labelled pass, on a terminal.

    Returns
    -------
    tuple of StaticWindow

    Raises
    ------
    RecordingError
        The recording breaks a rule of the contract.
    """
    opts = options or WindowOptions()
    hdr = header
    cap = int(buffer_samples or BUFFER_SAMPLES)
    use_detect = opts.detect if opts.detect is not None else not hdr.has_pose
    pieces = _Pieces(opts, cap)
    raw_dtype = hdr.stub.raw_dtype
    if raw_dtype is not None and np.dtype(raw_dtype).kind in "iu":
        info = np.iinfo(np.dtype(raw_dtype))
        pieces.int_bound = float(max(-int(info.min), int(info.max)))
    n_sat = 0
    with _open(hdr.path) as fh:
        step = _chunk_step(hdr, chunk_samples)
        if use_detect:
            n_sat = _detect_into(pieces, fh, hdr, opts, step)
        else:
            if not hdr.has_pose:
                raise ValueError("recording has no pose labels")
            state: dict[str, Any] = {}
            chunks = _iter(fh, hdr, ("time", "raw", "temperature", "pose"), step)
            for c in _with_progress(chunks, hdr, "reading", progress):
                excl = _saturated(c.data["raw"], hdr.stub)
                n_sat += int(excl.sum())
                _feed_labels(pieces, c, excl, state, hdr.stub.sample_rate_hz)
            pieces.close(hdr.n_samples)
        summaries = list(pieces.done)
        for label, a, b, min_raw in pieces.long:
            summ = _summarise_long(fh, hdr, label, a, b, opts, step, min_raw)
            if summ is not None:
                summaries.append(summ)
    if n_sat:
        dropped = sum(1 for x in summaries if x.saturated)
        warnings.warn(f"{hdr.label}: {n_sat} saturated sample(s); {dropped} static window(s) "
                      "holding them dropped from the fit", CalibfitWarning, stacklevel=2)
    return _windows_of(summaries, hdr, opts)


# ----------------------------------------------------------------------------- detection
_DETECT_KEYS = ("window_s", "threshold", "min_duration_s", "noise_from", "initial_s",
                "noise_quantile", "noise_sd", "drift_sigma", "sweep_thresholds",
                "window_options")


def _overlapped(fh: Any, hdr: RecordingHeader, step: int, w: int,
                keys: Sequence[str]) -> Iterator[tuple[int, int, int, dict[str, NDArray[Any]]]]:
    """Chunks ``[c0, c1)`` with ``w`` samples of context each side: (c0, c1, e0, arrays)."""
    prev: Chunk | None = None
    cur: Chunk | None = None
    it = _iter(fh, hdr, keys, step)
    while cur is not None or prev is None:
        nxt = next(it, None)
        if cur is not None:
            parts = []
            if prev is not None:
                parts.append({k: v[-w:] for k, v in prev.data.items()})
            parts.append(dict(cur.data))
            if nxt is not None:
                parts.append({k: v[:w] for k, v in nxt.data.items()})
            e0 = cur.start - (min(w, prev.n) if prev is not None else 0)
            ext = {k: np.concatenate([p[k] for p in parts]) for k in cur.data}
            yield cur.start, cur.start + cur.n, e0, ext
        elif nxt is None:
            return
        prev, cur = cur, nxt


def _noise_var(fh: Any, hdr: RecordingHeader, step: int, w: int, source: str,
               o: dict[str, Any]) -> NDArray[np.float64]:
    """The noise variance per axis, as analyse_static estimates it (one or two extra passes)."""
    from calibfit.windows.detect import (
        _chi2_factor,
        _parse_noise_sd,
        _segments,
        _start_variance,
        _window_starts,
    )

    n, rate = hdr.n_samples, hdr.stub.sample_rate_hz
    floor = np.full(3, np.inf)
    init_end = None
    if source == "initial":
        length = o["initial_s"] if o["initial_s"] is not None else \
            hdr.stub.attrs.get("initialization_time_s")
        if length is None or not float(length) > 0:
            raise _detect_fail(hdr, "initial_s", "noise_from='initial' needs initial_s (seconds of "
                               "initial stillness) or an initialization_time_s attribute")
    init_x: list[NDArray[np.float64]] = []
    init_t: list[NDArray[np.float64]] = []
    nbins = 1 << 20
    hist = np.zeros((3, nbins), dtype=np.int64) if source == "quantile" else None
    prev_last = None
    t_first = None
    for c0, c1, e0, ext in _overlapped(fh, hdr, step, w, ("time", "raw")):
        x = ext["raw"]
        own = x[c0 - e0: c0 - e0 + (c1 - c0)]
        d = np.abs(np.diff(own if prev_last is None else np.vstack([prev_last, own]), axis=0))
        prev_last = own[-1:]
        for j in range(3):
            dj = d[:, j][d[:, j] > 0]
            if dj.size:
                floor[j] = min(floor[j], float(dj.min()))
        if source == "initial":
            t = ext["time"][c0 - e0: c0 - e0 + (c1 - c0)]
            t_first = t[0] if t_first is None else t_first
            if init_end is None:
                init_t.append(t)
                init_x.append(own)
                tt = np.concatenate(init_t)
                gaps = np.flatnonzero(np.diff(tt) > 1.5 / rate)
                if tt[-1] >= t_first + float(length) or gaps.size or c1 == n:
                    init_end = c1
        if hist is not None:
            for j, v in enumerate(_starts_v(ext, c0, c1, e0, w, n, rate)):
                bits = v.view(np.uint64) >> np.uint64(44)
                hist[j] += np.bincount(bits.astype(np.int64), minlength=nbins)
    floor = np.where(np.isfinite(floor), floor**2 / 12.0, 1e-300)
    if source == "given":
        var = _parse_noise_sd(hdr.stub, o["noise_sd"]) ** 2
    elif source == "initial":
        tt, xx = np.concatenate(init_t), np.concatenate(init_x)
        starts, stops = _segments(tt, rate)
        end = int(np.searchsorted(tt, tt[0] + float(length), side="left"))
        end = min(end, int(stops[0]))
        m = tt.size
        if m < w:
            raise _detect_fail(hdr, "initial_s", f"the initial period ({float(length):g} s) is "
                               f"shorter than one window ({w / rate:g} s)")
        _, _, start_ok = _window_starts(m, w, starts, stops)
        init = (np.arange(m - w + 1) + w <= end) & start_ok
        if not init.any():
            raise _detect_fail(hdr, "initial_s", f"the initial period ({float(length):g} s) is "
                               f"shorter than one window ({w / rate:g} s)")
        var = np.array([np.median(_start_variance(xx[:, j], w)[init]) for j in range(3)])
        var = var / _chi2_factor(0.5, w - 1)
    else:
        var = _exact_quantile(fh, hdr, step, w, hist, o["noise_quantile"])  # type: ignore[arg-type]
        var = var / _chi2_factor(o["noise_quantile"], w - 1)
    return np.maximum(var, floor)


def _starts_v(ext: dict[str, NDArray[Any]], c0: int, c1: int, e0: int, w: int, n: int,
              rate: float) -> list[NDArray[np.float64]]:
    """Moving variance of the windows starting in [c0, c1) that lie inside one segment."""
    from calibfit.windows.detect import _segments, _start_variance, _window_starts

    t, x = ext["time"], ext["raw"]
    m = t.size
    if m < w:
        return [np.zeros(0)] * 3
    starts, stops = _segments(t, rate)
    _, _, ok = _window_starts(m, w, starts, stops)
    lo, hi = c0 - e0, min(c1, n - w + 1) - e0
    sel = ok[lo:hi] if hi > lo else np.zeros(0, bool)
    return [_start_variance(x[:, j], w)[lo:hi][sel] if hi > lo else np.zeros(0)
            for j in range(3)]


def _exact_quantile(fh: Any, hdr: RecordingHeader, step: int, w: int,
                    hist: NDArray[np.int64], q: float) -> NDArray[np.float64]:
    """np.quantile(v[start_ok], q) per axis from a bit histogram and one gathering pass."""
    m = int(hist[0].sum())
    if m == 0:
        return np.full(3, np.nan)
    vi = m * q + (1.0 + q * (1 - 1 - 1)) - 1  # numpy's 'linear' virtual index
    lo = int(np.floor(vi))
    hi = min(lo + 1, m - 1)
    gamma = vi - lo
    cum = np.cumsum(hist, axis=1)
    want = [(int(np.searchsorted(cum[j], lo, side="right")),
             int(np.searchsorted(cum[j], hi, side="right"))) for j in range(3)]
    got: list[list[NDArray[np.float64]]] = [[] for _ in range(3)]
    rate = hdr.stub.sample_rate_hz
    for c0, c1, e0, ext in _overlapped(fh, hdr, step, w, ("time", "raw")):
        for j, v in enumerate(_starts_v(ext, c0, c1, e0, w, hdr.n_samples, rate)):
            bits = (v.view(np.uint64) >> np.uint64(44)).astype(np.int64)
            keep = (bits >= want[j][0]) & (bits <= want[j][1])
            got[j].append(v[keep])
    out = np.empty(3)
    for j in range(3):
        vals = np.sort(np.concatenate(got[j]))
        before = int(cum[j][want[j][0] - 1]) if want[j][0] > 0 else 0
        a, b = vals[lo - before], vals[hi - before]
        diff = b - a
        out[j] = b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma
    return out


def _detect_fail(hdr: RecordingHeader, fld: str, msg: str) -> CalibfitError:
    return CalibfitError(msg, file=hdr.path, recording=hdr.name, field=f"detector.{fld}")


def _detect_into(pieces: _Pieces, fh: Any, hdr: RecordingHeader, opts: WindowOptions,
                 step: int) -> int:
    """analyse_static's detection, chunk by chunk; detected runs go to ``pieces``."""
    from calibfit.windows.detect import (
        _MIN_WINDOW_SAMPLES,
        AUTO_THRESHOLD,
        _chi2_factor,
        _segments,
        _start_variance,
        _window_starts,
    )

    o = {"window_s": 0.5, "threshold": "auto", "min_duration_s": 0.5, "noise_from": "auto",
         "initial_s": None, "noise_quantile": 0.1, "noise_sd": None, "drift_sigma": 4.0,
         "sweep_thresholds": None, "window_options": None}
    unknown = set(opts.detector) - set(_DETECT_KEYS)
    if unknown:
        raise TypeError(f"unknown detector option(s) {sorted(unknown)}")
    o.update(opts.detector)
    rec, rate, n = hdr.stub, hdr.stub.sample_rate_hz, hdr.n_samples
    # the option checks of analyse_static, with its messages
    probe = Recording(name=rec.name, sensor_id=rec.sensor_id, sample_rate_hz=rate,
                      raw_units=rec.raw_units, time=np.arange(2) / rate, raw=np.zeros((2, 3)),
                      source=rec.source)
    if o["threshold"] == "sweep":
        raise _detect_fail(hdr, "threshold", "'sweep' needs the whole recording in memory; "
                           "give a number or 'auto', or read it whole (streaming=False)")
    from calibfit.windows.detect import analyse_static

    analyse_static(probe, **{k: v for k, v in o.items() if k != "initial_s"})  # option checks
    w = max(_MIN_WINDOW_SAMPLES, round(o["window_s"] * rate))
    step = max(step, ((2 * w) // hdr.chunk_samples + 1) * hdr.chunk_samples)
    if n < w:
        for _ in _iter(fh, hdr, ("time",), step):
            pass
        return 0
    if o["noise_sd"] is not None:
        source = "given"
    elif o["noise_from"] == "auto":
        has_init = o["initial_s"] is not None or "initialization_time_s" in rec.attrs
        source = "initial" if has_init else "quantile"
    else:
        source = o["noise_from"]
    var = _noise_var(fh, hdr, step, w, source, o)
    sd = np.sqrt(var)
    if o["threshold"] == "auto":
        tau = max(AUTO_THRESHOLD, _chi2_factor(1.0 - 1e-6, 3 * (w - 1)))
    else:
        tau = float(o["threshold"])
    drift = o["drift_sigma"]
    tol = None if drift is None else drift * sd
    min_raw = o["min_duration_s"]
    run = _Run(pieces, w, tol, min_raw)
    n_static = n_sat = 0
    for c0, c1, e0, ext in _overlapped(fh, hdr, step, w, ("time", "raw", "temperature")):
        t, x = ext["time"], ext["raw"]
        m = t.size
        starts, stops = _segments(t, rate)
        a, valid, _ = _window_starts(m, w, starts, stops)
        stat = np.zeros(m - w + 1) if m >= w else np.zeros(0)
        for j in range(3):
            if m >= w:
                stat += _start_variance(x[:, j], w) / (3.0 * var[j])
        lo, hi = c0 - e0, c1 - e0
        s_c = np.where(valid[lo:hi], stat[a[lo:hi]] if m >= w else np.inf, np.inf)
        static = s_c < tau
        n_static += int(static.sum())
        own = {k: v[lo:hi] for k, v in ext.items()}
        excl = _saturated(own["raw"], rec)
        n_sat += int(excl.sum())
        seg_start = np.zeros(c1 - c0, bool)
        g_starts = starts + e0
        seg_start[(g_starts[(g_starts >= c0) & (g_starts < c1)] - c0)] = True
        run.feed(c0, own, excl, static, seg_start)
    run.end(n)
    frac = n_static / n
    if source == "quantile" and frac < 2 * o["noise_quantile"]:
        warnings.warn(
            f"{rec.label}: only {100 * frac:.0f} % of the samples look static, so the noise "
            f"estimate (the {o['noise_quantile']:g} quantile of the moving variance) is "
            "doubtful; give noise_sd or an initial still period (initial_s)",
            CalibfitWarning, stacklevel=3,
        )
    return n_sat


class _Run:
    """Static runs (broken at segment starts), cut where their mean drifts; pieces out.

    A cut falls on a block boundary (blocks of ``w`` samples from the run's
    start), where a block mean departs from the first block mean of the
    piece by more than ``tol`` on any axis (detect._split_drift).
    """

    def __init__(self, pieces: _Pieces, w: int, tol: NDArray[np.float64] | None,
                 min_raw_s: float) -> None:
        self.pieces, self.w, self.tol = pieces, w, tol
        self.pieces.min_raw_s = min_raw_s
        self.active = False
        self.pending: list[tuple[dict[str, NDArray[Any]], NDArray[np.bool_]]] = []
        self.block = 0  # blocks of the run judged so far
        self.m0: NDArray[np.float64] | None = None
        self.pos = 0  # global index of the first pending sample

    def _joined(self) -> tuple[dict[str, NDArray[Any]], NDArray[np.bool_]]:
        d = {k: np.concatenate([p[0][k] for p in self.pending]) for k in self.pending[0][0]}
        return d, np.concatenate([p[1] for p in self.pending])

    def _feed(self, d: dict[str, NDArray[Any]], ex: NDArray[np.bool_], a: int, b: int) -> None:
        if b > a:
            temp = d.get("temperature")
            self.pieces.feed(d["time"][a:b], d["raw"][a:b],
                             None if temp is None else temp[a:b], ex[a:b])

    def _judge(self) -> None:
        d, ex = self._joined()
        w, m = self.w, ex.size
        k = fed = 0
        while m - k >= w:
            bm = d["raw"][k:k + w].mean(axis=0)
            if self.block == 0:
                self.m0 = bm
            elif self.tol is not None and np.any(np.abs(bm - self.m0) > self.tol):
                self._feed(d, ex, fed, k)
                self.pieces.close(self.pos + k)
                self.pieces.open(-1, self.pos + k)
                self.m0, fed = bm, k
            self.block += 1
            k += w
        self._feed(d, ex, fed, k)
        self.pos += k
        self.pending = [({key: v[k:] for key, v in d.items()}, ex[k:])]

    def _start(self, at: int) -> None:
        self.active, self.block, self.m0, self.pos, self.pending = True, 0, None, at, []
        self.pieces.open(-1, at)

    def end(self, stop: int) -> None:
        """Close the run in progress at ``stop``."""
        if not self.active:
            return
        d, ex = self._joined()
        self._feed(d, ex, 0, ex.size)
        self.pieces.close(stop)
        self.active, self.pending = False, []

    def feed(self, c0: int, own: dict[str, NDArray[Any]], excl: NDArray[np.bool_],
             static: NDArray[np.bool_], seg_start: NDArray[np.bool_]) -> None:
        """One chunk's samples with their static mask and segment starts."""
        m = static.size
        change = np.flatnonzero((static[1:] != static[:-1]) | seg_start[1:]) + 1
        edges = [0, *change.tolist(), m]
        for a, b in itertools.pairwise(edges):
            if self.active and (a > 0 or not static[0] or seg_start[0]):
                self.end(c0 + a)
            if not static[a]:
                continue
            if not self.active:
                self._start(c0 + a)
            self.pending.append(({k: v[a:b] for k, v in own.items()}, excl[a:b]))
            self._judge()

# ----------------------------------------------------------------------------- choosing
def should_stream(inputs: Sequence[str | os.PathLike[str]], streaming: bool | None) -> bool:
    """Whether to stream: as asked, or (None) when an HDF5 input holds a long recording.

    Parameters
    ----------
    inputs : sequence of path
    streaming : bool or None
        True or False forces; None streams when any recording of an HDF5
        input has more than :data:`STREAM_THRESHOLD` samples.

    Returns
    -------
    bool
    """
    if streaming is not None:
        return bool(streaming)
    import h5py

    from calibfit.io.readers import _is_hdf5

    for p in inputs:
        if not _is_hdf5(Path(p)):
            continue
        try:
            with h5py.File(p, "r") as fh:
                for g in fh["recordings"].values():
                    t = g.get("time")
                    if t is not None and t.shape and t.shape[0] > STREAM_THRESHOLD:
                        return True
        except (OSError, KeyError, ValueError, AttributeError, TypeError):
            continue  # the in-memory reader reports what is wrong
    return False


# ----------------------------------------------------------------------------- fit
def fit_files(
    inputs: Sequence[str | os.PathLike[str]],
    options: Any = None,
    *,
    chunk_samples: int | None = None,
    buffer_samples: int | None = None,
) -> Any:
    """:func:`calibfit.app.pipeline.fit_files`, reading HDF5 recordings chunk by chunk.

    The static windows are those :func:`calibfit.app.pipeline.collect_windows`
    finds; the fit after them is :func:`calibfit.app.pipeline.fit_found_windows`
    (thermal when they span temperatures). CSV inputs are read whole.

    Parameters
    ----------
    inputs : sequence of path
    options : calibfit.app.pipeline.FitOptions, optional
    chunk_samples, buffer_samples : int, optional
        See :func:`iter_chunks` and :data:`BUFFER_SAMPLES`.

    Returns
    -------
    Calibration
    """
    from calibfit.app.pipeline import FitOptions, collect_windows, file_sha256, fit_found_windows
    from calibfit.io.readers import CSV_SUFFIXES, _is_hdf5, read_recordings

    opts = options or FitOptions()
    stubs: list[Recording] = []
    windows: list[StaticWindow] = []
    seen: dict[tuple[str, str], str] = {}
    with warnings.catch_warnings(record=True) as early:
        warnings.simplefilter("always")
        for p in inputs:
            path = Path(p)
            if path.suffix.lower() in CSV_SUFFIXES and not _is_hdf5(path):
                recs = read_recordings([path])
                stubs.extend(recs)
                windows.extend(collect_windows(recs, opts.windows))
                file_recs = [(r.sensor_id, r.name) for r in recs]
            else:
                file_recs = []
                for name in recording_names(path):
                    hdr = read_header(path, name)
                    ws = stream_windows(hdr, opts.windows, chunk_samples=chunk_samples,
                                        buffer_samples=buffer_samples, progress=opts.progress)
                    stubs.append(hdr.stub)
                    windows.extend(ws)
                    file_recs.append((hdr.stub.sensor_id, name))
            for key in file_recs:
                if key in seen and seen[key] != str(path):
                    raise RecordingError(
                        f"has the same name and sensor as a recording of {seen[key]}; rename one",
                        file=path, recording=key[1])
                seen[key] = str(path)
    if not stubs:
        raise CalibfitError("no recordings to fit")
    prov = {"inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in inputs],
            "reader": "streaming"}
    return fit_found_windows(windows, stubs, opts, early=early, provenance=prov)


# ----------------------------------------------------------------------------- apply
def apply_file(
    coeffs: str | os.PathLike[str],
    input_path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    chunk_samples: int | None = None,
) -> None:
    """:func:`calibfit.app.pipeline.apply_file`, chunk by chunk, with the same output layout.

    Each chunk is read, validated, corrected and written into chunked,
    gzip-compressed datasets of a temporary file that replaces ``output``
    only when whole (:func:`calibfit.io.atomic.atomic_path`).

    Parameters
    ----------
    coeffs
        Contract coefficient file.
    input_path
        Contract HDF5 recording file.
    output
        HDF5 file with ``/recordings/<name>/accel`` [N, 3] in m/s², ``time``,
        ``temperature`` and ``pose`` (when present) and ``reference``.
    chunk_samples : int, optional
        See :func:`iter_chunks`.
    """
    from calibfit.app.pipeline import file_sha256
    from calibfit.checks.validate import check_units
    from calibfit.core import model
    from calibfit.core.errors import ExtrapolationWarning
    from calibfit.io.atomic import atomic_hdf5
    from calibfit.io.coefficients import read_coefficients
    from calibfit.io.readers import CSV_SUFFIXES, _is_hdf5

    src = Path(input_path)
    if src.suffix.lower() in CSV_SUFFIXES and not _is_hdf5(src):
        from calibfit.app.pipeline import apply_file as apply_whole

        apply_whole(coeffs, input_path, output, streaming=False)  # text is read whole
        return
    cal = read_coefficients(coeffs)
    names = recording_names(src)
    mismatch: CalibfitError | None = None
    notes: list[str] = []
    with atomic_hdf5(output, in_memory=False) as out, _open(src) as fh:
        out.attrs["calibfit_coefficients"] = str(Path(coeffs))
        out.attrs["calibfit_coefficients_sha256"] = file_sha256(coeffs)
        root = out.create_group("recordings")
        for name in names:
            hdr = _header(src, name, fh["recordings"][name])
            rec = hdr.stub
            if mismatch is None and not hdr.deferred:
                try:
                    check_units(cal, rec)  # as pipeline.apply_file
                except CalibfitError as exc:
                    mismatch = exc
            if mismatch is not None:  # validate the rest, as the in-memory reader would
                for _ in _iter(fh, hdr, ("time",), chunk_samples):
                    pass
                continue
            n = hdr.n_samples
            g = root.create_group(name)
            for k, v in (("sensor_id", rec.sensor_id), ("sample_rate_hz", rec.sample_rate_hz),
                         ("units", "m/s^2"), ("g_local", rec.g_local)):
                g.attrs[k] = v
            step = _chunk_step(hdr, chunk_samples or _APPLY_CHUNK_SAMPLES)
            kw: dict[str, Any] = ({"compression": "gzip", "shuffle": True, "chunks": True}
                                  if n > 1000 else {})
            d_acc = g.create_dataset("accel", (n, 3), np.float64, **kw)
            d_time = g.create_dataset("time", (n,), np.float64, **kw)
            d_temp = (g.create_dataset("temperature", (n,), np.float64, **kw)
                      if hdr.has_temperature else None)
            d_pose = g.create_dataset("pose", (n,), np.int32, **kw) if hdr.has_pose else None
            if rec.reference is not None:
                g.create_dataset("reference", data=rec.reference)
            t_lo, t_hi = np.inf, -np.inf
            chunks = _iter(fh, hdr, ("time", "raw", "temperature", "pose"), step)
            for c in _with_progress(chunks, hdr, "applying", True):
                a, b = c.start, c.start + c.n
                temp = c.data.get("temperature")
                d_acc[a:b] = model.forward(c.data["raw"], cal.terms, temp, cal.b_d)
                d_time[a:b] = c.data["time"]
                if d_temp is not None and temp is not None:
                    d_temp[a:b] = temp
                    t_lo, t_hi = min(t_lo, float(temp.min())), max(t_hi, float(temp.max()))
                if d_pose is not None:
                    d_pose[a:b] = c.data["pose"].astype(np.int32)
            if hdr.has_temperature and cal.extrapolated(np.array([t_lo, t_hi])):
                lo, hi = cal.valid_temperature_c  # type: ignore[misc]
                notes.append(f"{rec.label}: temperature {t_lo:.1f} to {t_hi:.1f} °C lies outside "
                             f"the fitted range {lo:.1f} to {hi:.1f} °C; the thermal "
                             "polynomials are extrapolated")
                warnings.warn(notes[-1], ExtrapolationWarning, stacklevel=2)
        if mismatch is not None:
            raise mismatch

