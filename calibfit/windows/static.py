"""Static windows of a recording and their statistics.

A static window is a stretch of samples where the sensor is held still. From
``pose`` labels, each contiguous run of one label is its own window, with its
edges trimmed; without labels, windows are detected from the data
(:mod:`calibfit.windows.detect`). Both are reductions over a recording's
chunks (:mod:`calibfit.windows.pieces`, :mod:`calibfit.windows.collect`).

Each window carries its mean raw output and an honest covariance of that
mean: the sample covariance divided by the number of samples, inflated by
the correlation of the noise when the data show any (estimated by batch
means, detrended, pooled over all windows of the recording, bias-corrected by a
Richardson extrapolation over two batch sizes; see
:func:`calibfit.windows.inflation.inflation_factors`). When the windows'
sample covariances are consistent with one covariance, each window uses the
recording's pooled per-sample covariance instead of its own
(:mod:`calibfit.windows.pooling`). This module holds the window type and the
step from per-window summaries to windows.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.options import WindowOptions
from calibfit.core.recording import Recording, RecordingHeader, saturated_samples
from calibfit.io.chunks import MemorySource, RecordingSource
from calibfit.windows.inflation import inflation_factors
from calibfit.windows.pooling import PoolTest, pool_noise
from calibfit.windows.summary import (
    BUFFER_SAMPLES,
    WindowSummary,
    integer_bound,
    summarise_long,
    summarise_samples,
)

__all__ = [
    "ResolutionSteps",
    "StaticWindow",
    "WindowOptions",
    "build_windows",
    "inflation_factors",
    "label_runs",
    "split_at_gaps",
    "window_stats",
]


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
        Known specific-force direction, unit vector, platform frame; for a
        gyroscope the table rate itself, rad/s (possibly 0).
    g_local : float
        The field's magnitude: local gravity, m/s²; 1 for a gyroscope (the
        field is ``g_local · reference``); the magnetic field in µT.
    b_d : ndarray, shape (3,)
        The recording's fixed offset.
    scale_sign : ndarray, shape (3,)
        The recording's scale signs.
    pooled : bool
        ``cov_mean`` uses the recording's pooled per-sample covariance
        (``pool.pooled_cov``) instead of ``sample_cov``: the windows' noise is
        consistent with one covariance (:mod:`calibfit.windows.pooling`).
    pool : PoolTest or None
        The recording's pooling decision (shared by its windows); None when
        pooling was off.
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
    pooled: bool = False
    pool: PoolTest | None = None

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


def split_at_gaps(
    time: NDArray[np.float64], start: int, stop: int, rate: float
) -> list[tuple[int, int]]:
    """Split [start, stop) where the time step exceeds 1.5 nominal steps.

    Parameters
    ----------
    time : ndarray
    start, stop : int
    rate : float
        Nominal sample rate, Hz.

    Returns
    -------
    list of (int, int)
    """
    dt = np.diff(time[start:stop])
    gaps = np.flatnonzero(dt > 1.5 / rate) + 1
    edges = [start, *(start + g for g in gaps), stop]
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


class ResolutionSteps:
    """The smallest step between distinct values of each raw axis over a recording.

    An axis that never moves in a window has noise below the output's
    resolution; its mean is then known to that step ``q`` (1 for counts) as a
    uniform rounding error, ``q²/12``. The step is a reduction over the
    recording's chunks, made only when a window needs it.

    Parameters
    ----------
    source : RecordingSource
    """

    def __init__(self, source: RecordingSource) -> None:
        self.source = source
        self._steps: dict[int, NDArray[np.float64]] = {}

    def step(self, axis: int) -> float:
        """The smallest step of ``axis`` (0, 1, 2), or a RecordingError if it never moves."""
        if axis not in self._steps:
            values = np.zeros(0)
            for c in self.source.chunks():
                values = np.union1d(values, np.unique(c.raw[:, axis]))
            self._steps[axis] = np.diff(values)
        steps = self._steps[axis]
        if steps.size == 0:
            hdr = self.source.header
            raise RecordingError(
                f"axis {'xyz'[axis]} holds one value over the whole recording (a stuck or "
                "disconnected axis): its noise and scale cannot be estimated",
                file=hdr.source or None, recording=hdr.name, field="raw")
        return float(steps.min())


def build_windows(summaries: Sequence[WindowSummary], header: RecordingHeader, n_batches: int,
                  steps: ResolutionSteps, pool: bool = True) -> tuple[StaticWindow, ...]:
    """Static windows from their summaries: the recording's pooled inflation applied.

    With ``pool`` the windows whose per-sample covariances are consistent
    with one covariance use the pooled one (:func:`calibfit.windows.pooling.pool_noise`;
    saturated windows and windows with an axis below the resolution keep
    their own): ``cov_mean = inflation · S_p / n``.

    Parameters
    ----------
    summaries : sequence of WindowSummary
        Every window of the recording (the pool), in the order wanted.
    header : RecordingHeader
    n_batches : int
    steps : ResolutionSteps
        For axes that never moved in a window.
    pool : bool
        Pool the per-sample covariances when the windows agree.

    Returns
    -------
    tuple of StaticWindow
        One per summary, in the same order.
    """
    factors = inflation_factors([s.ratio for s in summaries], n_batches)
    test: PoolTest | None = None
    shared = np.zeros(len(summaries), dtype=bool)
    if pool and summaries:
        shared, test = pool_noise(
            [s.sample_cov for s in summaries],
            [(s.n - 1) / f for s, f in zip(summaries, factors, strict=True)],
            [not (s.saturated or bool(np.any(s.flat))) for s in summaries])
    out = []
    for s, inflation, pooled in zip(summaries, factors, shared, strict=True):
        sc = np.array(s.sample_cov)
        noise = test.pooled_cov if pooled and test is not None else sc
        cov_mean = noise * inflation / s.n
        for j in np.flatnonzero(s.flat):
            q2 = steps.step(int(j)) ** 2 / 12.0
            sc[j, :] = sc[:, j] = cov_mean[j, :] = cov_mean[:, j] = 0.0  # rounding residue
            sc[j, j] = cov_mean[j, j] = q2
        ref = None
        if header.reference is not None and s.label >= 0:
            ref = np.array(header.reference[s.label], dtype=float)
            if header.sensor != "gyroscope":  # directions; a gyroscope's rows are rates, rad/s
                ref /= np.linalg.norm(ref)
        out.append(StaticWindow(
            recording=header.name, source=header.source, start=s.start, stop=s.stop,
            label=s.label, n=s.n, mean=s.mean, cov_mean=cov_mean, sample_cov=sc,
            inflation=float(inflation), temperature_c=s.temperature_c,
            temperature_span_c=s.temperature_span_c, t_start=s.t_start, t_stop=s.t_stop,
            reference=ref, g_local=header.g_local, b_d=np.array(header.b_d),
            scale_sign=np.array(header.scale_sign), pooled=bool(pooled), pool=test))
    return tuple(out)


def window_stats(
    rec: Recording,
    ranges: Sequence[tuple[int, int, int]],
    options: WindowOptions | None = None,
    exclude: NDArray[np.bool_] | None = None,
) -> tuple[StaticWindow, ...]:
    """Statistics of the given sample ranges of ``rec``.

    The noise-correlation inflation comes from batch means pooled over every
    window and axis of the recording (:func:`calibfit.windows.inflation.inflation_factors`):
    1 exactly when the data are consistent with white noise, else the
    bias-corrected pooled factor, and a window that alone is far more
    correlated than the others (it drifted during the hold) keeps its own
    larger factor.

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
    source = MemorySource(rec)
    hdr = source.header
    bound = integer_bound(hdr)
    summaries = []
    for label, a, b in ranges:
        if exclude is None and b - a > BUFFER_SAMPLES:
            summ = summarise_long(source, label, a, b, 0.0, 0.0, opts.n_batches)
            if summ is not None:
                summaries.append(summ)
            continue
        idx = np.arange(a, b) if exclude is None else np.arange(a, b)[~exclude[a:b]]
        if idx.size < 2:
            continue
        if exclude is None:
            part = source.read(a, b)
            time, raw, temp = part.time, part.raw, part.temperature
        else:
            time, raw = rec.time[idx], rec.raw[idx]
            temp = None if rec.temperature is None else rec.temperature[idx]
        summaries.append(summarise_samples(label, a, b, time, raw, temp,
                                           saturated_samples(raw, hdr), opts.n_batches, bound))
    return build_windows(summaries, hdr, opts.n_batches, ResolutionSteps(source),
                         opts.noise_pooling)
