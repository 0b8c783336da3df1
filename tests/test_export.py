"""The export verb and registry: json, hdf5, csv, bad input, atomic writes, warnings."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest
from test_export_common import K_NOMINAL, make_cal

from calibfit.cli import main
from calibfit.core import model
from calibfit.core.errors import CalibfitError
from calibfit.io.coefficients import read_coefficients, write_coefficients
from calibfit.outputs.export import (
    FORMATS,
    ExportOptions,
    ExportWarning,
    export_calibration,
    format_module,
)


@pytest.fixture
def coeffs(tmp_path):
    path = tmp_path / "unit.json"
    write_coefficients(make_cal(30), path)
    return path


def _run(argv, capsys):
    status = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return status, cap.out, cap.err


def test_json_export_is_the_contract_file(coeffs, tmp_path, capsys):
    out = tmp_path / "copy.json"
    status, _, err = _run(["export", coeffs, "--format", "json", "-o", out], capsys)
    assert status == 0 and err == ""
    a, b = read_coefficients(coeffs), read_coefficients(out)
    np.testing.assert_array_equal(a.terms, b.terms)
    np.testing.assert_array_equal(a.covariance, b.covariance)
    assert a.valid_temperature_c == b.valid_temperature_c and dict(a.fit) == dict(b.fit)


def test_csv_rows_and_normal_intervals(coeffs, tmp_path, capsys):
    out = tmp_path / "c.csv"
    assert _run(["export", coeffs, "--format", "csv", "-o", out], capsys)[0] == 0
    rows = list(csv.DictReader(io.StringIO(out.read_text())))
    cal = read_coefficients(coeffs)
    assert len(rows) == 48
    assert [(r["name"], int(r["term"])) for r in rows] == [
        (n, k) for n in model.COEFF_NAMES for k in range(4)
    ]
    for r in rows:
        i, k = model.COEFF_NAMES.index(r["name"]), int(r["term"])
        v, s = cal.terms[i, k], cal.std[i, k]
        assert float(r["value"]) == v and float(r["std"]) == s  # repr round-trips
        assert float(r["lower_95"]) == pytest.approx(v - 1.959964 * s, abs=1e-6 * s + 1e-300)
        assert r["interval"] == "normal"
    units = {(r["name"], r["term"]): r["units"] for r in rows}
    assert units[("S_X", "0")] == "counts/(m/s^2)" and units[("B_Y", "2")] == "counts/degC^2"
    assert units[("M_XY", "1")] == "1/degC"


def test_csv_uses_mcmc_quantiles_when_the_fit_has_them():
    cal = make_cal(31)
    q = {
        f"{n}.{k}": [cal.terms[i, k] - 1.0, cal.terms[i, k] + 2.0]
        for i, n in enumerate(model.COEFF_NAMES)
        for k in range(4)
    }
    from calibfit.core.calibration import Calibration

    cal = Calibration(
        cal.sensor_id,
        cal.raw_units,
        cal.frame,
        cal.b_d,
        cal.terms,
        cal.std,
        "mcmc",
        fit={"mcmc": {"quantiles": q}},
    )
    text, _, _ = format_module("csv").render(cal, ExportOptions())
    rows = format_module("csv").parse(text)
    assert {r["interval"] for r in rows} == {"mcmc-quantiles"}
    r = rows[model.COEFF_NAMES.index("B_Z") * 4 + 3]
    assert float(r["upper_95"]) == pytest.approx(cal.terms[11, 3] + 2.0)


def test_hdf5_export_with_samples(tmp_path, capsys):
    import h5py

    cal = make_cal(32)
    rng = np.random.default_rng(0)
    chain = cal.terms.ravel() + rng.normal(size=(50, 8, 48)) * cal.std.ravel()
    samples = tmp_path / "post.h5"
    with h5py.File(samples, "w") as fh:
        fh.create_dataset("chain", data=chain)
    from calibfit.core.calibration import Calibration

    cal = Calibration(
        cal.sensor_id,
        cal.raw_units,
        cal.frame,
        cal.b_d,
        cal.terms,
        cal.std,
        "mcmc",
        covariance=cal.covariance,
        valid_temperature_c=(-40.0, 85.0),
        fit={"mcmc": {"samples_file": "post.h5", "tau": [12.0]}},
        provenance={"seed": 3},
    )
    coeffs = tmp_path / "unit.json"
    write_coefficients(cal, coeffs)
    out = tmp_path / "unit.h5"
    assert _run(["export", coeffs, "--format", "hdf5", "-o", out], capsys)[0] == 0
    back = format_module("hdf5").read(out)
    np.testing.assert_array_equal(back["terms"], cal.terms)
    np.testing.assert_array_equal(back["std"], cal.std)
    np.testing.assert_array_equal(back["covariance"], cal.covariance)
    assert back["fit"]["mcmc"]["tau"] == [12.0] and back["provenance"] == {"seed": 3}
    assert back["samples"].shape == (400, 48) and back["sample_names"] == list(model.TERM_NAMES)
    np.testing.assert_array_equal(back["samples"], chain.reshape(-1, 48))
    assert list(back["valid_temperature_c"]) == [-40.0, 85.0]


def test_hdf5_refuses_a_samples_file_without_samples(coeffs, tmp_path, capsys):
    import h5py

    bad = tmp_path / "empty.h5"
    with h5py.File(bad, "w") as fh:
        fh.create_dataset("other", data=np.zeros((3, 5)))
    out = tmp_path / "x.h5"
    status, _, err = _run(
        ["export", coeffs, "--format", "hdf5", "-o", out, "--samples", bad], capsys
    )
    assert status == 2 and "calibfit: error:" in err and "empty.h5" in err
    assert not out.exists()


def test_unknown_format_lists_the_known_ones(coeffs, tmp_path, capsys):
    status, _, err = _run(["export", coeffs, "--format", "mavlink", "-o", tmp_path / "x"], capsys)
    assert status == 2
    assert err.startswith("calibfit: error:") and err.count("\n") == 1
    for name in FORMATS:
        assert name in err


def test_bad_coefficient_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "calibfit.coefficients", "format_version": 99}')
    status, _, err = _run(["export", bad, "--format", "csv", "-o", tmp_path / "x.csv"], capsys)
    assert status == 2 and "bad.json" in err and "format_version" in err
    assert not (tmp_path / "x.csv").exists()


def test_failed_export_leaves_existing_output(coeffs, tmp_path, capsys):
    out = tmp_path / "old.params"
    out.write_text("precious\n")
    status, _, err = _run(["export", coeffs, "--format", "px4", "-o", out], capsys)
    assert status == 2 and "--nominal-scale" in err and "raw_units" in err
    assert out.read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.params", "unit.json"]


def test_lossy_export_prints_its_loss(coeffs, tmp_path, capsys):
    out = tmp_path / "u.parm"
    status, _, err = _run(
        ["export", coeffs, "--format", "ardupilot", "-o", out, "--nominal-scale", K_NOMINAL], capsys
    )
    assert status == 0
    assert "calibfit: export ardupilot: worst difference" in err and " mg " in err
    assert "dropped terms: M_XY.0" in err
    assert "# loss: worst difference" in out.read_text()


def test_declared_range_wider_than_fitted_warns(coeffs, tmp_path, capsys):
    out = tmp_path / "u.params"
    status, _, err = _run(
        [
            "export",
            coeffs,
            "--format",
            "px4",
            "-o",
            out,
            "--nominal-scale",
            K_NOMINAL,
            "--temperature-range",
            -50,
            100,
        ],
        capsys,
    )
    assert status == 0 and "calibfit: warning:" in err and "wider than the fitted range" in err
    p = format_module("px4").parse(out.read_text())
    assert (p["TC_A0_TMIN"], p["TC_A0_TMAX"]) == (-50.0, 100.0)


def test_option_of_another_format_is_refused(coeffs, tmp_path, capsys):
    status, _, err = _run(
        ["export", coeffs, "--format", "csv", "-o", tmp_path / "x.csv", "--device-id", 5], capsys
    )
    assert status == 2 and "--device-id does not apply" in err and "px4" in err


def test_library_api_warns_and_returns_the_loss(tmp_path):
    with pytest.warns(ExportWarning) as rec:
        res = export_calibration(
            make_cal(33), "px4", tmp_path / "a.params", ExportOptions(nominal_scale=K_NOMINAL)
        )
    assert any("CAL_ACC0_ID" in str(w.message) for w in rec)
    assert res.loss.worst_mg > 0 and res.format == "px4"
    with pytest.raises(CalibfitError, match="known formats"):
        format_module("nope")


def test_output_that_is_not_a_regular_file_is_refused(tmp_path):
    import os

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(CalibfitError, match="not a regular file"):
        export_calibration(make_cal(34), "csv", fifo)
    assert fifo.exists() and not fifo.is_file()


def test_hdf5_export_copies_the_thermal_fit_posterior(cli, tmp_path) -> None:
    """calibfit fit with MCMC writes one chain per coefficient; export joins them."""
    import json

    from calibfit.outputs.export import hdf5_file

    data = tmp_path / "t.h5"
    status, _, err = cli("synth", "--scenario", "thermal-plateaus", "--seed", "3", "-o", data,
                         "--set", "temperatures=[-20,10,40,70]", "--set", "schedule=faces18")
    assert status == 0, err
    coeffs = tmp_path / "c.json"
    status, _, err = cli("fit", data, "-o", coeffs, "--seed", "1", "--quiet")
    assert status == 0, err
    out = tmp_path / "e.h5"
    status, _, err = cli("export", coeffs, "--format", "hdf5", "-o", out)
    assert status == 0, err
    got = hdf5_file.read(out)
    assert got["samples"].shape[1] == 48 and got["sample_names"][0] == "M_XY.0"
    doc = json.loads(coeffs.read_text())
    # the posterior's spread is the coefficient file's std (same draws)
    std = np.array([doc["uncertainty"]["std"][n] for n in ("S_X", "B_Z")])
    cols = [got["sample_names"].index(f"{n}.{k}") for n in ("S_X", "B_Z") for k in range(4)]
    sample_std = got["samples"][:, cols].std(axis=0, ddof=1).reshape(2, 4)
    # the draws are thinned to about τ/2, so n rows have an effective size ≳ n/2 and a
    # sample std has a relative standard error ≲ 1/√n: allow 5 of them
    n = got["samples"].shape[0]
    np.testing.assert_allclose(sample_std, std, rtol=5 / np.sqrt(n))
