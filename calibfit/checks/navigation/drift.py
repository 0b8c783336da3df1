"""The drift check: velocity and position error of a held-out recording, before and after.

Each stretch of the recording (the whole of it, or each static window) is
navigated with the calibration under test (and with nominal coefficients,
when given) and compared with the true velocity and position, or with rest.
The noise alone would give the drift of :func:`~calibfit.checks.navigation.chain.noise_drift_sigma`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.checks.navigation.attitude import attitude_from_specific_force
from calibfit.checks.navigation.chain import NavigationSolution, navigate, noise_drift_sigma
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.recording import Recording
from calibfit.windows.static import StaticWindow

__all__ = [
    "ATTITUDE_SOURCES",
    "AttitudeSource",
    "DriftPoint",
    "DriftResult",
    "DriftSegment",
    "drift_check",
    "format_drift",
    "read_navigation_truth",
]

#: Where ``validate --attitude`` takes the orientation from.
ATTITUDE_SOURCES = ("dataset", "level", "window")
AttitudeSource = Literal["dataset", "level", "window"]


@dataclass(frozen=True)
class DriftPoint:
    """Velocity and position error a given time after the start of integration.

    Attributes
    ----------
    time_s : float
    velocity_m_s, position_m : ndarray, shape (3,)
        Error against the truth (against rest without truth), NED.
    """

    time_s: float
    velocity_m_s: NDArray[np.float64]
    position_m: NDArray[np.float64]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready row with the horizontal and total magnitudes."""
        v, p = self.velocity_m_s, self.position_m
        return {
            "time_s": self.time_s,
            "velocity_error_m_s": [float(x) for x in v],
            "position_error_m": [float(x) for x in p],
            "speed_error_m_s": float(np.linalg.norm(v)),
            "position_error_norm_m": float(np.linalg.norm(p)),
            "horizontal_position_error_m": float(np.hypot(p[0], p[1])),
        }


@dataclass(frozen=True)
class DriftSegment:
    """Drift over one integrated stretch of a recording.

    Attributes
    ----------
    start, stop : int
        Samples (half-open).
    duration_s : float
    after : tuple of DriftPoint
        With the calibration under test.
    before : tuple of DriftPoint or None
        With the nominal coefficients, when given.
    sigma_a_m_s2 : float
        Per-sample noise per axis, estimated from first differences of ``A``.
    noise_velocity_m_s, noise_position_m : tuple of float
        Expected 1σ per component at each time from that noise alone
        (:func:`noise_drift_sigma`).
    """

    start: int
    stop: int
    duration_s: float
    after: tuple[DriftPoint, ...]
    before: tuple[DriftPoint, ...] | None
    sigma_a_m_s2: float
    noise_velocity_m_s: tuple[float, ...]
    noise_position_m: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "start": self.start,
            "stop": self.stop,
            "duration_s": self.duration_s,
            "after": [p.to_dict() for p in self.after],
            "before": None if self.before is None else [p.to_dict() for p in self.before],
            "sigma_a_m_s2": self.sigma_a_m_s2,
            "noise_velocity_m_s": list(self.noise_velocity_m_s),
            "noise_position_m": list(self.noise_position_m),
        }


@dataclass(frozen=True)
class DriftResult:
    """The drift check of one recording.

    Attributes
    ----------
    recording : str
    attitude : str
        ``'dataset'``, ``'level'`` or ``'window'``.
    truth : bool
        Errors are against ``true_velocity``/``true_position`` (else rest).
    times_s : tuple of float
        Times asked for; those beyond a segment's length are left out of it.
    segments : tuple of DriftSegment
    """

    recording: str
    attitude: str
    truth: bool
    times_s: tuple[float, ...]
    segments: tuple[DriftSegment, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "attitude": self.attitude,
            "truth": self.truth,
            "times_s": list(self.times_s),
            "segments": [s.to_dict() for s in self.segments],
        }


def read_navigation_truth(
    path: str | os.PathLike[str], name: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The optional ``true_velocity`` and ``true_position`` datasets of a recording.

    Parameters
    ----------
    path
        An HDF5 recording file (anything else gives None).
    name
        Recording name.

    Returns
    -------
    (velocity, position) : ndarray, shape (N, 3), NED, or None when absent.
    """
    import h5py  # heavy (~0.2 s): only the optional truth datasets need it

    try:
        fh = h5py.File(path, "r")
    except (OSError, ValueError):
        return None
    with fh:
        g = fh.get(f"recordings/{name}")
        if g is None or "true_velocity" not in g or "true_position" not in g:
            return None
        return np.asarray(g["true_velocity"], dtype=float), np.asarray(g["true_position"],
                                                                        dtype=float)


def _points(
    sol: NavigationSolution, times: Sequence[float],
    truth: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
) -> tuple[DriftPoint, ...]:
    t = sol.time - sol.time[0]
    dv = sol.velocity if truth is None else sol.velocity - truth[0]
    dp = sol.position if truth is None else sol.position - truth[1]
    step = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    out = []
    for tau in times:
        if tau > t[-1] + 1.5 * step + 1e-9:  # a time within 1.5 steps of the end: last sample
            continue
        at = min(tau, float(t[-1]))
        v = np.array([np.interp(at, t, dv[:, k]) for k in range(3)])
        p = np.array([np.interp(at, t, dp[:, k]) for k in range(3)])
        out.append(DriftPoint(float(tau), v, p))
    return tuple(out)


def _segments(rec: Recording, source: str,
              windows: Sequence[StaticWindow]) -> list[tuple[int, int]]:
    if source == "window":
        return [(int(w.start), int(w.stop)) for w in windows]
    return [(0, rec.n_samples)]


def _navigate_segment(
    rec: Recording, attitude: str, accel: NDArray[np.float64], a: int, b: int,
    v0: ArrayLike, p0: ArrayLike,
) -> NavigationSolution:
    if attitude == "dataset":
        C = rec.attitude[a:b]  # type: ignore[index]
    elif attitude == "level":
        C = np.eye(3)
    else:
        C = attitude_from_specific_force(accel.mean(axis=0))
    return navigate(rec.time[a:b], accel, C, rec.g_local, v0=v0, p0=p0)


def _check_inputs(rec: Recording, attitude: str,
                  truth: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
                  windows: Sequence[StaticWindow]) -> None:
    """Refuse a drift check the recording cannot support, before any work."""
    if attitude not in ATTITUDE_SOURCES:
        raise ValueError(f"attitude must be one of {ATTITUDE_SOURCES}, got {attitude!r}")
    src = rec.source or None
    if attitude == "dataset" and rec.attitude is None:
        raise CalibfitError("has no attitude dataset (see --attitude level or window)",
                            file=src, recording=rec.name, field="attitude")
    if attitude == "window" and not windows:
        raise CalibfitError("has no static window to level from", file=src, recording=rec.name)
    if truth is not None and any(np.shape(x) != (rec.n_samples, 3) for x in truth):
        raise CalibfitError(f"must have shape [{rec.n_samples}, 3]", file=src,
                            recording=rec.name, field="true_velocity/true_position")


def _segment(
    rec: Recording, attitude: str, a: int, b: int, times: tuple[float, ...],
    after_a: NDArray[np.float64], before_a: NDArray[np.float64] | None,
    truth: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
) -> DriftSegment:
    """Navigate samples ``a:b`` after (and before) calibration; the errors at ``times``."""
    t = rec.time[a:b]
    tr = None if truth is None else (truth[0][a:b], truth[1][a:b])
    v0 = 0.0 if tr is None else tr[0][0]
    p0 = 0.0 if tr is None else tr[1][0]
    after = _points(_navigate_segment(rec, attitude, after_a[a:b], a, b, v0, p0), times, tr)
    before = None if before_a is None else _points(
        _navigate_segment(rec, attitude, before_a[a:b], a, b, v0, p0), times, tr)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0 / rec.sample_rate_hz
    seg_a = after_a[a:b]
    sigma_a = (float(np.sqrt(np.mean(np.var(np.diff(seg_a, axis=0), axis=0)) / 2))
               if seg_a.shape[0] > 2 else float("nan"))
    kept = [p.time_s for p in after]
    sv, sp = noise_drift_sigma(sigma_a, dt, kept)
    return DriftSegment(
        start=a, stop=b, duration_s=float(t[-1] - t[0]), after=after, before=before,
        sigma_a_m_s2=sigma_a, noise_velocity_m_s=tuple(float(x) for x in sv),
        noise_position_m=tuple(float(x) for x in sp),
    )


def drift_check(
    cal: Calibration,
    rec: Recording,
    *,
    attitude: AttitudeSource = "dataset",
    times: Sequence[float] = (10.0, 60.0),
    nominal: Calibration | None = None,
    truth: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    windows: Sequence[StaticWindow] = (),
) -> DriftResult:
    """Velocity and position drift of a held-out recording, after (and before) calibration.

    Parameters
    ----------
    cal : Calibration
        The calibration under test.
    rec : Recording
    attitude : {'dataset', 'level', 'window'}
        ``'dataset'``: the recording's ``attitude`` [N, 3, 3] (the whole
        recording is integrated); ``'level'``: ``C = I`` throughout (a soak
        lying level, z down); ``'window'``: each static window is integrated
        on its own, its attitude levelled from its own mean calibrated
        specific force (roll, pitch; yaw 0). Self-levelling absorbs the
        horizontal part of any bias (as an INS alignment does), so only
        ``|A| − g`` and noise remain.
    times : sequence of float
        Seconds after the start of each segment. A time beyond the segment's
        end is left out, except within 1.5 sample steps of it (a 60 s
        recording at 200 Hz ends at 59.995 s): then the last sample is used.
    nominal : Calibration, optional
        "Before": e.g. datasheet coefficients.
    truth : (velocity, position), optional
        True NED velocity and position [N, 3]; errors are against them and
        integration starts from their first values. Without truth the
        sensor is taken to be at rest.
    windows : sequence of StaticWindow
        The recording's static windows (for ``'window'``).

    Returns
    -------
    DriftResult

    Raises
    ------
    CalibfitError
        ``'dataset'`` without an ``attitude`` dataset; ``'window'`` without
        static windows; truth of the wrong shape.
    """
    _check_inputs(rec, attitude, truth, windows)
    times = tuple(sorted(float(t) for t in times))
    after_a = cal.correct(rec.raw, rec.temperature, context=rec.label)
    before_a = None if nominal is None else nominal.correct(rec.raw, rec.temperature,
                                                            context=rec.label)
    segs = tuple(_segment(rec, attitude, a, b, times, after_a, before_a, truth)
                 for a, b in _segments(rec, attitude, windows))
    return DriftResult(recording=rec.name, attitude=attitude, truth=truth is not None,
                       times_s=times, segments=segs)


def format_drift(result: DriftResult) -> str:
    """A readable table of a drift check.

    Parameters
    ----------
    result : DriftResult

    Returns
    -------
    str
    """
    against = "truth" if result.truth else "rest"
    lines = [f"drift of {result.recording} (attitude: {result.attitude}, error against {against})",
             f"{'segment':<16} {'t s':>7} {'|v| after m/s':>14} {'|p| after m':>12} "
             f"{'|v| before':>11} {'|p| before':>11} {'noise 1σ v, p':>18}"]
    for s in result.segments:
        before = s.before or ()
        for k, p in enumerate(s.after):
            b = before[k] if k < len(before) else None
            bv = f"{np.linalg.norm(b.velocity_m_s):.4g}" if b else "-"
            bp = f"{np.linalg.norm(b.position_m):.4g}" if b else "-"
            lines.append(
                f"{f'[{s.start}:{s.stop}]':<16} {p.time_s:>7.1f} "
                f"{np.linalg.norm(p.velocity_m_s):>14.4g} {np.linalg.norm(p.position_m):>12.4g} "
                f"{bv:>11} {bp:>11} "
                f"{f'{s.noise_velocity_m_s[k]:.2g}, {s.noise_position_m[k]:.2g}':>18}")
        if not s.after:
            lines.append(f"{f'[{s.start}:{s.stop}]':<16} shorter ({s.duration_s:.1f} s) than "
                         "every asked time")
    return "\n".join(lines)
