"""A whole IMU of one unit: accelerometer, gyroscope and magnetometer, with truth for all three.

Two experiments of one unit (:func:`draw_imu`):

- :func:`rate_table` — the gyroscope on a single-axis rate table: the unit is
  mounted with each of its axes up and down along the table's vertical axis
  and spun at constant rates (default ±30, ±90, ±180 °/s, and at rest);
  ``pose`` labels each constant-rate hold and ``rate_reference`` gives its
  angular velocity in the platform frame (rad/s), **Earth's rate included**
  (the window mean of its component in the platform frame, from the site's
  latitude and the table's heading), as a lab that knows its site would
  write it. ``earth_rate_in_reference=False`` leaves it out, to show what
  that costs.
- :func:`static_tumble` — the unit held still in ``n_holds`` orientations
  (well spread, random), turned between them at constant body rate (1–3 s,
  up to a few hundred °/s), with all three triads recorded: ``raw``
  (accelerometer), ``gyro`` (body rate plus Earth's rate), ``mag`` (the local
  field, ``field_ut`` and ``dip_deg``). ``disturbed`` holds see an extra
  field (steel nearby, ``disturbance_ut``).

The platform frame of every truth is the accelerometer's ``sensor-x-xy``
frame (``M_XY = M_XZ = M_YZ = 0`` for the accelerometer): the gyroscope and
magnetometer truths are referred to it (frame ``accelerometer``, all six
misalignments drawn), which is what a fit aligned to that accelerometer's
calibration estimates. The rate-table gyroscope fit estimates the same
numbers in frame ``reference`` when the table's axes are the platform's.
Temperature is constant in a recording (25 °C unless told); a thermal unit
(``draw_imu(..., thermal=True)``) has linear temperature coefficients, so
rate-table recordings at several temperatures exercise the thermal fit.
Noise is white, Gaussian, then quantised to integer counts.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.gravity import normal_gravity
from calibfit.io.atomic import atomic_hdf5
from calibfit.io.coefficients import write_coefficients

__all__ = [
    "EARTH_RATE",
    "ImuTruth",
    "Recorded",
    "draw_imu",
    "imu_truth_paths",
    "rate_table",
    "static_tumble",
    "write_imu",
]

#: Earth's rotation rate, rad/s.
EARTH_RATE = 7.292115e-5
#: Nominal sensitivities (counts per output unit): ±16 g, ±250 °/s, 0.15 µT/LSB classes.
_S_NOMINAL = {"accelerometer": 2048 / 9.80665, "gyroscope": 131.0 * 180 / math.pi,
              "magnetometer": 1 / 0.15}
#: Per-sample white noise, in output units: 1 mg, 0.05 °/s, 0.25 µT.
_SIGMA_OUT = {"accelerometer": 9.80665e-3, "gyroscope": math.radians(0.05),
              "magnetometer": 0.25}
#: Bias ranges, in output units: 50 mg, 2 °/s, hard iron 40 µT.
_BIAS_OUT = {"accelerometer": 0.49, "gyroscope": math.radians(2.0), "magnetometer": 40.0}
#: Misalignment (rad; soft iron for the magnetometer) and scale-error ranges.
_MIS = {"accelerometer": math.radians(1.0), "gyroscope": math.radians(1.0),
        "magnetometer": 0.05}
_SCALE_ERR = {"accelerometer": 0.03, "gyroscope": 0.03, "magnetometer": 0.10}


@dataclass(frozen=True)
class ImuTruth:
    """The three true calibrations of one unit and its per-sample noise (raw units).

    Attributes
    ----------
    accel, gyro, mag : Calibration
        Constant terms; ``accel`` in frame ``sensor-x-xy``, ``gyro`` and
        ``mag`` in frame ``accelerometer`` (the accelerometer's platform frame).
    sigma : dict of str to ndarray (3,)
        White noise per sample and axis, raw units, by sensor type.
    """

    accel: Calibration
    gyro: Calibration
    mag: Calibration
    sigma: dict[str, NDArray[np.float64]]

    def of(self, sensor: str) -> Calibration:
        """The truth of ``sensor`` (``'accelerometer'``, ``'gyroscope'``, ``'magnetometer'``)."""
        return {"accelerometer": self.accel, "gyroscope": self.gyro,
                "magnetometer": self.mag}[sensor]


@dataclass(frozen=True)
class Recorded:
    """One simulated recording: its datasets and attributes as the contract file holds them.

    ``orientations`` (not written) holds the true NED → body matrix of each
    hold of a static tumble, by pose label, for bounds and checks.
    """

    name: str
    datasets: dict[str, NDArray[Any]]
    attrs: dict[str, Any]
    orientations: NDArray[np.float64] | None = None


#: Temperature coefficients of a thermal unit (per °C): scale in ppm of S, bias in output
#: units, misalignment in rad.
_TEMPCO = {"accelerometer": (150e-6, 0.5e-3 * 9.80665, 5e-6),
           "gyroscope": (150e-6, math.radians(0.02), 5e-6),
           "magnetometer": (300e-6, 0.05, 5e-6)}
#: The temperatures a thermal unit's truth is valid over, °C.
THERMAL_RANGE_C = (-20.0, 70.0)


def _truth_of(sensor: str, rng: np.random.Generator, sensor_id: str, gauge: bool,
              thermal: bool = False) -> Calibration:
    s_nom = _S_NOMINAL[sensor]
    M = np.eye(3)
    off = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    for i, j in off:
        if not (gauge and (i, j) in ((0, 1), (0, 2), (1, 2))):
            M[i, j] = math.sin(rng.uniform(-1, 1) * _MIS[sensor])
    S = -s_nom * (1 + rng.uniform(-1, 1, 3) * _SCALE_ERR[sensor])
    B = rng.uniform(-1, 1, 3) * _BIAS_OUT[sensor] * s_nom
    terms = np.zeros((12, 4))
    terms[:, 0] = model.pack(M, S, B)
    t_range = (24.99, 25.01)
    if thermal:  # linear tempcos, drawn from the same stream after the constant terms
        s_ppm, b_out, m_rad = _TEMPCO[sensor]
        free = [k for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)))
                if not (gauge and (i, j) in ((0, 1), (0, 2), (1, 2)))]
        terms[free, 1] = rng.uniform(-1, 1, len(free)) * m_rad
        terms[6:9, 1] = S * rng.uniform(-1, 1, 3) * s_ppm
        terms[9:12, 1] = rng.uniform(-1, 1, 3) * b_out * s_nom
        t_range = THERMAL_RANGE_C
    units = {"accelerometer": "counts", "gyroscope": "counts", "magnetometer": "counts"}
    return Calibration(sensor_id=sensor_id, raw_units=units[sensor],
                       frame="sensor-x-xy" if gauge else "accelerometer", b_d=np.zeros(3),
                       terms=terms, std=np.zeros((12, 4)), uncertainty_method="truth",
                       valid_temperature_c=t_range, sensor_type=sensor,
                       fit={"simulated": "data_synth.imu"})


def draw_imu(unit_seed: int, sensor_id: str | None = None, *, thermal: bool = False
             ) -> ImuTruth:
    """Draw one unit: its three true calibrations and its noise.

    Parameters
    ----------
    unit_seed : int
    sensor_id : str, optional
        Default ``IMU-<unit_seed>``.
    thermal : bool
        Give every coefficient a linear temperature coefficient (:data:`_TEMPCO`;
        valid over :data:`THERMAL_RANGE_C`); the constant terms are the same
        unit's as without.

    Returns
    -------
    ImuTruth
    """
    rng = np.random.default_rng([unit_seed, 16])
    sid = sensor_id or f"IMU-{unit_seed}"
    cals = {s: _truth_of(s, rng, sid, gauge=(s == "accelerometer")) for s in _S_NOMINAL}
    sigma = {s: _SIGMA_OUT[s] * _S_NOMINAL[s] * rng.uniform(0.8, 1.2, 3) for s in _S_NOMINAL}
    if thermal:  # the same constant terms, tempcos from their own stream
        trng = np.random.default_rng([unit_seed, 17])
        for s, cal in cals.items():
            hot = _truth_of(s, trng, sid, gauge=(s == "accelerometer"), thermal=True)
            terms = np.array(hot.terms)
            terms[:, 0] = cal.terms[:, 0]
            cals[s] = replace(cal, terms=terms, valid_temperature_c=THERMAL_RANGE_C)
    return ImuTruth(cals["accelerometer"], cals["gyroscope"], cals["magnetometer"], sigma)


def _raw(cal: Calibration, truth_out: NDArray[np.float64], sigma: NDArray[np.float64],
         rng: np.random.Generator, temperature_c: float = 25.0) -> NDArray[np.float64]:
    """Raw counts of a triad whose true output is ``truth_out`` (n, 3): inverse model + noise."""
    v = model.inverse(truth_out, cal.terms, temperature_c, cal.b_d)
    return np.round(v + rng.normal(0.0, 1.0, v.shape) * sigma)


def _earth_ned(latitude_deg: float) -> NDArray[np.float64]:
    lat = math.radians(latitude_deg)
    return EARTH_RATE * np.array([math.cos(lat), 0.0, -math.sin(lat)])


def rate_table(truth: ImuTruth, seed: int, *, rates_dps: tuple[float, ...] = (30, 90, 180),
               hold_s: float = 10.0, rate_hz: float = 100.0, latitude_deg: float = 48.0,
               earth_rate_in_reference: bool = True, name: str = "rate_table",
               temperature_c: float = 25.0) -> Recorded:
    """The gyroscope on a rate table (see the module docstring).

    Parameters
    ----------
    truth : ImuTruth
    seed : int
        Draws the noise and the table's headings.
    rates_dps : tuple of float
        Table rates, °/s, each turned both ways about each of the unit's axes.
    hold_s, rate_hz : float
        Length of each constant-rate hold (s) and the sample rate.
    latitude_deg : float
        The site (Earth's rate).
    earth_rate_in_reference : bool
        Add Earth's rate to ``rate_reference`` (its window mean in the platform frame).
    name : str
    temperature_c : float
        The unit's (constant) temperature: a thermal chamber on the table.

    Returns
    -------
    Recorded
        Datasets ``time``, ``gyro``, ``pose``, ``rate_reference``.
    """
    rng = np.random.default_rng([seed, 61])
    n = round(hold_s * rate_hz)
    t_hold = np.arange(n) / rate_hz
    plan = [(2, 0.0)] + [(k, sgn * math.radians(r)) for k in range(3) for r in rates_dps
                         for sgn in (1, -1)]
    earth = _earth_ned(latitude_deg)
    gyro, pose, refs, times = [], [], [], []
    for p, (k, w) in enumerate(plan):
        # the unit's axis k points up (NED −z); the table turns about it at rate w
        up_body = np.zeros(3)
        up_body[k] = 1.0
        mount = Rotation.align_vectors([up_body], [[0.0, 0.0, -1.0]])[0]  # NED → body
        heading = rng.uniform(0, 2 * math.pi)
        angles = heading + w * t_hold
        # C(t) = mount · Rz(angle): NED → body; Earth's rate in the body frame per sample
        spin = Rotation.from_rotvec(np.outer(angles, [0.0, 0.0, 1.0]))
        earth_body = (mount * spin).apply(earth)
        true = w * up_body + earth_body
        gyro.append(_raw(truth.gyro, true, truth.sigma["gyroscope"], rng, temperature_c))
        pose.append(np.full(n, p))
        refs.append(w * up_body + (earth_body.mean(axis=0) if earth_rate_in_reference else 0))
        times.append(p * (hold_s + 2.0) + t_hold)  # 2 s gaps while the table changes rate
    attrs = {"sensor_id": truth.gyro.sensor_id, "sample_rate_hz": rate_hz,
             "gyro_units": truth.gyro.raw_units, "temperature_c": temperature_c,
             "latitude_deg": latitude_deg, "earth_rate_in_reference": earth_rate_in_reference}
    return Recorded(name, {"time": np.concatenate(times), "gyro": np.vstack(gyro),
                           "pose": np.concatenate(pose).astype(np.int32),
                           "rate_reference": np.array(refs)}, attrs)


def _orientations(n: int, rng: np.random.Generator) -> Rotation:
    """``n`` well-spread orientations (NED → body): random, with gravity on a spiral."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = k * math.pi * (3 - math.sqrt(5))
    down = np.column_stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z])
    rots = []
    for d in down[rng.permutation(n)]:
        base = Rotation.align_vectors([d], [[0.0, 0.0, 1.0]])[0]  # NED down → body d
        rots.append(Rotation.from_rotvec(d * rng.uniform(0, 2 * math.pi)) * base)
    return Rotation.concatenate(rots)


def static_tumble(truth: ImuTruth, seed: int, *, n_holds: int = 24, hold_s: float = 5.0,
                  rate_hz: float = 100.0, field_ut: float = 49.5, dip_deg: float = 64.0,
                  latitude_deg: float = 48.0, disturbed: int = 0,
                  disturbance_ut: float = 8.0, name: str = "tumble",
                  temperature_c: float = 25.0) -> Recorded:
    """A static tumble of the whole unit (see the module docstring).

    Parameters
    ----------
    truth : ImuTruth
    seed : int
        Draws the orientations, the moves and the noise.
    n_holds : int
    hold_s, rate_hz : float
    field_ut, dip_deg : float
        The local field's magnitude (µT) and inclination (°, positive down).
    latitude_deg : float
    disturbed : int
        Holds (the last ones) that see an extra field of ``disturbance_ut``.
    disturbance_ut : float
    name : str
    temperature_c : float
        The unit's (constant) temperature.

    Returns
    -------
    Recorded
        Datasets ``time``, ``raw``, ``gyro``, ``mag``, ``pose``; attributes
        include ``field_ut`` and ``latitude_deg`` (and ``g_local``).
    """
    rng = np.random.default_rng([seed, 62])
    g = normal_gravity(latitude_deg, 0.0)
    dip = math.radians(dip_deg)
    f_ned = field_ut * np.array([math.cos(dip), 0.0, math.sin(dip)])
    earth = _earth_ned(latitude_deg)
    rots = _orientations(n_holds, rng)
    n_hold = round(hold_s * rate_hz)
    parts: list[tuple[Rotation, NDArray[np.float64], int, NDArray[np.float64]]] = []
    for i in range(n_holds):
        extra = np.zeros(3)
        if i >= n_holds - disturbed:
            v = rng.normal(size=3)
            extra = disturbance_ut * v / np.linalg.norm(v)
        parts.append((Rotation.concatenate([rots[i]] * n_hold), np.zeros((n_hold, 3)), i,
                      np.tile(extra, (n_hold, 1))))
        if i + 1 < n_holds:  # constant body rate from this hold to the next
            dur = rng.uniform(1.0, 3.0)
            m = round(dur * rate_hz)
            rel = (rots[i + 1] * rots[i].inv()).as_rotvec()  # C1·C0ᵀ = exp([rel×])
            s = (np.arange(1, m + 1) / (m + 1))[:, None]
            path = Rotation.from_rotvec(rel * s) * rots[i]
            # Ċ = −[ω×]·C for C: NED → body, so the body rate is −rel / T, T = (m + 1) / rate
            rate = np.tile(-rel * rate_hz / (m + 1), (m, 1))
            parts.append((path, rate, -1, np.zeros((m, 3))))
    C = Rotation.concatenate([p[0] for p in parts])
    body = np.vstack([p[1] for p in parts])
    pose = np.concatenate([np.full(len(p[1]), p[2]) for p in parts]).astype(np.int32)
    disturb = np.vstack([p[3] for p in parts])
    accel_true = C.apply(np.array([0.0, 0.0, -g]))
    gyro_true = body + C.apply(earth)
    mag_true = C.apply(f_ned) + disturb
    datasets = {
        "time": np.arange(len(pose)) / rate_hz,
        "raw": _raw(truth.accel, accel_true, truth.sigma["accelerometer"], rng, temperature_c),
        "gyro": _raw(truth.gyro, gyro_true, truth.sigma["gyroscope"], rng, temperature_c),
        "mag": _raw(truth.mag, mag_true, truth.sigma["magnetometer"], rng, temperature_c),
        "pose": pose,
    }
    attrs = {"sensor_id": truth.accel.sensor_id, "sample_rate_hz": rate_hz,
             "raw_units": "counts", "gyro_units": "counts", "mag_units": "counts",
             "temperature_c": temperature_c, "g_local": g, "latitude_deg": latitude_deg,
             "field_ut": field_ut, "dip_deg": dip_deg}
    return Recorded(name, datasets, attrs, orientations=rots.as_matrix())


def imu_truth_paths(path: str | os.PathLike[str]) -> dict[str, Path]:
    """Where :func:`write_imu` puts the truth of each sensor: ``OUT.<sensor>.truth.json``."""
    p = Path(path)
    stem = p.with_suffix("")
    return {s: Path(f"{stem}.{s}.truth.json") for s in ("accelerometer", "gyroscope",
                                                         "magnetometer")}


def write_imu(path: str | os.PathLike[str], recordings: list[Recorded], truth: ImuTruth) -> None:
    """Write recordings as one contract HDF5 file, and the three truth files beside it.

    Parameters
    ----------
    path
        The recording file; the truths go to :func:`imu_truth_paths`.
    recordings : list of Recorded
    truth : ImuTruth
    """
    with atomic_hdf5(path) as fh:
        root = fh.create_group("recordings")
        for rec in recordings:
            grp = root.create_group(rec.name)
            for k, v in rec.attrs.items():
                grp.attrs[k] = v
            for k, v in rec.datasets.items():
                data = v.astype(np.int32) if k in ("raw", "gyro", "mag") else v
                grp.create_dataset(k, data=data)
    for sensor, out in imu_truth_paths(path).items():
        cal = truth.of(sensor)
        write_coefficients(replace(cal, fit={**cal.fit, "sigma_raw": truth.sigma[sensor].tolist()}),
                           out)
