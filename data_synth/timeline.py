"""The motion of a tumble: static holds and the moves between them.

A :class:`Timeline` is a list of segments on the sample grid. A hold keeps
the specific force constant (``g·u`` plus an optional bump offset). A move
turns the up-direction ``u`` from one hold to the next about the shortest
axis with a minimum-jerk angle profile (zero rate and angular acceleration
at both ends) and adds hand or rig shaking: a few sinusoids of 1.5–6 Hz
under a ``sin²`` envelope, so the linear acceleration starts and ends at
zero. :meth:`Timeline.specific_force` evaluates any sample range on its own,
so long recordings can be rendered chunk by chunk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from data_synth.schedules import rotate, rotation_to

__all__ = ["Timeline", "TimelineBuilder"]

_N_SHAKE = 3  # sinusoids per move
_SHAKE_HZ = (1.5, 6.0)


@dataclass(frozen=True)
class Timeline:
    """Segments of constant or moving specific force on the sample grid.

    Attributes
    ----------
    rate_hz : float
    g : float
        Local gravity, m/s².
    start, length : ndarray of int, shape (K,)
        First sample and number of samples of each segment.
    label : ndarray of int, shape (K,)
        Pose label of a hold, −1 for a move.
    u0, axis : ndarray, shape (K, 3)
        Up-direction at the segment's start; rotation axis of a move.
    angle : ndarray, shape (K,)
        Total rotation of a move (0 for a hold), radians.
    offset : ndarray, shape (K, 3)
        Constant extra specific force, m/s² (a bumped hold).
    shake_amp : ndarray, shape (K, 3, 3)
        Amplitude (m/s²) of each shaking sinusoid per axis.
    shake_hz, shake_phase : ndarray, shape (K, 3)
    """

    rate_hz: float
    g: float
    start: NDArray[np.int64]
    length: NDArray[np.int64]
    label: NDArray[np.int64]
    u0: NDArray[np.float64]
    axis: NDArray[np.float64]
    angle: NDArray[np.float64]
    offset: NDArray[np.float64]
    shake_amp: NDArray[np.float64]
    shake_hz: NDArray[np.float64]
    shake_phase: NDArray[np.float64]

    @property
    def n_samples(self) -> int:
        """Total number of samples."""
        return int(self.start[-1] + self.length[-1]) if self.start.size else 0

    def specific_force(
        self, k0: int = 0, k1: int | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """True specific force and pose label of samples ``k0 … k1 − 1``.

        Parameters
        ----------
        k0, k1 : int
            Sample range (``k1`` None: to the end).

        Returns
        -------
        f : ndarray, shape (n, 3)
            Specific force in the platform frame, m/s².
        label : ndarray of int, shape (n,)
        """
        k1 = self.n_samples if k1 is None else k1
        k = np.arange(k0, k1)
        s = np.searchsorted(self.start, k, side="right") - 1
        tau = (k - self.start[s]) / self.length[s]
        prof = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)  # minimum jerk
        u = rotate(self.u0[s], self.axis[s] * (self.angle[s] * prof)[:, None])
        f = self.g * u + self.offset[s]
        moving = self.label[s] < 0
        if np.any(moving):
            km, sm, tm = k[moving], s[moving], tau[moving]
            t = km / self.rate_hz
            phase = 2 * np.pi * self.shake_hz[sm] * t[:, None] + self.shake_phase[sm]
            shake = np.einsum("nc,ncj->nj", np.sin(phase), self.shake_amp[sm])
            f[moving] += (np.sin(np.pi * tm) ** 2)[:, None] * shake
        return f, np.maximum(self.label[s], -1)


class TimelineBuilder:
    """Build a :class:`Timeline` hold by hold.

    Parameters
    ----------
    rate_hz : float
    g : float
        Local gravity, m/s².
    rng : numpy.random.Generator
        Draws move durations and shaking.
    transition_s : float
        Mean move duration; each move lasts ``U(2/3, 4/3)`` times it.
    shake_ms2 : float
        Typical amplitude of the linear acceleration while moving, m/s².
    """

    def __init__(
        self,
        rate_hz: float,
        g: float,
        rng: np.random.Generator,
        transition_s: float = 1.5,
        shake_ms2: float = 0.5,
    ) -> None:
        self.rate_hz, self.g, self.rng = float(rate_hz), float(g), rng
        self.transition_s, self.shake_ms2 = float(transition_s), float(shake_ms2)
        self._rows: list[tuple] = []
        self._n = 0
        self._u: NDArray[np.float64] | None = None

    @property
    def n_samples(self) -> int:
        """Samples so far."""
        return self._n

    def _add(self, n, label, u0, axis, angle, offset, amp, hz, phase) -> None:
        if n <= 0:
            return
        self._rows.append((self._n, n, label, u0, axis, angle, offset, amp, hz, phase))
        self._n += n

    def hold(self, u: ArrayLike, seconds: float, label: int, offset: ArrayLike = (0, 0, 0)) -> None:
        """Hold still with up-direction ``u``; moves there first if needed.

        Parameters
        ----------
        u : array_like, shape (3,)
            Unit up-direction in the platform frame.
        seconds : float
        label : int
            Pose label (≥ 0), or −1 for an unlabelled still period.
        offset : array_like, shape (3,)
            Extra constant specific force, m/s² (a bumped hold).
        """
        u = np.asarray(u, dtype=float) / np.linalg.norm(u)
        if self._u is not None and np.linalg.norm(u - self._u) > 1e-12:
            self.move_to(u)
        z3 = np.zeros(3)
        n = round(seconds * self.rate_hz)
        self._add(n, max(int(label), -1), u, z3, 0.0, np.asarray(offset, float),
                  np.zeros((_N_SHAKE, 3)), np.zeros(_N_SHAKE), np.zeros(_N_SHAKE))
        self._u = u

    def move_to(self, u: ArrayLike, seconds: float | None = None) -> None:
        """Turn from the current up-direction to ``u`` while shaking.

        Parameters
        ----------
        u : array_like, shape (3,)
        seconds : float, optional
            Duration; drawn around ``transition_s`` when None.
        """
        u = np.asarray(u, dtype=float) / np.linalg.norm(u)
        if self._u is None:
            self._u = u
            return
        if seconds is None:
            seconds = self.transition_s * self.rng.uniform(2 / 3, 4 / 3)
        axis, angle = rotation_to(self._u, u)
        amp = self.rng.normal(0.0, self.shake_ms2 / np.sqrt(_N_SHAKE), (_N_SHAKE, 3))
        hz = self.rng.uniform(*_SHAKE_HZ, _N_SHAKE)
        phase = self.rng.uniform(0, 2 * np.pi, _N_SHAKE)
        n = max(round(seconds * self.rate_hz), 2)
        self._add(n, -1, self._u, axis, angle, np.zeros(3), amp, hz, phase)
        self._u = u

    def build(self) -> Timeline:
        """The finished :class:`Timeline`."""
        if not self._rows:
            raise ValueError("empty timeline")
        cols = list(zip(*self._rows, strict=True))
        label = np.asarray(cols[2], dtype=np.int64)
        tl = Timeline(
            rate_hz=self.rate_hz,
            g=self.g,
            start=np.asarray(cols[0], dtype=np.int64),
            length=np.asarray(cols[1], dtype=np.int64),
            label=label,
            u0=np.asarray(cols[3], float),
            axis=np.asarray(cols[4], float),
            angle=np.asarray(cols[5], float),
            offset=np.asarray(cols[6], float),
            shake_amp=np.asarray(cols[7], float),
            shake_hz=np.asarray(cols[8], float),
            shake_phase=np.asarray(cols[9], float),
        )
        return tl
