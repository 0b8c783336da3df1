"""The static windows of a recording: from its labels or detected, one reduction over its chunks.

:func:`source_windows` is the one body: a recording in memory is a source of
one chunk, a long HDF5 recording a source of many
(:mod:`calibfit.io.chunks`), and both give the same windows. The other
functions are its in-memory forms.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import replace

from calibfit.core.errors import CalibfitWarning
from calibfit.core.options import WindowOptions
from calibfit.core.recording import Recording
from calibfit.io.chunks import MemorySource, RecordingSource
from calibfit.windows.detect import SweepScore, detected_summaries
from calibfit.windows.pieces import labelled_summaries
from calibfit.windows.static import (
    ResolutionSteps,
    StaticWindow,
    build_windows,
    split_at_gaps,
    window_stats,
)
from calibfit.windows.summary import trimmed

__all__ = [
    "collect_windows",
    "find_windows",
    "source_windows",
    "windows_from_labels",
    "windows_from_ranges",
]


def source_windows(
    source: RecordingSource,
    options: WindowOptions | None = None,
    *,
    score: SweepScore | None = None,
    buffer_samples: int | None = None,
    progress: bool = False,
    drop_saturated: bool = True,
) -> tuple[StaticWindow, ...]:
    """The static windows of one recording; windows holding a saturated sample dropped.

    From ``pose`` labels when present (each contiguous run of one label,
    split at time gaps, trimmed), else (or with ``options.detect``) detected
    (:mod:`calibfit.windows.detect`). A window that holds any saturated
    sample is dropped whole, with a warning, after the recording's pooled
    inflation is estimated: dropping only the clipped samples would leave a
    truncated, biased mean on that axis.

    Parameters
    ----------
    source : RecordingSource
    options : WindowOptions, optional
    score : SweepScore, optional
        For ``detector={'threshold': 'sweep'}`` (:func:`calibfit.fit.sweep.tumble_score`).
    buffer_samples : int, optional
        Longest piece held in memory (:class:`calibfit.windows.pieces.Pieces`).
    progress : bool
        A progress bar over the labelled pass (chunked sources, on a terminal).
    drop_saturated : bool
        False keeps the saturated windows (and does not warn).

    Returns
    -------
    tuple of StaticWindow
        In time order.

    Raises
    ------
    RecordingError
        The recording breaks a rule of the contract (found while reading it),
        or an axis never moves.
    """
    opts = options or WindowOptions()
    hdr = source.header
    use_detect = opts.detect if opts.detect is not None else not hdr.has_pose
    if use_detect:
        summaries, n_sat = detected_summaries(source, opts, score=score,
                                              buffer_samples=buffer_samples)
    else:
        summaries, n_sat = labelled_summaries(source, opts, buffer_samples=buffer_samples,
                                              progress=progress)
    found = build_windows(summaries, hdr, opts.n_batches, ResolutionSteps(source),
                          opts.noise_pooling)
    if not drop_saturated or not n_sat:
        return found
    kept = tuple(w for w, s in zip(found, summaries, strict=True) if not s.saturated)
    warnings.warn(
        f"{hdr.label}: {n_sat} saturated sample(s); {len(found) - len(kept)} static window(s) "
        "holding them dropped from the fit", CalibfitWarning, stacklevel=2)
    return kept


def collect_windows(
    recordings: Sequence[Recording],
    options: WindowOptions | None = None,
    *,
    score: SweepScore | None = None,
) -> tuple[StaticWindow, ...]:
    """Static windows of every recording (:func:`source_windows` of each, in memory).

    Parameters
    ----------
    recordings : sequence of Recording
    options : WindowOptions, optional
    score : SweepScore, optional

    Returns
    -------
    tuple of StaticWindow
    """
    out: list[StaticWindow] = []
    for rec in recordings:
        out.extend(source_windows(MemorySource(rec), options, score=score))
    return tuple(out)


def find_windows(
    rec: Recording,
    options: WindowOptions | None = None,
    *,
    score: SweepScore | None = None,
) -> tuple[StaticWindow, ...]:
    """Static windows of ``rec``: from labels when present, else detected; saturated kept.

    Parameters
    ----------
    rec : Recording
    options : WindowOptions, optional
        ``detect=True`` forces detection even with labels.
    score : SweepScore, optional

    Returns
    -------
    tuple of StaticWindow
    """
    return source_windows(MemorySource(rec), options, score=score, drop_saturated=False)


def windows_from_labels(
    rec: Recording, options: WindowOptions | None = None
) -> tuple[StaticWindow, ...]:
    """Static windows from the ``pose`` labels: each contiguous run, trimmed; saturated kept.

    A run is also split where ``time`` has a gap; pieces shorter than
    ``min_duration_s`` after trimming are dropped.

    Parameters
    ----------
    rec : Recording
        Must have ``pose``.
    options : WindowOptions, optional

    Returns
    -------
    tuple of StaticWindow
    """
    opts = options or WindowOptions()
    if rec.pose is None:
        raise ValueError("recording has no pose labels")
    return source_windows(MemorySource(rec), replace(opts, detect=False), drop_saturated=False)


def windows_from_ranges(
    rec: Recording,
    ranges: Sequence[tuple[int, int]],
    options: WindowOptions | None = None,
) -> tuple[StaticWindow, ...]:
    """Static windows (label −1) from given sample ranges: split at gaps, trimmed.

    Parameters
    ----------
    rec : Recording
    ranges : sequence of (start, stop)
        Half-open sample ranges, before trimming.
    options : WindowOptions, optional

    Returns
    -------
    tuple of StaticWindow
    """
    opts = options or WindowOptions()
    kept = []
    for a, b in ranges:
        for a2, b2 in split_at_gaps(rec.time, a, b, rec.sample_rate_hz):
            span = trimmed(rec.time[a2:b2], opts.trim_s, opts.min_duration_s)
            if span is not None:
                kept.append((-1, a2 + span[0], a2 + span[1]))
    return window_stats(rec, kept, opts)
