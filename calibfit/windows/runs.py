"""Static runs: the moving-variance statistic of each sample against a threshold, chunk by chunk.

:func:`static_pass` computes ``s`` for each chunk's own samples (the chunk
extended by the samples its moving windows reach, :func:`calibfit.windows.moving.with_context`),
marks the static ones, and :class:`StaticRuns` turns them into runs: broken
at time gaps and at every non-static sample, cut where the run's mean drifts,
handed to a :class:`~calibfit.windows.pieces.PieceSink` (the window summaries,
or :class:`RangeSink` for the ranges alone). A recording in memory is one chunk.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from calibfit.core.recording import saturated_samples
from calibfit.io.chunks import Chunk, RecordingSource
from calibfit.windows.moving import Context, segments, start_variance, window_starts, with_context
from calibfit.windows.noise import NoiseEstimate
from calibfit.windows.pieces import PieceSink

__all__ = ["RangeSink", "StaticRuns", "static_pass"]


class StaticRuns:
    """Static runs (broken at segment starts), cut where their mean drifts; pieces to ``sink``.

    A cut falls on a block boundary (blocks of ``w`` samples from the run's
    start), where a block mean departs from the first block mean of the
    piece by more than ``tol`` on any axis.
    """

    def __init__(self, sink: PieceSink, w: int, tol: NDArray[np.float64] | None) -> None:
        self.sink, self.w, self.tol = sink, w, tol
        self.active = False
        self.pending: list[tuple[Chunk, NDArray[np.bool_]]] = []
        self.block = 0  # blocks of the run judged so far
        self.m0: NDArray[np.float64] | None = None
        self.pos = 0  # index of the first pending sample

    def _joined(self) -> tuple[Chunk, NDArray[np.bool_]]:
        if len(self.pending) == 1:
            return self.pending[0]
        return (Chunk.join([p for p, _ in self.pending]),
                np.concatenate([s for _, s in self.pending]))

    def _feed(self, d: Chunk, sat: NDArray[np.bool_], a: int, b: int) -> None:
        if b > a:
            self.sink.feed(d.part(a, b), sat[a:b])

    def _judge(self) -> None:
        """Judge the complete blocks pending: cut where the mean has drifted."""
        d, sat = self._joined()
        w = self.w
        nb = d.n // w if self.tol is not None else 0
        fed = 0
        if nb:
            means = d.raw[: nb * w].reshape(nb, w, 3).mean(axis=1)
            for k in range(nb):
                if self.block == 0:
                    self.m0 = means[k]
                elif np.any(np.abs(means[k] - self.m0) > self.tol):
                    self._feed(d, sat, fed, k * w)
                    self.sink.close(self.pos + k * w)
                    self.sink.open(-1, self.pos + k * w)
                    self.m0, fed = means[k], k * w
                self.block += 1
        k = nb * w if self.tol is not None else d.n
        self._feed(d, sat, fed, k)
        self.pos += k
        self.pending = [(d.part(k, d.n), sat[k:])] if k < d.n else []

    def end(self, stop: int) -> None:
        """Close the run in progress at ``stop``."""
        if not self.active:
            return
        if self.pending:
            d, sat = self._joined()
            self._feed(d, sat, 0, d.n)
        self.sink.close(stop)
        self.active, self.pending = False, []

    def feed(self, own: Chunk, sat: NDArray[np.bool_], static: NDArray[np.bool_],
             seg_start: NDArray[np.bool_]) -> None:
        """One chunk's samples with their static mask and segment starts."""
        m = static.size
        change = np.flatnonzero((static[1:] != static[:-1]) | seg_start[1:]) + 1
        for a, b in itertools.pairwise([0, *change.tolist(), m]):
            if self.active and (a > 0 or not static[0] or seg_start[0]):
                self.end(own.start + a)
            if not static[a]:
                continue
            if not self.active:
                self.active, self.block, self.m0 = True, 0, None
                self.pos, self.pending = own.start + a, []
                self.sink.open(-1, own.start + a)
            self.pending.append((own.part(a, b), sat[a:b]))
            self._judge()


class RangeSink:
    """The runs as (start, stop): those lasting ``min_duration_s`` (first to last sample)."""

    def __init__(self, min_duration_s: float) -> None:
        self.min = min_duration_s
        self.ranges: list[tuple[int, int]] = []
        self.start = 0
        self.t0: float | None = None
        self.t1 = 0.0

    def open(self, label: int, start: int) -> None:
        """A run starts at sample ``start``."""
        self.start, self.t0 = start, None

    def feed(self, part: Chunk, saturated: NDArray[np.bool_]) -> None:
        """The run's next samples: only their times matter here."""
        if self.t0 is None:
            self.t0 = float(part.time[0])
        self.t1 = float(part.time[-1])

    def close(self, stop: int) -> None:
        """The run ends before ``stop``: kept when it lasted long enough."""
        if self.t0 is not None and self.t1 - self.t0 >= self.min:
            self.ranges.append((self.start, stop))
        self.t0 = None


def _statistic(ctx: Context, w: int, noise: NoiseEstimate, rate: float
               ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """``s`` of the chunk's own samples and the chunk's segment starts (its own indices)."""
    t, x = ctx.ext.time, ctx.ext.raw
    m, e0 = t.size, ctx.ext.start
    lo, hi = ctx.c0 - e0, ctx.c1 - e0
    starts, stops = segments(t, rate)
    own_starts = starts[(starts >= lo) & (starts < hi)] - lo
    if m < w:
        return np.full(hi - lo, np.inf), own_starts
    a, valid, _ = window_starts(m, w, starts, stops)
    stat = np.zeros(m - w + 1)
    for j in range(3):
        v = start_variance(x[:, j], w, float(noise.origin[j]))
        v /= 3.0 * noise.var[j]
        stat += v
    return np.where(valid[lo:hi], stat[a[lo:hi]], np.inf), own_starts


def static_pass(source: RecordingSource, w: int, noise: NoiseEstimate, tau: float,
                drift_sigma: float | None, sink: PieceSink, keep_statistic: bool = False
                ) -> tuple[int, int, NDArray[np.float64] | None]:
    """One pass: the static mask of every sample, its runs cut at drifts, fed to ``sink``.

    Parameters
    ----------
    source : RecordingSource
    w : int
        Moving-window length.
    noise : NoiseEstimate
    tau : float
        Threshold on ``s``.
    drift_sigma : float or None
    sink : PieceSink
    keep_statistic : bool
        Also return ``s`` of every sample (memory ∝ N).

    Returns
    -------
    n_static : int
        Samples with ``s < tau``.
    n_saturated : int
    statistic : ndarray or None
    """
    hdr = source.header
    tol = None if drift_sigma is None else drift_sigma * np.sqrt(noise.var)
    run = StaticRuns(sink, w, tol)
    n_static = n_sat = 0
    kept: list[NDArray[np.float64]] = []
    for ctx in with_context(source.chunks(), w):
        stat, seg = _statistic(ctx, w, noise, hdr.sample_rate_hz)
        static = stat < tau
        n_static += int(static.sum())
        own = ctx.own
        sat = saturated_samples(own.raw, hdr)
        n_sat += int(sat.sum())
        seg_start = np.zeros(own.n, bool)
        seg_start[seg] = True
        run.feed(own, sat, static, seg_start)
        if keep_statistic:
            kept.append(stat)
    run.end(hdr.n_samples)
    statistic = (kept[0] if len(kept) == 1 else np.concatenate(kept)) if keep_statistic else None
    return n_static, n_sat, statistic
