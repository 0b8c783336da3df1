"""Static-window detection from the data (calibfit.windows.detect)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from calibfit.core import model
from calibfit.core.errors import CalibfitError, IdentifiabilityError
from calibfit.core.gravity import MG
from calibfit.core.recording import Recording
from calibfit.fit.sweep import tumble_score
from calibfit.fit.tumble import TumbleOptions, fit_tumble
from calibfit.windows.collect import find_windows
from calibfit.windows.detect import (
    DEFAULT_SWEEP,
    analyse_static,
    detect_static,
    labelled_ranges,
    match_windows,
    moving_variance,
)
from calibfit.windows.static import WindowOptions

G = 9.80665
RATE = 100.0
SIGMA = 2.0  # counts, per sample
TERMS = model.identity_terms(scale=-2048 / G, bias=[12.0, -7.0, 30.0])
TERMS[3:6, 0] = [1.5e-3, -1e-3, 2e-3]  # lower-triangular misalignment (sensor-x-xy gauge)


def _rotate(u: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotate unit vector u about unit axis by each angle."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return u * c + np.cross(axis, u) * s + axis * (axis @ u) * (1 - c)


def _directions(n: int, rng: np.random.Generator) -> np.ndarray:
    """n well-spread up-directions: the six faces, then random ones."""
    faces = np.vstack([np.eye(3), -np.eye(3)])
    extra = rng.normal(size=(max(n - 6, 0), 3))
    return np.vstack([faces, extra / np.linalg.norm(extra, axis=1, keepdims=True)])[:n]


def tumble(
    seed: int = 0,
    *,
    n_poses: int = 14,
    hold_s: float = 3.0,
    move_s: float = 1.2,
    shake: float = 0.5,
    blip_in: int | None = None,
    gap_in: int | None = None,
    drift_deg_s: float = 0.0,
    attrs: dict | None = None,
    initial_s: float = 0.0,
) -> tuple[Recording, list[tuple[int, int]], np.ndarray]:
    """Holds with white noise, moves that turn smoothly while shaking.

    Returns the recording, the true hold ranges and the noiseless raw of each hold.
    ``blip_in``: hold index that gets a 0.1 s tap in its middle. ``gap_in``: hold
    index whose middle loses 0.5 s of samples (a time gap). ``drift_deg_s``: the
    last hold turns slowly at that rate.
    """
    rng = np.random.default_rng(seed)
    dirs = _directions(n_poses, rng)
    f_parts, holds, hold_raw = [], [], []
    k = 0
    u = dirs[0]
    for p, d in enumerate(dirs):
        if p > 0:  # move: minimum-jerk turn plus shaking under a sin² envelope
            n = int(move_s * RATE)
            tau = np.arange(n) / n
            prof = tau**3 * (10 - 15 * tau + 6 * tau**2)
            axis = np.cross(u, d)
            ang = np.arctan2(np.linalg.norm(axis), u @ d)
            axis = axis / np.linalg.norm(axis)
            f = G * _rotate(u, axis, ang * prof)
            t = np.arange(n) / RATE
            f += (np.sin(np.pi * tau) ** 2)[:, None] * shake * np.sin(
                2 * np.pi * rng.uniform(2, 5, 3) * t[:, None] + rng.uniform(0, 6, 3))
            f_parts.append(f)
            k += n
        n = int((initial_s if p == 0 and initial_s else hold_s) * RATE)
        f = np.tile(G * d, (n, 1))
        if p == len(dirs) - 1 and drift_deg_s:
            axis = np.cross(d, [0.3, 0.5, 0.8])
            axis /= np.linalg.norm(axis)
            f = G * _rotate(d, axis, np.deg2rad(drift_deg_s) * np.arange(n) / RATE)
        if p == blip_in:
            m = n // 2
            f[m : m + 10] += rng.normal(0, 3.0, (10, 3))
        f_parts.append(f)
        holds.append((k, k + n))
        hold_raw.append(model.inverse(G * d, TERMS))
        k += n
        u = d
    f_all = np.vstack(f_parts)
    raw = model.inverse(f_all, TERMS) + rng.normal(0, SIGMA, f_all.shape)
    time = np.arange(k) / RATE
    if gap_in is not None:
        a, b = holds[gap_in]
        m = (a + b) // 2
        time[m:] += 0.5
    rec = Recording(name="sim", sensor_id="unit", sample_rate_hz=RATE, raw_units="counts",
                    time=time, raw=raw, scale_sign=-1.0, attrs=attrs or {})
    return rec, holds, np.array(hold_raw)


# --------------------------------------------------------------------------- helpers


def test_moving_variance_matches_direct_and_is_accurate_with_large_offsets() -> None:
    rng = np.random.default_rng(1)
    n, w = 300_000, 50
    x = 3.0e6 + rng.normal(0, 1.5, n)  # big offset: a plain cumsum of x² would lose it
    time = np.arange(n) / RATE
    time[200_000:] += 10.0  # a gap
    v = moving_variance(x, w, time, RATE)
    for i in (0, 7, 12_345, 199_990, 199_999, 200_000, 200_020, n - 1):
        seg0, seg1 = (0, 200_000) if i < 200_000 else (200_000, n)
        a = min(max(i - w // 2, seg0), seg1 - w)
        assert v[i] == pytest.approx(x[a : a + w].var(), rel=1e-9)
    # every sample, including windows that straddle the internal summation blocks
    from numpy.lib.stride_tricks import sliding_window_view

    direct = sliding_window_view(x[:200_000], w).var(axis=1)
    a = np.clip(np.arange(200_000) - w // 2, 0, 200_000 - w)
    np.testing.assert_allclose(v[:200_000], direct[a], rtol=1e-9)
    short = moving_variance(np.arange(10.0), 20)
    assert np.all(np.isnan(short))


def test_match_windows_by_hand() -> None:
    m = match_windows([(0, 10), (20, 25), (27, 30), (40, 60)],
                      [(0, 10), (20, 30), (50, 70), (80, 90)])
    assert m.n_detected == 4 and m.n_labelled == 4
    assert m.hits.tolist() == [1, 2, 1, 0]
    assert m.iou.tolist() == pytest.approx([1.0, 0.5, 10 / 30, 0.0])
    assert m.merged == 0
    assert m.found_fraction == 0.75
    assert m.precision == pytest.approx((10 + 5 + 3 + 10) / 38)
    assert m.coverage == pytest.approx((10 + 8 + 10) / 50)
    merged = match_windows([(0, 30)], [(0, 10), (20, 30)])
    assert merged.merged == 1


# --------------------------------------------------------------------- simulated tumbles


def _check_means(rec: Recording, holds: list, hold_raw: np.ndarray) -> None:
    """Every window lies in one hold and its mean is the hold's noiseless raw within noise."""
    wins = find_windows(rec, WindowOptions(detect=True))
    assert wins
    z_max = stats.norm.isf(1e-3 / (2 * 3 * len(wins)))  # Bonferroni over windows and axes
    for w in wins:
        inside = [p for p, (a, b) in enumerate(holds) if a <= w.start and w.stop <= b]
        assert len(inside) == 1, f"window {w.key} is not inside one hold"
        z = (w.mean - hold_raw[inside[0]]) / (SIGMA / np.sqrt(w.n))
        assert np.all(np.abs(z) < z_max), (w.key, z)


def test_finds_every_hold_once_with_unbiased_means() -> None:
    rec, holds, hold_raw = tumble(seed=3)
    det = analyse_static(rec)
    m = match_windows(det.ranges, holds)
    assert m.hits.tolist() == [1] * len(holds)
    assert m.merged == 0
    # a sample within half a window of the move is seen moving, and the minimum-jerk
    # ramp stays below the noise for about a tenth of the move at each end
    w_s = det.window_samples / RATE
    hold_s = (holds[0][1] - holds[0][0]) / RATE
    assert m.iou.min() >= (hold_s - w_s - 0.2 * 1.2) / hold_s
    assert det.noise_source == "quantile"
    _check_means(rec, holds, hold_raw)


def test_noise_estimate_is_the_white_noise_level() -> None:
    rec, _, _ = tumble(seed=4, n_poses=12)
    det = analyse_static(rec)
    w = det.window_samples
    # the 0.1 quantile of K independent window variances: sd ≈ sqrt(q(1−q)/K) / pdf
    k = 0.75 * rec.n_samples / w
    dist = stats.chi2(w - 1, scale=1 / (w - 1))
    q = 0.1
    sd_var = np.sqrt(q * (1 - q) / k) / dist.pdf(dist.ppf(q)) / dist.ppf(q)
    assert np.all(np.abs(det.noise_sd / SIGMA - 1) < 5 * sd_var / 2)


def test_initial_still_period_and_given_noise() -> None:
    rec, holds, _ = tumble(seed=5, initial_s=20.0, attrs={"initialization_time_s": 20.0})
    det = analyse_static(rec)
    assert det.noise_source == "initial"
    # median of ~ (20 s / window) window variances: relative sd of σ ≈ sqrt(π/2)·sqrt(2/(w−1))/√K/2
    w = det.window_samples
    k = 20.0 * RATE / w
    rel = np.sqrt(np.pi / 2) * np.sqrt(2 / (w - 1)) / np.sqrt(k) / 2
    assert np.all(np.abs(det.noise_sd / SIGMA - 1) < 5 * rel)
    assert match_windows(det.ranges, holds).hits.tolist() == [1] * len(holds)
    given = analyse_static(rec, noise_sd=[SIGMA, SIGMA, SIGMA])
    assert given.noise_source == "given" and np.allclose(given.noise_sd, SIGMA)
    assert match_windows(given.ranges, holds).hits.tolist() == [1] * len(holds)


def test_no_window_across_a_time_gap() -> None:
    rec, holds, _ = tumble(seed=6, gap_in=4)
    gap = int(np.flatnonzero(np.diff(rec.time) > 1.5 / RATE)[0]) + 1
    ranges = detect_static(rec)
    assert not any(a < gap < b for a, b in ranges)
    m = match_windows(ranges, holds)
    assert m.hits[4] == 2 and m.merged == 0


def test_a_blip_splits_a_hold_and_nothing_is_merged() -> None:
    rec, holds, hold_raw = tumble(seed=7, blip_in=5)
    ranges = detect_static(rec)
    m = match_windows(ranges, holds)
    assert m.hits[5] == 2, "the tapped hold must give two windows, not one across the tap"
    mid = (holds[5][0] + holds[5][1]) // 2
    assert not any(a <= mid + 5 < b for a, b in ranges)
    assert m.merged == 0
    _check_means(rec, holds, hold_raw)


def test_slow_drift_is_cut_into_pieces() -> None:
    rate_deg = 0.4  # °/s: well below what a 0.5 s variance can see
    long_rec, long_holds, _ = tumble(seed=8, n_poses=10, hold_s=30.0, drift_deg_s=rate_deg)
    det = analyse_static(long_rec)
    a, b = long_holds[-1]
    pieces = [(p, q) for p, q in det.ranges if a <= p and q <= b]
    assert len(pieces) >= 2
    # each piece's mean moves at most drift_sigma·σ (plus one block of the window) on any axis
    counts_per_s = 2048 * np.deg2rad(rate_deg)  # fastest an axis can move, counts/s
    longest = (4.0 * det.noise_sd.max() / counts_per_s) + 2 * det.window_samples / RATE
    assert max((q - p) / RATE for p, q in pieces) <= longest
    whole = analyse_static(long_rec, drift_sigma=None)
    assert sum(a <= p and q <= b for p, q in whole.ranges) == 1


def test_sweep_picks_the_best_fit() -> None:
    rec, holds, _ = tumble(seed=9, n_poses=14)
    det = analyse_static(rec, threshold="sweep", score=tumble_score)
    assert len(det.sweep) == len(DEFAULT_SWEEP)
    finite = [p for p in det.sweep if np.isfinite(p.chi2_per_dof)]
    assert finite
    best = min(finite, key=lambda p: p.chi2_per_dof)
    assert det.threshold == best.threshold
    assert match_windows(det.ranges, holds).hits.tolist() == [1] * len(holds)


def test_unknown_orientation_fit_on_detected_windows_is_consistent() -> None:
    rec, _, _ = tumble(seed=10, n_poses=20)
    fit = fit_tumble(find_windows(rec, WindowOptions(detect=True)),
                     TumbleOptions(orientation="unknown"))
    assert len(fit.windows) == 20 and not fit.dropped
    # χ² of the fit follows χ²(dof) when the windows are clean: two-sided 0.1 % test
    p = stats.chi2.sf(fit.chi2, fit.dof)
    assert 5e-4 < p < 1 - 5e-4


def test_bad_options_name_the_recording_and_option() -> None:
    rec, _, _ = tumble(seed=0, n_poses=6)
    for kw, fld in [({"window_s": 0.0}, "window_s"), ({"threshold": "fast"}, "threshold"),
                    ({"threshold": 0.5}, "threshold"), ({"noise_from": "x"}, "noise_from"),
                    ({"noise_from": "initial"}, "initial_s"), ({"noise_sd": [1, 2]}, "noise_sd"),
                    ({"noise_quantile": 0.9}, "noise_quantile")]:  # fmt: skip
        with pytest.raises(CalibfitError) as exc:
            detect_static(rec, **kw)
        assert exc.value.recording == "sim" and exc.value.field == f"detector.{fld}"


def test_too_short_recording_finds_nothing() -> None:
    rec = Recording(name="tiny", sensor_id="u", sample_rate_hz=RATE, raw_units="counts",
                    time=np.arange(3) / RATE, raw=np.zeros((3, 3)))
    assert detect_static(rec) == []


# ------------------------------------------------------------------------ data_synth


def _synth():
    try:
        from data_synth import make_scenario
    except ImportError:
        pytest.skip("data_synth is not importable")
    return make_scenario


@pytest.mark.parametrize("seed", [0, 1])
def test_hand18_unlabelled_holds_found_and_fit_consistent(seed: int) -> None:
    make_scenario = _synth()
    unl = make_scenario("hand18-unlabelled", seed=seed)
    lab = make_scenario("hand18", seed=seed)
    rec, rec_l = unl.recordings[0], lab.recordings[0]
    assert rec.pose is None and np.array_equal(rec.raw, rec_l.raw)
    labels = labelled_ranges(rec_l)
    m = match_windows(detect_static(rec), labels)
    assert m.hits.tolist() == [1] * len(labels) and m.merged == 0
    assert m.precision > 0.99  # detected samples are hold samples
    fit = fit_tumble(find_windows(rec, WindowOptions(detect=True)),
                     TumbleOptions(orientation="unknown"))
    assert len(fit.windows) == len(labels) and not fit.dropped
    p = stats.chi2.sf(fit.chi2, fit.dof)
    assert 5e-4 < p < 1 - 5e-4
    # and the coefficients agree with the truth within their covariance (χ²(9) test)
    truth = model.coefficients_at(unl.truth.terms, fit.temperature_c)
    free = [i for i in range(12) if fit.std[i] > 0]
    e = fit.values[free] - truth[free]
    chi2 = float(e @ np.linalg.solve(fit.covariance[np.ix_(free, free)], e))
    assert chi2 < stats.chi2.isf(1e-3, len(free))


# ------------------------------------------------------------------------- real data


def _real_dir() -> Path:
    path = Path(__file__).resolve().parents[1].parent / "shared" / "real_data"
    if not path.is_dir():
        pytest.skip(f"real data folder {path} is absent")
    return path


def _norm_rms_mg(fit: object) -> float:
    return float(np.sqrt(np.mean(fit.norm_residual_mg**2)))


@pytest.mark.real_data
def test_mpu6050_session() -> None:
    from calibfit.io.csv import read_csv

    d = _real_dir() / "mpu6050_tomisuarez2"
    rec = read_csv(d / "calibration_session.csv")[0]
    det = analyse_static(rec)
    assert det.noise_source == "initial"  # the log's 36.5 s of initial stillness
    author = np.loadtxt(d / "author_static_intervals.csv", delimiter=",")
    intervals = [(int(a), int(b)) for a, b in zip(author[0], author[1], strict=True)]
    m = match_windows(det.ranges, intervals)
    assert m.hits.min() >= 1, "every author interval overlaps a detected window"
    assert m.merged == 0
    assert len(intervals) <= len(det.ranges) <= len(intervals) + 2
    # the initial still period is one window of (nearly) its full length
    a, b = det.ranges[0]
    assert a < 0.5 * RATE and b / RATE > 36.5 - 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_tumble(find_windows(rec, WindowOptions(detect=True)),
                         TumbleOptions(orientation="unknown"))
    assert fit.converged
    assert _norm_rms_mg(fit) < 2.0  # a real MEMS unit fits gravity's norm to a few mg or less


@pytest.mark.real_data
def test_imucal_session_parts() -> None:
    from calibfit.io.csv import FACE_REFERENCE, read_csv

    rec = read_csv(_real_dir() / "imucal_annotated" / "annotated_session.csv")[0]
    det = analyse_static(dataclasses.replace(rec, pose=None))
    faces = labelled_ranges(rec)
    assert len(faces) == 6
    m = match_windows(det.ranges, faces)
    assert m.hits.tolist() == [1] * 6 and m.merged == 0
    # a label also covers the flip that ends its face: a detected hold loses about that
    assert m.iou.min() > 0.8
    assert m.precision > 0.9  # the rest are pauses within the *_rot parts
    wins = find_windows(rec, WindowOptions(detect=True))
    with pytest.raises(IdentifiabilityError):  # six orientations cannot fix nine unknowns
        fit_tumble(wins, TumbleOptions(orientation="unknown"))
    # known orientation: each detected window inside a face gets that face's reference
    rec_ref = dataclasses.replace(rec, reference=FACE_REFERENCE)
    from calibfit.windows.static import window_stats

    ranges = []
    for w in wins:
        lab = [p for p, (a, b) in enumerate(faces) if a <= w.start and w.stop <= b]
        if lab:
            ranges.append((int(rec.pose[faces[lab[0]][0]]), w.start, w.stop))
    assert len(ranges) == 6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_tumble(window_stats(rec_ref, ranges), TumbleOptions(orientation="known"))
    assert _norm_rms_mg(fit) < 5.0
    assert np.all(np.abs(fit.norm_residual_mg) * MG < 0.01 * G)
