"""Gyroscope on a rate table and magnetometer aligned to an accelerometer (issue 16).

One simulated unit (``data_synth.imu``), fixed seeds: recovery within
Cramér–Rao-derived tolerances (the fits' own standard deviations, checked
against the truth at 4.5σ: with 12 coefficients a false alarm is ~1e-4), the
refusals' wording, the contract's validate keys, apply's outputs, and the
three C headers compiled together.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

import data_synth.imu as imu
from calibfit.app.pipeline import apply_file, fit_files
from calibfit.cli import main
from calibfit.core import model
from calibfit.core.errors import IdentifiabilityError, RecordingError
from calibfit.core.options import FitOptions, HoldoutSpec
from calibfit.io.coefficients import read_coefficients, write_coefficients
from calibfit.io.readers import read_recordings

Z_MAX = 4.5


@pytest.fixture(scope="module")
def unit(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("imu")
    truth = imu.draw_imu(7)
    paths = {"rt": d / "rt.h5", "rt2": d / "rt2.h5", "tb": d / "tb.h5", "tb2": d / "tb2.h5"}
    imu.write_imu(paths["rt"], [imu.rate_table(truth, 1)], truth)
    imu.write_imu(paths["rt2"], [imu.rate_table(truth, 2)], truth)
    imu.write_imu(paths["tb"], [imu.static_tumble(truth, 3, disturbed=1)], truth)
    imu.write_imu(paths["tb2"], [imu.static_tumble(truth, 4)], truth)
    opts = FitOptions(mcmc=False)
    write_coefficients(fit_files([paths["tb"]], opts), d / "accel.json")
    paths["accel"] = d / "accel.json"
    return paths


def _z(cal, truth) -> np.ndarray:
    free = cal.std[:, 0] > 0
    return (cal.terms[free, 0] - truth.terms[free, 0]) / cal.std[free, 0]


def test_rate_table_gyroscope_recovers_the_truth(unit: dict[str, Path]) -> None:
    cal = fit_files([unit["rt"]], FitOptions(sensor="gyroscope", mcmc=False))
    truth = read_coefficients(imu.imu_truth_paths(unit["rt"])["gyroscope"])
    assert cal.sensor_type == "gyroscope" and cal.units_out == "rad/s"
    assert cal.frame == "reference"
    z = _z(cal, truth)
    assert z.size == 12 and np.max(np.abs(z)) < Z_MAX


def test_earth_rate_left_out_biases_the_gyroscope(tmp_path: Path) -> None:
    """Without Earth's rate in rate_reference a good gyroscope's fit sees it: χ² far above."""
    truth = imu.draw_imu(8)
    path = tmp_path / "rt.h5"
    imu.write_imu(path, [imu.rate_table(truth, 1, earth_rate_in_reference=False,
                                        hold_s=30.0)], truth)
    with pytest.warns(Warning, match="residuals sit far above the noise"):
        fit_files([path], FitOptions(sensor="gyroscope", mcmc=False))


def test_rates_about_one_axis_are_refused(tmp_path: Path) -> None:
    truth = imu.draw_imu(7)
    rec = imu.rate_table(truth, 1)
    keep = np.isin(rec.datasets["pose"], [0, 1, 2, 3, 4, 5, 6])  # rest, then x only
    data = {**rec.datasets, "time": rec.datasets["time"][keep],
            "gyro": rec.datasets["gyro"][keep], "pose": rec.datasets["pose"][keep],
            "rate_reference": rec.datasets["rate_reference"][:7]}
    path = tmp_path / "x.h5"
    imu.write_imu(path, [imu.Recorded("x_only", data, rec.attrs)], truth)
    with pytest.raises(IdentifiabilityError, match="rates about one axis only") as info:
        fit_files([path], FitOptions(sensor="gyroscope", mcmc=False))
    assert "platform x" in str(info.value) and "rate_reference" in str(info.value)


def test_gyroscope_without_a_table_takes_the_hand_tumble_method(unit: dict[str, Path]) -> None:
    # no rate_reference: the rotations between the holds (docs/hand-tumble-gyro.md); this
    # tumble's constant-rate moves start and stop between samples, so only the route is checked
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = fit_files([unit["tb"]], FitOptions(sensor="gyroscope", mcmc=False))
    assert cal.fit["method"] == "hand-tumble" and cal.frame == "accelerometer"


def test_missing_dataset_and_field_are_named(unit: dict[str, Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(RecordingError, match="'mag'"):
        fit_files([unit["rt"]], FitOptions(sensor="magnetometer", mcmc=False))
    bad = tmp_path / "nofield.h5"
    shutil.copy(unit["tb2"], bad)
    with h5py.File(bad, "r+") as fh:
        del fh["recordings/tumble"].attrs["field_ut"]
    assert main(["fit", str(bad), "--sensor", "magnetometer", "-o",
                 str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("calibfit: error:") and "field_ut" in err and "longitude_deg" in err


def test_field_from_the_geomagnetic_model(unit: dict[str, Path], tmp_path: Path) -> None:
    site = tmp_path / "site.h5"
    shutil.copy(unit["tb2"], site)
    with h5py.File(site, "r+") as fh:
        g = fh["recordings/tumble"]
        del g.attrs["field_ut"]
        g.attrs.update({"longitude_deg": 11.0, "date": "2026-12-16"})
    rec = read_recordings(site, sensor="magnetometer")[0]
    assert 40.0 < rec.g_local < 55.0  # WMM at 48° N, 11° E: about 48 µT


def test_magnetometer_aligned_recovers_the_truth_and_warns(unit: dict[str, Path]) -> None:
    with pytest.warns(Warning, match="field disturbed"):
        cal = fit_files([unit["tb"]], FitOptions(sensor="magnetometer", mcmc=False,
                                                 accel=str(unit["accel"])))
    truth = read_coefficients(imu.imu_truth_paths(unit["tb"])["magnetometer"])
    assert cal.frame == "accelerometer" and cal.units_out == "uT"
    z = _z(cal, truth)
    assert z.size == 12 and np.max(np.abs(z)) < Z_MAX
    assert abs(cal.fit["alignment"]["dip_deg"] - 64.0) < 0.05


def test_validate_keys_and_apply(unit: dict[str, Path], tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    g, m = tmp_path / "g.json", tmp_path / "m.json"
    assert main(["fit", str(unit["rt"]), "--sensor", "gyroscope", "--no-mcmc", "-o", str(g)]) == 0
    assert main(["fit", str(unit["tb"]), "--sensor", "magnetometer", "--no-mcmc", "--accel",
                 str(unit["accel"]), "-o", str(m)]) == 0
    capsys.readouterr()
    assert main(["validate", str(g), str(unit["rt2"]), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    rate = doc["overall"]["rate_residual_dps_rms"]
    assert doc["overall"]["pass"] and 0 < rate < 3 * doc["overall"][
        "expected_rate_residual_dps_rms"]
    assert main(["validate", str(m), str(unit["tb2"]), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)["recordings"]["tumble"]
    assert 0 < rec["norm_residual_ut_rms"] < 3 * rec["expected_norm_residual_ut_rms"]
    assert 0 < rec["dip_residual_deg_rms"] < 0.1
    out = tmp_path / "applied.h5"
    assert main(["apply", str(m), str(unit["tb2"]), "-o", str(out)]) == 0
    with h5py.File(out, "r") as fh:
        grp = fh["recordings/tumble"]
        mag = grp["mag"][()]
        pose = grp["pose"][()]
        assert grp.attrs["units"] == "uT" and "accel" not in grp
    norms = np.linalg.norm(mag[pose >= 0], axis=1)
    assert abs(np.median(norms) - 49.5) < 0.1  # the simulated field's magnitude


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_three_headers_compile_together(unit: dict[str, Path], tmp_path: Path) -> None:
    g, m = tmp_path / "g.json", tmp_path / "m.json"
    assert main(["fit", str(unit["rt"]), "--sensor", "gyroscope", "--no-mcmc", "-o", str(g)]) == 0
    assert main(["fit", str(unit["tb"]), "--sensor", "magnetometer", "--no-mcmc",
                 "-o", str(m)]) == 0
    for src, name in ((unit["accel"], "a.h"), (g, "g.h"), (m, "m.h")):
        assert main(["export", str(src), "--format", "c-header", "-o", str(tmp_path / name)]) == 0
    cal = read_coefficients(g)
    raw = cal.terms[9:12, 0] - 1000.0
    values = ", ".join(repr(float(x)) for x in raw)
    (tmp_path / "t.c").write_text(
        '#include "a.h"\n#include "g.h"\n#include "m.h"\n#include <stdio.h>\n'
        f"int main(void) {{ double r[3] = {{{values}}}, o[3];\n"
        "  calibfit_correct_gyro(r, 25.0, o);\n"
        '  printf("%.17g %.17g %.17g\\n", o[0], o[1], o[2]);\n'
        "  calibfit_correct(r, 25.0, o); calibfit_correct_mag(r, 25.0, o); return 0; }\n")
    exe = tmp_path / "t"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-Wextra", "-o", str(exe),
                    str(tmp_path / "t.c")], check=True, cwd=tmp_path)
    got = np.array(subprocess.run([str(exe)], capture_output=True, text=True,
                                  check=True).stdout.split(), dtype=float)
    want = model.forward(raw, cal.terms, 25.0, cal.b_d)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def _thermal_tables(tmp_path: Path) -> tuple[list[Path], imu.ImuTruth]:
    truth = imu.draw_imu(5, thermal=True)
    paths = []
    for k, temp in enumerate((-10.0, 5.0, 20.0, 35.0, 50.0)):
        p = tmp_path / f"rt{k}.h5"
        imu.write_imu(p, [imu.rate_table(truth, k, temperature_c=temp, name=f"rt_{k}",
                                         hold_s=5.0)], truth)
        paths.append(p)
    return paths, truth


def test_rate_table_thermal_cubic(tmp_path: Path) -> None:
    """Five chamber temperatures on the table: every one of the 48 terms within 4.5σ."""
    paths, truth = _thermal_tables(tmp_path)
    cal = fit_files(paths, FitOptions(sensor="gyroscope", mcmc=False))
    assert cal.is_thermal and cal.valid_temperature_c == pytest.approx((-10.0, 50.0), abs=0.1)
    free = cal.std > 0
    z = (cal.terms[free] - truth.gyro.terms[free]) / cal.std[free]
    assert z.size == 48 and np.max(np.abs(z)) < Z_MAX


@pytest.mark.slow
def test_rate_table_thermal_mcmc(tmp_path: Path) -> None:
    paths, truth = _thermal_tables(tmp_path)
    cal = fit_files(paths, FitOptions(sensor="gyroscope", mcmc=True, seed=1))
    assert cal.uncertainty_method == "mcmc" and cal.sensor_type == "gyroscope"
    z = (cal.terms - truth.gyro.terms) / cal.std
    assert np.max(np.abs(z)) < Z_MAX


def test_report_per_sensor(unit: dict[str, Path], tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    g, m = tmp_path / "g.json", tmp_path / "m.json"
    assert main(["fit", str(unit["rt"]), "--sensor", "gyroscope", "--no-mcmc", "-o", str(g)]) == 0
    assert main(["fit", str(unit["tb"]), "--sensor", "magnetometer", "--no-mcmc", "--accel",
                 str(unit["accel"]), "-o", str(m)]) == 0
    assert main(["report", str(g), "--data", str(unit["rt"]), "--validate", str(unit["rt2"]),
                 "-o", str(tmp_path / "g.html")]) == 0
    html = (tmp_path / "g.html").read_text()
    assert "counts/(rad/s)" in html and "RMS |Ω−ω| (°/s)" in html and "m/s^2" not in html
    assert main(["report", str(m), "--data", str(unit["tb"]), "--validate", str(unit["tb2"]),
                 "-o", str(tmp_path / "m.html")]) == 0
    html = (tmp_path / "m.html").read_text()
    assert "counts/(uT)" in html and "RMS dip residual (°)" in html
    capsys.readouterr()
    assert main(["report", str(g)]) == 0
    text = capsys.readouterr().out
    assert "RMS reference residual (°/s)" in text and "RMS norm residual" not in text


def test_batch_unit_fits_the_asked_sensor(unit: dict[str, Path], tmp_path: Path) -> None:
    """A batch unit (the Dask task, run here directly) reads and fits the --sensor triad."""
    from calibfit.app.batch.scan import scan_inputs  # reason: batch pulls in dask
    from calibfit.app.batch.unit import fit_unit  # reason: batch pulls in dask

    (spec,) = scan_inputs([unit["rt"]])
    res = fit_unit(spec, FitOptions(sensor="gyroscope", mcmc=False, progress=False),
                   str(tmp_path), report=False)
    assert res.status == "ok", res.error
    cal = read_coefficients(tmp_path / spec.folder / "coefficients.json")
    assert cal.sensor_type == "gyroscope" and cal.frame == "reference"


def test_batch_refuses_accel(unit: dict[str, Path], tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["batch", str(unit["tb"]), "-o", str(tmp_path / "out"), "--sensor",
                 "magnetometer", "--accel", str(unit["accel"])]) == 2
    assert "--accel" in capsys.readouterr().err


def test_synth_imu_scenarios_end_to_end(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """calibfit synth → fit (three sensors) → validate, from the command line alone."""
    rt, tb, tb2 = tmp_path / "rt.h5", tmp_path / "tb.h5", tmp_path / "tb2.h5"
    assert main(["synth", "--scenario", "imu-rate-table", "-o", str(rt), "--unit-seed", "9",
                 "--seed", "1"]) == 0
    assert main(["synth", "--scenario", "imu-tumble", "-o", str(tb), "--unit-seed", "9",
                 "--seed", "2"]) == 0
    assert main(["synth", "--scenario", "imu-tumble", "-o", str(tb2), "--unit-seed", "9",
                 "--seed", "3"]) == 0
    for s in ("accelerometer", "gyroscope", "magnetometer"):
        assert (tmp_path / f"rt.{s}.truth.json").exists()
    assert read_coefficients(tmp_path / "rt.truth.json").sensor_type == "gyroscope"
    a, g, m = (tmp_path / f"{k}.json" for k in "agm")
    assert main(["fit", str(tb), "--no-mcmc", "-o", str(a)]) == 0
    assert main(["fit", str(rt), "--sensor", "gyroscope", "--no-mcmc", "-o", str(g)]) == 0
    assert main(["fit", str(tb), "--sensor", "magnetometer", "--accel", str(a), "--no-mcmc",
                 "-o", str(m)]) == 0
    truth = read_coefficients(tmp_path / "tb.magnetometer.truth.json")
    assert np.max(np.abs(_z(read_coefficients(m), truth))) < Z_MAX
    capsys.readouterr()
    assert main(["validate", str(m), str(tb2)]) == 0
    out = capsys.readouterr().out
    assert "dip residual" in out and "PASS" in out
    assert main(["synth", "--scenario", "imu-tumble", "-o", str(tmp_path / "x.csv"),
                 "--csv"]) == 2


def test_thermal_magnetometer_aligned(tmp_path: Path) -> None:
    """Five temperatures: the aligned magnetometer's 48 terms within 4.5σ, χ² near its dof."""
    truth = imu.draw_imu(6, thermal=True)
    paths = []
    for k, temp in enumerate((-10.0, 5.0, 20.0, 35.0, 50.0)):
        p = tmp_path / f"tb{k}.h5"
        imu.write_imu(p, [imu.static_tumble(truth, k, temperature_c=temp, name=f"tb_{k}",
                                            hold_s=3.0)], truth)
        paths.append(p)
    write_coefficients(fit_files(paths, FitOptions(mcmc=False)), tmp_path / "a.json")
    cal = fit_files(paths, FitOptions(sensor="magnetometer", accel=str(tmp_path / "a.json")))
    assert cal.frame == "accelerometer" and cal.is_thermal
    assert cal.uncertainty_method == "laplace"  # no MCMC for an aligned magnetometer
    al = cal.fit["alignment"]
    assert al["order"] == 3 and abs(al["chi2"] / al["dof"] - 1) < 0.35  # ~4σ of χ²(191)
    free = cal.std > 0
    z = (cal.terms[free] - truth.mag.terms[free]) / cal.std[free]
    assert z.size == 48 and np.max(np.abs(z)) < Z_MAX


def test_accel_option_where_it_has_no_use(unit: dict[str, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.json"
    assert main(["fit", str(unit["tb"]), "--accel", str(unit["accel"]), "-o", str(out)]) == 2
    assert main(["fit", str(unit["rt"]), "--sensor", "gyroscope", "--no-mcmc", "--accel",
                 str(unit["accel"]), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("calibfit: error:") == 2 and "rate table fixes" in err
    assert not out.exists()


def test_gyroscope_holdout_inside_fit(unit: dict[str, Path]) -> None:
    cal = fit_files([unit["rt"]], FitOptions(sensor="gyroscope", mcmc=False,
                                             holdout=HoldoutSpec(every=4)))
    ov = cal.fit["holdout"]["validation"]["overall"]
    assert ov["pass"] and ov["rate_residual_dps_rms"] < 3 * ov["expected_rate_residual_dps_rms"]
    assert ov["norm_residual_mg_rms"] is None


def test_streamed_equals_in_memory(unit: dict[str, Path], tmp_path: Path) -> None:
    """The chunked reader reads the sensor's dataset too: same fit, same apply, bit for bit."""
    opts = FitOptions(sensor="gyroscope", mcmc=False)
    whole = fit_files([unit["rt"]], opts, streaming=False)
    parts = fit_files([unit["rt"]], opts, streaming=True, chunk_samples=1000)
    assert np.array_equal(whole.terms, parts.terms) and np.array_equal(whole.std, parts.std)
    write_coefficients(whole, tmp_path / "g.json")
    apply_file(tmp_path / "g.json", unit["rt2"], tmp_path / "a.h5", streaming=False)
    apply_file(tmp_path / "g.json", unit["rt2"], tmp_path / "b.h5", streaming=True,
               chunk_samples=777)
    with h5py.File(tmp_path / "a.h5", "r") as fa, h5py.File(tmp_path / "b.h5", "r") as fb:
        ga, gb = fa["recordings/rate_table"], fb["recordings/rate_table"]
        assert np.array_equal(ga["gyro"][()], gb["gyro"][()])
        assert ga.attrs["units"] == "rad/s" and "rate_reference" in ga


def test_apply_writes_every_sensor_beside_the_first(unit: dict[str, Path], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    m = tmp_path / "m.json"
    assert main(["fit", str(unit["tb"]), "--sensor", "magnetometer", "--no-mcmc", "--accel",
                 str(unit["accel"]), "-o", str(m)]) == 0
    out = tmp_path / "both.h5"
    assert main(["apply", str(unit["accel"]), str(unit["tb2"]), "-o", str(out), "--also",
                 str(m)]) == 0
    with h5py.File(out, "r") as fh:
        g = fh["recordings/tumble"]
        accel, mag, pose = g["accel"][()], g["mag"][()], g["pose"][()]
        assert g["accel"].attrs["units"] == "m/s^2" and g["mag"].attrs["units"] == "uT"
        assert fh.attrs["calibfit_magnetometer_coefficients"] == str(m)
    still = pose >= 0
    assert abs(np.median(np.linalg.norm(accel[still], axis=1)) - 9.8089) < 0.01
    # the field's angle to specific force is the site's: 90° + 64° of dip
    cosang = np.einsum("ij,ij->i", accel[still], mag[still]) / (
        np.linalg.norm(accel[still], axis=1) * np.linalg.norm(mag[still], axis=1))
    assert abs(np.degrees(np.arccos(np.median(cosang))) - 154.0) < 0.1
    capsys.readouterr()
    assert main(["apply", str(m), str(unit["tb2"]), "-o", str(tmp_path / "x.h5"), "--also",
                 str(m)]) == 2
    assert "one coefficient file per sensor" in capsys.readouterr().err


def test_autopilot_exports_write_a_gyroscope_as_gyroscope_parameters(
        unit: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A gyroscope's file becomes the firmware's gyro parameters, never its accelerometer's."""
    g = tmp_path / "g.json"
    write_coefficients(fit_files([unit["rt"]], FitOptions(sensor="gyroscope", mcmc=False)), g)
    coeffs = json.loads(g.read_text())["coefficients"]
    k = float(np.mean([abs(coeffs[f"S_{a}"][0]) for a in "XYZ"]))  # counts per rad/s
    expected = {"px4": ("CAL_GYRO0_XOFF", "CAL_ACC"), "ardupilot": ("INS_GYROFFS_X", "INS_ACC"),
                "vectornav": ("$VNWRG,84,", "$VNWRG,25,")}
    for fmt, (gyro_name, accel_name) in expected.items():
        out = tmp_path / fmt
        args = ["export", str(g), "--format", fmt, "-o", str(out)]
        extra = (["--device-id", "1246474"] if fmt == "px4" else []) + ["--nominal-scale", repr(k)]
        assert main(args + extra) == 0, \
            capsys.readouterr().err
        text = out.read_text()
        assert gyro_name in text and accel_name not in text
    capsys.readouterr()
    assert main(["export", str(g), "--format", "csv", "-o", str(tmp_path / "g.csv")]) == 0
    assert "counts/(rad/s)" in (tmp_path / "g.csv").read_text()
