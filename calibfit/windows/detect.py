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

Detection is a reduction over the recording's chunks (a recording in memory
is one chunk): one pass for the noise level (two for the quantile), one to
find the runs, each chunk extended by the few samples the moving window
needs (:mod:`calibfit.windows.moving`), so memory stays bounded by the chunk
size and the numbers do not depend on it. Moving sums come from cumulative
sums taken block by block (so their rounding error does not grow with the
length of the recording), O(N) in time.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import CalibfitError, CalibfitWarning
from calibfit.core.options import WindowOptions
from calibfit.core.recording import Recording, RecordingHeader, saturated_samples
from calibfit.io.chunks import MemorySource, RecordingSource, drain
from calibfit.windows.match import WindowMatch, labelled_ranges, match_windows
from calibfit.windows.moving import moving_variance
from calibfit.windows.noise import NoiseEstimate, chi2_factor, detector_error, estimate_noise
from calibfit.windows.pieces import Pieces
from calibfit.windows.runs import RangeSink, static_pass
from calibfit.windows.static import ResolutionSteps, StaticWindow, build_windows
from calibfit.windows.summary import WindowSummary

__all__ = [
    "AUTO_THRESHOLD",
    "DEFAULT_SWEEP",
    "Detection",
    "DetectorOptions",
    "SweepPoint",
    "SweepScore",
    "WindowMatch",
    "analyse_source",
    "analyse_static",
    "detect_static",
    "detected_summaries",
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

#: Scores the windows one threshold of the sweep finds: (χ²/dof, norm residual RMS in mg),
#: (inf, NaN) when they cannot be fitted. :func:`calibfit.fit.sweep.tumble_score` is the
#: unknown-orientation tumble fit's.
SweepScore = Callable[[Sequence[StaticWindow]], tuple[float, float]]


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
class DetectorOptions:
    """The options of :func:`analyse_static` (``WindowOptions.detector`` in a fit).

    See :func:`analyse_static` for each.
    """

    window_s: float = 0.5
    threshold: float | str = "auto"
    min_duration_s: float = 0.5
    noise_from: str = "auto"
    initial_s: float | None = None
    noise_quantile: float = 0.1
    noise_sd: float | Sequence[float] | None = None
    drift_sigma: float | None = 4.0
    sweep_thresholds: Sequence[float] | None = None
    window_options: WindowOptions | None = None

    @classmethod
    def of(cls, options: WindowOptions) -> DetectorOptions:
        """``options.detector``, trimming by ``options``; TypeError on an unknown option."""
        unknown = set(options.detector) - {f.name for f in fields(cls)}
        if unknown:
            raise TypeError(f"unknown detector option(s) {sorted(unknown)}")
        return cls(**{"window_options": options, **options.detector})

    def check(self, header: RecordingHeader) -> None:
        """Refuse a bad option with a CalibfitError naming the recording and the option."""
        def fail(fld: str, msg: str) -> CalibfitError:
            return detector_error(header, fld, msg)

        if not (np.isfinite(self.window_s) and self.window_s > 0):
            raise fail("window_s", f"must be a positive number of seconds, got {self.window_s!r}")
        if not (np.isfinite(self.min_duration_s) and self.min_duration_s >= 0):
            raise fail("min_duration_s", f"must be ≥ 0 seconds, got {self.min_duration_s!r}")
        if not 0 < self.noise_quantile <= 0.5:
            raise fail("noise_quantile", f"must be in (0, 0.5], got {self.noise_quantile!r}")
        if self.drift_sigma is not None and not self.drift_sigma > 0:
            raise fail("drift_sigma", f"must be positive or None, got {self.drift_sigma!r}")
        if self.noise_from not in ("auto", "initial", "quantile"):
            raise fail("noise_from",
                       f"must be 'auto', 'initial' or 'quantile', got {self.noise_from!r}")
        if isinstance(self.threshold, str):
            if self.threshold not in ("auto", "sweep"):
                raise fail("threshold",
                           f"must be a number, 'auto' or 'sweep', got {self.threshold!r}")
        elif not (np.isfinite(self.threshold) and self.threshold > 1.0):
            raise fail("threshold", "must be above 1 (a multiple of the noise variance), "
                       f"got {self.threshold!r}")

    def window_samples(self, rate_hz: float) -> int:
        """Samples in the moving window (at least 5)."""
        return max(_MIN_WINDOW_SAMPLES, round(self.window_s * rate_hz))

    def noise_source(self, header: RecordingHeader) -> str:
        """'given', 'initial' or 'quantile', as ``noise_from='auto'`` resolves for the recording."""
        if self.noise_sd is not None:
            return "given"
        if self.noise_from == "auto":
            has_init = self.initial_s is not None or "initialization_time_s" in header.attrs
            return "initial" if has_init else "quantile"
        return self.noise_from

    def initial_length(self, header: RecordingHeader) -> float | None:
        """Seconds of initial stillness: ``initial_s``, else the recording's attribute."""
        length = self.initial_s if self.initial_s is not None else \
            header.attrs.get("initialization_time_s")
        return None if length is None else float(length)


def _threshold(source: RecordingSource, det: DetectorOptions, w: int, noise: NoiseEstimate,
               score: SweepScore | None) -> tuple[float, tuple[SweepPoint, ...]]:
    if det.threshold == "sweep":
        return _sweep(source, det, w, noise, score)
    if det.threshold == "auto":
        return max(AUTO_THRESHOLD, chi2_factor(1.0 - 1e-6, 3 * (w - 1))), ()
    return float(det.threshold), ()


def _sweep(source: RecordingSource, det: DetectorOptions, w: int, noise: NoiseEstimate,
           score: SweepScore | None) -> tuple[float, tuple[SweepPoint, ...]]:
    """Detect at each threshold, score the windows (a tumble fit), keep the best χ²/dof."""
    hdr = source.header
    if score is None:
        raise detector_error(hdr, "threshold", "'sweep' scores each threshold with a fit of "
                             "its windows; pass score=calibfit.fit.sweep.tumble_score")
    wopts = det.window_options or WindowOptions()
    points = []
    for tau in sorted(float(t) for t in det.sweep_thresholds or DEFAULT_SWEEP):
        pieces = Pieces(source, wopts, min_raw_s=det.min_duration_s)
        static_pass(source, w, noise, tau, det.drift_sigma, pieces)
        wins = build_windows(pieces.finish(), hdr, wopts.n_batches, ResolutionSteps(source),
                             wopts.noise_pooling)
        chi2_dof, rms = score(wins)
        points.append(SweepPoint(tau, len(wins), chi2_dof, rms))
    best = min(points, key=lambda p: (p.chi2_per_dof, -p.threshold))
    if not np.isfinite(best.chi2_per_dof):
        warnings.warn(
            f"{hdr.label}: no threshold of the sweep gave a tumble fit (too few windows); "
            f"using {AUTO_THRESHOLD:g}", CalibfitWarning, stacklevel=3,
        )
        return AUTO_THRESHOLD, tuple(points)
    return best.threshold, tuple(points)


def _warn_doubtful(header: RecordingHeader, source: str, frac: float, q: float) -> None:
    if source == "quantile" and frac < 2 * q:
        warnings.warn(
            f"{header.label}: only {100 * frac:.0f} % of the samples look static, so the noise "
            f"estimate (the {q:g} quantile of the moving variance) is doubtful; "
            "give noise_sd or an initial still period (initial_s)",
            CalibfitWarning, stacklevel=3,
        )


def _noise(source: RecordingSource, det: DetectorOptions) -> tuple[int, NoiseEstimate | None]:
    """The moving window's length and the noise (None: no segment holds a window)."""
    hdr = source.header
    det.check(hdr)
    w = det.window_samples(hdr.sample_rate_hz)
    if hdr.n_samples < w:
        return w, None
    src = det.noise_source(hdr)
    return w, estimate_noise(source, w, src, det.initial_length(hdr), det.noise_quantile,
                             det.noise_sd)


def analyse_source(source: RecordingSource, det: DetectorOptions, *,
                   keep_statistic: bool = True, score: SweepScore | None = None) -> Detection:
    """:func:`analyse_static` over a recording's chunks.

    Parameters
    ----------
    source : RecordingSource
    det : DetectorOptions
    keep_statistic : bool
        Keep ``s`` of every sample in the result (memory ∝ N).
    score : SweepScore, optional
        Needed by ``threshold='sweep'``.

    Returns
    -------
    Detection
    """
    hdr = source.header
    n = hdr.n_samples
    w, noise = _noise(source, det)
    if noise is None:
        if n < w:
            drain([source])  # its samples are checked all the same
        return Detection((), float("nan"), np.full(3, np.nan), "none", w, np.full(n, np.inf),
                         0.0)
    tau, sweep = _threshold(source, det, w, noise, score)
    ranges = RangeSink(det.min_duration_s)
    n_static, _, stat = static_pass(source, w, noise, tau, det.drift_sigma, ranges,
                                    keep_statistic)
    frac = n_static / n
    _warn_doubtful(hdr, noise.source, frac, det.noise_quantile)
    return Detection(tuple(ranges.ranges), float(tau), np.sqrt(noise.var), noise.source, w,
                     np.zeros(0) if stat is None else stat, frac, sweep)


def detected_summaries(source: RecordingSource, options: WindowOptions, *,
                       score: SweepScore | None = None, buffer_samples: int | None = None
                       ) -> tuple[list[WindowSummary], int]:
    """The detected static runs of a recording, trimmed and summarised as windows.

    Parameters
    ----------
    source : RecordingSource
    options : WindowOptions
        ``options.detector`` are the options of :func:`analyse_static`.
    score : SweepScore, optional
        Needed by ``threshold='sweep'``.
    buffer_samples : int, optional
        See :class:`calibfit.windows.pieces.Pieces`.

    Returns
    -------
    summaries : list of WindowSummary
    n_saturated : int
    """
    det = DetectorOptions.of(options)
    hdr = source.header
    w, noise = _noise(source, det)
    if noise is None:
        n_sat = sum(int(saturated_samples(c.raw, hdr).sum()) for c in source.chunks())
        return [], n_sat
    tau, _ = _threshold(source, det, w, noise, score)
    pieces = Pieces(source, options, buffer_samples, min_raw_s=det.min_duration_s)
    n_static, n_sat, _ = static_pass(source, w, noise, tau, det.drift_sigma, pieces)
    _warn_doubtful(hdr, noise.source, n_static / hdr.n_samples, det.noise_quantile)
    return pieces.finish(), n_sat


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
    window_options: WindowOptions | None = None,
    score: SweepScore | None = None,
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
    score : SweepScore, optional
        Scores the windows of each threshold of the sweep; ``threshold='sweep'``
        needs it (:func:`calibfit.fit.sweep.tumble_score`).

    Returns
    -------
    Detection

    Raises
    ------
    CalibfitError
        A bad option (the message names the recording and the option).
    """
    det = DetectorOptions(window_s, threshold, min_duration_s, noise_from, initial_s,
                          noise_quantile, noise_sd, drift_sigma, sweep_thresholds,
                          window_options)
    return analyse_source(MemorySource(rec), det, score=score)


def detect_static(rec: Recording, **options: Any) -> list[tuple[int, int]]:
    """Static sample ranges of ``rec`` (half-open, before trimming).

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
