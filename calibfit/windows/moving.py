"""Moving variance over short windows, the same whichever chunks it is computed from.

The variance of each ``w``-sample window comes from moving sums of the
samples less the recording's first value, taken from prefix sums restarted
every block of :func:`block_length` samples (so their rounding does not grow
with the recording's length). Blocks are counted from the recording's first
sample and a chunk is extended to a block boundary before it
(:func:`with_context`), so a window's variance is the same number in memory
(one chunk) and streamed.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.io.chunks import Chunk

__all__ = [
    "Context",
    "block_length",
    "moving_variance",
    "segments",
    "start_sums",
    "start_variance",
    "window_starts",
    "with_context",
]

_BLOCK = 4096


def block_length(w: int) -> int:
    """Samples per restart of the prefix sums for windows of ``w`` (at least 4096, ≥ w)."""
    return max(_BLOCK, 1 << int(np.ceil(np.log2(max(w, 2)))))


def segments(time: NDArray[np.float64], rate: float
             ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Starts and stops of the gap-free segments (a step above 1.5 nominal steps is a gap).

    Parameters
    ----------
    time : ndarray
    rate : float
        Nominal rate, Hz.

    Returns
    -------
    starts, stops : ndarray of int
    """
    gaps = np.flatnonzero(np.diff(time) > 1.5 / rate) + 1
    starts = np.concatenate([[0], gaps]).astype(np.int64)
    stops = np.concatenate([gaps, [time.size]]).astype(np.int64)
    return starts, stops


def window_starts(
    n: int, w: int, starts: NDArray[np.int64], stops: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]]:
    """The w-window of every sample and which windows lie inside one segment.

    Parameters
    ----------
    n, w : int
        Samples, window length.
    starts, stops : ndarray of int
        From :func:`segments`.

    Returns
    -------
    a : ndarray of int, shape (n,)
        First sample of the window of each sample: centred, shifted to stay
        inside the sample's segment (0 when the segment is shorter than w).
    valid : ndarray of bool, shape (n,)
        The sample's segment holds at least w samples.
    start_ok : ndarray of bool, shape (n − w + 1,)
        The window starting at each sample lies inside one segment.
    """
    seg = np.repeat(np.arange(starts.size), stops - starts)
    s0, s1 = starts[seg], stops[seg]
    a = np.arange(n, dtype=np.int64) - w // 2
    a = np.minimum(np.maximum(a, s0), s1 - w)
    valid = (s1 - s0) >= w
    start_ok = seg[: max(n - w + 1, 0)] == seg[w - 1 :]
    return np.where(valid, a, 0), valid, start_ok


def start_sums(y: NDArray[np.float64], w: int) -> NDArray[np.float64]:
    """``sum(y[a : a + w])`` for every start a = 0 … n − w, from block-restarted prefix sums.

    Restarting the prefix sum every :func:`block_length` samples keeps it
    small, so the rounding error of a window sum does not grow with the
    recording's length (a plain ``cumsum`` of 10⁷ squared counts loses
    several digits). The sums depend only on the samples and on where the
    blocks fall: ``y[0]`` must be the first sample of a block.

    Parameters
    ----------
    y : ndarray, shape (n,)
    w : int

    Returns
    -------
    ndarray, shape (n − w + 1,)
    """
    n = y.size
    blk = block_length(w)
    nb = n // blk + 1
    excl = np.zeros(nb * blk)
    excl[1 : n + 1] = y
    excl[::blk] = 0.0  # each block's prefix starts at 0
    ex2 = excl.reshape(nb, blk)
    np.cumsum(ex2, axis=1, out=ex2)
    # excl[i] = sum of y from the start of i's block up to i (exclusive); block totals:
    total = ex2[:, -1].copy()
    last = np.arange(nb) * blk + blk - 1
    last = last[last < n]
    total[: last.size] += y[last]
    out = excl[w : n + 1] - excl[: n - w + 1]
    # windows that end in the next block (w ≤ blk, so at most one boundary)
    first = np.arange(1, nb) * blk - w  # first start whose window reaches past block k
    for k, f in enumerate(first):
        lo, hi = max(f, 0), min(f + w, n - w + 1)
        if lo < hi:
            out[lo:hi] += total[k]
    return out


def start_variance(xj: NDArray[np.float64], w: int, origin: float | None = None
                   ) -> NDArray[np.float64]:
    """Population variance of every w-window of one axis, by start sample.

    Parameters
    ----------
    xj : ndarray, shape (n,)
        One axis; ``xj[0]`` the first sample of a block (:func:`start_sums`).
    w : int
    origin : float, optional
        Subtracted first (smaller numbers, smaller rounding): the recording's
        first value of this axis; default ``xj[0]``.

    Returns
    -------
    ndarray, shape (n − w + 1,)
    """
    y = xj - (xj[0] if origin is None else origin)
    m = start_sums(y, w) / w
    v = start_sums(y * y, w) / w - m * m
    return np.maximum(v, 0.0)


def moving_variance(
    x: ArrayLike, window: int, time: ArrayLike | None = None, rate_hz: float | None = None
) -> NDArray[np.float64]:
    """Per-axis variance over a ``window``-sample window around each sample.

    The window is centred on the sample and shifted to stay inside the
    sample's gap-free segment; samples of a segment shorter than the window
    get NaN.

    Parameters
    ----------
    x : array_like, shape (N,) or (N, k)
    window : int
        Samples per window (≥ 2).
    time : array_like, shape (N,), optional
        Sample times; with ``rate_hz``, windows never cross a gap.
    rate_hz : float, optional
        Nominal rate (a gap is a step above 1.5 nominal steps).

    Returns
    -------
    ndarray, same shape as ``x``
        Population variance (divisor ``window``).
    """
    arr = np.asarray(x, dtype=float)
    flat = arr.reshape(arr.shape[0], -1)
    n = flat.shape[0]
    w = int(window)
    if w < 2:
        raise ValueError(f"window must be at least 2 samples, got {window}")
    out = np.full(flat.shape, np.nan)
    if n < w:
        return out.reshape(arr.shape)
    if time is not None and rate_hz is not None:
        starts, stops = segments(np.asarray(time, dtype=float), float(rate_hz))
    else:
        starts, stops = np.array([0]), np.array([n])
    a, valid, _ = window_starts(n, w, starts, stops)
    for j in range(flat.shape[1]):
        out[:, j] = np.where(valid, start_variance(flat[:, j], w)[a], np.nan)
    return out.reshape(arr.shape)


@dataclass(frozen=True)
class Context:
    """Chunk ``[c0, c1)`` with the samples around it a moving window needs.

    Attributes
    ----------
    c0, c1 : int
        The chunk's own samples.
    ext : Chunk
        Samples ``ext.start … c1 + w − 1`` (to the recording's end), where
        ``ext.start ≤ c0 − w`` falls on a block boundary (or is 0).
    """

    c0: int
    c1: int
    ext: Chunk

    @property
    def own(self) -> Chunk:
        """The chunk's own samples."""
        e0 = self.ext.start
        return self.ext.part(self.c0 - e0, self.c1 - e0)


def with_context(chunks: Iterable[Chunk], w: int) -> Iterator[Context]:
    """Each chunk with ``w`` samples after it and a block-aligned stretch of ≥ w before it.

    Parameters
    ----------
    chunks : iterable of Chunk
        A recording's chunks in order.
    w : int
        Window length.

    Yields
    ------
    Context
    """
    blk = block_length(w)
    buf: Chunk | None = None
    pending: list[tuple[int, int]] = []

    def emit(span: tuple[int, int]) -> Context:
        assert buf is not None
        c0, c1 = span
        e0 = max(0, ((c0 - w) // blk) * blk)
        return Context(c0, c1, buf.part(e0 - buf.start, min(c1 + w, buf.stop) - buf.start))

    def keep_from(index: int) -> Chunk:
        assert buf is not None
        e0 = max(buf.start, ((index - w) // blk) * blk)
        return buf.part(e0 - buf.start, buf.n)

    for c in chunks:
        buf = c if buf is None else Chunk.join([buf, c])
        pending.append((c.start, c.stop))
        while pending and buf.stop >= pending[0][1] + w:
            yield emit(pending.pop(0))
            buf = keep_from(pending[0][0] if pending else buf.stop)
    while pending:
        yield emit(pending.pop(0))
