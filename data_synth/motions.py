"""A hand tumble of a whole IMU: holds, and the rotations of a hand between them.

The board is held still in ``n_holds`` orientations and turned by hand from
one to the next. A turn lasts 1–3 s and reaches a few hundred °/s; it is the
composition of two rotations about different axes with minimum-jerk profiles
that overlap in time,

    C(t) = C_i · exp(s₁(t)·a) · exp(s₂(t)·b),   C_i·exp(a)·exp(b) = C_{i+1},

so the rate axis turns during the motion (coning), the way a wrist moves, and
the body rate is known exactly: ``ω = exp(s₂·b)ᵀ·(ṡ₁·a) + ṡ₂·b``.

Outputs (numpy arrays, one time base): the accelerometer's raw output
(gravity's reaction in the body, plus a small linear acceleration during
motions), the gyroscope's raw output through the seed's model with the true
``M``, ``S``, ``B`` (``model.inverse``), white rate noise (angle random walk),
a first-order Gauss–Markov bias (bias instability), the Earth's rate when a
latitude is given, quantisation and clipping at full scale. Sample times run
on the sensor's clock (``clock_ppm`` off nominal) with optional jitter; the
recorded ``time`` is the true time of each sample.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.fit import so3
from calibfit.fit.gyro_earth import EARTH_RATE
from data_synth.imu import ImuTruth, Recorded, draw_imu, write_imu

__all__ = ["HandTumble", "MotionSpec", "draw_gyro_terms", "hand_tumble", "hand_tumble_imu",
           "hold_directions", "write_hand_tumble_imu"]

_DEG_H = np.pi / 180.0 / 3600.0  # 1 °/h in rad/s


@dataclass(frozen=True)
class MotionSpec:
    """How the tumble is done and what the sensors are like.

    Attributes
    ----------
    n_holds : int
        Static orientations (18: faces and edges of a cube).
    hold_s : (float, float)
        Range of hold durations, s; the first hold lasts ``first_hold_s``.
    first_hold_s : float
        The first hold (imu_tk's initial static interval).
    motion_s : (float, float)
        Range of motion durations, s.
    rate_hz : float
        Nominal sample rate.
    clock_ppm : float
        The sensor clock's error: samples come every ``(1 + ppm·1e-6)/rate_hz`` s.
    jitter_s : float
        Standard deviation of each sample time about its clock tick, s.
    arw_deg_rt_h : float
        Angle random walk, °/√h.
    bias_instability_deg_h : float
        Standard deviation of the Gauss–Markov bias, °/h.
    bias_tau_s : float
        Its correlation time, s.
    accel_noise_mg : float
        Accelerometer noise density, mg/√Hz.
    linear_accel : float
        Peak linear acceleration of the hand during a motion, m/s².
    latitude_deg : float or None
        Site latitude: the Earth's rate is in the gyroscope's output.
    g_local : float
        Local gravity, m/s².
    gyro_lsb, accel_lsb : float
        Quantisation step, raw units (0: none).
    gyro_full_scale : float or None
        Gyroscope clipping at ``B_D ± full_scale`` raw units.
    slip_holds : tuple of int
        Holds during which the board slips (turns slowly by ``slip_deg``).
    slip_deg : float
    """

    n_holds: int = 18
    hold_s: tuple[float, float] = (2.0, 4.0)
    first_hold_s: float = 10.0
    motion_s: tuple[float, float] = (1.0, 3.0)
    rate_hz: float = 200.0
    clock_ppm: float = 0.0
    jitter_s: float = 0.0
    arw_deg_rt_h: float = 0.3
    bias_instability_deg_h: float = 5.0
    bias_tau_s: float = 100.0
    accel_noise_mg: float = 0.14
    linear_accel: float = 1.0
    latitude_deg: float | None = None
    g_local: float = 9.80665
    gyro_lsb: float = 1.0
    accel_lsb: float = 1.0
    gyro_full_scale: float | None = None
    slip_holds: tuple[int, ...] = ()
    slip_deg: float = 2.0


@dataclass(frozen=True)
class HandTumble:
    """One simulated hand tumble.

    Attributes
    ----------
    time : ndarray, shape (N,)
        True sample times, s.
    accel_raw, gyro_raw : ndarray, shape (N, 3)
    pose : ndarray, shape (N,)
        Hold index of each sample, −1 while moving.
    rate : ndarray, shape (N, 3)
        True body rate (without the Earth's), rad/s.
    attitude : ndarray, shape (N, 3, 3)
        True body-to-NED rotation.
    holds : ndarray, shape (H, 2)
        Sample ranges (half-open) of the holds.
    rate_bias : ndarray, shape (N, 3)
        The Gauss–Markov rate bias (bias instability) added to each sample, rad/s.
    """

    time: NDArray[np.float64]
    accel_raw: NDArray[np.float64]
    gyro_raw: NDArray[np.float64]
    pose: NDArray[np.int64]
    rate: NDArray[np.float64]
    attitude: NDArray[np.float64]
    holds: NDArray[np.int64]
    rate_bias: NDArray[np.float64]

    def bias_during(self, gyro_terms: NDArray[np.float64]) -> NDArray[np.float64]:
        """The gyroscope's bias ``B`` over this tumble: ``B − S·M⁻¹·mean(rate_bias)``, raw units.

        The unit's own ``B`` is its long-run value; a tumble sees it offset by
        the bias instability's state, which no fit of one tumble can separate.
        """
        M, S, B = model.unpack(gyro_terms[:, 0])
        return B - S * np.linalg.solve(M, self.rate_bias.mean(axis=0))


def hold_directions(n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """Body 'up' directions of ``n`` holds: faces, then edges, then random, shuffled.

    Parameters
    ----------
    n : int
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n, 3), unit vectors
    """
    eye = np.eye(3)
    faces = np.concatenate([eye, -eye])
    edges = [s1 * eye[i] + s2 * eye[j] for i in range(3) for j in range(i + 1, 3)
             for s1 in (1, -1) for s2 in (1, -1)]
    cand = np.concatenate([faces, np.array(edges) / np.sqrt(2.0)])
    if n > len(cand):
        extra = rng.normal(size=(n - len(cand), 3))
        cand = np.concatenate([cand, extra / np.linalg.norm(extra, axis=1, keepdims=True)])
    return cand[rng.permutation(len(cand))[:n]]


def _attitude_for_up(up: NDArray[np.float64], heading: float) -> NDArray[np.float64]:
    """Body-to-NED ``C`` with ``Cᵀ·[0, 0, −1] = up`` and a heading about the vertical."""
    z = -up  # body components of NED down
    a = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = a - (a @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    C = np.stack([x, y, z])  # rows: NED axes in body
    return so3.exp(np.array([0.0, 0.0, heading])) @ C


def _min_jerk(tau: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t = np.clip(tau, 0.0, 1.0)
    s = t**3 * (10 - 15 * t + 6 * t * t)
    ds = 30 * t * t * (1 - t) ** 2
    return s, ds


def _motion(t: NDArray[np.float64], T: float, C0: NDArray[np.float64], C1: NDArray[np.float64],
            rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Attitude and body rate at times ``t`` (0…T) of the turn from ``C0`` to ``C1``."""
    R = C0.T @ C1
    ax = rng.normal(size=3)
    b = np.radians(rng.uniform(15, 45)) * ax / np.linalg.norm(ax)
    a = so3.log(R @ so3.exp(-b))
    # profile 1 on [0, 0.8T], profile 2 on [0.2T, T]
    s1, d1 = _min_jerk(t / (0.8 * T))
    s2, d2 = _min_jerk((t - 0.2 * T) / (0.8 * T))
    d1, d2 = d1 / (0.8 * T), d2 / (0.8 * T)
    Eb = so3.exp(s2[:, None] * b)
    rate = np.einsum("kji,j->ki", Eb, a) * d1[:, None] + d2[:, None] * b
    att = C0 @ so3.exp(s1[:, None] * a) @ Eb
    return att, rate


def _timeline(spec: MotionSpec, rng: np.random.Generator) -> tuple[NDArray[np.float64],
                                                                     list[float], list[float]]:
    holds = [spec.first_hold_s, *rng.uniform(*spec.hold_s, spec.n_holds - 1)]
    moves = list(rng.uniform(*spec.motion_s, spec.n_holds - 1))
    total = sum(holds) + sum(moves)
    dt = (1.0 + spec.clock_ppm * 1e-6) / spec.rate_hz
    n = int(total / dt)
    t = np.arange(n) * dt
    if spec.jitter_s:
        t = t + rng.normal(0.0, spec.jitter_s, n)
    return np.sort(t), holds, moves


def _gauss_markov(n: int, dt: float, sigma: float, tau: float,
                  rng: np.random.Generator) -> NDArray[np.float64]:
    if sigma == 0.0:
        return np.zeros((n, 3))
    a = np.exp(-dt / tau)
    e = rng.normal(0.0, sigma * np.sqrt(1 - a * a), (n, 3))
    x = np.empty((n, 3))
    x[0] = rng.normal(0.0, sigma, 3)
    for k in range(1, n):
        x[k] = a * x[k - 1] + e[k]
    return x


def hand_tumble(spec: MotionSpec, accel_terms: NDArray[np.float64], gyro_terms: NDArray[np.float64],
                rng: np.random.Generator, *, accel_b_d: float = 0.0,
                gyro_b_d: float = 0.0) -> HandTumble:
    """Simulate one hand tumble at 25 °C.

    Parameters
    ----------
    spec : MotionSpec
    accel_terms, gyro_terms : ndarray, shape (12, 4)
        True coefficients (the gyroscope's in raw units per rad/s, frame of the
        accelerometer's platform).
    rng : numpy.random.Generator
    accel_b_d, gyro_b_d : float
        Fixed device offsets.

    Returns
    -------
    HandTumble
    """
    t, holds, moves = _timeline(spec, rng)
    ups = hold_directions(spec.n_holds, rng)
    Cs = [_attitude_for_up(u, h) for u, h in zip(ups, rng.uniform(0, 2 * np.pi, len(ups)),
                                                 strict=True)]
    n = len(t)
    att = np.empty((n, 3, 3))
    rate = np.zeros((n, 3))
    lin = np.zeros((n, 3))
    pose = np.full(n, -1, dtype=np.int64)
    ranges = []
    t0 = 0.0
    for i in range(spec.n_holds):
        sel = (t >= t0) & (t < t0 + holds[i])
        k = np.flatnonzero(sel)
        att[sel] = Cs[i]
        if i in spec.slip_holds:  # a slow slip through the hold, about a horizontal axis
            s, ds = _min_jerk((t[sel] - t0) / holds[i])
            axis = np.cross(ups[i], rng.normal(size=3))
            axis *= np.radians(spec.slip_deg) / np.linalg.norm(axis)
            att[sel] = Cs[i] @ so3.exp(s[:, None] * axis)
            rate[sel] = ds[:, None] * axis / holds[i]
            Cs[i] = Cs[i] @ so3.exp(axis)
        pose[sel] = i
        ranges.append((k[0], k[-1] + 1))
        t0 += holds[i]
        if i == spec.n_holds - 1:
            break
        T = moves[i]
        sel = (t >= t0) & (t < t0 + T)
        att[sel], rate[sel] = _motion(t[sel] - t0, T, Cs[i], Cs[i + 1], rng)
        s = np.sin(np.pi * (t[sel] - t0) / T) ** 2
        lin[sel] = spec.linear_accel * s[:, None] * rng.normal(size=3) / np.sqrt(3.0)
        t0 += T
    att[t >= t0] = att[np.flatnonzero(t < t0)[-1]]
    g_ned = np.array([0.0, 0.0, spec.g_local])
    f_body = np.einsum("kji,kj->ki", att, lin - g_ned)
    rate_meas = rate.copy()
    if spec.latitude_deg is not None:
        lat = np.radians(spec.latitude_deg)
        w_e = EARTH_RATE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
        rate_meas += np.einsum("kji,j->ki", att, w_e)
    dt = 1.0 / spec.rate_hz
    arw = np.radians(spec.arw_deg_rt_h) / 60.0  # rad/√s
    rate_meas += rng.normal(0.0, arw * np.sqrt(spec.rate_hz), (n, 3))
    drift = _gauss_markov(n, dt, spec.bias_instability_deg_h * _DEG_H, spec.bias_tau_s, rng)
    rate_meas += drift
    gyro = model.inverse(rate_meas, gyro_terms, None, gyro_b_d)
    a_sigma = spec.accel_noise_mg * 9.80665e-3 * np.sqrt(spec.rate_hz / 2.0)
    accel = model.inverse(f_body + rng.normal(0.0, a_sigma, (n, 3)), accel_terms, None, accel_b_d)
    if spec.gyro_lsb:
        gyro = np.round(gyro / spec.gyro_lsb) * spec.gyro_lsb
    if spec.accel_lsb:
        accel = np.round(accel / spec.accel_lsb) * spec.accel_lsb
    if spec.gyro_full_scale is not None:
        gyro = np.clip(gyro, gyro_b_d - spec.gyro_full_scale, gyro_b_d + spec.gyro_full_scale)
    return HandTumble(time=t, accel_raw=accel, gyro_raw=gyro, pose=pose, rate=rate,
                      attitude=att, holds=np.array(ranges, dtype=np.int64), rate_bias=drift)


def draw_gyro_terms(rng: np.random.Generator, *, lsb_per_dps: float = 16.4,
                    scale_error: float = 0.03, misalignment_deg: float = 1.0,
                    bias_dps: float = 2.0) -> NDArray[np.float64]:
    """True gyroscope coefficients of one unit (constant in temperature).

    Parameters
    ----------
    rng : numpy.random.Generator
    lsb_per_dps : float
        Nominal sensitivity, counts per °/s (16.4 for a ±2000 °/s MEMS part).
    scale_error : float
        Relative scale error, uniform in ±.
    misalignment_deg : float
        Each of the six misalignment terms, uniform in ±, degrees.
    bias_dps : float
        Each bias, uniform in ±, °/s.

    Returns
    -------
    ndarray, shape (12, 4)
        ``S`` negative (raw output rises with rate), in counts per rad/s.
    """
    s_nom = lsb_per_dps * 180.0 / np.pi
    S = -s_nom * (1.0 + rng.uniform(-scale_error, scale_error, 3))
    M = np.eye(3)
    off = ~np.eye(3, dtype=bool)
    M[off] = np.sin(np.radians(rng.uniform(-misalignment_deg, misalignment_deg, 6)))
    B = rng.uniform(-bias_dps, bias_dps, 3) * lsb_per_dps
    terms = np.zeros((12, 4))
    terms[:, 0] = model.pack(M, S, B)
    return terms


def hand_tumble_imu(truth: ImuTruth, seed: int, *, n_holds: int = 18, rate_hz: float = 200.0,
                    latitude_deg: float | None = 48.0, bias_instability_deg_h: float = 0.0,
                    clock_ppm: float = 0.0, slip_holds: Sequence[int] = (),
                    field_ut: float = 49.5, dip_deg: float = 64.0,
                    name: str = "tumble") -> Recorded:
    """One unit's whole IMU in a hand tumble: ``raw``, ``gyro`` and ``mag`` on one time base.

    The board is turned by hand between ``n_holds`` holds (:func:`hand_tumble`);
    the white noise of each triad is the unit's (``truth.sigma``: the
    gyroscope's sets the angle random walk, the accelerometer's its noise
    density). With ``bias_instability_deg_h`` > 0 the gyroscope also has a
    Gauss–Markov bias (100 s), so its ``B`` over one tumble differs from the
    truth file's long-run ``B`` by about that much (the benchmark compares
    with the bias the tumble saw, :meth:`HandTumble.bias_during`). Nothing is
    clipped.

    Parameters
    ----------
    truth : ImuTruth
        :func:`data_synth.imu.draw_imu`.
    seed : int
        Draws the procedure and the noise.
    n_holds, rate_hz, latitude_deg, bias_instability_deg_h, clock_ppm, slip_holds
        Of :class:`MotionSpec` (``latitude_deg=None``: no Earth's rate).
    field_ut, dip_deg : float
        The local field (µT, inclination positive down).
    name : str

    Returns
    -------
    Recorded
        Datasets ``time``, ``raw``, ``gyro``, ``mag``, ``pose``; attributes
        as :func:`data_synth.imu.static_tumble` writes them.
    """
    s_g = np.abs(truth.gyro.terms[6:9, 0])
    s_a = np.abs(truth.accel.terms[6:9, 0])
    arw = float(np.mean(truth.sigma["gyroscope"] / s_g)) / np.sqrt(rate_hz)  # rad/√s
    nd = float(np.mean(truth.sigma["accelerometer"] / s_a)) / np.sqrt(rate_hz / 2) / 9.80665e-3
    spec = MotionSpec(n_holds=n_holds, rate_hz=rate_hz, latitude_deg=latitude_deg,
                      bias_instability_deg_h=bias_instability_deg_h, clock_ppm=clock_ppm,
                      slip_holds=tuple(slip_holds), arw_deg_rt_h=float(np.degrees(arw)) * 60.0,
                      accel_noise_mg=nd)
    rng = np.random.default_rng([seed, 63])
    ht = hand_tumble(spec, truth.accel.terms, truth.gyro.terms, rng,
                     accel_b_d=0.0, gyro_b_d=0.0)
    dip = np.radians(dip_deg)
    f_ned = field_ut * np.array([np.cos(dip), 0.0, np.sin(dip)])
    mag_true = np.einsum("kji,j->ki", ht.attitude, f_ned)
    s_m = np.abs(truth.mag.terms[6:9, 0])
    mag = model.inverse(mag_true + rng.normal(0.0, 1.0, mag_true.shape)
                        * (truth.sigma["magnetometer"] / s_m), truth.mag.terms, None,
                        truth.mag.b_d)
    attrs = {"sensor_id": truth.accel.sensor_id, "sample_rate_hz": rate_hz,
             "raw_units": "counts", "gyro_units": "counts", "mag_units": "counts",
             "temperature_c": 25.0, "g_local": spec.g_local, "field_ut": field_ut,
             "dip_deg": dip_deg}
    if latitude_deg is not None:
        attrs["latitude_deg"] = latitude_deg
    datasets = {"time": ht.time, "raw": ht.accel_raw, "gyro": ht.gyro_raw,
                "mag": np.round(mag), "pose": ht.pose.astype(np.int32)}
    return Recorded(name, datasets, attrs)


def write_hand_tumble_imu(path: str | os.PathLike[str], *, seed: int = 0,
                          unit_seed: int | None = None, **options: object) -> None:
    """Write one unit's hand tumble (``OUT.h5``) and its truths (``OUT.<sensor>.truth.json``).

    ``options`` are those of :func:`hand_tumble_imu`.
    """
    truth = draw_imu(seed if unit_seed is None else unit_seed)
    write_imu(path, [hand_tumble_imu(truth, seed, **options)], truth)  # type: ignore[arg-type]
