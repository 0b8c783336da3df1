"""The coefficient file: exact round trips and strict refusals.

The table of bad coefficient files (other format, newer version, missing
coefficient, wrong term count, NaN/inf, zero scale, unknown frame, gauge
terms, malformed and truncated JSON, …) is ``COEFF_CASES`` of
``test_bad_input.py``; it runs through :func:`read_coefficients` and through
``calibfit apply``. This file adds round trips and the finer rules.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_unchanged, good_calibration, snapshot_file

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CoefficientFileError
from calibfit.io.coefficients import (
    FORMAT,
    FORMAT_VERSION,
    calibration_from_dict,
    calibration_to_dict,
    read_coefficients,
    write_coefficients,
)


def _thermal(frame: str = "reference", with_cov: bool = True, seed: int = 0) -> Calibration:
    rng = np.random.default_rng(seed)
    terms = rng.normal(0, 1e-3, (12, 4)) * np.array([1, 1e-2, 1e-4, 1e-6])
    terms[6:9, 0] = rng.choice([-1, 1], 3) * rng.uniform(100, 30000, 3)
    terms[9:12, 0] = rng.uniform(-1e6, 1e6, 3)
    std = np.abs(rng.normal(0, 1e-4, (12, 4)))
    if frame == "sensor-x-xy":
        for n in model.GAUGE_FIXED:
            terms[model.COEFF_NAMES.index(n)] = 0.0
            std[model.COEFF_NAMES.index(n)] = 0.0
    cov = None
    if with_cov:
        a = rng.normal(size=(48, 48))
        cov = a @ a.T * 1e-9
    return Calibration(
        sensor_id="VN100-0042", raw_units="counts", frame=frame,  # type: ignore[arg-type]
        b_d=np.array([32768.0, 32768.0, 2**23]), terms=terms, std=std,
        uncertainty_method="mcmc", covariance=cov, valid_temperature_c=(-40.0, 85.0),
        fit={"n_poses": 26, "residual_mg": [0.01, 0.02], "converged": True, "tau": {"S_X": 41.5}},
        provenance={"calibfit_version": "0.1.0", "seed": 7, "inputs": {"a.h5": "ab12"}},
    )


@pytest.mark.parametrize(("frame", "with_cov"), [("reference", True), ("sensor-x-xy", False)])
def test_round_trip_is_exact(frame: str, with_cov: bool, tmp_path: Path) -> None:
    cal = _thermal(frame, with_cov)
    path = tmp_path / "c.json"
    write_coefficients(cal, path)
    back = read_coefficients(path)
    np.testing.assert_array_equal(back.terms, cal.terms)
    np.testing.assert_array_equal(back.std, cal.std)
    np.testing.assert_array_equal(back.b_d, cal.b_d)
    if with_cov:
        np.testing.assert_array_equal(back.covariance, cal.covariance)
    else:
        assert back.covariance is None
    assert (back.sensor_id, back.raw_units, back.frame, back.uncertainty_method) == (
        cal.sensor_id, cal.raw_units, cal.frame, cal.uncertainty_method)
    assert back.valid_temperature_c == cal.valid_temperature_c
    assert dict(back.fit) == dict(cal.fit) and dict(back.provenance) == dict(cal.provenance)
    # and the dict form is a fixed point
    assert calibration_to_dict(back) == calibration_to_dict(cal)
    assert json.loads(path.read_text()) == calibration_to_dict(cal)


def test_contract_keys_and_term_lists(tmp_path: Path) -> None:
    doc = calibration_to_dict(good_calibration())
    assert doc["format"] == FORMAT == "calibfit.coefficients" and doc["format_version"] == 1
    for key in ("sensor_id", "sensor_type", "raw_units", "units_out", "model", "frame", "B_D",
                "reference_temperature_c", "valid_temperature_c", "coefficients",
                "uncertainty", "fit"):
        assert key in doc
    assert list(doc["coefficients"]) == list(model.COEFF_NAMES)
    assert all(len(v) == 4 for v in doc["coefficients"].values())
    assert doc["sensor_type"] == "accelerometer" and doc["units_out"] == "m/s^2"


def test_no_temperature_range_round_trips() -> None:
    cal = good_calibration()
    doc = calibration_to_dict(cal)
    doc["valid_temperature_c"] = None
    assert calibration_from_dict(doc).valid_temperature_c is None


def test_scalar_b_d_is_accepted() -> None:
    doc = calibration_to_dict(good_calibration())
    doc["B_D"] = 512
    np.testing.assert_array_equal(calibration_from_dict(doc).b_d, [512, 512, 512])


def _edit(edit) -> dict:
    doc = calibration_to_dict(_thermal())
    edit(doc)
    return doc


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda d: d.update(format_version=0), "format_version", "positive integer"),
        (lambda d: d.update(format_version=True), "format_version", "positive integer"),
        (lambda d: d.update(format_version="1"), "format_version", "positive integer"),
        (lambda d: d.pop("format"), "format", "expected"),
        (lambda d: d.update(model="quadratic"), "model", "linear-misalignment-scale-bias"),
        (lambda d: d.update(sensor_type="barometer"), "sensor_type", "gyroscope"),
        (lambda d: d.update(sensor_type="gyroscope"), "units_out", "rad/s"),
        (lambda d: d.update(units_out="g"), "units_out", "m/s^2"),
        (lambda d: d.update(reference_temperature_c=20.0), "reference_temperature_c", "25"),
        (lambda d: d.update(valid_temperature_c=[85, -40]), "valid_temperature_c", "low, high"),
        (lambda d: d.update(B_D=[1, 2]), "B_D", "3"),
        (lambda d: d["coefficients"].update(M_QQ=[0, 0, 0, 0]), "coefficients", "M_QQ"),
        (lambda d: d["coefficients"].update(S_X=[1, 2, 3, "4"]), "coefficients.S_X", "4 numbers"),
        (lambda d: d["coefficients"].update(S_X=[1, 2, 3, True]), "coefficients.S_X", "4 numbers"),
        (lambda d: d["uncertainty"].update(method=3), "uncertainty.method", "string"),
        (lambda d: d["uncertainty"]["covariance"].update(names=["x"]),
         "uncertainty.covariance.names", "48"),
        (lambda d: d["uncertainty"]["covariance"]["matrix"].pop(), "uncertainty.covariance.matrix",
         "48×48"),
        (lambda d: d["uncertainty"]["covariance"]["matrix"][0].__setitem__(1, 1.0),
         "uncertainty.covariance.matrix", "symmetric"),
        (lambda d: d.update(fit=[1]), "fit", "object"),
        (lambda d: d.update(sensor_id=None), "sensor_id", "string"),
    ],
)
def test_refusals_name_the_field(edit, field: str, words: str) -> None:
    with pytest.raises(CoefficientFileError, match=re.escape(words)) as info:
        calibration_from_dict(_edit(edit), file="unit.json")
    assert info.value.field == field and info.value.file == "unit.json"
    assert str(info.value).startswith(f"unit.json: field '{field}': ")


def test_gauge_std_must_be_zero() -> None:
    doc = calibration_to_dict(_thermal("sensor-x-xy", with_cov=False))
    doc["uncertainty"]["std"]["M_XZ"] = [1e-4, 0, 0, 0]
    with pytest.raises(CoefficientFileError, match="sensor-x-xy") as info:
        calibration_from_dict(doc)
    assert info.value.field == "uncertainty.std.M_XZ"


def test_newer_version_message_tells_to_upgrade(tmp_path: Path) -> None:
    doc = calibration_to_dict(good_calibration())
    doc["format_version"] = FORMAT_VERSION + 1
    (tmp_path / "new.json").write_text(json.dumps(doc))
    with pytest.raises(CoefficientFileError) as info:
        read_coefficients(tmp_path / "new.json")
    msg = str(info.value)
    assert "new.json" in msg and "format_version" in msg and "upgrade calibfit" in msg


def test_folder_and_binary_are_refused(tmp_path: Path) -> None:
    with pytest.raises(CoefficientFileError, match="folder"):
        read_coefficients(tmp_path)
    (tmp_path / "b.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CoefficientFileError, match="cannot be read"):
        read_coefficients(tmp_path / "b.json")


def test_failed_write_leaves_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    write_coefficients(good_calibration(), path)
    before = snapshot_file(path)
    cal = good_calibration()
    bad = Calibration(**{**{f: getattr(cal, f) for f in (
        "sensor_id", "raw_units", "frame", "b_d", "terms", "std", "uncertainty_method",
        "covariance", "valid_temperature_c", "provenance")}, "fit": {"x": object()}})
    with pytest.raises(TypeError):
        write_coefficients(bad, path)
    assert_unchanged(path, before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]
