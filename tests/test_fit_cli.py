"""``calibfit fit`` end to end on data_synth recordings: recovery, refusals, warnings.

Recovery tolerances come from the Cramér–Rao bound of each experiment: the
Fisher information of the window-mean model at the truth, with the true
window-mean covariance ``diag(sigma_raw²)/n`` of every window the fit used.
The scenarios are simulated with white noise only (``bias_rw_mg=0``), so that
covariance is exact. ``|error| ≤ 4.5 σ_CRLB`` fails for a correct, efficient
fit with probability ≤ 12 × 6.8e-6 ≈ 8e-5 per fit (Bonferroni over the 12
coefficients); seeds are fixed.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_unchanged, snapshot_file

from calibfit.core import model
from calibfit.core.gravity import STANDARD_GRAVITY, normal_gravity
from calibfit.fit.fisher import FREE_KNOWN, FREE_UNKNOWN, fisher
from calibfit.io.coefficients import read_coefficients
from calibfit.io.hdf5 import write_hdf5
from calibfit.io.readers import read_recordings

data_synth = pytest.importorskip("data_synth")

K_SIGMA = 4.5  # see the module docstring


def scenario_file(tmp_path: Path, name: str, seed: int, **overrides):
    """Simulate a scenario with white noise and write it; return (scenario, path)."""
    overrides.setdefault("bias_rw_mg", 0.0)
    sc = data_synth.make_scenario(name, seed=seed, **overrides)
    path = tmp_path / f"{name}-{seed}.h5"
    write_hdf5(path, sc.recordings)
    return sc, path


def crlb_of_fit(cal, recordings, sigma_raw: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Cramér–Rao std of each coefficient for the windows ``cal`` was fitted on."""
    recs = {r.name: r for r in recordings}
    rows = cal.fit["windows"]
    known = cal.frame == "reference"
    means, covs, g_ref = [], [], []
    for row in rows:
        rec = recs[row["recording"]]
        x = rec.raw[row["start"] : row["stop"]]
        means.append(x.mean(axis=0))
        covs.append(np.diag(sigma_raw**2) / row["n"])
        if known:
            g_ref.append(rec.g_local * rec.reference[row["label"]])
    b_d = recordings[0].b_d
    F = fisher(truth, np.array(means), np.array(covs),
               g_ref=np.array(g_ref) if known else None, b_d=b_d)  # fmt: skip
    free = list(FREE_KNOWN if known else FREE_UNKNOWN)
    out = np.zeros(12)
    out[free] = np.sqrt(np.diag(np.linalg.inv(F[np.ix_(free, free)])))
    return out


def assert_recovered(cal, sc, recordings=None) -> np.ndarray:
    truth = sc.truth_at()
    crlb = crlb_of_fit(cal, recordings or sc.recordings, sc.sigma_raw, truth)
    free = crlb > 0
    z = (cal.terms[:, 0] - truth)[free] / crlb[free]
    names = np.array(model.COEFF_NAMES)[free]
    assert np.all(np.abs(z) < K_SIGMA), dict(zip(names, np.round(z, 2), strict=True))
    return crlb


def assert_contract_output(cal) -> None:
    assert np.all(cal.terms[:, 1:] == 0.0)  # C1 = C2 = C3 = 0: one temperature
    assert cal.uncertainty_method == "laplace"
    assert cal.covariance is not None
    cov = np.asarray(cal.covariance)
    assert np.allclose(cov, cov.T)
    assert np.allclose(np.sqrt(np.diag(cov)).reshape(12, 4), cal.std, rtol=1e-9, atol=0)
    assert np.all(cal.std[:, 1:] == 0.0)
    if cal.frame == "sensor-x-xy":
        for name in model.GAUGE_FIXED:
            i = model.COEFF_NAMES.index(name)
            assert np.all(cal.terms[i] == 0.0) and np.all(cal.std[i] == 0.0)
            assert np.all(cov[4 * i] == 0.0)
        free = [model.COEFF_NAMES.index(n) for n in model.COEFF_NAMES if n not in model.GAUGE_FIXED]
    else:
        free = list(range(12))
    assert np.all(cal.std[free, 0] > 0)


# ----------------------------------------------------------------- recovery
@pytest.mark.parametrize(("name", "seed"), [("rig26", 3), ("rig18", 4), ("rig6", 5),
                                            ("hand18", 6)])  # fmt: skip
def test_fit_recovers_truth(cli, tmp_path: Path, name: str, seed: int) -> None:
    sc, path = scenario_file(tmp_path, name, seed)
    out = tmp_path / "c.json"
    status, stdout, stderr = cli("fit", path, "-o", out)
    assert status == 0, stderr
    assert stderr == ""  # a clean experiment warns about nothing
    assert stdout.startswith(f"wrote {out}")
    cal = read_coefficients(out)
    assert cal.frame == sc.truth.frame
    assert cal.sensor_id == sc.truth.sensor_id
    assert_contract_output(cal)
    assert_recovered(cal, sc)
    assert cal.fit["windows_used"] == len(sc.recordings[0].reference if name != "hand18"
                                          else np.unique(sc.recordings[0].pose[sc.recordings[0].pose >= 0]))  # noqa: E501
    assert cal.fit["warnings"] == []
    doc = json.loads(out.read_text())
    assert doc["provenance"]["inputs"][0]["sha256"]
    assert doc["uncertainty"]["method"] == "laplace"


def test_fit_hand_unlabelled_with_detection(cli, tmp_path: Path) -> None:
    sc, path = scenario_file(tmp_path, "hand18-unlabelled", 7)
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out)
    assert status == 0, stderr
    cal = read_coefficients(out)
    assert cal.frame == "sensor-x-xy"
    assert_contract_output(cal)
    assert cal.fit["windows_used"] == 18
    assert_recovered(cal, sc)


def test_detect_flag_ignores_labels(cli, tmp_path: Path) -> None:
    sc, path = scenario_file(tmp_path, "hand18", 8)
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out, "--detect", "--quiet")
    assert status == 0, stderr
    cal = read_coefficients(out)
    assert all(row["label"] == -1 for row in cal.fit["windows"])
    assert_recovered(cal, sc)


def test_two_input_files_are_fitted_together(cli, tmp_path: Path) -> None:
    """Two tumbles of the same unit (other procedure seeds) in two files: one fit of both."""
    sc1 = data_synth.make_scenario("rig6", seed=10, unit_seed=9, bias_rw_mg=0.0,
                                   g_local=9.81, temperature_c=25.0)  # fmt: skip
    sc2 = data_synth.make_scenario("rig6", seed=11, unit_seed=9, bias_rw_mg=0.0,
                                   g_local=9.81, temperature_c=25.0)  # fmt: skip
    r2 = dataclasses.replace(sc2.recordings[0], name="tumble-b")
    p1, p2 = tmp_path / "a.h5", tmp_path / "b.h5"
    write_hdf5(p1, sc1.recordings)
    write_hdf5(p2, [r2])
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", p1, p2, "-o", out)
    assert status == 0, stderr
    cal = read_coefficients(out)
    assert cal.fit["windows_used"] == 12
    assert cal.fit["n_recordings"] == 2
    assert_recovered(cal, sc1, read_recordings([p1, p2]))


# ----------------------------------------------------------------- gravity
def test_gravity_from_the_site_is_used(cli, tmp_path: Path) -> None:
    """A file with latitude_deg/height_m and no g_local: the site's gravity sets the scale.

    At 70° N, 120 m, g = 9.8254 m/s², 0.19 % above standard gravity; fitted
    with 9.80665 the scale factors would come out 0.19 % small, about 90 of
    their Cramér–Rao standard deviations.
    """
    import h5py

    lat, height = 70.0, 120.0
    g = normal_gravity(lat, height)
    sc, path = scenario_file(tmp_path, "rig26", 12, g_local=g)
    with h5py.File(path, "r+") as fh:
        grp = fh["recordings/tumble"]
        del grp.attrs["g_local"]
        grp.attrs["latitude_deg"] = lat
        grp.attrs["height_m"] = height
    rec = read_recordings(path)[0]
    assert rec.g_local == pytest.approx(g, rel=1e-12)
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out)
    assert status == 0, stderr
    cal = read_coefficients(out)
    crlb = assert_recovered(cal, sc)
    # the bias 9.80665 would cause, in σ_CRLB: S scales as 1/g
    shift = np.abs(sc.truth_at()[6:9]) * (g / STANDARD_GRAVITY - 1.0)
    assert np.all(shift > 10 * K_SIGMA * crlb[6:9])
    # and with standard gravity the same data fail the recovery test
    wrong = dataclasses.replace(rec, g_local=STANDARD_GRAVITY)
    p2 = tmp_path / "standard-g.h5"
    write_hdf5(p2, [wrong])
    status, _, _ = cli("fit", p2, "-o", tmp_path / "c2.json")
    assert status == 0
    cal2 = read_coefficients(tmp_path / "c2.json")
    z = (cal2.terms[6:9, 0] - sc.truth_at()[6:9]) / crlb[6:9]
    assert np.all(np.abs(z) > 10 * K_SIGMA)


# ----------------------------------------------------------------- warnings
def test_bumped_hold_dropped_and_recorded(cli, tmp_path: Path) -> None:
    sc, path = scenario_file(tmp_path, "rig26", 13, bumped_hold=9)
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out)
    assert status == 0, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibfit: warning: ")
    assert "dropped as an outlier" in lines[0] and "label 9" in lines[0]
    assert str(path) in lines[0] or "tumble" in lines[0]
    cal = read_coefficients(out)
    assert len(cal.fit["windows_dropped"]) == 1
    assert cal.fit["windows_used"] == 25
    assert any("dropped as an outlier" in w for w in cal.fit["warnings"])
    assert all(row["label"] != 9 for row in cal.fit["windows"])
    assert_recovered(cal, sc)


def test_no_drop_outliers_keeps_the_bump(cli, tmp_path: Path) -> None:
    _, path = scenario_file(tmp_path, "rig26", 13, bumped_hold=9)
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out, "--no-drop-outliers")
    assert status == 0
    assert "far above the noise" in stderr and "dropped" not in stderr
    cal = read_coefficients(out)
    assert cal.fit["windows_dropped"] == []
    sc = cal.fit["extra_scatter"]
    assert sc["on"] and max(sc["tau_mg"], sc["tilt_mg"]) > 0


def test_hand_faces_trusted_as_exact_warns(cli, tmp_path: Path) -> None:
    """Six faces placed by hand (2° RMS) given as an exact reference: residuals far above noise."""
    _, path = scenario_file(tmp_path, "hand-faces6-trusted", 14)
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out)
    assert status == 0, stderr
    assert "far above the noise" in stderr and "trusted as exact" in stderr
    assert len(stderr.strip().splitlines()) == 1
    cal = read_coefficients(out)
    assert cal.fit["chi2_per_dof"] > 100
    # the scatter carries the misfit; the Student-t factor of six faces (dof 6) scales it
    assert cal.fit["extra_scatter"]["on"]
    assert cal.fit["covariance_scale"] == pytest.approx(cal.fit["extra_scatter"]["t_factor"])
    assert cal.fit["covariance_scale"] == pytest.approx((2.446912 / 1.959964) ** 2, rel=1e-5)
    assert any("far above the noise" in w for w in cal.fit["warnings"])
    status, _, stderr = cli("fit", path, "-o", out, "--extra-scatter", "off")
    assert status == 0, stderr
    cal = read_coefficients(out)
    assert cal.fit["covariance_scale"] == pytest.approx(cal.fit["chi2_per_dof"])
    assert cal.fit["extra_scatter"] == {**cal.fit["extra_scatter"], "mode": "off", "on": False}


def test_saturated_samples_warned_and_recorded(cli, tmp_path: Path) -> None:
    """A ±1.05 g part: one face (bias and scale error add up) sits at the limit; it is left out."""
    sc, path = scenario_file(tmp_path, "rig26", 3, full_scale_g=1.05)
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out)
    assert status == 0, stderr
    assert "saturated sample(s); 1 static window(s) holding them dropped" in stderr
    cal = read_coefficients(out)
    assert any("static window(s) holding them dropped" in w for w in cal.fit["warnings"])
    assert cal.fit["windows_used"] == 25
    assert_recovered(cal, sc)


# ----------------------------------------------------------------- options
def test_orientation_unknown_on_a_rig(cli, tmp_path: Path) -> None:
    _, path = scenario_file(tmp_path, "rig26", 15)
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out, "--orientation", "unknown", "--seed", "3")
    assert status == 0, stderr
    cal = read_coefficients(out)
    assert cal.frame == "sensor-x-xy"
    assert_contract_output(cal)
    assert cal.provenance["seed"] == 3


def test_orientation_known_without_reference_is_refused(cli, tmp_path: Path) -> None:
    _, path = scenario_file(tmp_path, "hand18", 16)
    status, _, stderr = cli("fit", path, "-o", tmp_path / "c.json", "--orientation", "known")
    assert status == 2
    assert stderr.startswith("calibfit: error: ") and "reference" in stderr
    assert not (tmp_path / "c.json").exists()


def test_quiet_trim_and_min_duration(cli, tmp_path: Path) -> None:
    sc, path = scenario_file(tmp_path, "rig6", 17)
    out = tmp_path / "c.json"
    status, stdout, _ = cli("fit", path, "-o", out, "--quiet", "--trim", "0.5",
                            "--min-duration", "1.0")  # fmt: skip
    assert status == 0 and stdout == ""
    cal = read_coefficients(out)
    rec = sc.recordings[0]
    hold = float(sc.options["hold_s"])
    for row in cal.fit["windows"]:  # 0.5 s off each end of every 3 s hold
        assert (row["stop"] - row["start"]) / rec.sample_rate_hz <= hold - 1.0 + 2 / 200
    assert cal.provenance["options"]["windows"]["trim_s"] == 0.5
    # windows longer than any hold: nothing left to fit
    status, _, stderr = cli("fit", path, "-o", out, "--min-duration", "10")
    assert status == 2 and "no static windows" in stderr


@pytest.mark.parametrize("bad", [["--trim", "-1"], ["--min-duration", "x"],
                                 ["--orientation", "sideways"]])  # fmt: skip
def test_bad_option_values(cli, tmp_path: Path, bad: list[str]) -> None:
    _, path = scenario_file(tmp_path, "rig6", 18)
    status, _, stderr = cli("fit", path, "-o", tmp_path / "c.json", *bad)
    assert status == 2 and stderr.startswith("calibfit: error:")


# ----------------------------------------------------------------- refusals
def _keep_labels(rec, keep):
    pose = np.where(np.isin(rec.pose, list(keep)), rec.pose, -1)
    return dataclasses.replace(rec, pose=pose)


def _refused(cli, tmp_path: Path, rec, *names: str, extra=()) -> str:
    path = tmp_path / "degenerate.h5"
    write_hdf5(path, [rec])
    out = tmp_path / "c.json"
    out.write_text("previous output\n")
    before = snapshot_file(out)
    status, stdout, stderr = cli("fit", path, "-o", out, *extra)
    assert status == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibfit: error: ")
    assert str(path) in lines[0] and "recording 'tumble'" in lines[0]
    for n in names:
        assert n in lines[0], lines[0]
    assert_unchanged(out, before)
    assert stdout == ""
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".c.json")]
    return lines[0]


def test_refuses_poses_in_one_plane(cli, tmp_path: Path) -> None:
    """Rig poses all perpendicular to (1, −1, 0)/√2 (the plane x = y): 8 of the 26."""
    sc = data_synth.make_scenario("rig26", seed=19, bias_rw_mg=0.0)
    rec = sc.recordings[0]
    keep = np.flatnonzero(np.abs(rec.reference @ np.array([1.0, -1.0, 0.0])) < 1e-9)
    assert len(keep) == 8
    msg = _refused(cli, tmp_path, _keep_labels(rec, keep))
    assert "degenerate design" in msg
    assert any(n in msg for n in model.COEFF_NAMES)


def test_refuses_axis_never_loaded(cli, tmp_path: Path) -> None:
    """Rig poses with the z axis always horizontal: S_Z and the z column are open."""
    sc = data_synth.make_scenario("rig26", seed=20, bias_rw_mg=0.0)
    rec = sc.recordings[0]
    keep = np.flatnonzero(np.abs(rec.reference[:, 2]) < 1e-9)
    msg = _refused(cli, tmp_path, _keep_labels(rec, keep), "S_Z", "M_XZ", "M_YZ")
    assert "degenerate design" in msg


def test_refuses_three_rig_poses(cli, tmp_path: Path) -> None:
    sc = data_synth.make_scenario("rig6", seed=21, bias_rw_mg=0.0)
    msg = _refused(cli, tmp_path, _keep_labels(sc.recordings[0], [0, 2, 4]))
    assert "too few poses" in msg and "3 distinct orientations" in msg


def test_refuses_eight_hand_poses(cli, tmp_path: Path) -> None:
    sc = data_synth.make_scenario("hand18", seed=22, bias_rw_mg=0.0)
    msg = _refused(cli, tmp_path, _keep_labels(sc.recordings[0], range(8)))
    assert "too few poses" in msg and "8 static windows" in msg


# ----------------------------------------------------------------- coverage
def test_coverage_rig26_data_synth() -> None:
    """Reported 95 % intervals cover the truth ~95 % of the time on simulated rig units.

    Each unit is a fresh sensor and procedure; the joint (χ²(12)) and the
    pooled marginal coverage are checked with binomial bounds at a 1e-3
    false-alarm rate each (see ``test_tumble._check_coverage``).
    """
    import os
    import warnings

    from test_tumble import _check_coverage

    from calibfit.app.pipeline import fit_recordings

    n_units = 400 if os.environ.get("CALIBFIT_FULL") == "1" else 40
    zs, d2 = [], []
    for u in range(n_units):
        sc = data_synth.make_scenario("rig26", seed=5000 + u, bias_rw_mg=0.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a χ² warning at its 1e-3 rate is allowed here
            cal = fit_recordings(sc.recordings)
        err = cal.terms[:, 0] - sc.truth_at()
        idx = np.arange(12) * 4
        cov = np.asarray(cal.covariance)[np.ix_(idx, idx)]
        zs.append(err / np.sqrt(np.diag(cov)))
        d2.append(err @ np.linalg.solve(cov, err))
    _check_coverage(np.array(zs), np.array(d2), 12)


def test_holdout_every_third_face_leaves_the_four_pose_minimum(cli, tmp_path: Path) -> None:
    """Six faces, every third held out: four known poses remain, exactly the minimum."""
    _, path = scenario_file(tmp_path, "rig6", 3)
    out = tmp_path / "c.json"
    status, _, err = cli("fit", path, "-o", out, "--holdout-every", "3", "--no-mcmc")
    assert status == 0, err
    doc = json.loads(out.read_text())
    assert doc["fit"]["windows_used"] == 4 and doc["fit"]["dof"] == 0
    assert doc["fit"]["holdout"]["n_held_windows"] == 2
    assert doc["fit"]["holdout"]["validation"]["overall"]["pass"] is True
