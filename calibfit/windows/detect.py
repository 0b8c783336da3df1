"""Static windows found from the data: moving variance against the noise.

Every sample gets the variance of each axis over a short window around it
(``window_s``), each divided by that axis's noise variance and averaged over
the three axes::

    s = (1/3) · Σ_j var_j / σ_j²

For white noise ``s`` follows ``χ²(3(w−1)) / (3(w−1))`` (mean 1), so it is a
pure number that means the same for every sensor; while the sensor turns,
``s`` is thousands. A sample is static when ``s < threshold``. Each axis is
used, not the norm: a slow turn keeps ``|V|`` nearly constant but moves the
axes, so the norm's variance would miss it.

The noise ``σ_j`` comes from the initial still period when the recording
has one (``initial_s``, or the ``initialization_time_s`` attribute of an
imu_tk-style log), else from a low quantile of the moving variance (robust
as long as the sensor is still for a fair part of the recording).

Static runs never cross a gap in ``time`` (a step above 1.5 nominal steps),
are cut where their mean drifts by more than ``drift_sigma`` noise standard
deviations from where the run began (so a slow drift is never "static
forever"), and are never merged across a non-static blip: two holds at the
same orientation separated by a tap stay two windows. Runs shorter than
``min_duration_s`` are dropped.

Everything is vectorised: moving sums come from cumulative sums taken
block by block (so their rounding error does not grow with the length of
the recording), O(N) in time and memory.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.core.errors import CalibfitError, CalibfitWarning
from calibfit.core.recording import Recording

__all__ = [
    "AUTO_THRESHOLD",
    "Detection",
    "SweepPoint",
    "WindowMatch",
    "analyse_static",
    "detect_static",
    "labelled_ranges",
    "match_windows",
    "moving_variance",
]

#: The ``threshold="auto"`` multiplier of the noise variance (raised for very short windows
#: so that white noise alone crosses it with probability below 1e-6 per sample).
AUTO_THRESHOLD = 5.0
#: Thresholds tried by ``threshold="sweep"`` unless ``sweep_thresholds`` is given.
DEFAULT_SWEEP = (2.0, 3.0, 4.0, 5.0, 7.0, 10.0, 15.0, 25.0, 40.0)
_MIN_WINDOW_SAMPLES = 5
_BLOCK = 4096


@dataclass(frozen=True)
class SweepPoint:
    """One threshold tried by the sweep.

    Attributes
    ----------
    threshold : float
    n_windows : int
        Windows after trimming (0 when the fit could not run).
    chi2_per_dof : float
        Of the unknown-orientation tumble fit on those windows (inf: no fit).
    norm_residual_mg_rms : float
        RMS of ``|A| − g`` over the windows, mg (NaN: no fit).
    """

    threshold: float
    n_windows: int
    chi2_per_dof: float
    norm_residual_mg_rms: float


@dataclass(frozen=True)
class Detection:
    """What :func:`analyse_static` found and how.

    Attributes
    ----------
    ranges : tuple of (int, int)
        Half-open sample ranges of the static runs (before any trimming).
    threshold : float
        Multiplier of the noise variance used (the chosen one for a sweep).
    noise_sd : ndarray, shape (3,)
        Per-sample noise standard deviation of each axis, raw units.
    noise_source : str
        'initial', 'quantile', 'given', or 'none' (recording shorter than one window).
    window_samples : int
        Samples in the moving window.
    statistic : ndarray, shape (N,)
        ``s`` of every sample (inf where a segment is shorter than the window).
    static_fraction : float
        Fraction of samples with ``s < threshold``.
    sweep : tuple of SweepPoint
        The thresholds tried (empty unless ``threshold="sweep"``).
    """

    ranges: tuple[tuple[int, int], ...]
    threshold: float
    noise_sd: NDArray[np.float64]
    noise_source: str
    window_samples: int
    statistic: NDArray[np.float64]
    static_fraction: float
    sweep: tuple[SweepPoint, ...] = ()


@dataclass(frozen=True)
class WindowMatch:
    """Agreement of detected windows with labelled ones (:func:`match_windows`).

    Attributes
    ----------
    n_detected, n_labelled : int
    iou : ndarray, shape (L,)
        Per labelled window, the best intersection-over-union with one detected window.
    hits : ndarray of int, shape (L,)
        Per labelled window, the number of detected windows overlapping it.
    merged : int
        Detected windows that overlap two or more labelled windows (wrongly merged).
    precision : float
        Fraction of detected samples inside some labelled window.
    coverage : float
        Fraction of labelled samples inside some detected window.
    """

    n_detected: int
    n_labelled: int
    iou: NDArray[np.float64]
    hits: NDArray[np.int64]
    merged: int
    precision: float
    coverage: float

    @property
    def found_fraction(self) -> float:
        """Fraction of labelled windows overlapped by at least one detected window."""
        return float(np.mean(self.hits > 0)) if self.n_labelled else 1.0

    @property
    def mean_iou(self) -> float:
        """Mean of :attr:`iou` (1 when nothing is labelled)."""
        return float(np.mean(self.iou)) if self.n_labelled else 1.0


def _fail(rec: Recording, fld: str, msg: str) -> CalibfitError:
    return CalibfitError(msg, file=rec.source or None, recording=rec.name, field=f"detector.{fld}")


def _segments(
    time: NDArray[np.float64], rate: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Starts and stops of the gap-free segments (a step above 1.5 nominal steps is a gap)."""
    gaps = np.flatnonzero(np.diff(time) > 1.5 / rate) + 1
    starts = np.concatenate([[0], gaps]).astype(np.int64)
    stops = np.concatenate([gaps, [time.size]]).astype(np.int64)
    return starts, stops


def _window_starts(
    n: int, w: int, starts: NDArray[np.int64], stops: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]]:
    """The w-window of every sample and which windows lie inside one segment.

    Returns
    -------
    a : ndarray of int, shape (N,)
        First sample of the window of each sample: centred, shifted to stay
        inside the sample's segment (0 when the segment is shorter than w).
    valid : ndarray of bool, shape (N,)
        The sample's segment holds at least w samples.
    start_ok : ndarray of bool, shape (N − w + 1,)
        The window starting at each sample lies inside one segment.
    """
    seg = np.repeat(np.arange(starts.size), stops - starts)
    s0, s1 = starts[seg], stops[seg]
    a = np.arange(n, dtype=np.int64) - w // 2
    a = np.minimum(np.maximum(a, s0), s1 - w)
    valid = (s1 - s0) >= w
    start_ok = seg[: max(n - w + 1, 0)] == seg[w - 1 :]
    return np.where(valid, a, 0), valid, start_ok


def _start_sums(y: NDArray[np.float64], w: int) -> NDArray[np.float64]:
    """``sum(y[a : a + w])`` for every start a = 0 … N − w, from block-restarted prefix sums.

    Restarting the prefix sum every block keeps it small, so the rounding
    error of a window sum does not grow with the recording's length (a plain
    ``cumsum`` of 10⁷ squared counts loses several digits).
    """
    n = y.size
    blk = max(_BLOCK, 1 << int(np.ceil(np.log2(max(w, 2)))))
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


def _start_variance(xj: NDArray[np.float64], w: int) -> NDArray[np.float64]:
    """Population variance of every w-window of one axis, by start sample."""
    y = xj - xj[0]  # smaller numbers, smaller rounding
    m = _start_sums(y, w) / w
    v = _start_sums(y * y, w) / w - m * m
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
        starts, stops = _segments(np.asarray(time, dtype=float), float(rate_hz))
    else:
        starts, stops = np.array([0]), np.array([n])
    a, valid, _ = _window_starts(n, w, starts, stops)
    for j in range(flat.shape[1]):
        out[:, j] = np.where(valid, _start_variance(flat[:, j], w)[a], np.nan)
    return out.reshape(arr.shape)


def _quant_floor(xj: NDArray[np.float64]) -> float:
    """Variance of quantisation: (smallest step)²/12, so a quiet axis never divides by 0."""
    d = np.abs(np.diff(xj))
    d = d[d > 0]
    return float(d.min()) ** 2 / 12.0 if d.size else 1e-300


def _chi2_factor(q: float, dof: int) -> float:
    """q-quantile of χ²(dof)/dof: the expected ratio of that quantile of a variance to σ²."""
    from calibfit.core import stats as stats

    return float(stats.chi2_ppf(q, dof) / dof)


def _parse_noise_sd(rec: Recording, noise_sd: Any) -> NDArray[np.float64]:
    sd = np.asarray(noise_sd, dtype=float)
    if sd.ndim == 0:
        sd = np.full(3, float(sd))
    if sd.shape != (3,) or not np.all(np.isfinite(sd)) or np.any(sd <= 0):
        raise _fail(rec, "noise_sd", f"must be one positive number or three, got {noise_sd!r}")
    return sd


def _initial_starts(rec: Recording, initial_s: float, w: int) -> NDArray[np.bool_]:
    """Window starts whose window lies inside the first ``initial_s`` seconds (first segment)."""
    _, stops = _segments(rec.time, rec.sample_rate_hz)
    end = int(np.searchsorted(rec.time, rec.time[0] + initial_s, side="left"))
    end = min(end, int(stops[0]))
    return np.arange(rec.n_samples - w + 1) + w <= end


def _static_runs(
    mask: NDArray[np.bool_], seg_starts: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Runs of True, broken at every segment start."""
    m = mask.astype(np.int8)
    brk = np.zeros(mask.size, dtype=bool)
    brk[seg_starts] = True
    prev = np.concatenate([[0], m[:-1]])
    begin = (m == 1) & ((prev == 0) | brk)
    nxt = np.concatenate([m[1:], [0]])
    nbrk = np.concatenate([brk[1:], [True]])
    end = (m == 1) & ((nxt == 0) | nbrk)
    return np.flatnonzero(begin), np.flatnonzero(end) + 1


def _split_drift(
    x: NDArray[np.float64], a: int, b: int, w: int, tol: NDArray[np.float64]
) -> list[tuple[int, int]]:
    """Cut [a, b) where a block mean departs from the piece's first block mean by > tol."""
    nb = (b - a) // w
    if nb < 2:
        return [(a, b)]
    means = x[a : a + nb * w].reshape(nb, w, 3).mean(axis=1)
    pieces = []
    k0 = 0
    while k0 < nb:
        dev = np.abs(means[k0 + 1 :] - means[k0]) > tol
        bad = np.flatnonzero(dev.any(axis=1))
        if bad.size == 0:
            pieces.append((a + k0 * w, b))
            break
        k1 = k0 + 1 + int(bad[0])
        pieces.append((a + k0 * w, a + k1 * w))
        k0 = k1
    return pieces


def _ranges_at(
    rec: Recording,
    stat: NDArray[np.float64],
    threshold: float,
    w: int,
    noise_sd: NDArray[np.float64],
    min_duration_s: float,
    drift_sigma: float | None,
) -> list[tuple[int, int]]:
    seg_starts, _ = _segments(rec.time, rec.sample_rate_hz)
    begin, end = _static_runs(stat < threshold, seg_starts)
    t = rec.time
    out: list[tuple[int, int]] = []
    for a, b in zip(begin.tolist(), end.tolist(), strict=True):
        if t[b - 1] - t[a] < min_duration_s:
            continue
        pieces = [(a, b)]
        if drift_sigma is not None:
            pieces = _split_drift(rec.raw, a, b, w, drift_sigma * noise_sd)
        out.extend((p, q) for p, q in pieces if t[q - 1] - t[p] >= min_duration_s)
    return out


def analyse_static(
    rec: Recording,
    *,
    window_s: float = 0.5,
    threshold: float | str = "auto",
    min_duration_s: float = 0.5,
    noise_from: str = "auto",
    initial_s: float | None = None,
    noise_quantile: float = 0.1,
    noise_sd: float | Sequence[float] | None = None,
    drift_sigma: float | None = 4.0,
    sweep_thresholds: Sequence[float] | None = None,
    window_options: Any = None,
) -> Detection:
    """Find the static runs of a recording, and say how.

    Parameters
    ----------
    rec : Recording
    window_s : float
        Length of the moving window, s (at least 5 samples are used).
    threshold : float or {'auto', 'sweep'}
        A sample is static when the moving variance, divided by the noise
        variance and averaged over the axes, is below this. 'auto':
        :data:`AUTO_THRESHOLD` (or the white-noise 1 − 1e-6 quantile of the
        statistic when that is larger). 'sweep': try ``sweep_thresholds``
        and keep the one whose unknown-orientation tumble fit has the
        smallest χ²/dof.
    min_duration_s : float
        Runs shorter than this (first to last sample) are dropped.
    noise_from : {'auto', 'initial', 'quantile'}
        Where the noise variance comes from. 'initial': the median moving
        variance over the first ``initial_s`` seconds; 'quantile': the
        ``noise_quantile`` quantile of the moving variance over the whole
        recording; 'auto': 'initial' when ``initial_s`` is given or the
        recording has an ``initialization_time_s`` attribute, else
        'quantile'. Ignored when ``noise_sd`` is given.
    initial_s : float, optional
        Length of the initial still period, s.
    noise_quantile : float
        In (0, 0.5]; the sensor must be still for well over this fraction
        of the recording.
    noise_sd : float or 3 floats, optional
        Per-sample noise standard deviation of each axis, raw units (skips
        the estimate).
    drift_sigma : float or None
        Cut a run where its mean (over blocks of one window) has moved more
        than this many noise standard deviations, on any axis, from the
        first block of the run. None: never cut.
    sweep_thresholds : sequence of float, optional
        Thresholds for the sweep (default :data:`DEFAULT_SWEEP`).
    window_options : calibfit.windows.static.WindowOptions, optional
        Trimming used to score the sweep (default ``WindowOptions()``).

    Returns
    -------
    Detection

    Raises
    ------
    CalibfitError
        A bad option (the message names the recording and the option).
    """
    rate = rec.sample_rate_hz
    if not (np.isfinite(window_s) and window_s > 0):
        raise _fail(rec, "window_s", f"must be a positive number of seconds, got {window_s!r}")
    if not (np.isfinite(min_duration_s) and min_duration_s >= 0):
        raise _fail(rec, "min_duration_s", f"must be ≥ 0 seconds, got {min_duration_s!r}")
    if not 0 < noise_quantile <= 0.5:
        raise _fail(rec, "noise_quantile", f"must be in (0, 0.5], got {noise_quantile!r}")
    if drift_sigma is not None and not drift_sigma > 0:
        raise _fail(rec, "drift_sigma", f"must be positive or None, got {drift_sigma!r}")
    if noise_from not in ("auto", "initial", "quantile"):
        raise _fail(rec, "noise_from",
                    f"must be 'auto', 'initial' or 'quantile', got {noise_from!r}")
    if isinstance(threshold, str):
        if threshold not in ("auto", "sweep"):
            raise _fail(rec, "threshold", f"must be a number, 'auto' or 'sweep', got {threshold!r}")
    elif not (np.isfinite(threshold) and threshold > 1.0):
        raise _fail(rec, "threshold", f"must be above 1 (a multiple of the noise variance), "
                    f"got {threshold!r}")
    w = max(_MIN_WINDOW_SAMPLES, round(window_s * rate))
    n = rec.n_samples
    starts, stops = _segments(rec.time, rate)
    if n < w:
        return Detection((), float("nan"), np.full(3, np.nan), "none", w, np.full(n, np.inf), 0.0)
    a, valid, start_ok = _window_starts(n, w, starts, stops)
    if not valid.any():
        return Detection((), float("nan"), np.full(3, np.nan), "none", w, np.full(n, np.inf), 0.0)

    if noise_sd is not None:
        source = "given"
    elif noise_from == "auto":
        has_init = initial_s is not None or "initialization_time_s" in rec.attrs
        source = "initial" if has_init else "quantile"
    else:
        source = noise_from
    init = None
    if source == "initial":
        length = initial_s if initial_s is not None else rec.attrs.get("initialization_time_s")
        if length is None or not float(length) > 0:
            raise _fail(rec, "initial_s", "noise_from='initial' needs initial_s (seconds of "
                        "initial stillness) or an initialization_time_s attribute")
        init = _initial_starts(rec, float(length), w) & start_ok
        if not init.any():
            raise _fail(rec, "initial_s", f"the initial period ({float(length):g} s) is shorter "
                        f"than one window ({w / rate:g} s)")

    sd = np.empty(3)
    stat_start = np.zeros(n - w + 1)
    if source == "given":
        sd[:] = _parse_noise_sd(rec, noise_sd)
    for j in range(3):
        xj = rec.raw[:, j]
        v = _start_variance(xj, w)
        if source == "initial":
            var = np.median(v[init]) / _chi2_factor(0.5, w - 1)
        elif source == "quantile":
            var = np.quantile(v[start_ok], noise_quantile) / _chi2_factor(noise_quantile, w - 1)
        else:
            var = sd[j] ** 2
        var = max(float(var), _quant_floor(xj))
        sd[j] = np.sqrt(var)
        v /= 3.0 * var
        stat_start += v
    stat = np.where(valid, stat_start[a], np.inf)

    sweep: tuple[SweepPoint, ...] = ()
    if threshold == "sweep":
        tau, sweep = _sweep(rec, stat, w, sd, min_duration_s, drift_sigma,
                            sweep_thresholds or DEFAULT_SWEEP, window_options)
    elif threshold == "auto":
        white = _chi2_factor(1.0 - 1e-6, 3 * (w - 1))
        tau = max(AUTO_THRESHOLD, white)
    else:
        tau = float(threshold)
    frac = float(np.mean(stat < tau))
    if source == "quantile" and frac < 2 * noise_quantile:
        warnings.warn(
            f"{rec.label}: only {100 * frac:.0f} % of the samples look static, so the noise "
            f"estimate (the {noise_quantile:g} quantile of the moving variance) is doubtful; "
            "give noise_sd or an initial still period (initial_s)",
            CalibfitWarning, stacklevel=2,
        )
    ranges = _ranges_at(rec, stat, tau, w, sd, min_duration_s, drift_sigma)
    return Detection(tuple(ranges), float(tau), sd, source, w, stat, frac, sweep)


def _sweep(
    rec: Recording,
    stat: NDArray[np.float64],
    w: int,
    sd: NDArray[np.float64],
    min_duration_s: float,
    drift_sigma: float | None,
    taus: Sequence[float],
    window_options: Any,
) -> tuple[float, tuple[SweepPoint, ...]]:
    """Detect at each threshold, fit the unknown-orientation tumble, keep the best χ²/dof."""
    from calibfit.core.errors import IdentifiabilityError
    from calibfit.fit.tumble import TumbleOptions, fit_tumble
    from calibfit.windows.static import WindowOptions, windows_from_ranges

    wopts = window_options or WindowOptions()
    topts = TumbleOptions(orientation="unknown", drop_outliers=False, scale_covariance=False)
    points = []
    for tau in sorted(float(t) for t in taus):
        ranges = _ranges_at(rec, stat, tau, w, sd, min_duration_s, drift_sigma)
        wins = windows_from_ranges(rec, ranges, wopts)
        score, rms = float("inf"), float("nan")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fit = fit_tumble(wins, topts)
            if fit.dof >= 3 and fit.converged:
                score = fit.chi2 / fit.dof
                rms = float(np.sqrt(np.mean(fit.norm_residual_mg**2)))
        except IdentifiabilityError:
            pass
        points.append(SweepPoint(tau, len(wins), score, rms))
    best = min(points, key=lambda p: (p.chi2_per_dof, -p.threshold))
    if not np.isfinite(best.chi2_per_dof):
        warnings.warn(
            f"{rec.label}: no threshold of the sweep gave a tumble fit (too few windows); "
            f"using {AUTO_THRESHOLD:g}", CalibfitWarning, stacklevel=3,
        )
        return AUTO_THRESHOLD, tuple(points)
    return best.threshold, tuple(points)


def detect_static(rec: Recording, **options: Any) -> list[tuple[int, int]]:
    """Static sample ranges of ``rec`` (half-open, before trimming).

    This is what :func:`calibfit.windows.static.find_windows` calls with
    ``WindowOptions.detector`` as keyword arguments.

    Parameters
    ----------
    rec : Recording
    **options
        Those of :func:`analyse_static`: ``window_s=0.5``,
        ``threshold='auto'``, ``min_duration_s=0.5``, ``noise_from='auto'``,
        ``initial_s=None``, ``noise_quantile=0.1``, ``noise_sd=None``,
        ``drift_sigma=4.0``, ``sweep_thresholds=None``.

    Returns
    -------
    list of (int, int)
    """
    return list(analyse_static(rec, **options).ranges)


def labelled_ranges(rec: Recording) -> list[tuple[int, int]]:
    """The contiguous runs of one pose label, as (start, stop) sample ranges.

    Parameters
    ----------
    rec : Recording
        Must have ``pose``.

    Returns
    -------
    list of (int, int)
    """
    from calibfit.windows.static import label_runs

    if rec.pose is None:
        raise _fail(rec, "pose", "has no pose labels to compare with")
    return [(a, b) for _, a, b in label_runs(rec.pose)]


def match_windows(
    detected: Sequence[tuple[int, int]], labelled: Sequence[tuple[int, int]]
) -> WindowMatch:
    """How well detected windows agree with labelled ones.

    Parameters
    ----------
    detected, labelled : sequence of (start, stop)
        Half-open sample ranges; each list without overlaps.

    Returns
    -------
    WindowMatch
    """
    d = np.asarray(detected, dtype=np.int64).reshape(-1, 2)
    lab = np.asarray(labelled, dtype=np.int64).reshape(-1, 2)
    inter = np.maximum(
        0, np.minimum(d[:, None, 1], lab[None, :, 1]) - np.maximum(d[:, None, 0], lab[None, :, 0])
    )  # (D, L)
    len_d = d[:, 1] - d[:, 0]
    len_l = lab[:, 1] - lab[:, 0]
    union = len_d[:, None] + len_l[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    best = iou.max(axis=0) if d.shape[0] else np.zeros(lab.shape[0])
    hits = (inter > 0).sum(axis=0)
    merged = int(np.sum((inter > 0).sum(axis=1) >= 2))
    precision = float(inter.sum() / len_d.sum()) if len_d.sum() else 1.0
    coverage = float(inter.sum() / len_l.sum()) if len_l.sum() else 1.0
    return WindowMatch(int(d.shape[0]), int(lab.shape[0]), best, hits.astype(np.int64), merged,
                       precision, coverage)
