"""Noise characterisation of a recording: its static stretch, per-axis Allan analysis, and a check.

The static stretch (:func:`static_stretch`) is one static window, found
exactly as ``calibfit fit`` finds its windows (:func:`calibfit.windows.collect.source_windows`:
the ``pose`` labels, else detection; ends trimmed by ``trim_s``): the
longest of them. A soak recorded as one hold therefore uses the whole
recording but its trimmed ends; a tumble or a session with an initial
still period uses its longest hold. ``stretch='whole'`` takes every sample
instead (the longest gap-free piece, trimmed), for a long soak that the
detector would cut where the bias wanders.

The check (:class:`WindowCheck`) compares the fitted white noise ``N`` with
the one the fit's own window covariance implies on the same samples:
``N_w = √(cov_mean·n/f_s)`` (the covariance of the window mean, batch-means
inflation included, times the window's duration: for white noise that is
``N²``). Its relative standard deviation is that of the batch-means factor
(``√(richardson_var(m)/K)`` over the ``K`` pooled ratios when the factor was
estimated, else that of the sample variance, ``√(2/(n−1))``) and of ``N``
(bootstrap). The batch means see the noise at the scale of one batch
(``n/m`` samples), so colored noise raises ``N_w`` above ``N``: the model's
own prediction at that scale, ``ADEV(τ_b)·√τ_b`` with ``τ_b`` the batch
length, is reported beside it. The fit pools the batch means over every
window of the recording; the window's own batch means (``own_ratio``) tell
whether a difference comes from the pool (a session whose hand-placed
windows wobble inflates a still window's covariance too).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.options import WindowOptions
from calibfit.core.recording import Recording
from calibfit.io.chunks import MemorySource
from calibfit.windows.collect import source_windows, windows_from_ranges
from calibfit.windows.inflation import batch_ratio, richardson_var
from calibfit.windows.noise_terms import AxisNoise, analyse_axis
from calibfit.windows.static import StaticWindow

__all__ = ["STRETCHES", "RecordingNoise", "WindowCheck", "characterise", "static_stretch"]

STRETCHES = ("auto", "whole")


@dataclass(frozen=True)
class WindowCheck:
    """The white noise the window covariance implies, against the fitted ``N``, per axis.

    Attributes
    ----------
    white_from_window : ndarray, shape (3,)
        ``√(cov_mean_jj·n/f_s)``, raw·√s.
    white_fitted : ndarray, shape (3,)
        The fitted ``N`` (0 when the fit found none).
    ratio : ndarray, shape (3,)
        ``white_from_window / white_fitted``.
    ratio_sd : ndarray, shape (3,)
        Relative standard deviation of ``ratio`` (batch means and bootstrap).
    own_ratio : ndarray, shape (3,)
        The same ratio from this window's own batch means alone (detrended
        ``R(b)``, not pooled over the recording's windows): ``√(s²·R(b)/f_s)/N``.
    own_ratio_sd : ndarray, shape (3,)
        Its relative standard deviation (``R(b)`` is ``χ²(m−2)/(m−2)`` under white noise).
    model_at_batch : ndarray, shape (3,)
        ``ADEV(τ_b)·√τ_b`` of the fitted model over ``N``: what the batch means
        should see relative to ``N`` if the model holds.
    inflation : float
        The window's batch-means factor.
    batch_s : float
        ``τ_b``, the batch length, s.
    """

    white_from_window: NDArray[np.float64]
    white_fitted: NDArray[np.float64]
    ratio: NDArray[np.float64]
    ratio_sd: NDArray[np.float64]
    own_ratio: NDArray[np.float64]
    own_ratio_sd: NDArray[np.float64]
    model_at_batch: NDArray[np.float64]
    inflation: float
    batch_s: float


@dataclass(frozen=True)
class RecordingNoise:
    """The noise characterisation of one recording.

    Attributes
    ----------
    name, source : str
        The recording and its file.
    sensor : str
        'accelerometer', 'gyroscope' or 'magnetometer'.
    units : str
        Raw units.
    rate_hz : float
    stretch : str
        How the stretch was chosen: 'longest of W static windows' or 'whole recording'.
    window : StaticWindow
        The stretch (its samples ``start:stop``).
    axes : tuple of AxisNoise
        x, y, z.
    check : WindowCheck
    """

    name: str
    source: str
    sensor: str
    units: str
    rate_hz: float
    stretch: str
    window: StaticWindow
    axes: tuple[AxisNoise, ...]
    check: WindowCheck


def static_stretch(rec: Recording, options: WindowOptions, stretch: str = "auto"
                   ) -> tuple[StaticWindow, int, str]:
    """The stretch to characterise: (window, number of windows in the pool, how chosen).

    Raises
    ------
    RecordingError
        No static window (or no gap-free piece) long enough.
    """
    if stretch not in STRETCHES:
        raise ValueError(f"stretch must be one of {STRETCHES}, got {stretch!r}")
    if stretch == "whole":
        found = windows_from_ranges(rec, [(0, rec.n_samples)], options)
        how = "whole recording"
    else:
        found = source_windows(MemorySource(rec), options, drop_saturated=False)
        how = f"longest of {len(found)} static window(s)"
    if not found:
        raise RecordingError("no static stretch long enough for a noise characterisation",
                             file=rec.source or None, recording=rec.name, field="raw")
    best = max(found, key=lambda w: w.n)
    return best, len(found), how


def _check(win: StaticWindow, x: NDArray[np.float64], axes: tuple[AxisNoise, ...], n_pool: int,
           n_batches: int, rate_hz: float) -> WindowCheck:
    """The window covariance's white noise against the fitted ``N`` (module docstring)."""
    var_mean = np.diag(win.cov_mean)
    nw = np.sqrt(var_mean * win.n / rate_hz)
    nf = np.array([a.terms.white for a in axes])
    nf_sd = np.array([a.std[1] for a in axes])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = nw / nf
        rel_n = np.where(nf > 0, nf_sd / nf, np.nan)
    m = n_batches - n_batches % 2
    if win.inflation > 1.0 and m // 2 >= 3:
        rel_w2 = np.sqrt(richardson_var(m) / (3 * n_pool))  # pooled over K = 3·W ratios
    else:
        rel_w2 = np.sqrt(2.0 / max(win.n - 1, 1))
    ratio_sd = np.sqrt((rel_w2 / 2.0) ** 2 + np.nan_to_num(rel_n) ** 2)
    own = batch_ratio(x, n_batches)
    r_b = own[0] if own is not None else np.full(3, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        own_ratio = np.sqrt(x.var(axis=0, ddof=1) * r_b / rate_hz) / nf
    own_sd = np.sqrt((np.sqrt(2.0 / (n_batches - 2)) / 2.0) ** 2 + np.nan_to_num(rel_n) ** 2)
    tb = (win.n // n_batches) / rate_hz
    with np.errstate(divide="ignore", invalid="ignore"):
        model = np.array([float(a.fitted_adev(np.array([tb]))[0]) * np.sqrt(tb) / a.terms.white
                          if a.terms.white > 0 else np.nan for a in axes])
    return WindowCheck(nw, nf, ratio, ratio_sd, own_ratio, own_sd, model, float(win.inflation),
                       float(tb))


def characterise(rec: Recording, options: WindowOptions | None = None, *,
                 stretch: str = "auto", sensor: str = "accelerometer", n_boot: int = 100,
                 rng: np.random.Generator | None = None,
                 terms: tuple[str, ...] | None = None) -> RecordingNoise:
    """ADEV, noise terms and the window check of one recording's static stretch.

    Parameters
    ----------
    rec : Recording
        ``raw`` holds the triad's samples (for a gyroscope or magnetometer, its dataset).
    options : WindowOptions, optional
        How static windows are found (as for ``fit``).
    stretch : {'auto', 'whole'}
    sensor : str
        Recorded in the result.
    n_boot : int
        Bootstrap replicates per axis.
    rng : numpy.random.Generator, optional
        The bootstrap's draws (default seed 0).
    terms : tuple of str, optional
        The model terms fitted (:data:`calibfit.core.noise_model.TERMS`; default
        all but the ramp).

    Returns
    -------
    RecordingNoise
    """
    opts = options or WindowOptions()
    gen = rng if rng is not None else np.random.default_rng(0)
    win, n_pool, how = static_stretch(rec, opts, stretch)
    x = rec.raw[win.start:win.stop]
    axes = tuple(analyse_axis(x[:, j], rec.sample_rate_hz, n_boot, gen, terms)
                 for j in range(3))
    check = _check(win, x, axes, n_pool, opts.n_batches, rec.sample_rate_hz)
    return RecordingNoise(rec.name, rec.source, sensor, rec.raw_units, rec.sample_rate_hz, how,
                          win, axes, check)
