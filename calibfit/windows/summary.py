"""One static window's numbers: mean, sample covariance, batch-means ratios, temperature.

A window up to :data:`BUFFER_SAMPLES` long is summarised from its samples at
once (:func:`summarise_samples`); a longer one (a soak in one orientation)
from blocks of :data:`LONG_BLOCK` samples counted from its first sample
(:func:`summarise_long`), read again from its source. Which of the two is
used depends only on the window's length, never on how the recording was
read, so a window has the same numbers in memory and streamed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core.recording import RecordingHeader, saturated_samples
from calibfit.io.chunks import RecordingSource
from calibfit.windows.inflation import ratio_from_batch_means

__all__ = [
    "BUFFER_SAMPLES",
    "LONG_BLOCK",
    "WindowSummary",
    "integer_bound",
    "summarise_long",
    "summarise_samples",
    "trimmed",
]

#: Windows (and pieces in progress) longer than this are summarised from blocks, read again.
BUFFER_SAMPLES = 1 << 21
#: Block length of :func:`summarise_long`.
LONG_BLOCK = 1 << 20


@dataclass(frozen=True)
class WindowSummary:
    """A window's numbers before the recording's pooled inflation is known.

    Attributes
    ----------
    label, start, stop, n : int
        Pose label (−1 detected), sample range (half-open), samples used.
    mean : ndarray, shape (3,)
    sample_cov : ndarray, shape (3, 3)
    ratio : ndarray, shape (2, 3), or None
        Batch-means ratios (:func:`calibfit.windows.inflation.ratio_from_batch_means`).
    temperature_c, temperature_span_c : float
    t_start, t_stop : float
    saturated : bool
        Holds a saturated sample (the window is dropped from fits).
    flat : ndarray of bool, shape (3,)
        Axes that never moved in the window (noise below the resolution).
    """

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
    saturated: bool
    flat: NDArray[np.bool_]


def integer_bound(header: RecordingHeader) -> float | None:
    """The largest ``|raw|`` of an integer ``raw_dtype`` (None for floats): sums are then exact."""
    if header.raw_dtype is None or np.dtype(header.raw_dtype).kind not in "iu":
        return None
    info = np.iinfo(np.dtype(header.raw_dtype))
    return float(max(-int(info.min), int(info.max)))


def trimmed(time: NDArray[np.float64], trim_s: float, min_duration_s: float
            ) -> tuple[int, int] | None:
    """``trim_s`` cut from each end of a piece; None when under 2 samples or ``min_duration_s``.

    Parameters
    ----------
    time : ndarray
        The piece's times (strictly increasing).
    trim_s, min_duration_s : float

    Returns
    -------
    (s, e) or None
        Indices into ``time`` (half-open).
    """
    s = int(np.searchsorted(time, time[0] + trim_s, side="left"))
    e = int(np.searchsorted(time, time[-1] - trim_s, side="right"))
    if e - s >= 2 and time[e - 1] - time[s] >= min_duration_s:
        return s, e
    return None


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
           exact: bool) -> NDArray[np.float64] | None:
    """:func:`calibfit.windows.inflation.batch_ratio` with the variance from the centred ``d``.

    numpy's var is ``Σ (x − mean)²`` over axis 0 divided by ``n − ddof``; with
    ``d`` at hand that is one reduction instead of three passes, the same
    numbers bit for bit. ``exact``: see :func:`summarise_samples`.
    """
    b = x.shape[0] // n_batches
    if b < 4:
        return None
    xb = x[: b * n_batches].reshape(n_batches, b, 3)
    xb = (np.ones(b) @ xb) / b if exact else xb.mean(axis=1)
    var = np.add.reduce(np.square(d), axis=0)
    var /= x.shape[0] - 1
    return ratio_from_batch_means(xb, b, var)


def summarise_samples(label: int, start: int, stop: int, time: NDArray[np.float64],
                      raw: NDArray[np.float64], temperature: NDArray[np.float64] | None,
                      saturated: NDArray[np.bool_], n_batches: int,
                      int_bound: float | None = None) -> WindowSummary:
    """A window from its samples (already trimmed; at least two).

    The arithmetic is numpy's mean, ``np.cov`` and batch-means variance,
    taken in fewer passes. ``int_bound``: the raw values are integers of at
    most this magnitude (an integer ``raw_dtype``). A sum of ``n`` of them
    below 2⁵³ is exact in float64 whatever the order of the additions, so
    the sums of the mean and of the batch means are taken by a matrix
    product (about 15× faster than numpy's reduction over the sample axis)
    and are still numpy's, bit for bit.

    Parameters
    ----------
    label, start, stop : int
    time, raw, temperature : ndarray
        The window's samples.
    saturated : ndarray of bool
        Per sample.
    n_batches : int
    int_bound : float, optional

    Returns
    -------
    WindowSummary
    """
    n = raw.shape[0]
    exact = int_bound is not None and n * int_bound < 2.0**53
    mean = (np.ones(n) @ raw) / n if exact else raw.mean(axis=0)
    d = raw - mean
    if temperature is not None:
        t_mean, t_span = float(temperature.mean()), float(np.ptp(temperature))
    else:
        t_mean, t_span = float("nan"), 0.0
    return WindowSummary(int(label), int(start), int(stop), int(n), mean, _sample_cov(d),
                         _ratio(raw, d, n_batches, exact), t_mean, t_span, float(time[0]),
                         float(time[-1]), bool(saturated.any()), np.ptp(raw, axis=0) == 0)


def summarise_long(source: RecordingSource, label: int, start: int, stop: int, trim_s: float,
                   min_duration_s: float, n_batches: int) -> WindowSummary | None:
    """A piece longer than :data:`BUFFER_SAMPLES`, trimmed and summarised from blocks.

    Its times are read once to find the trimmed range, so that the batch
    size ``n // n_batches`` is known; then blocks of :data:`LONG_BLOCK`
    samples from the first sample kept are merged (mean and covariance by
    Chan et al.'s update, batch sums, temperature, saturation).

    Parameters
    ----------
    source : RecordingSource
        Already read once in full (its samples checked).
    label, start, stop : int
        The piece, before trimming.
    trim_s, min_duration_s : float
    n_batches : int

    Returns
    -------
    WindowSummary or None
        None when too short once trimmed.
    """
    span = _trimmed_range(source, start, stop, trim_s, min_duration_s)
    if span is None:
        return None
    s, e, t_s, t_e = span
    n, hdr = e - s, source.header
    bsize = n // n_batches
    count, mean, m2 = 0, np.zeros(3), np.zeros((3, 3))
    bsum = np.zeros((n_batches, 3))
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    sat = False
    t_sum, t_lo, t_hi = 0.0, np.inf, -np.inf
    for a in range(s, e, LONG_BLOCK):
        c = source.read(a, min(a + LONG_BLOCK, e))
        x, m = c.raw, c.n
        sat = sat or bool(saturated_samples(x, hdr).any())
        lo, hi = np.minimum(lo, x.min(axis=0)), np.maximum(hi, x.max(axis=0))
        if c.temperature is not None:
            t_sum += float(c.temperature.sum())
            t_lo, t_hi = min(t_lo, float(c.temperature.min())), max(t_hi,
                                                                    float(c.temperature.max()))
        cm = x.mean(axis=0)
        d = x - cm
        delta, tot = cm - mean, count + m
        mean = mean + delta * (m / tot)
        m2 = m2 + d.T @ d + np.outer(delta, delta) * (count * m / tot)
        if bsize >= 4:
            pos = count + np.arange(m)
            sel = pos < bsize * n_batches
            k = pos[sel] // bsize
            for j in range(3):
                bsum[:, j] += np.bincount(k, weights=x[sel, j], minlength=n_batches)
        count = tot
    sc = m2 / (n - 1)
    ratio = ratio_from_batch_means(bsum / bsize, bsize, np.diag(sc)) if bsize >= 4 else None
    t_mean, t_span = (t_sum / n, t_hi - t_lo) if hdr.has_temperature else (float("nan"), 0.0)
    return WindowSummary(int(label), s, e, n, mean, sc, ratio, t_mean, t_span, t_s, t_e, sat,
                         hi == lo)


def _trimmed_range(source: RecordingSource, start: int, stop: int, trim_s: float,
                   min_duration_s: float) -> tuple[int, int, float, float] | None:
    """:func:`trimmed` of a piece too long to hold: (s, e, time[s], time[e − 1]) or None."""
    t_first = float(source.read(start, start + 1).time[0])
    t_last = float(source.read(stop - 1, stop).time[0])
    t0, t1 = t_first + trim_s, t_last - trim_s
    s = e = None
    for a in range(start, stop, LONG_BLOCK):
        t = source.read(a, min(a + LONG_BLOCK, stop)).time
        if s is None and t[-1] >= t0:
            s = a + int(np.searchsorted(t, t0, side="left"))
        if t[0] <= t1:
            e = a + int(np.searchsorted(t, t1, side="right"))
    if s is None or e is None or not e - s >= 2:
        return None
    t_s = float(source.read(s, s + 1).time[0])
    t_e = float(source.read(e - 1, e).time[0])
    if not t_e - t_s >= min_duration_s:
        return None
    return s, e, t_s, t_e
