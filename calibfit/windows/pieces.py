"""Static pieces fed chunk by chunk and summarised when they close.

A *piece* is a candidate window before trimming: a contiguous run of one
pose label split at time gaps (:func:`labelled_summaries`), or a static run
found by detection (:mod:`calibfit.windows.detect`). Its samples are held
while it is open (views of the chunk when the recording is in memory) and
summarised when it closes (:func:`calibfit.windows.summary.summarise_samples`);
a piece longer than ``buffer_samples`` is not held: its range is kept and
summarised after the pass by :func:`calibfit.windows.summary.summarise_long`.
A recording in memory is the same reduction over one chunk.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from calibfit.core.options import WindowOptions
from calibfit.core.recording import saturated_samples
from calibfit.io.chunks import Chunk, RecordingSource, with_progress
from calibfit.windows.summary import (
    BUFFER_SAMPLES,
    WindowSummary,
    integer_bound,
    summarise_long,
    summarise_samples,
    trimmed,
)

__all__ = ["PieceSink", "Pieces", "labelled_summaries"]


class PieceSink(Protocol):
    """Where pieces go as they are found: opened, fed in order, closed."""

    def open(self, label: int, start: int) -> None:
        """A piece starts at sample ``start``."""
        ...

    def feed(self, part: Chunk, saturated: NDArray[np.bool_]) -> None:
        """The next samples of the open piece, with their saturation mask."""
        ...

    def close(self, stop: int) -> None:
        """The open piece ends before sample ``stop``."""
        ...


class Pieces:
    """The piece in progress, held until it closes, then trimmed and summarised.

    Parameters
    ----------
    source : RecordingSource
        For the header and the second pass over long pieces.
    options : WindowOptions
        Trimming, shortest window, batches.
    buffer_samples : int, optional
        Longest piece held (default :data:`calibfit.windows.summary.BUFFER_SAMPLES`).
    min_raw_s : float, optional
        Pieces shorter than this before trimming are dropped (detection's rule).
    """

    def __init__(self, source: RecordingSource, options: WindowOptions,
                 buffer_samples: int | None = None, min_raw_s: float | None = None) -> None:
        self.source, self.opts = source, options
        self.cap = int(buffer_samples or BUFFER_SAMPLES)
        self.min_raw_s = min_raw_s
        self.int_bound = integer_bound(source.header)
        self.done: list[WindowSummary] = []
        self.long: list[tuple[int, int, int]] = []
        self.label, self.start, self.count = -1, 0, 0
        self.parts: list[tuple[Chunk, NDArray[np.bool_]]] = []
        self.is_long = self.active = False

    def open(self, label: int, start: int) -> None:
        """Start a piece."""
        self.label, self.start, self.parts, self.count = label, start, [], 0
        self.is_long, self.active = False, True

    def feed(self, part: Chunk, saturated: NDArray[np.bool_]) -> None:
        """Hold the piece's next samples (or only count them, once it is too long)."""
        if not self.active or self.is_long:
            return
        self.count += part.n
        if self.count > self.cap:
            self.is_long, self.parts = True, []
            return
        self.parts.append((part, saturated))

    def close(self, stop: int) -> None:
        """End the piece: summarise it now, or after the pass when it is long."""
        if not self.active or stop <= self.start:
            self.active = False
            return
        if self.is_long:
            self.long.append((self.label, self.start, stop))
        elif self.parts:
            piece = Chunk.join([p for p, _ in self.parts])
            sat = np.concatenate([s for _, s in self.parts]) if len(self.parts) > 1 \
                else self.parts[0][1]
            self._summarise(piece, sat)
        self.active, self.parts = False, []

    def _summarise(self, piece: Chunk, sat: NDArray[np.bool_]) -> None:
        t = piece.time
        if self.min_raw_s is not None and not t[-1] - t[0] >= self.min_raw_s:
            return
        span = trimmed(t, self.opts.trim_s, self.opts.min_duration_s)
        if span is None:
            return
        s, e = span
        w = piece.part(s, e)
        self.done.append(summarise_samples(self.label, w.start, w.stop, w.time, w.raw,
                                           w.temperature, sat[s:e], self.opts.n_batches,
                                           self.int_bound))

    def finish(self) -> list[WindowSummary]:
        """Every summary, in time order: the long pieces summarised by a second pass."""
        out = list(self.done)
        for label, a, b in self.long:
            if self.min_raw_s is not None:
                t0 = float(self.source.read(a, a + 1).time[0])
                t1 = float(self.source.read(b - 1, b).time[0])
                if not t1 - t0 >= self.min_raw_s:
                    continue
            summ = summarise_long(self.source, label, a, b, self.opts.trim_s,
                                  self.opts.min_duration_s, self.opts.n_batches)
            if summ is not None:
                out.append(summ)
        return sorted(out, key=lambda s: s.start)


class _LabelRuns:
    """Splits chunks at label changes and time gaps, carrying the last sample across chunks."""

    def __init__(self, pieces: Pieces, rate: float) -> None:
        self.pieces, self.rate = pieces, rate
        self.prev_t: float | None = None
        self.prev_label = -1

    def feed(self, c: Chunk, sat: NDArray[np.bool_]) -> None:
        t, pose = c.time, c.pose
        assert pose is not None
        gap = 1.5 / self.rate
        brk = np.flatnonzero((np.diff(pose) != 0) | (np.diff(t) > gap)) + 1
        if self.prev_t is None or pose[0] != self.prev_label or t[0] - self.prev_t > gap:
            brk = np.concatenate([[0], brk])
        pos = 0
        for j in [*brk.tolist(), c.n]:
            if j > pos:
                self.pieces.feed(c.part(pos, j), sat[pos:j])
            if j < c.n:
                self.pieces.close(c.start + j)
                if pose[j] >= 0:
                    self.pieces.open(int(pose[j]), c.start + j)
            pos = j
        self.prev_t, self.prev_label = float(t[-1]), int(pose[-1])


def labelled_summaries(source: RecordingSource, options: WindowOptions, *,
                       buffer_samples: int | None = None, progress: bool = False
                       ) -> tuple[Sequence[WindowSummary], int]:
    """Each contiguous run of one ``pose`` label, split at time gaps, trimmed and summarised.

    Parameters
    ----------
    source : RecordingSource
        With ``pose``.
    options : WindowOptions
    buffer_samples : int, optional
        See :class:`Pieces`.
    progress : bool
        A progress bar over the samples (chunked sources, on a terminal).

    Returns
    -------
    summaries : sequence of WindowSummary
        In time order.
    n_saturated : int
        Saturated samples in the recording.
    """
    hdr = source.header
    if not hdr.has_pose:
        raise ValueError("recording has no pose labels")
    pieces = Pieces(source, options, buffer_samples)
    runs = _LabelRuns(pieces, hdr.sample_rate_hz)
    n_sat = 0
    for c in with_progress(source.chunks(), source, "reading", progress):
        sat = saturated_samples(c.raw, hdr)
        n_sat += int(sat.sum())
        runs.feed(c, sat)
    pieces.close(hdr.n_samples)
    return pieces.finish(), n_sat
