"""The noise level static detection compares the moving variance with, as reductions over chunks.

Three sources (:func:`estimate_noise`): given (``noise_sd``); the median
moving variance of the initial still period; or a low quantile of the
moving variance over the whole recording, found exactly with a histogram of
the values' leading bits and a second pass gathering the few values near the
quantile (numpy's ``quantile``, linear interpolation). Each axis's variance
is floored at the quantisation variance (smallest step)²/12.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import stats
from calibfit.core.errors import CalibfitError
from calibfit.core.recording import RecordingHeader
from calibfit.io.chunks import RecordingSource
from calibfit.windows.moving import Context, segments, start_variance, window_starts, with_context

__all__ = ["NoiseEstimate", "chi2_factor", "estimate_noise", "parse_noise_sd"]

_BITS = 44  # float64 bits dropped: 2²⁰ histogram bins (sign, exponent, 8 mantissa bits)


def chi2_factor(q: float, dof: int) -> float:
    """q-quantile of χ²(dof)/dof: the expected ratio of that quantile of a variance to σ²."""
    return float(stats.chi2_ppf(q, dof) / dof)


def detector_error(header: RecordingHeader, fld: str, msg: str) -> CalibfitError:
    """An error naming the recording and the detector option ``fld``."""
    return CalibfitError(msg, file=header.source or None, recording=header.name,
                         field=f"detector.{fld}")


def parse_noise_sd(header: RecordingHeader, noise_sd: float | Sequence[float]
                   ) -> NDArray[np.float64]:
    """``noise_sd`` as 3 positive numbers, or a CalibfitError naming the option."""
    sd = np.asarray(noise_sd, dtype=float)
    if sd.ndim == 0:
        sd = np.full(3, float(sd))
    if sd.shape != (3,) or not np.all(np.isfinite(sd)) or np.any(sd <= 0):
        raise detector_error(header, "noise_sd",
                             f"must be one positive number or three, got {noise_sd!r}")
    return sd


@dataclass(frozen=True)
class NoiseEstimate:
    """The noise variance per axis, and whether detection can run at all.

    Attributes
    ----------
    var : ndarray, shape (3,)
        Per-sample noise variance, raw units², floored at the quantisation variance.
    source : str
        'given', 'initial' or 'quantile'.
    origin : ndarray, shape (3,)
        The recording's first sample (the moving sums' offset).
    """

    var: NDArray[np.float64]
    source: str
    origin: NDArray[np.float64]


class _FirstPass:
    """One pass: quantisation floor, whether a segment holds a window, what the source needs."""

    def __init__(self, header: RecordingHeader, w: int, source: str, initial_s: float | None):
        self.hdr, self.w, self.source, self.initial_s = header, w, source, initial_s
        self.floor = np.full(3, np.inf)
        self.valid = False
        self.prev_last: NDArray[np.float64] | None = None
        self.origin: NDArray[np.float64] | None = None
        self.hist = np.zeros((3, 1 << (64 - _BITS)), np.int64) if source == "quantile" else None
        self.init_t: list[NDArray[np.float64]] = []
        self.init_x: list[NDArray[np.float64]] = []
        self.init_done = initial_s is None or not initial_s > 0

    def feed(self, ctx: Context) -> None:
        own = ctx.own
        if self.origin is None:
            self.origin = own.raw[0].copy()
        x = own.raw if self.prev_last is None else np.vstack([self.prev_last, own.raw])
        d = np.abs(np.diff(x, axis=0))
        self.prev_last = own.raw[-1:]
        for j in range(3):
            dj = d[:, j][d[:, j] > 0]
            if dj.size:
                self.floor[j] = min(self.floor[j], float(dj.min()))
        starts, stops = segments(ctx.ext.time, self.hdr.sample_rate_hz)
        self.valid |= bool(np.any(stops - starts >= self.w))
        if not self.init_done:
            self._initial(own.time, own.raw, ctx.c1)
        if self.hist is not None:
            for j, v in enumerate(own_starts_variance(ctx, self.w, self.hdr, self.origin)):
                if v.size:
                    bits = (v.view(np.uint64) >> np.uint64(_BITS)).astype(np.int64)
                    lo = int(bits.min())
                    counts = np.bincount(bits - lo)
                    self.hist[j, lo:lo + counts.size] += counts

    def _initial(self, t: NDArray[np.float64], x: NDArray[np.float64], c1: int) -> None:
        """Gather samples from the start until the initial period (or its segment) has ended."""
        self.init_t.append(t)
        self.init_x.append(x)
        tt = np.concatenate(self.init_t) if len(self.init_t) > 1 else self.init_t[0]
        gaps = np.flatnonzero(np.diff(tt) > 1.5 / self.hdr.sample_rate_hz)
        assert self.initial_s is not None
        if tt[-1] >= tt[0] + self.initial_s or gaps.size or c1 == self.hdr.n_samples:
            self.init_done = True

    def quant_floor(self) -> NDArray[np.float64]:
        """Variance of quantisation: (smallest step)²/12, so a quiet axis never divides by 0."""
        return np.where(np.isfinite(self.floor), self.floor**2 / 12.0, 1e-300)


def own_starts_variance(ctx: Context, w: int, header: RecordingHeader,
                        origin: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """Moving variance of the windows that start in the chunk and lie inside one segment."""
    t, x = ctx.ext.time, ctx.ext.raw
    m, e0 = t.size, ctx.ext.start
    if m < w:
        return [np.zeros(0)] * 3
    starts, stops = segments(t, header.sample_rate_hz)
    _, _, ok = window_starts(m, w, starts, stops)
    lo, hi = ctx.c0 - e0, min(ctx.c1, header.n_samples - w + 1) - e0
    if hi <= lo:
        return [np.zeros(0)] * 3
    sel = ok[lo:hi]
    return [start_variance(x[:, j], w, float(origin[j]))[lo:hi][sel] for j in range(3)]


def _initial_var(first: _FirstPass, w: int, initial_s: float) -> NDArray[np.float64]:
    """Median moving variance over the windows inside the initial period (first segment)."""
    hdr = first.hdr
    tt, xx = np.concatenate(first.init_t), np.concatenate(first.init_x)
    rate = hdr.sample_rate_hz
    too_short = detector_error(hdr, "initial_s", f"the initial period ({initial_s:g} s) is "
                               f"shorter than one window ({w / rate:g} s)")
    m = tt.size
    if m < w:
        raise too_short
    starts, stops = segments(tt, rate)
    end = min(int(np.searchsorted(tt, tt[0] + initial_s, side="left")), int(stops[0]))
    _, _, start_ok = window_starts(m, w, starts, stops)
    init = (np.arange(m - w + 1) + w <= end) & start_ok
    if not init.any():
        raise too_short
    var = np.array([np.median(start_variance(xx[:, j], w)[init]) for j in range(3)])
    return var / chi2_factor(0.5, w - 1)


def _exact_quantile(source: RecordingSource, w: int, first: _FirstPass, q: float
                    ) -> NDArray[np.float64]:
    """``np.quantile(v[start_ok], q)`` per axis from the bit histogram and one gathering pass."""
    hist = first.hist
    assert hist is not None and first.origin is not None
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
    for ctx in with_context(source.chunks(), w):
        for j, v in enumerate(own_starts_variance(ctx, w, source.header, first.origin)):
            bits = (v.view(np.uint64) >> np.uint64(_BITS)).astype(np.int64)
            got[j].append(v[(bits >= want[j][0]) & (bits <= want[j][1])])
    out = np.empty(3)
    for j in range(3):
        vals = np.sort(np.concatenate(got[j]))
        before = int(cum[j][want[j][0] - 1]) if want[j][0] > 0 else 0
        a, b = vals[lo - before], vals[hi - before]
        diff = b - a
        out[j] = b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma
    return out


def estimate_noise(source: RecordingSource, w: int, noise_source: str,
                   initial_s: float | None, noise_quantile: float,
                   noise_sd: float | Sequence[float] | None) -> NoiseEstimate | None:
    """The per-axis noise variance of a recording, by one or two passes over its chunks.

    Parameters
    ----------
    source : RecordingSource
    w : int
        Moving-window length, samples.
    noise_source : {'given', 'initial', 'quantile'}
    initial_s : float or None
        Length of the initial still period, s (``noise_source='initial'``).
    noise_quantile : float
    noise_sd : float or 3 floats, optional
        ``noise_source='given'``.

    Returns
    -------
    NoiseEstimate or None
        None when no gap-free segment holds a window (nothing can be detected).

    Raises
    ------
    CalibfitError
        No initial period given, or one shorter than a window.
    """
    hdr = source.header
    first = _FirstPass(hdr, w, noise_source, initial_s if noise_source == "initial" else None)
    for ctx in with_context(source.chunks(), w):
        first.feed(ctx)
    if not first.valid:
        return None
    assert first.origin is not None
    if noise_source == "given":
        assert noise_sd is not None
        var = parse_noise_sd(hdr, noise_sd) ** 2
    elif noise_source == "initial":
        if initial_s is None or not initial_s > 0:
            raise detector_error(hdr, "initial_s", "noise_from='initial' needs initial_s "
                                 "(seconds of initial stillness) or an initialization_time_s "
                                 "attribute")
        var = _initial_var(first, w, initial_s)
    else:
        var = _exact_quantile(source, w, first, noise_quantile)
        var = var / chi2_factor(noise_quantile, w - 1)
    return NoiseEstimate(np.maximum(var, first.quant_floor()), noise_source, first.origin)
