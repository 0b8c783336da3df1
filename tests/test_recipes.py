"""Recipes (``calibfit run``): every recipe of ``recipes/`` end to end, and the schema checks.

Every recipe runs on its own ``[synth]`` data, written with every output under
``tmp_path`` (``base_dir``). Sizes are kept small with ``--set`` overrides
where a recipe's defaults are larger than a test needs.

The recovery check compares the fitted coefficients with the simulated truth
at temperatures the fit saw, in units of the fit's own stated standard
deviation (propagated through the polynomial terms with the covariance).
Those deviations are verified elsewhere (benchmarks) to sit at the
Cramér–Rao bound, so a correct run is within 5σ with probability
1 − 6·10⁻⁷ per comparison; a recipe that fed the wrong files, the wrong
gravity or the wrong options into the fit shows up as tens of σ.
"""

from __future__ import annotations

import hashlib
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from calibfit.app.recipe import (
    RecipeError,
    apply_metadata,
    check_recipe,
    load_recipe,
    parse_recipe,
    run_recipe,
)
from calibfit.core import model
from calibfit.io.coefficients import read_coefficients

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
#: Overrides that keep each recipe's data small (the recipe itself is unchanged).
SMALL = {
    "thermal_plateaus": ["synth.plateaus.temperatures=[-40.0, 0.0, 40.0, 85.0]",
                         "synth.plateaus.hold_s=1.5"],
    "thermal_ramp": ["synth.ramp.n_tumbles=4"],
    "bias_soak": ["synth.soak.soak_s=20.0", "synth.soak.soak_window_s=8.0"],
    "soak_only": ["synth.soak.soak_s=20.0", "synth.soak.soak_window_s=8.0",
                  "synth.check.soak_s=20.0", "synth.check.soak_window_s=8.0"],
}
Z_MAX = 5.0


def _sigma_at(cal, t: float) -> np.ndarray:
    """Standard deviation of each coefficient's value at temperature t (covariance)."""
    x = (t - model.REFERENCE_TEMPERATURE_C) ** np.arange(model.N_TERMS)
    if cal.covariance is None:
        return np.sqrt((cal.std**2) @ (x**2))
    out = np.empty(len(model.COEFF_NAMES))
    for i in range(len(model.COEFF_NAMES)):
        sl = slice(i * model.N_TERMS, (i + 1) * model.N_TERMS)
        out[i] = np.sqrt(max(x @ cal.covariance[sl, sl] @ x, 0.0))
    return out


def _eval_temperatures(cal) -> list[float]:
    fit = cal.fit
    if fit.get("groups"):
        return [float(g["temperature_c"]) for g in fit["groups"]]
    return [float(fit["temperature_c"])]


def _z_scores(cal, truth) -> np.ndarray:
    rows = []
    for t in _eval_temperatures(cal):
        sig = _sigma_at(cal, t)
        d = cal.values_at(t) - truth.values_at(t)
        rows.append(np.where(sig > 0, d / np.where(sig > 0, sig, 1.0), 0.0))
    return np.array(rows)


def _soak_z_scores(cal, truth, a: np.ndarray) -> np.ndarray:
    """Relative offset curve against the truth: (ΔB_fit − Δv)/σ at the soak's temperatures.

    A soak at specific force ``a`` reads ``v(T) = B(T) − S(T)∘(M(T)⁻¹·a)`` (B_D = 0), so a
    soak-only fit's ``B(T) − B(T_ref)`` estimates ``v(T) − v(T_ref)``; σ from its covariance.
    """
    t_ref = cal.fit["soak"]["reference_temperature_c"]

    def v(t):
        M, S, B = model.unpack(truth.values_at(t))
        return B - S * np.linalg.solve(M, a)

    rows = []
    for g in cal.fit["soak"]["soak_groups"]:
        t = g["temperature_c"]
        if abs(t - t_ref) < 1.0:
            continue
        x = (np.array([t, t_ref]) - model.REFERENCE_TEMPERATURE_C)[:, None] ** np.arange(4)
        dx = x[0] - x[1]
        d = cal.values_at(t)[9:12] - cal.values_at(t_ref)[9:12] - (v(t) - v(t_ref))
        sig = [np.sqrt(dx @ cal.covariance[c * 4:c * 4 + 4, c * 4:c * 4 + 4] @ dx)
               for c in range(9, 12)]
        rows.append(d / np.array(sig))
    return np.array(rows)


@pytest.mark.parametrize("name", sorted(p.stem for p in RECIPES.glob("*.toml")))
def test_recipe_end_to_end(name: str, tmp_path: Path) -> None:
    path = RECIPES / f"{name}.toml"
    recipe = load_recipe(path, base_dir=tmp_path, overrides=SMALL.get(name, []))
    assert recipe.section("synth"), f"{name}: every recipe must be runnable on its own [synth]"
    with warnings.catch_warnings():  # lossy exports and thermal order notes warn by design
        warnings.simplefilter("ignore")
        result = run_recipe(recipe, echo=None)
    assert result.status == 0
    assert result.passed is True
    for p in result.written:
        assert p.is_file() and p.stat().st_size > 0, p
        assert tmp_path in p.parents, f"{p} written outside base_dir"
    outs = recipe.section("outputs")
    coeffs = tmp_path / outs["coefficients"]
    cal = read_coefficients(coeffs)
    prov = cal.provenance["recipe"]
    text = path.read_text(encoding="utf-8")
    assert prov["text"] == text
    assert prov["sha256"] == hashlib.sha256(text.encode()).hexdigest()
    assert prov["overrides"] == SMALL.get(name, [])
    for entry in cal.provenance["inputs"]:
        assert Path(entry["path"]).is_file()
    # fit agrees with the simulated unit within the fit's own uncertainty
    first = next(iter(recipe.section("synth").values()))
    truth = read_coefficients(tmp_path / Path(first["output"]).with_suffix(".truth.json"))
    if cal.fit.get("mode") == "soak-only":  # nominal M, S: only the offset curve is fitted
        import h5py  # reason: only this recipe needs the recording's g_local

        with h5py.File(tmp_path / first["output"], "r") as fh:
            g_local = float(fh["recordings/soak"].attrs["g_local"])
        z = _soak_z_scores(cal, truth, g_local * np.array([0.0, 0.0, -1.0]))
    else:
        z = _z_scores(cal, truth)
    if cal.fit.get("mode") == "bias-only":  # M, S constant from the room tumble by design
        z = z[:, 9:]
    assert np.abs(z).max() < Z_MAX, (name, np.round(z, 1))
    # the validation file says what the run said
    if "validation" in outs:
        doc = json.loads((tmp_path / outs["validation"]).read_text())
        if result.validation is not None:
            assert doc["overall"]["pass"] is True
            if cal.sensor_type == "gyroscope":  # contract §5: the rate residual, °/s
                ov = doc["overall"]
                assert ov["rate_residual_dps_rms"] < 3 * ov["expected_rate_residual_dps_rms"]
            else:
                assert doc["overall"]["norm_residual_mg_rms"] < doc["overall"]["norm_limit_mg"]
        if result.holdout is not None:
            assert doc["holdout"]["overall"]["pass"] is True
    if recipe.section("magnetometer"):
        _check_magnetometer(recipe, result, tmp_path, first)
    for e in outs.get("exports", []):
        out = tmp_path / e["path"]
        assert out.is_file()
        _check_autopilot_names(e, out, tmp_path, recipe)
        if e["format"] == "c-header":  # calibfit_correct, or its gyro / mag name (contract §5)
            assert re.search(r"void calibfit_correct(_gyro|_mag)?\(const double raw\[3\]",
                             out.read_text())


#: The parameter prefixes of each sensor in an autopilot file (instance 0 / IMU 1).
AUTOPILOT_PREFIXES = {
    "px4": {"accelerometer": ("CAL_ACC0_", "TC_A0_", "TC_A_"),
            "gyroscope": ("CAL_GYRO0_", "TC_G0_", "TC_G_"),
            "magnetometer": ("CAL_MAG0_",)},
    "ardupilot": {"accelerometer": ("INS_ACCOFFS_", "INS_ACCSCAL_", "INS_ACC1_", "INS_TCAL1_ACC1_"),
                  "gyroscope": ("INS_GYROFFS_", "INS_GYR1_", "INS_TCAL1_GYR1_"),
                  "magnetometer": ("COMPASS_",)},
}
#: The parameters a whole-IMU recipe's files must hold: offsets, scales, soft iron.
AUTOPILOT_NAMES = {
    "px4": {"accelerometer": ("CAL_ACC0_XOFF", "CAL_ACC0_ZSCALE", "CAL_ACC0_ID"),
            "gyroscope": ("CAL_GYRO0_XOFF", "CAL_GYRO0_ZOFF", "CAL_GYRO0_ID"),
            "magnetometer": ("CAL_MAG0_XOFF", "CAL_MAG0_ZSCALE", "CAL_MAG0_ZODIAG",
                             "CAL_MAG0_ID")},
    "ardupilot": {"accelerometer": ("INS_ACCOFFS_X", "INS_ACCSCAL_Z"),
                  "gyroscope": ("INS_GYROFFS_X", "INS_GYROFFS_Z"),
                  "magnetometer": ("COMPASS_OFS_X", "COMPASS_DIA_Z", "COMPASS_ODI_Z")},
}


def _check_autopilot_names(entry, out: Path, tmp_path: Path, recipe) -> None:
    """A PX4 / ArduPilot file holds its own sensor's parameters and none of another's."""
    fmt = entry["format"]
    if fmt not in AUTOPILOT_PREFIXES:
        return
    which = entry.get("coefficients", "fit")
    src = {"fit": recipe.section("outputs")["coefficients"],
           "accel": recipe.section("model").get("accel_out"),
           "mag": recipe.section("magnetometer").get("coefficients")}[which]
    sensor = read_coefficients(tmp_path / src).sensor_type
    rows = {(r := line.split())[2 if fmt == "px4" else 0]: r[3 if fmt == "px4" else 1]
            for line in out.read_text().splitlines() if line.strip() and line[0] != "#"}
    own = AUTOPILOT_PREFIXES[fmt][sensor]
    assert rows and any(n.startswith(own) for n in rows), out.name
    for other, prefixes in AUTOPILOT_PREFIXES[fmt].items():
        if other != sensor:
            assert not [n for n in rows if n.startswith(prefixes)], (out.name, other)
    if recipe.section("magnetometer"):  # the whole-IMU recipe: every sensor's own names
        for name in AUTOPILOT_NAMES[fmt][sensor]:
            assert name in rows, (out.name, name)
        if fmt == "px4":  # CAL_<S>0_ID holds the device id given
            assert int(rows[AUTOPILOT_NAMES[fmt][sensor][-1]]) == entry["device_id"]


def _check_magnetometer(recipe, result, tmp_path: Path, first) -> None:
    """A ``[magnetometer]`` fit: its file, against the unit's magnetometer truth, checked on
    the held-out files (contract §5 keys in the validation file)."""
    mag_path = tmp_path / recipe.section("magnetometer")["coefficients"]
    mag = read_coefficients(mag_path)
    assert mag.sensor_type == "magnetometer" and mag.frame == "accelerometer"
    assert result.magnetometer is not None and mag_path in result.written
    truth = read_coefficients(
        tmp_path / Path(first["output"]).with_name(Path(first["output"]).stem
                                                   + ".magnetometer.truth.json"))
    z = _z_scores(mag, truth)
    assert np.abs(z).max() < Z_MAX, np.round(z, 1)
    assert result.mag_validation is not None and result.mag_validation.passed
    doc = json.loads((tmp_path / recipe.section("outputs")["validation"]).read_text())
    ov = doc["magnetometer"]["overall"]
    assert ov["pass"] is True and doc["magnetometer"]["sensor_type"] == "magnetometer"
    assert ov["windows"] >= 6  # held-out holds, not one lucky window
    if "report" in recipe.section("magnetometer"):
        assert (tmp_path / recipe.section("magnetometer")["report"]) in result.written
    if recipe.section("outputs").get("report_also"):  # one report of the whole unit
        html = (tmp_path / recipe.section("outputs")["report"]).read_text(encoding="utf-8")
        for kind in ("gyroscope", "accelerometer", "magnetometer"):
            assert f'id="{kind}-coefficients"' in html, kind


def test_imu_hand_tumble_is_three_sensors() -> None:
    """One recipe: three coefficient files, each checked, six autopilot files (issue 16)."""
    recipe = load_recipe(RECIPES / "imu_hand_tumble.toml")
    steps = check_recipe(recipe)
    names = [s.name for s in steps]
    assert "fit.magnetometer" in names and "validate.magnetometer" in names
    assert names.index("fit") < names.index("fit.magnetometer") < names.index("validate")
    fit = next(s for s in steps if s.name == "fit.magnetometer")
    assert "--sensor=magnetometer" in fit.argv
    assert f"--accel={recipe.resolve(recipe.section('model')['accel_out'])}" in fit.argv
    exports = recipe.section("outputs")["exports"]
    auto = {(e["format"], e.get("coefficients", "fit")) for e in exports
            if e["format"] in ("px4", "ardupilot")}
    assert auto == {(f, c) for f in ("px4", "ardupilot") for c in ("fit", "accel", "mag")}
    assert all("device_id" in e for e in exports if e["format"] == "px4")


def test_demo_is_the_whole_procedure() -> None:
    recipe = load_recipe(RECIPES / "demo.toml")
    verbs = [s.verb for s in check_recipe(recipe)]
    assert verbs[:2] == ["synth", "synth"]
    assert verbs[2:] == ["fit", "validate", "export", "export", "report"]
    fmts = [e["format"] for e in recipe.section("outputs")["exports"]]
    assert "c-header" in fmts and {"px4", "ardupilot"} & set(fmts)
    assert recipe.section("mcmc").get("enabled", True) is True


def test_every_recipe_is_documented() -> None:
    for path in RECIPES.glob("*.toml"):
        head = path.read_text().split("\n\n")[0]
        assert head.startswith(f"# {path.name}"), path
        assert len(head.splitlines()) >= 8, f"{path.name}: describe the procedure at the top"


# ----------------------------------------------------------------------------- bad recipes
MINIMAL = """
[inputs]
fit = "data.h5"
[outputs]
coefficients = "c.json"
"""


@pytest.mark.parametrize(("extra", "field", "words"), [
    ("[mcmc]\nwalkers = \"many\"\n", "mcmc.walkers", "expected integer, got string 'many'"),
    ("[mcmc]\nwalker = 3\n", "mcmc.walker", "unknown key"),
    ("[mcmcc]\nseed = 1\n", "mcmcc", "unknown section"),
    ("[metadata]\nB_D = [1, 2]\n", "metadata.B_D", "expected number or array of 3 numbers"),
    ("[metadata]\nheight_m = 100.0\n", "metadata.height_m", "latitude_deg"),
    ("[model]\norientation = \"sideways\"\n", "model.orientation", "invalid choice"),
    ("[model]\norder = 7\n", "model.order", "invalid choice"),
    ("[model]\nplateau_gap_c = -1.0\n", "model.plateau_gap_c", "positive"),
    ("[windows]\ntrim_s = -1.0\n", "windows.trim_s", "≥ 0"),
    ("[windows.detector]\nwindow = 1.0\n", "windows.detector.window", "unknown detector option"),
    ("[holdout]\nevery = 1\n", "holdout.every", "≥ 2"),
    ("[[outputs.exports]]\nformat = \"pdf\"\npath = \"x\"\n", "outputs.exports[0].format",
     "unknown export format"),
    ("[[outputs.exports]]\nformat = \"csv\"\n", "outputs.exports[0].path", "required"),
    ("[synth.a]\nscenario = \"rig27\"\noutput = \"x.h5\"\n", "synth.a.scenario",
     "unknown scenario"),
    ("[synth.a]\nscenario = \"rig6\"\noutput = \"x.h5\"\nhold = 3\n", "synth.a.hold",
     "unknown key"),
    ("[synth.a]\nscenario = \"rig6\"\noutput = \"x.h5\"\nhold_s = \"long\"\n", "synth.a.hold_s",
     "expected number, got string"),
    ("recipe_version = 9\n", "recipe_version", "upgrade calibfit"),
    ("[magnetometer]\nreport = \"m.html\"\n", "magnetometer.coefficients", "required"),
    ("[magnetometer]\ncoefficients = \"m.json\"\n", "magnetometer.accel", "model.accel_out"),
    ("[[outputs.exports]]\nformat = \"csv\"\npath = \"x\"\ncoefficients = \"mag\"\n",
     "outputs.exports[0].coefficients", "[magnetometer]"),
])
def test_bad_recipe_names_the_key(extra: str, field: str, words: str, tmp_path: Path) -> None:
    text = (extra + MINIMAL) if not extra.startswith("[") else (MINIMAL + extra)
    with pytest.raises(RecipeError) as info:
        check_recipe(parse_recipe(text, path=tmp_path / "r.toml"))
    assert info.value.field == field
    assert words in str(info.value)
    assert str(tmp_path / "r.toml") in str(info.value)


def test_bad_recipe_cli_exit_2_and_nothing_written(tmp_path: Path, cli) -> None:
    (tmp_path / "r.toml").write_text(MINIMAL + "[mcmc]\nseed = 1.5\n")
    status, _out, err = cli("run", tmp_path / "r.toml")
    assert status == 2
    assert err.startswith("calibfit: error: ") and err.count("\n") == 1
    assert "field 'mcmc.seed': expected integer, got number 1.5" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.toml"]


def test_missing_input_is_named(tmp_path: Path, cli) -> None:
    (tmp_path / "r.toml").write_text(MINIMAL.replace('"data.h5"', '["data/*.h5"]'))
    status, _, err = cli("run", tmp_path / "r.toml")
    assert status == 2
    assert "field 'inputs.fit[0]': 'data/*.h5' matches no file" in err


def test_not_toml(tmp_path: Path, cli) -> None:
    (tmp_path / "r.toml").write_text("[inputs\n")
    status, _, err = cli("run", tmp_path / "r.toml")
    assert status == 2 and "not valid TOML" in err


def test_check_prints_the_commands_and_writes_nothing(tmp_path: Path, cli) -> None:
    status, out, err = cli("run", RECIPES / "rig26.toml", "--check", "--base-dir", tmp_path)
    assert status == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("calibfit synth -o ")
    assert any(line.startswith("calibfit fit ") and "--orientation=known" in line
               for line in lines)
    assert "OK" in lines[-1]
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- metadata
def test_metadata_overrides_in_memory_only(tmp_path: Path) -> None:
    from calibfit.core.gravity import normal_gravity
    from calibfit.io.readers import read_recordings

    recipe = load_recipe(RECIPES / "six_face_check.toml", base_dir=tmp_path, overrides=[
        "metadata.latitude_deg=10.0", "metadata.height_m=2000.0",
        "metadata.sensor_id=\"LAB-7\"", "metadata.B_D=[1.0, 2.0, 3.0]",
    ])
    result = run_recipe(recipe, echo=None)
    data = tmp_path / "data/six_face_check/faces.h5"
    on_disk = read_recordings([data])[0]
    assert on_disk.sensor_id != "LAB-7" and not np.any(on_disk.b_d)
    mod = apply_metadata([on_disk], recipe.section("metadata"))[0]
    assert mod.g_local == pytest.approx(normal_gravity(10.0, 2000.0), abs=1e-12)
    assert mod.sensor_id == "LAB-7" and list(mod.b_d) == [1.0, 2.0, 3.0]
    assert mod.attrs["recipe_overrides"] == ["B_D", "height_m", "latitude_deg", "sensor_id"]
    cal = result.calibration
    assert cal.sensor_id == "LAB-7" and list(cal.b_d) == [1.0, 2.0, 3.0]
    assert cal.provenance["recipe"]["metadata"]["latitude_deg"] == 10.0
    # the inputs are the files synth wrote, unchanged (their hash is in the provenance)
    sha = {e["path"]: e["sha256"] for e in cal.provenance["inputs"]}
    assert sha[str(data)] == hashlib.sha256(data.read_bytes()).hexdigest()


def test_bad_metadata_value_names_the_key(tmp_path: Path) -> None:
    recipe = load_recipe(RECIPES / "six_face_check.toml", base_dir=tmp_path,
                         overrides=["metadata.g_local=98.0665"])
    with pytest.raises(RecipeError) as info:
        run_recipe(recipe, echo=None)
    assert info.value.field == "metadata.g_local"
    assert "9.7 … 9.9" in str(info.value)


def test_strict_acceptance_failure_exits_1(tmp_path: Path, cli) -> None:
    # a 0.001 mg limit no real tumble meets (noise_factor 0 makes it absolute)
    status, out, err = cli("run", RECIPES / "six_face_check.toml", "--base-dir", tmp_path,
                           "--set", "acceptance.max_norm_mg=0.001",
                           "--set", "acceptance.noise_factor=0")
    assert status == 1, err
    assert "held-out check FAIL" in out
    assert (tmp_path / "out/six_face_check/unit.json").is_file()
