"""One report for a whole IMU: ``calibfit report ACCEL.json --also GYRO.json --also MAG.json``.

Three calibrations built here (the accelerometer of ``conftest.good_calibration``,
the gyroscope and magnetometer of ``test_export_firmware``), and one simulated
unit's truth files with its tumbles (``data_synth.imu``) for the data and
validation parts: each part holds its sensor's name, its units and its own
data, and two files of one sensor type are refused.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import good_calibration
from test_export_firmware import gyro_cal, mag_cal

import data_synth.imu as imu
from calibfit.cli import main
from calibfit.io.coefficients import write_coefficients

SENSORS = ("accelerometer", "gyroscope", "magnetometer")


@pytest.fixture
def three(tmp_path: Path) -> list[Path]:
    paths = [tmp_path / "accel.json", tmp_path / "gyro.json", tmp_path / "mag.json"]
    for p, cal in zip(paths, (good_calibration("ACC-1"), gyro_cal(1), mag_cal(2)), strict=True):
        write_coefficients(cal, p)
    return paths


def test_one_report_holds_three_sensors_in_their_units(three: list[Path], tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    a, g, m = three
    out = tmp_path / "imu.html"
    assert main(["report", str(a), "--also", str(g), "--also", str(m), "-o", str(out)]) == 0
    html = out.read_text()
    heads = re.findall(r"<h2>(.*?)</h2>", html)
    assert heads == ["Accelerometer: ACC-1", "Gyroscope: GYRO-1", "Magnetometer: MAG-2"]
    parts = _parts_of(html, SENSORS)
    units = {"accelerometer": "counts/(m/s^2)", "gyroscope": "counts/(rad/s)",
             "magnetometer": "counts/(uT)"}
    for kind, part in parts.items():
        assert units[kind] in part, kind
        others = [u for k, u in units.items() if k != kind]
        assert not any(u in part for u in others), kind  # no sensor's units in another's part
        assert f'id="{kind}-coefficients"' in part and f'id="{kind}-provenance"' in part
    ids = re.findall(r' id="([^"]+)"', html)
    assert len(ids) == len(set(ids))  # every anchor of the table of contents is unique
    capsys.readouterr()
    assert main(["report", str(a), "--also", str(g), "--also", str(m)]) == 0
    text = capsys.readouterr().out
    assert [ln for ln in text.splitlines() if ln.startswith("====")] == [
        "==== Accelerometer (m/s^2) ====", "==== Gyroscope (rad/s) ====",
        "==== Magnetometer (uT) ===="]
    assert text.count("[[Calibration]]") == 3


def test_two_files_of_one_sensor_are_refused(three: list[Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    a, g, _ = three
    other = tmp_path / "gyro2.json"
    write_coefficients(gyro_cal(5), other)
    out = tmp_path / "r.html"
    capsys.readouterr()
    assert main(["report", str(a), "--also", str(g), "--also", str(other), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "gyro2.json" in err and "second gyroscope calibration" in err and "--also" in err
    assert not out.exists()
    assert main(["report", str(a), "--also", str(g), "--noise", str(a), "-o", str(out)]) == 2
    assert "--noise is for one sensor's report" in capsys.readouterr().err


def test_each_sensor_reads_its_own_data_and_is_validated(tmp_path: Path) -> None:
    """One tumble file holds raw, gyro and mag: each part shows its own residuals and check."""
    truth = imu.draw_imu(7)
    tb, tb2 = tmp_path / "tb.h5", tmp_path / "tb2.h5"
    imu.write_imu(tb, [imu.static_tumble(truth, 3)], truth)
    imu.write_imu(tb2, [imu.static_tumble(truth, 4)], truth)
    t = imu.imu_truth_paths(tb)
    out = tmp_path / "imu.html"
    assert main(["report", str(t["accelerometer"]), "--also", str(t["magnetometer"]),
                 "--data", str(tb), "--validate", str(tb2), "-o", str(out), "--pdf"]) == 0
    parts = _parts_of(out.read_text(), ("accelerometer", "magnetometer"))
    for kind, unit in (("accelerometer", "mg"), ("magnetometer", "µT")):
        part = parts[kind]
        assert f'id="{kind}-data"' in part and f'id="{kind}-validation"' in part
        assert f"({unit})" in part, kind
        # the true coefficients pass their own held-out check
        assert re.search(r"<span>validation</span><b>pass</b>", part), kind
    # each check is its sensor's: the norm of gravity, the norm of the local field
    assert "RMS |A|−g (mg)" in parts["accelerometer"] and "|m|−F" not in parts["accelerometer"]
    assert "RMS |m|−F (µT)" in parts["magnetometer"] and "|A|−g" not in parts["magnetometer"]
    pdf = out.with_suffix(".pdf").read_bytes()
    assert pdf.startswith(b"%PDF") and b"Calibration report: IMU-7" in pdf


def _parts_of(html: str, kinds: tuple[str, ...]) -> dict[str, str]:
    starts = sorted((html.index(f'<section id="{k}">'), k) for k in kinds)
    return {k: html[s:(starts[i + 1][0] if i + 1 < len(starts) else len(html))]
            for i, (s, k) in enumerate(starts)}


def test_recipe_report_also_writes_one_report_of_the_unit(tmp_path: Path) -> None:
    """``outputs.report_also = ["accel"]``: the hand-tumble recipe's report holds both sensors."""
    import warnings  # reason: this test only; lossy exports warn by design

    from calibfit.app.recipe import load_recipe, run_recipe  # reason: this test only

    path = Path(__file__).resolve().parents[1] / "recipes" / "imu_hand_tumble.toml"
    recipe = load_recipe(path, base_dir=tmp_path, overrides=['outputs.report_also=["accel"]'])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run_recipe(recipe, echo=None)
    assert result.status == 0
    (step,) = [s for s in result.steps if s.verb == "report"]
    assert "--also" in step.argv and step.inputs[0].endswith("accel.json")
    html = (tmp_path / recipe.section("outputs")["report"]).read_text()
    assert re.findall(r"<h2>(\w+):", html) == ["Gyroscope", "Accelerometer"]
    parts = _parts_of(html, ("gyroscope", "accelerometer"))
    assert "counts/(rad/s)" in parts["gyroscope"] and "(mg)" in parts["accelerometer"]
    assert "m/s^2" not in parts["gyroscope"]
