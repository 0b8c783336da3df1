"""``calibfit plan``: the schema of its output, predictions equal to the Cramér–Rao bound,
predictions that hold on simulated units, targets met, rig poses, and the recipe it writes."""

from __future__ import annotations

import contextlib
import io
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import data_synth as ds
from calibfit.app.plan import make_plan
from calibfit.app.plan_recipe import plan_recipe
from calibfit.app.recipe import RecipeError, parse_recipe
from calibfit.cli import main
from calibfit.core import model
from calibfit.core.gravity import MG
from calibfit.core.options.planning import PlanOptions, parse_rig
from calibfit.fit import optimal
from calibfit.fit.experiment import Experiment, NoiseModel, predict, to_target_units

SCALE = 2048 / 9.80665
WHITE = 0.14 * MG * SCALE / np.sqrt(2)  # 0.14 mg/√Hz in counts·√s
TARGETS = (("S", 20.0), ("B", 0.05), ("M", 0.1))


def _cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as e:
            code = int(e.code or 0)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def thermal_plan():
    return make_plan(PlanOptions(white_raw_sqrt_s=(WHITE,), scale=SCALE, targets=TARGETS,
                                 rig=parse_rig("faces26"), temperature_range_c=(-40.0, 85.0),
                                 starts=2))


@pytest.fixture(scope="module")
def rig_plan():
    return make_plan(PlanOptions(white_raw_sqrt_s=(WHITE,), scale=SCALE, targets=TARGETS,
                                 starts=3))


# ----------------------------------------------------------------------------- the output
def test_json_schema_constant_and_thermal() -> None:
    base = ("plan", "--white-raw-sqrt-s", f"{WHITE}", "--scale", f"{SCALE}", "--starts", "2",
            "--json")
    code, out, _ = _cli(*base, "--poses", "8", "--total-s", "120")
    assert code == 0
    doc = json.loads(out)
    assert len(doc["poses"]) == 8
    for p in doc["poses"]:
        assert len(p["reference"]) == 3 and abs(np.linalg.norm(p["reference"]) - 1) < 1e-5
        assert p["hold_s"] >= 2.0
    assert sum(p["hold_s"] for p in doc["poses"]) == pytest.approx(120.0, rel=1e-6)
    assert set(doc["predicted_std"]) == {f"{n}.0" for n in model.COEFF_NAMES}
    assert all(v > 0 for v in doc["predicted_std"].values())
    assert "plateaus_c" not in doc
    code, out, _ = _cli(*base, "--target", "S=20ppm", "B=0.05mg", "M=0.1mrad",
                        "--temperature-range", "-40", "85")
    assert code == 0
    doc = json.loads(out)
    assert doc["plateaus_c"] == pytest.approx([-40.0, -5.45, 50.45, 85.0], abs=0.01)
    assert set(doc["predicted_std"]) == {f"{n}.{k}" for n in model.COEFF_NAMES for k in range(4)}
    assert {a["name"] for a in doc["alternatives"]} >= {"six faces, 7 uniform plateaus",
                                                        "26 poses, 7 uniform plateaus"}


@pytest.mark.parametrize(("argv", "what"), [
    (("--white-raw-sqrt-s", "0.2"), "--scale"),
    (("--scale", "208"), "--noise"),
    (("--scale", "208", "--white-raw-sqrt-s", "0.2", "--target", "S=20mg"), "ppm"),
    (("--scale", "208", "--white-raw-sqrt-s", "0.2", "--rig", "three-axis"), "faces26"),
    (("--scale", "208", "--white-raw-sqrt-s", "0.2", "--temperature-range", "85", "-40"),
     "LOW < HIGH"),
    (("--scale", "208", "--white-raw-sqrt-s", "0.2", "--rig", "hand:3", "--temperature-range",
      "-40", "85"), "one temperature"),
])
def test_bad_requests_are_one_line_exit_2(argv: tuple[str, ...], what: str) -> None:
    code, out, err = _cli("plan", *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("calibfit") and what in err


def test_noise_file_sets_noise_and_caps_holds(tmp_path: Path) -> None:
    axis = {"white_raw_sqrt_s": WHITE, "bias_instability_raw": 0.004,
            "bias_instability_tau_s": 9.0, "random_walk_raw_per_sqrt_s": None,
            "quantization_raw": None, "optimal_tau_s": 6.0, "sample_rate_hz": 200.0}
    doc = {"schema": "calibfit-noise/1",
           "recordings": {"soak": {"sensor": "accelerometer",
                                   "axes": {a: dict(axis) for a in "xyz"}}}}
    path = tmp_path / "noise.json"
    path.write_text(json.dumps(doc))
    code, out, _ = _cli("plan", "--noise", str(path), "--scale", f"{SCALE}", "--target",
                        "S=30ppm", "--starts", "2", "--json")
    assert code == 0
    plan = json.loads(out)
    assert max(p["hold_s"] for p in plan["poses"]) <= 6.0 + 0.4 + 1e-6
    assert len(plan["poses"]) > 6  # more poses instead of longer holds
    assert plan["noise"]["white_raw_sqrt_s"] == pytest.approx([WHITE] * 3)
    doc["schema"] = "calibfit-noise/9"
    path.write_text(json.dumps(doc))
    out = tmp_path / "plan.toml"
    out.write_text("previous\n")
    code, _, err = _cli("plan", "--noise", str(path), "--scale", f"{SCALE}", "-o", str(out))
    assert code == 2 and "schema" in err and str(path) in err
    assert out.read_text() == "previous\n"  # an existing output is left as it was
    code, _, err = _cli("plan", "--noise", str(path), "--scale", f"{SCALE}", "-o", str(path))
    assert code == 2 and err.count("\n") == 1  # the output would overwrite the input


# ----------------------------------------------------------------------------- the bound
def _fd_jacobian(f, x: np.ndarray, rel: float = 1e-6) -> np.ndarray:
    cols = []
    for j in range(x.size):
        h = rel * max(abs(x[j]), 1e-3)
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        cols.append((f(xp) - f(xm)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_prediction_is_the_crlb_of_the_thermal_plan(thermal_plan) -> None:
    """48 terms: finite differences of the model's inverse at every window, weighted by noise."""
    e, g = thermal_plan.experiment, thermal_plan.options.g_local
    terms0 = model.identity_terms(-SCALE)
    noise = thermal_plan.noise
    F = np.zeros((48, 48))
    for T in e.plateaus_c:
        def means(x: np.ndarray, T: float = T) -> np.ndarray:
            return model.inverse(g * e.directions, x.reshape(12, 4), T, 0.0).ravel()

        J = _fd_jacobian(means, terms0.ravel().astype(float))
        w = 1.0 / noise.mean_var(e.averaging_s).ravel()
        F += J.T @ (J * w[:, None])
    std = np.sqrt(np.diag(np.linalg.inv(F)))
    np.testing.assert_allclose(thermal_plan.prediction.std, std, rtol=2e-4)


def test_prediction_is_the_crlb_with_unknown_orientation() -> None:
    """Hand placement: 9 coefficients and two nuisance angles per pose, Schur complement."""
    rng = np.random.default_rng(3)
    dirs = ds.schedule("random", 14, rng)
    avg = rng.uniform(2, 6, 14)
    noise = NoiseModel(np.array([0.2, 0.25, 0.3]), np.zeros(3))
    pred = predict(Experiment(dirs, avg, known=False), noise, SCALE)
    free = [i for i, n in enumerate(model.COEFF_NAMES) if n not in model.GAUGE_FIXED]
    base = model.identity_terms(-SCALE)[:, 0]
    az, el = np.arctan2(dirs[:, 1], dirs[:, 0]), np.arcsin(dirs[:, 2])

    def means(x: np.ndarray) -> np.ndarray:
        v = base.copy()
        v[free] = x[:9]
        a, b = x[9:9 + 14], x[9 + 14:]
        u = np.stack([np.cos(b) * np.cos(a), np.cos(b) * np.sin(a), np.sin(b)], axis=1)
        terms = np.zeros((12, 4))
        terms[:, 0] = v
        return model.inverse(9.80665 * u, terms, None, 0.0).ravel()

    x0 = np.concatenate([base[free], az, el])
    J = _fd_jacobian(means, x0)
    w = 1.0 / noise.mean_var(avg).ravel()
    F = J.T @ (J * w[:, None])
    cov = np.linalg.inv(F)[:9, :9]  # the inverse's block is the Schur complement's inverse
    np.testing.assert_allclose(pred.std[free], np.sqrt(np.diag(cov)), rtol=1e-4)
    assert np.all(pred.std[[0, 1, 3]] == 0)  # the gauge terms


def test_plateaus_are_the_lobatto_points_and_beat_uniform() -> None:
    got = optimal.optimal_plateaus(4, -40.0, 85.0, np.random.default_rng(0))
    mid, half = 22.5, 62.5
    assert got == pytest.approx([-40.0, mid - half / 5**0.5, mid + half / 5**0.5, 85.0],
                                abs=0.01)
    dirs = ds.schedule("faces6")
    noise = NoiseModel(np.full(3, WHITE), np.zeros(3))
    lob = predict(Experiment(dirs, np.full(6, 10.0), True, got), noise, SCALE)
    uniform = optimal.uniform_plateaus(4, -40, 85)
    uni = predict(Experiment(dirs, np.full(6, 10.0), True, uniform), noise, SCALE)
    assert lob.curve_max["S_X"] < uni.curve_max["S_X"]
    one = predict(Experiment(dirs, np.full(6, 10.0), True), noise, SCALE)  # one tumble
    # G-optimal: the largest variance of C(T) over the range is one tumble's (gain 4/K = 1)
    assert lob.curve_max["S_X"] == pytest.approx(one.std[6], rel=1e-3)


def test_d_optimal_design_reaches_the_isotropic_optimum() -> None:
    """Known orientation, equal noise: any design with Σw·u = 0 and Σw·uuᵀ = I/3 is optimal."""
    c = optimal.Criterion("d", True, np.full(3, WHITE), SCALE, 9.80665, np.full(12, np.inf))
    got = optimal.design_poses(c, 7, np.random.default_rng(2), starts=2)
    faces = optimal.equal_shape(c, ds.schedule("faces6"))
    assert got.value == pytest.approx(faces.value, abs=1e-6)
    m = (got.directions * got.shares[:, None]).sum(axis=0)
    np.testing.assert_allclose(m, 0, atol=1e-4)


# ----------------------------------------------------------------------------- targets, rigs
def test_targets_met_in_the_least_time(rig_plan, thermal_plan) -> None:
    for plan in (rig_plan, thermal_plan):
        tg = dict(plan.options.targets)
        worst = 0.0
        for name in model.COEFF_NAMES:
            std = plan.prediction.curve_max[name] if plan.prediction.curve_max else \
                plan.prediction.by_name()[f"{name}.0"]
            worst = max(worst, to_target_units(name, std, SCALE) / tg[name[0]])
        assert worst <= 1.0 + 1e-6
        assert worst > 0.99  # not longer than needed (no hold sits at the minimum here)
        assert min(plan.holds_s) > plan.options.min_hold_s
        for alt in plan.alternatives:  # the standard procedures need more time
            if not alt.name.startswith("ramp"):
                assert alt.chamber_s >= plan.chamber_s * 0.99


def test_faces26_rounding_gives_rig_poses(thermal_plan) -> None:
    rig = ds.schedule("faces26")
    for d in thermal_plan.experiment.directions:
        assert np.min(np.linalg.norm(rig - d, axis=1)) < 1e-12


def test_two_axis_ranges_are_kept() -> None:
    plan = make_plan(PlanOptions(white_raw_sqrt_s=(WHITE,), scale=SCALE, total_s=120.0,
                                 rig=parse_rig("two-axis:0:180:-90:45"), starts=2))
    d = plan.experiment.directions
    assert np.all(np.degrees(np.arcsin(d[:, 2])) <= 45 + 1e-6)  # elevation ≤ 45°
    assert np.all(d[:, 1] >= -1e-6)  # azimuth in 0…180°: the up-direction's y never negative


# ----------------------------------------------------------------------------- predictions hold
def _errors(text: str, units: int) -> np.ndarray:
    from calibfit.app.pipeline import fit_recordings
    from calibfit.app.recipe import plan as steps

    doc = tomllib.loads(text)
    synth = dict(doc["synth"]["planned"])
    scenario = synth.pop("scenario")
    for k in ("output", "seed", "unit_seed"):
        synth.pop(k)
    (fit,) = (s for s in steps(parse_recipe(text, base_dir="/tmp"), synth=False)
              if s.verb == "fit")
    out = []
    for u in range(units):
        scen = ds.make_scenario(scenario, seed=100 + u, unit_seed=100 + u, **synth)
        cal = fit_recordings(scen.recordings, fit.spec)
        out.append(cal.terms[:, 0] - scen.truth.terms[:, 0])
    return np.array(out)


def test_monte_carlo_rmse_matches_the_prediction(rig_plan) -> None:
    """30 units of exactly the planned procedure: Σ(error/predicted)² per family is χ²."""
    units = 30
    err = _errors(plan_recipe(rig_plan), units)
    std = rig_plan.prediction.std
    for fam, idx in (("M", range(0, 6)), ("S", range(6, 9)), ("B", range(9, 12))):
        z2 = float(np.sum((err[:, list(idx)] / std[list(idx)]) ** 2))
        df = units * len(idx)
        lo, hi = stats.chi2.ppf([0.0005, 0.9995], df)
        # the units' noise differs from the plan's by a factor U(0.9, 1.1): E f² = 1.0033
        assert lo * 0.99 < z2 < hi * 1.01, (fam, z2 / df)


# ----------------------------------------------------------------------------- the recipe
def test_written_recipe_runs(tmp_path: Path) -> None:
    out = tmp_path / "plan.toml"
    code, _, err = _cli("plan", "--white-raw-sqrt-s", f"{WHITE}", "--scale", f"{SCALE}",
                        "--target", "S=50ppm", "B=0.1mg", "M=0.3mrad", "--rig", "hand:3",
                        "--starts", "2", "-o", str(out))
    assert code == 0, err
    doc = tomllib.loads(out.read_text())
    assert doc["procedure"]["orientation"] == "unknown"
    assert len(doc["procedure"]["poses"]) == len(doc["procedure"]["hold_s"])
    assert doc["synth"]["planned"]["directions"] == doc["procedure"]["poses"]
    code, _, err = _cli("run", str(out))
    assert code == 0, err
    cal = json.loads((tmp_path / "out" / "plan" / "unit.json").read_text())
    truth = json.loads((tmp_path / "data" / "plan" / "planned.truth.json").read_text())
    assert cal["frame"] == "sensor-x-xy"
    for name in ("S_X", "B_Z", "M_ZY"):
        z = (cal["coefficients"][name][0] - truth["coefficients"][name][0]) / \
            cal["uncertainty"]["std"][name][0]
        assert abs(z) < 5, name


def test_recipe_procedure_is_checked(rig_plan) -> None:
    text = plan_recipe(rig_plan)
    parse_recipe(text, base_dir="/tmp")
    bad = text.replace("hold_s = [", "hold_s = [1.0, ", 1)
    with pytest.raises(RecipeError, match=r"procedure\.hold_s"):
        parse_recipe(bad, base_dir="/tmp")
    bad = text.replace("poses = [\n  [", "poses = [\n  [2.0, 0.0, 0.0],\n  [", 1)
    with pytest.raises(RecipeError, match=r"procedure.poses\[0\]"):
        parse_recipe(bad, base_dir="/tmp")


def test_window_variance_is_the_allan_variance() -> None:
    """Each window mean's variance is the noise command's Allan model at the hold (IEEE 952)."""
    from calibfit.core.noise_model import NoiseTerms, allan_variance

    n = NoiseModel(np.array([0.2, 0.3, 0.4]), np.array([1e-3, 0.0, 2e-3]), 30.0,
                   np.array([0.01, 0.02, 0.0]))
    t = np.array([1.0, 10.0, 100.0, 1000.0])
    for j in range(3):
        terms = NoiseTerms(white=n.white[j], bias_instability=n.flicker[j],
                           random_walk=n.random_walk[j])
        np.testing.assert_allclose(n.mean_var(t)[:, j], allan_variance(terms, t), rtol=1e-12)
