"""The seed's navigation chain: NED rotation, gravity removal, trapezoidal integration, drift.

Conventions (the seed page's, and the ``attitude`` dataset's):

- The orientation matrix ``C`` takes North-East-Down vectors into the
  platform frame: ``A = C·f_NED``, hence ``f_NED = Cᵀ·A``.
- Yaw ψ, pitch θ, roll φ are the aerospace 3-2-1 sequence:
  ``C = Rx(φ)·Ry(θ)·Rz(ψ)`` with the frame (passive) rotations
  ``Rz(ψ) = [[cψ, sψ, 0], [−sψ, cψ, 0], [0, 0, 1]]`` and so on; equivalently
  ``Cᵀ = Rz(ψ)·Ry(θ)·Rx(φ)`` with active rotations (body to NED).
- Quaternions are scalar first ``[w, x, y, z]``, Hamilton product, and rotate
  body (platform) vectors into NED: ``v_NED = q ⊗ v_body ⊗ q*``. So the
  quaternion's rotation matrix ``R(q)`` is ``Cᵀ`` and ``C = R(q)ᵀ``.
  ``q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)`` for the 3-2-1 angles.
- At rest, level, z down: ``A = C·[0, 0, −g] = [0, 0, −g]``; the linear
  acceleration is ``a_NED = f_NED + [0, 0, g]``.
- Integration is the seed's trapezoidal rule with the real time steps,
  ``V_t = V_{t−1} + Δt_t·(A_t + A_{t−1})/2``, ``P_t = P_{t−1} + Δt_t·(V_t + V_{t−1})/2``,
  ``Δt_t = t_t − t_{t−1}``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.recording import Recording

__all__ = [
    "ATTITUDE_SOURCES",
    "DriftPoint",
    "DriftResult",
    "DriftSegment",
    "NavigationSolution",
    "attitude_from_specific_force",
    "dcm_from_quaternion",
    "dcm_from_ypr",
    "drift_check",
    "format_drift",
    "integrate_trapezoid",
    "navigate",
    "noise_drift_sigma",
    "orientation_matrix",
    "quaternion_from_dcm",
    "read_navigation_truth",
    "remove_gravity",
    "to_ned",
    "ypr_from_dcm",
]

#: Where ``validate --attitude`` takes the orientation from.
ATTITUDE_SOURCES = ("dataset", "level", "window")
AttitudeSource = Literal["dataset", "level", "window"]


# ---------------------------------------------------------------- orientation
def dcm_from_ypr(
    yaw: ArrayLike, pitch: ArrayLike, roll: ArrayLike, *, degrees: bool = False
) -> NDArray[np.float64]:
    """Orientation matrix ``C`` (NED → platform) of 3-2-1 yaw, pitch, roll.

    Parameters
    ----------
    yaw, pitch, roll : array_like
        Broadcast against each other.
    degrees : bool
        Angles in degrees instead of radians.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    y, p, r = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (yaw, pitch, roll)))
    if degrees:
        y, p, r = np.deg2rad(y), np.deg2rad(p), np.deg2rad(r)
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    C = np.empty((*y.shape, 3, 3))
    C[..., 0, 0] = cp * cy
    C[..., 0, 1] = cp * sy
    C[..., 0, 2] = -sp
    C[..., 1, 0] = sr * sp * cy - cr * sy
    C[..., 1, 1] = sr * sp * sy + cr * cy
    C[..., 1, 2] = sr * cp
    C[..., 2, 0] = cr * sp * cy + sr * sy
    C[..., 2, 1] = cr * sp * sy - sr * cy
    C[..., 2, 2] = cr * cp
    return C


def ypr_from_dcm(C: ArrayLike, *, degrees: bool = False) -> NDArray[np.float64]:
    """Yaw, pitch, roll of an orientation matrix (inverse of :func:`dcm_from_ypr`).

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)
    degrees : bool

    Returns
    -------
    ndarray, shape (..., 3)
        ``[yaw, pitch, roll]``; pitch in [−90°, 90°].
    """
    C = np.asarray(C, dtype=float)
    yaw = np.arctan2(C[..., 0, 1], C[..., 0, 0])
    pitch = -np.arcsin(np.clip(C[..., 0, 2], -1.0, 1.0))
    roll = np.arctan2(C[..., 1, 2], C[..., 2, 2])
    out = np.stack([yaw, pitch, roll], axis=-1)
    return np.rad2deg(out) if degrees else out


def dcm_from_quaternion(q: ArrayLike) -> NDArray[np.float64]:
    """Orientation matrix ``C`` (NED → platform) of a body-to-NED quaternion.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Scalar first ``[w, x, y, z]``, Hamilton, rotating platform vectors
        into NED; normalised here (must not be zero).

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``C = R(q)ᵀ``.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternions must have 4 components, got shape {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0) or not np.all(np.isfinite(norm)):
        raise ValueError("quaternions must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    R = np.empty((*w.shape, 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return np.swapaxes(R, -1, -2)


def quaternion_from_dcm(C: ArrayLike) -> NDArray[np.float64]:
    """Body-to-NED quaternion ``[w, x, y, z]`` (w ≥ 0) of an orientation matrix.

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    R = np.swapaxes(np.asarray(C, dtype=float), -1, -2)
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    for k, r in enumerate(m):  # Shepperd's method, the largest pivot
        tr = np.trace(r)
        i = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
        if i == 0:
            s = 2 * math.sqrt(1 + tr)
            q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif i == 1:
            s = 2 * math.sqrt(1 + r[0, 0] - r[1, 1] - r[2, 2])
            q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif i == 2:
            s = 2 * math.sqrt(1 + r[1, 1] - r[0, 0] - r[2, 2])
            q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
        else:
            s = 2 * math.sqrt(1 + r[2, 2] - r[0, 0] - r[1, 1])
            q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
        out[k] = np.sign(q[0] or 1.0) * np.asarray(q)
    return out.reshape(*R.shape[:-2], 4)


def orientation_matrix(
    attitude: ArrayLike, kind: Literal["dcm", "quaternion", "ypr"] = "dcm", *,
    degrees: bool = False,
) -> NDArray[np.float64]:
    """Orientation matrices ``C`` from any of the three representations.

    Parameters
    ----------
    attitude : array_like
        ``(..., 3, 3)`` for ``'dcm'``, ``(..., 4)`` for ``'quaternion'``,
        ``(..., 3)`` ``[yaw, pitch, roll]`` for ``'ypr'``.
    kind : {'dcm', 'quaternion', 'ypr'}
    degrees : bool
        For ``'ypr'``: angles in degrees.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    a = np.asarray(attitude, dtype=float)
    if kind == "dcm":
        if a.shape[-2:] != (3, 3):
            raise ValueError(f"a DCM must have shape (..., 3, 3), got {a.shape}")
        return a
    if kind == "quaternion":
        return dcm_from_quaternion(a)
    if kind == "ypr":
        if a.shape[-1] != 3:
            raise ValueError(f"yaw-pitch-roll must have shape (..., 3), got {a.shape}")
        return dcm_from_ypr(a[..., 0], a[..., 1], a[..., 2], degrees=degrees)
    raise ValueError(f"kind must be 'dcm', 'quaternion' or 'ypr', got {kind!r}")


def attitude_from_specific_force(f: ArrayLike) -> NDArray[np.float64]:
    """Levelling: the orientation whose gravity reaction points along ``f``, yaw 0.

    At rest ``A = C·[0, 0, −g] = g·[sin θ, −sin φ·cos θ, −cos φ·cos θ]``, so
    ``θ = atan2(A_x, √(A_y² + A_z²))`` and ``φ = atan2(−A_y, −A_z)``. Yaw is
    unobservable from gravity and set to 0.

    Parameters
    ----------
    f : array_like, shape (..., 3)
        Mean specific force at rest, platform frame.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    f = np.asarray(f, dtype=float)
    pitch = np.arctan2(f[..., 0], np.hypot(f[..., 1], f[..., 2]))
    roll = np.arctan2(-f[..., 1], -f[..., 2])
    return dcm_from_ypr(np.zeros_like(pitch), pitch, roll)


# ------------------------------------------------------------- the chain itself
def to_ned(accel: ArrayLike, C: ArrayLike) -> NDArray[np.float64]:
    """``f_NED = Cᵀ·A`` for every sample.

    Parameters
    ----------
    accel : array_like, shape (N, 3)
        Calibrated specific force, platform frame, m/s².
    C : array_like, shape (N, 3, 3) or (3, 3)
        Orientation matrices (NED → platform).

    Returns
    -------
    ndarray, shape (N, 3)
    """
    A = np.asarray(accel, dtype=float)
    C = np.asarray(C, dtype=float)
    return np.einsum("...ji,...j->...i", C, A)


def remove_gravity(f_ned: ArrayLike, g: float) -> NDArray[np.float64]:
    """Linear acceleration ``a_NED = f_NED + [0, 0, g]`` (gravity points down, +z).

    Parameters
    ----------
    f_ned : array_like, shape (N, 3)
    g : float
        Local gravity, m/s².

    Returns
    -------
    ndarray, shape (N, 3)
    """
    return np.asarray(f_ned, dtype=float) + np.array([0.0, 0.0, float(g)])


def integrate_trapezoid(
    time: ArrayLike, accel: ArrayLike, v0: ArrayLike = 0.0, p0: ArrayLike = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Velocity and position by the seed's trapezoidal rule with the real time steps.

    ``V_t = V_{t−1} + Δt_t·(A_t + A_{t−1})/2`` and
    ``P_t = P_{t−1} + Δt_t·(V_t + V_{t−1})/2`` with ``Δt_t = t_t − t_{t−1}``.

    Parameters
    ----------
    time : array_like, shape (N,)
        Seconds, strictly increasing (gaps are integrated across).
    accel : array_like, shape (N, 3)
        Linear acceleration, NED, m/s².
    v0, p0 : array_like of 3 or float
        Velocity and position at ``time[0]``.

    Returns
    -------
    velocity, position : ndarray, shape (N, 3)
    """
    t = np.asarray(time, dtype=float)
    a = np.asarray(accel, dtype=float)
    if a.ndim != 2 or a.shape[0] != t.shape[0]:
        raise ValueError(f"accel must have shape ({t.shape[0]}, k), got {a.shape}")
    dt = np.diff(t)[:, None]
    v = np.empty_like(a)
    v[0] = v0
    v[1:] = v[0] + np.cumsum(dt * (a[1:] + a[:-1]) / 2, axis=0)
    p = np.empty_like(a)
    p[0] = p0
    p[1:] = p[0] + np.cumsum(dt * (v[1:] + v[:-1]) / 2, axis=0)
    return v, p


@dataclass(frozen=True)
class NavigationSolution:
    """The navigation chain's output on one stretch of samples.

    Attributes
    ----------
    time : ndarray, shape (N,)
    f_ned, a_ned, velocity, position : ndarray, shape (N, 3)
        Specific force and linear acceleration in NED (m/s²), velocity (m/s)
        and position (m).
    """

    time: NDArray[np.float64]
    f_ned: NDArray[np.float64]
    a_ned: NDArray[np.float64]
    velocity: NDArray[np.float64]
    position: NDArray[np.float64]


def navigate(
    time: ArrayLike, accel: ArrayLike, attitude: ArrayLike, g: float, *,
    v0: ArrayLike = 0.0, p0: ArrayLike = 0.0,
) -> NavigationSolution:
    """Rotate into NED, remove gravity, integrate twice (the seed's chain).

    Parameters
    ----------
    time : array_like, shape (N,)
    accel : array_like, shape (N, 3)
        Calibrated specific force, platform frame, m/s².
    attitude : array_like, shape (N, 3, 3) or (3, 3)
        Orientation matrices ``C`` (use :func:`orientation_matrix` for
        quaternions or angles).
    g : float
        Local gravity, m/s².
    v0, p0 : array_like of 3 or float
        Initial velocity and position, NED.

    Returns
    -------
    NavigationSolution
    """
    f = to_ned(accel, attitude)
    a = remove_gravity(f, g)
    v, p = integrate_trapezoid(time, a, v0, p0)
    return NavigationSolution(np.asarray(time, dtype=float), f, a, v, p)


def noise_drift_sigma(
    sigma_a: float, dt: float, t: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """1σ drift of each velocity and position component from white noise alone.

    White noise of standard deviation ``σ_a`` per sample, integrated with
    step ``Δt``: ``σ_v(t) = σ_a·√(t·Δt)`` (velocity random walk) and
    ``σ_p(t) = σ_a·√(Δt)·t^{3/2}/√3``.

    Parameters
    ----------
    sigma_a : float
        Per-sample noise of one component, m/s².
    dt : float
        Sample step, s.
    t : array_like
        Times since the start of integration, s.

    Returns
    -------
    sigma_v, sigma_p : ndarray
    """
    t = np.asarray(t, dtype=float)
    return sigma_a * np.sqrt(t * dt), sigma_a * np.sqrt(dt) * t**1.5 / math.sqrt(3.0)


# ------------------------------------------------------------------ drift check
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
    import h5py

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


def _segments(rec: Recording, source: str, windows: Sequence[Any]) -> list[tuple[int, int]]:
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


def drift_check(
    cal: Calibration,
    rec: Recording,
    *,
    attitude: AttitudeSource = "dataset",
    times: Sequence[float] = (10.0, 60.0),
    nominal: Calibration | None = None,
    truth: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    windows: Sequence[Any] = (),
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
    times = tuple(sorted(float(t) for t in times))
    after_a = cal.correct(rec.raw, rec.temperature, context=rec.label)
    before_a = None if nominal is None else nominal.correct(rec.raw, rec.temperature,
                                                            context=rec.label)
    segs = []
    for a, b in _segments(rec, attitude, windows):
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
        segs.append(DriftSegment(
            start=a, stop=b, duration_s=float(t[-1] - t[0]), after=after, before=before,
            sigma_a_m_s2=sigma_a, noise_velocity_m_s=tuple(float(x) for x in sv),
            noise_position_m=tuple(float(x) for x in sp),
        ))
    return DriftResult(recording=rec.name, attitude=attitude, truth=truth is not None,
                       times_s=times, segments=tuple(segs))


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
