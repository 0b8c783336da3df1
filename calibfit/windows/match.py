"""How well detected static windows agree with labelled ones."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import CalibfitError
from calibfit.core.recording import Recording
from calibfit.windows.static import label_runs

__all__ = ["WindowMatch", "labelled_ranges", "match_windows"]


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
    if rec.pose is None:
        raise CalibfitError("has no pose labels to compare with", file=rec.source or None,
                            recording=rec.name, field="detector.pose")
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
