"""Overlapping Allan deviation of a static stretch, with confidence intervals (allantools).

The samples of one axis are the "frequency" data of the time-and-frequency
literature (the sensor's output, not its integral). The overlapping ADEV is
computed by :func:`allantools.oadev` at octave-spaced averaging times
``τ = m/f_s``, ``m = 1, 2, 4, …`` up to a quarter of the stretch (beyond
that fewer than about three independent differences remain). The
equivalent degrees of freedom of each point come from Greenhall's
algorithm (:func:`allantools.edf_greenhall`, overlapping ADEV, ``d = 2``)
for the power-law noise that dominates at that τ (``α = 2`` quantisation,
``0`` white, ``−1`` bias instability, ``−2`` rate random walk and ramp);
the interval is the χ² one of :func:`allantools.confidence_interval`, at
68.3 % (one standard deviation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["ALPHA", "AllanCurve", "confidence", "octave_m", "overlapping_adev"]

#: Power-law exponent α (frequency noise ∝ f^α) of each model term, in TERMS order.
ALPHA = (2, 0, -1, -2, -2)
#: Longest averaging time, as a fraction of the stretch's length.
MAX_FRACTION = 0.25


@dataclass(frozen=True)
class AllanCurve:
    """The overlapping ADEV of one axis with its confidence interval.

    Attributes
    ----------
    tau : ndarray, shape (m,)
        Averaging times, s.
    adev : ndarray, shape (m,)
        Overlapping Allan deviation, raw units.
    edf : ndarray, shape (m,)
        Equivalent degrees of freedom of each ``adev²``.
    lo, hi : ndarray, shape (m,)
        68.3 % confidence interval of ``adev``.
    alpha : ndarray of int, shape (m,)
        The power-law exponent the ``edf`` assumed.
    n_samples : int
    rate_hz : float
    """

    tau: NDArray[np.float64]
    adev: NDArray[np.float64]
    edf: NDArray[np.float64]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    alpha: NDArray[np.int64]
    n_samples: int
    rate_hz: float


def octave_m(n: int) -> NDArray[np.int64]:
    """Averaging factors ``1, 2, 4, …`` up to ``MAX_FRACTION·n`` samples."""
    top = max(1, int(np.floor(np.log2(max(1.0, MAX_FRACTION * n)))))
    return (2 ** np.arange(top + 1)).astype(np.int64)


def overlapping_adev(x: NDArray[np.float64], rate_hz: float,
                     m: NDArray[np.int64] | None = None) -> tuple[NDArray[np.float64],
                                                                NDArray[np.float64]]:
    """Overlapping ADEV of one axis at ``τ = m/f_s``.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Samples, raw units, uniformly spaced.
    rate_hz : float
    m : ndarray of int, optional
        Averaging factors (default :func:`octave_m`).

    Returns
    -------
    tau, adev : ndarray
    """
    import allantools  # heavy: only when noise is characterised

    mm = octave_m(x.size) if m is None else m
    tau = mm / float(rate_hz)
    t, dev, _, _ = allantools.oadev(np.asarray(x, dtype=float), rate=float(rate_hz),
                                    data_type="freq", taus=tau)
    if t.size != tau.size:  # allantools drops τ it cannot compute; the callers' m never are
        raise ValueError(f"allantools computed {t.size} of {tau.size} averaging times")
    return tau, dev


def confidence(tau: NDArray[np.float64], adev: NDArray[np.float64], n_samples: int,
               rate_hz: float, alpha: NDArray[np.int64]) -> AllanCurve:
    """The curve with Greenhall's edf and the χ² interval for the given noise types.

    Parameters
    ----------
    tau, adev : ndarray, shape (m,)
    n_samples : int
    rate_hz : float
    alpha : ndarray of int, shape (m,)
        Dominant power-law noise at each τ.

    Returns
    -------
    AllanCurve
    """
    import allantools  # heavy: only when noise is characterised

    m = np.rint(tau * rate_hz).astype(int)
    edf = np.array([allantools.edf_greenhall(alpha=int(a), d=2, m=int(mi), N=n_samples + 1,
                                             overlapping=True, modified=False)
                    for a, mi in zip(alpha, m, strict=True)], dtype=float)
    lo = np.empty_like(adev)
    hi = np.empty_like(adev)
    for i, (dv, e) in enumerate(zip(adev, edf, strict=True)):
        lo[i], hi[i] = allantools.confidence_interval(dv, e, ci=0.6826894921370859)
    return AllanCurve(tau, adev, edf, lo, hi, np.asarray(alpha, dtype=np.int64),
                      int(n_samples), float(rate_hz))
