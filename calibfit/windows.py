"""Static windows of a recording and their statistics.

A static window is a stretch of samples where the sensor is held still. From
``pose`` labels, each contiguous run of one label is its own window, with its
edges trimmed; without labels, windows are detected from the data
(:mod:`calibfit.detect`).

Each window carries its mean raw output and an honest covariance of that
mean: the sample covariance divided by the number of samples, inflated by
the correlation of the noise when the data show any (estimated by batch
means pooled over all windows of the recording).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from calibfit.recording import Recording

__all__ = [
    "StaticWindow",
    "WindowOptions",
    "find_windows",
    "label_runs",
    "window_stats",
    "windows_from_labels",
    "windows_from_ranges",
]


@dataclass(frozen=True)
class WindowOptions:
    """How static windows are found and summarised.

    Parameters
    ----------
    trim_s : float
        Seconds cut from each end of a labelled or detected window (settling).
    min_duration_s : float
        Shorter windows (after trimming) are dropped.
    n_batches : int
        Batches per window for the noise-correlation estimate.
    detect : bool or None
        Detect windows from the data; None: only when there is no ``pose``.
    detector : dict
        Options passed to :func:`calibfit.detect.detect_static`.
    """

    trim_s: float = 0.2
    min_duration_s: float = 0.5
    n_batches: int = 16
    detect: bool | None = None
    detector: dict = field(default_factory=dict)


@dataclass(frozen=True)
class StaticWindow:
    """One static window with the statistics the fits use.

    Attributes
    ----------
    recording : str
        Name of the recording.
    source : str
        File of the recording.
    start, stop : int
        Sample indices (half-open) of the samples used.
    label : int
        Pose label, −1 when detected.
    n : int
        Samples used.
    mean : ndarray, shape (3,)
        Mean raw output.
    cov_mean : ndarray, shape (3, 3)
        Covariance of ``mean``.
    sample_cov : ndarray, shape (3, 3)
        Per-sample covariance.
    inflation : float
        Factor applied to ``sample_cov / n`` for correlated noise (≥ 1).
    temperature_c : float
        Mean sensor temperature, NaN when unknown.
    temperature_span_c : float
        Max − min temperature within the window (0 when unknown).
    t_start, t_stop : float
        Times of the first and last sample used, s.
    reference : ndarray, shape (3,) or None
        Known specific-force direction, unit vector, platform frame.
    g_local : float
        Local gravity, m/s².
    b_d : ndarray, shape (3,)
        The recording's fixed offset.
    scale_sign : ndarray, shape (3,)
        The recording's scale signs.
    """

    recording: str
    source: str
    start: int
    stop: int
    label: int
    n: int
    mean: NDArray[np.float64]
    cov_mean: NDArray[np.float64]
    sample_cov: NDArray[np.float64]
    inflation: float
    temperature_c: float
    temperature_span_c: float
    t_start: float
    t_stop: float
    reference: NDArray[np.float64] | None
    g_local: float
    b_d: NDArray[np.float64]
    scale_sign: NDArray[np.float64]

    @property
    def duration_s(self) -> float:
        """Seconds from first to last sample used."""
        return self.t_stop - self.t_start

    @property
    def key(self) -> str:
        """``recording[start:stop]``, to name the window in messages."""
        return f"{self.recording}[{self.start}:{self.stop}]"


def label_runs(pose: NDArray[np.int64]) -> list[tuple[int, int, int]]:
    """Contiguous runs of one non-negative label.

    Parameters
    ----------
    pose : ndarray of int, shape (N,)

    Returns
    -------
    list of (label, start, stop)
        Half-open sample ranges, in time order.
    """
    if pose.size == 0:
        return []
    change = np.flatnonzero(np.diff(pose) != 0) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [pose.size]])
    return [
        (int(pose[a]), int(a), int(b)) for a, b in zip(starts, stops, strict=True) if pose[a] >= 0
    ]


def _split_at_gaps(
    time: NDArray[np.float64], start: int, stop: int, rate: float
) -> list[tuple[int, int]]:
    """Split [start, stop) where the time step exceeds 1.5 nominal steps."""
    dt = np.diff(time[start:stop])
    gaps = np.flatnonzero(dt > 1.5 / rate) + 1
    edges = [start, *(start + g for g in gaps), stop]
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


def _trim(time: NDArray[np.float64], start: int, stop: int, trim_s: float) -> tuple[int, int]:
    t0, t1 = time[start] + trim_s, time[stop - 1] - trim_s
    a = int(np.searchsorted(time, t0, side="left"))
    b = int(np.searchsorted(time, t1, side="right"))
    return max(a, start), min(b, stop)


def _batch_ratio(x: NDArray[np.float64], n_batches: int) -> NDArray[np.float64] | None:
    """Per axis: variance of batch means × batch size / sample variance (≈ 1 if white)."""
    b = x.shape[0] // n_batches
    if b < 4:
        return None
    xb = x[: b * n_batches].reshape(n_batches, b, 3).mean(axis=1)
    var = x.var(axis=0, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = xb.var(axis=0, ddof=1) * b / var
    return np.where(var > 0, r, np.nan)


def window_stats(
    rec: Recording,
    ranges: Sequence[tuple[int, int, int]],
    options: WindowOptions | None = None,
    exclude: NDArray[np.bool_] | None = None,
) -> tuple[StaticWindow, ...]:
    """Statistics of the given sample ranges of ``rec``.

    The noise-correlation inflation is one factor per recording: the batch-
    means variance ratio pooled over every window and axis. When it is
    consistent with 1 (within three standard errors of the white-noise
    value) it is 1 exactly; otherwise that factor, so correlated noise (bias
    instability, filtering) widens the covariance of every window mean.

    Parameters
    ----------
    rec : Recording
    ranges : sequence of (label, start, stop)
        Half-open sample ranges (already trimmed).
    options : WindowOptions, optional
    exclude : ndarray of bool, shape (N,), optional
        Samples to leave out (for example saturated ones).

    Returns
    -------
    tuple of StaticWindow
    """
    opts = options or WindowOptions()
    picked = []
    ratios = []
    for label, a, b in ranges:
        idx = np.arange(a, b)
        if exclude is not None:
            idx = idx[~exclude[a:b]]
        if idx.size < 2:
            continue
        x = rec.raw[idx]
        picked.append((label, a, b, idx, x))
        r = _batch_ratio(x, opts.n_batches)
        if r is not None:
            ratios.append(r)
    inflation = 1.0
    if ratios:
        r = np.concatenate(ratios)
        r = r[np.isfinite(r)]
        if r.size:
            # white noise: each ratio ~ chi2(nb-1)/(nb-1), sd sqrt(2/(nb-1))
            se = np.sqrt(2.0 / (opts.n_batches - 1) / r.size)
            mean_r = float(np.mean(r))
            if mean_r > 1.0 + 3.0 * se:
                inflation = mean_r
    out = []
    for label, a, b, idx, x in picked:
        n = x.shape[0]
        mean = x.mean(axis=0)
        sc = np.cov(x, rowvar=False, ddof=1)
        if rec.temperature is not None:
            temps = rec.temperature[idx]
            t_mean, t_span = float(temps.mean()), float(np.ptp(temps))
        else:
            t_mean, t_span = float("nan"), 0.0
        ref = None
        if rec.reference is not None and label >= 0:
            ref = np.array(rec.reference[label], dtype=float)
            ref /= np.linalg.norm(ref)
        out.append(
            StaticWindow(
                recording=rec.name,
                source=rec.source,
                start=int(a),
                stop=int(b),
                label=int(label),
                n=int(n),
                mean=mean,
                cov_mean=sc * inflation / n,
                sample_cov=sc,
                inflation=float(inflation),
                temperature_c=t_mean,
                temperature_span_c=t_span,
                t_start=float(rec.time[idx[0]]),
                t_stop=float(rec.time[idx[-1]]),
                reference=ref,
                g_local=rec.g_local,
                b_d=np.array(rec.b_d),
                scale_sign=np.array(rec.scale_sign),
            )
        )
    return tuple(out)


def windows_from_labels(
    rec: Recording,
    options: WindowOptions | None = None,
    exclude: NDArray[np.bool_] | None = None,
) -> tuple[StaticWindow, ...]:
    """Static windows from the ``pose`` labels: each contiguous run, trimmed.

    A run is also split where ``time`` has a gap; pieces shorter than
    ``min_duration_s`` after trimming are dropped.

    Parameters
    ----------
    rec : Recording
        Must have ``pose``.
    options : WindowOptions, optional
    exclude : ndarray of bool, optional
        Samples to leave out.

    Returns
    -------
    tuple of StaticWindow
    """
    opts = options or WindowOptions()
    if rec.pose is None:
        raise ValueError("recording has no pose labels")
    ranges = []
    for label, a, b in label_runs(rec.pose):
        for a2, b2 in _split_at_gaps(rec.time, a, b, rec.sample_rate_hz):
            s, e = _trim(rec.time, a2, b2, opts.trim_s)
            if e - s >= 2 and rec.time[e - 1] - rec.time[s] >= opts.min_duration_s:
                ranges.append((label, s, e))
    return window_stats(rec, ranges, opts, exclude)


def find_windows(
    rec: Recording,
    options: WindowOptions | None = None,
    exclude: NDArray[np.bool_] | None = None,
) -> tuple[StaticWindow, ...]:
    """Static windows of ``rec``: from labels when present, else detected.

    Parameters
    ----------
    rec : Recording
    options : WindowOptions, optional
        ``detect=True`` forces detection even with labels.
    exclude : ndarray of bool, optional
        Samples to leave out (saturated).

    Returns
    -------
    tuple of StaticWindow
    """
    opts = options or WindowOptions()
    use_detect = opts.detect if opts.detect is not None else rec.pose is None
    if not use_detect:
        return windows_from_labels(rec, opts, exclude)
    from calibfit.detect import detect_static

    ranges = detect_static(rec, **{"window_options": opts, **opts.detector})
    return windows_from_ranges(rec, ranges, opts, exclude)


def windows_from_ranges(
    rec: Recording,
    ranges: Sequence[tuple[int, int]],
    options: WindowOptions | None = None,
    exclude: NDArray[np.bool_] | None = None,
) -> tuple[StaticWindow, ...]:
    """Static windows (label −1) from detected sample ranges: split at gaps, trimmed.

    Parameters
    ----------
    rec : Recording
    ranges : sequence of (start, stop)
        Half-open sample ranges, before trimming.
    options : WindowOptions, optional
    exclude : ndarray of bool, optional
        Samples to leave out.

    Returns
    -------
    tuple of StaticWindow
    """
    opts = options or WindowOptions()
    trimmed = []
    for a, b in ranges:
        for a2, b2 in _split_at_gaps(rec.time, a, b, rec.sample_rate_hz):
            s, e = _trim(rec.time, a2, b2, opts.trim_s)
            if e - s >= 2 and rec.time[e - 1] - rec.time[s] >= opts.min_duration_s:
                trimmed.append((-1, s, e))
    return window_stats(rec, trimmed, opts, exclude)
