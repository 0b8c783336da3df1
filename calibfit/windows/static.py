"""Static windows of a recording and their statistics.

A static window is a stretch of samples where the sensor is held still. From
``pose`` labels, each contiguous run of one label is its own window, with its
edges trimmed; without labels, windows are detected from the data
(:mod:`calibfit.windows.detect`).

Each window carries its mean raw output and an honest covariance of that
mean: the sample covariance divided by the number of samples, inflated by
the correlation of the noise when the data show any (estimated by batch
means, detrended, pooled over all windows of the recording, bias-corrected by a
Richardson extrapolation over two batch sizes; see :func:`inflation_factors`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.options import WindowOptions
from calibfit.core.recording import Recording

__all__ = [
    "StaticWindow",
    "WindowOptions",
    "find_windows",
    "inflation_factors",
    "label_runs",
    "window_stats",
    "windows_from_labels",
    "windows_from_ranges",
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


def _detrended_ss(xb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sum of squares of ``xb`` (shape (k, 3)) about its least-squares line in the row index.

    Under white noise of variance ``σ²`` per row it is ``σ²·χ²(k − 2)``, whatever the
    line: a linear trend of the samples makes the batch means exactly linear in
    the batch index, so it leaves no trace here.
    """
    k = xb.shape[0]
    t = np.arange(k, dtype=float) - (k - 1) / 2.0
    c = xb - xb.mean(axis=0)
    slope = (t @ c) / float(t @ t)
    e = c - t[:, None] * slope
    return np.square(e).sum(axis=0)


def _ratio_from_batch_means(
    xb: NDArray[np.float64], b: int, var: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Detrended batch-means variance ratios at batch sizes ``b`` and ``2b`` (pairs merged).

    The batch means are taken about their least-squares line in the batch
    index (a steady drift inside the hold, such as the sensor's temperature
    moving along a ramp, does not make the window mean noisier: the model
    evaluates it at the window's mean temperature), with ``m − 2`` degrees
    of freedom at ``m`` batches, so under white noise each row has expectation 1.

    Parameters
    ----------
    xb : ndarray, shape (m, 3)
        Means of ``m`` consecutive batches of ``b`` samples (``m`` even).
    b : int
    var : ndarray, shape (3,)
        Per-sample variance of the window (not detrended: the same as the
        window's ``sample_cov`` diagonal, which the factor multiplies).

    Returns
    -------
    ndarray, shape (2, 3)
        Row 0: ``b·Σe²/(m − 2) / var`` over the residuals ``e`` of the ``m`` batch
        means about their line (≈ 1 if white); row 1 the same with the ``m/2``
        batches of ``2b`` (``m/2 − 2`` dof). NaN on an axis without variance;
        row 0 NaN with fewer than 3 batches, row 1 when ``m/2 < 3`` (a line
        through 2 points leaves nothing).
    """
    m = xb.shape[0] - xb.shape[0] % 2
    h = m // 2
    with np.errstate(divide="ignore", invalid="ignore"):
        k = xb.shape[0]
        r1 = _detrended_ss(xb) / (k - 2) * b / var if k >= 3 else np.full(3, np.nan)
        if h >= 3:
            x2 = xb[:m].reshape(h, 2, 3).mean(axis=1)
            r2 = _detrended_ss(x2) / (h - 2) * 2 * b / var
        else:
            r2 = np.full(3, np.nan)
    return np.where(var > 0, np.array([r1, r2]), np.nan)


def _batch_ratio(x: NDArray[np.float64], n_batches: int) -> NDArray[np.float64] | None:
    """Batch-means ratios of one window at ``n_batches`` and ``n_batches/2`` batches.

    See :func:`_ratio_from_batch_means`; None when a batch would hold fewer
    than 4 samples.
    """
    b = x.shape[0] // n_batches
    if b < 4:
        return None
    xb = x[: b * n_batches].reshape(n_batches, b, 3).mean(axis=1)
    return _ratio_from_batch_means(xb, b, x.var(axis=0, ddof=1))


def _richardson_var(m: int) -> float:
    """Variance of ``2·R(2b) − R(b)`` per window axis under white noise (``m`` batches of b).

    Detrended: the residuals of the ``h = m/2`` pair means about their line span
    a subspace of the residuals of the ``m`` batch means about theirs
    (orthogonal to the constant, the batch index and the within-pair
    alternation), so with ``Q ~ χ²(h − 2)`` their sum of squares and
    ``P ~ χ²(h)`` the rest, independent, ``R(b) = (Q + P)/(m − 2)`` and
    ``R(2b) = Q/(h − 2)``.
    """
    h = m // 2
    return (2.0 / (h - 2) - 1.0 / (m - 2)) ** 2 * 2 * (h - 2) + 2.0 * h / (m - 2) ** 2


def inflation_factors(
    ratios: Sequence[NDArray[np.float64] | None], n_batches: int
) -> NDArray[np.float64]:
    """Noise-correlation factor of each window, from its batch-means ratios.

    The ratios are detrended (:func:`_ratio_from_batch_means`): a steady
    drift inside a window, a line in time, is not read as correlated noise.

    Detection: the ratios at ``n_batches`` batches, pooled over every window
    and axis, are compared with their white-noise value 1; unless the pooled
    mean exceeds ``1 + 3·se`` (``se = √(2/(m−2)/K)`` over ``K`` ratios, each
    ``χ²(m−2)/(m−2)`` under white noise; false alarm ≈ 0.0015) every factor is 1
    exactly.

    Estimate: batch means of ``b`` samples are biased low by ``Γ/b`` for a
    correlation of integrated moment ``Γ = Σ|k|·ρ_k`` (detrended, 14.1 instead
    of 19.3 for an AR(1) with φ = 0.9 and 16 batches of 37), so the factor is the
    Richardson extrapolation ``2·R(2b) − R(b)``, pooled, which removes that term
    (bias −2.2 % at φ = 0.9, < 0.4 % at φ ≤ 0.6, for 600-sample windows; the
    line removes a little of the slowest noise), at least 1. Under white noise
    ``R(b)`` and ``2·R(2b) − R(b)`` both have expectation 1.

    A window whose own ``R(b)`` is far above the pooled one (one-sided
    ``χ²(k·(m−2))`` test over its ``k`` axes at 10⁻³, Bonferroni over the
    windows: it wandered or moved during the hold) is left out of the pool
    and keeps its own, larger factor, so one bad window does not inflate all
    the others.

    Parameters
    ----------
    ratios : sequence of ndarray of shape (2, 3), or None
        Per window, as returned by :func:`_batch_ratio` (None: too short to tell).
    n_batches : int

    Returns
    -------
    ndarray, shape (W,)
        ≥ 1; windows without ratios get the pooled factor.
    """
    from calibfit.core import stats as stats

    W = len(ratios)
    out = np.ones(W)
    have = [i for i, r in enumerate(ratios) if r is not None and np.any(np.isfinite(r[0]))]
    if not have:
        return out
    m = n_batches - n_batches % 2
    rich_ok = m // 2 >= 3  # R(2b) needs 3 pair means about their line
    r1 = [np.asarray(ratios[i])[0] for i in have]
    r2 = [np.asarray(ratios[i])[1] for i in have]
    # per-window mean of R(b): under white noise ≈ χ²(k·(m−2))/(k·(m−2)), k finite axes
    own = np.array([float(np.nanmean(r)) for r in r1])
    k_ax = np.array([int(np.sum(np.isfinite(r))) for r in r1])
    keep = np.ones(len(have), bool)
    for _ in range(3):
        kept = [r for r, kp in zip(r1, keep, strict=True) if kp]
        pooled = float(np.nanmean(np.concatenate(kept)))
        dof = k_ax * (n_batches - 2)
        limit = pooled * stats.chi2_isf(1e-3 / len(have), dof) / dof
        new_keep = own <= limit
        if new_keep.sum() == 0 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    a1 = np.concatenate([r for r, kp in zip(r1, keep, strict=True) if kp])
    a2 = np.concatenate([r for r, kp in zip(r2, keep, strict=True) if kp])
    ok = np.isfinite(a1)
    if not ok.any():
        return out
    se = np.sqrt(2.0 / (n_batches - 2) / ok.sum())
    pooled = 1.0
    if float(np.mean(a1[ok])) > 1.0 + 3.0 * se:
        both = ok & np.isfinite(a2)
        rich = 2.0 * a2[both] - a1[both]
        pooled = max(1.0, float(np.mean(rich)) if rich_ok and rich.size else float(np.mean(a1[ok])))
    out[:] = pooled
    for j, i in enumerate(have):
        if not keep[j]:
            rr = np.asarray(ratios[i])
            fin = np.isfinite(rr[0]) & np.isfinite(rr[1])
            rich = float(np.mean(2.0 * rr[1][fin] - rr[0][fin])) if rich_ok and fin.any() else 1.0
            out[i] = max(pooled, own[j], rich)
    return out


def window_stats(
    rec: Recording,
    ranges: Sequence[tuple[int, int, int]],
    options: WindowOptions | None = None,
    exclude: NDArray[np.bool_] | None = None,
) -> tuple[StaticWindow, ...]:
    """Statistics of the given sample ranges of ``rec``.

    The noise-correlation inflation comes from batch means pooled over every
    window and axis of the recording (:func:`inflation_factors`): 1 exactly
    when the data are consistent with white noise, else the bias-corrected
    pooled factor, and a window that alone is far more correlated than the
    others (it drifted during the hold) keeps its own larger factor.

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
    ratios: list[NDArray[np.float64] | None] = []
    for label, a, b in ranges:
        idx = np.arange(a, b)
        if exclude is not None:
            idx = idx[~exclude[a:b]]
        if idx.size < 2:
            continue
        x = rec.raw[idx]
        picked.append((label, a, b, idx, x))
        ratios.append(_batch_ratio(x, opts.n_batches))
    factors = inflation_factors(ratios, opts.n_batches)
    out = []
    for (label, a, b, idx, x), inflation in zip(picked, factors, strict=True):
        n = x.shape[0]
        mean = x.mean(axis=0)
        sc = np.cov(x, rowvar=False, ddof=1)
        cov_mean = sc * inflation / n
        for j in np.flatnonzero(np.ptp(x, axis=0) == 0):
            # an axis that never moved: noise below the output's resolution. The mean is
            # then known to the resolution step q (the smallest step between distinct values
            # of that axis in the recording, 1 for counts) as a uniform rounding error,
            # q²/12, which averaging does not shrink since it never changes
            steps = np.diff(np.unique(rec.raw[:, j]))
            if steps.size == 0:
                raise RecordingError(
                    f"axis {'xyz'[j]} holds one value over the whole recording (a stuck or "
                    "disconnected axis): its noise and scale cannot be estimated",
                    file=rec.source or None, recording=rec.name, field="raw")
            sc[j, :] = sc[:, j] = cov_mean[j, :] = cov_mean[:, j] = 0.0  # rounding residue
            sc[j, j] = cov_mean[j, j] = float(steps.min()) ** 2 / 12.0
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
                cov_mean=cov_mean,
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
    from calibfit.windows.detect import detect_static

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
