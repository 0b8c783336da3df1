"""Numerical range of the raw output: storage types, large offsets, scaled sensors, saturation.

Each case simulates a rig tumble with ``data_synth`` (white noise only), writes
``raw`` in the stated storage type, fits it with ``calibfit fit`` and checks
every coefficient against the truth within ``K_SIGMA`` Cramér–Rao standard
deviations (the Fisher information of the window-mean model at the truth,
:func:`test_fit_cli.crlb_of_fit`).

float32 storage rounds each raw value to the nearest float32: an error
uniform on ``±ulp/2``, independent of the noise when the noise spans many
ulps, so the per-sample variance becomes ``σ² + ulp²/12``. With the 24-bit
offset ``B_D = 2²³`` the raw values lie in [2²², 2²⁴), where the float32 ulp
is at most 1 count, so the bound uses ``√(σ² + ulp²/12)`` with the largest
ulp of each axis's stored values, derived per axis from the scenario's
``sigma_raw`` (about 2.6 counts: the rounding adds about 0.6 % to σ).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from test_fit_cli import K_SIGMA, assert_contract_output, crlb_of_fit

from calibfit.core import model
from calibfit.core.recording import saturated_mask
from calibfit.io.coefficients import read_coefficients
from calibfit.io.hdf5 import write_hdf5
from calibfit.io.readers import read_recordings

data_synth = pytest.importorskip("data_synth")


def _fit(cli, path: Path, tmp_path: Path, *extra: str):
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", path, "-o", out, *extra)
    assert status == 0, stderr
    return read_coefficients(out), stderr


def _check(cal, sc, recordings, sigma_raw) -> None:
    assert_contract_output(cal)
    truth = sc.truth_at()
    crlb = crlb_of_fit(cal, recordings, sigma_raw, truth)
    z = (cal.terms[:, 0] - truth) / crlb
    assert np.all(np.abs(z) < K_SIGMA), dict(zip(model.COEFF_NAMES, np.round(z, 2),
                                                 strict=True))


CASES = {
    # id: (scenario options, stored dtype)
    "int16": ({}, "int16"),
    "uint16-offset-binary": ({"b_d": 32768.0}, "uint16"),
    "int32-24bit-offset": ({"b_d": float(2**23)}, "int32"),
    "float64-24bit-offset-unquantized": ({"b_d": float(2**23), "quantize": False}, "float64"),
    "float32-24bit-offset-unquantized": ({"b_d": float(2**23), "quantize": False}, "float32"),
    "float64-scaled-m/s2": ({"raw_units": "m/s^2"}, "float64"),
    "float32-scaled-m/s2": ({"raw_units": "m/s^2"}, "float32"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_storage_type_and_offset(case: str, cli, tmp_path: Path) -> None:
    opts, dtype = CASES[case]
    sc = data_synth.make_scenario("rig26", seed=31, bias_rw_mg=0.0, hold_s=2.0, **opts)
    rec = dataclasses.replace(sc.recordings[0], raw_dtype=dtype)
    path = tmp_path / "r.h5"
    write_hdf5(path, [rec])
    back = read_recordings(path)
    assert back[0].raw_dtype == dtype
    sigma = np.asarray(sc.sigma_raw, dtype=float)
    if dtype == "float32":
        raw = back[0].raw
        ulp = np.spacing(np.abs(raw).astype(np.float32)).astype(float).max(axis=0)
        if opts.get("b_d") == 2**23:
            assert np.all(ulp <= 1.0)  # the derivation's premise: values below 2²⁴
        # Gaussian noise of σ ≥ ulp makes the rounding error uniform and independent of the
        # value to within exp(−2π²σ²/ulp²) < 1e-8 (Sheppard's correction is then exact)
        assert np.all(sigma >= ulp), "the uniform rounding model needs σ ≥ ulp"
        sigma = np.sqrt(sigma**2 + ulp**2 / 12.0)
        stored = np.asarray(rec.raw, dtype=np.float32).astype(float)
        assert np.array_equal(raw, stored)  # what was fitted is the rounded data
    cal, stderr = _fit(cli, path, tmp_path)
    assert stderr == ""
    assert cal.raw_units == sc.truth.raw_units
    assert np.allclose(cal.b_d, sc.truth.b_d)
    if opts.get("raw_units") == "m/s^2":
        assert np.all(np.abs(cal.terms[6:9, 0] + 1.0) < 0.05)  # S ≈ −1 for a scaled sensor
    _check(cal, sc, back, sigma)


def test_float32_rounding_matters_at_a_24bit_offset() -> None:
    """The derivation's premise: at 2²³ float32 storage moves raw values by up to half a count."""
    sc = data_synth.make_scenario("rig6", seed=32, bias_rw_mg=0.0, hold_s=1.0, b_d=float(2**23),
                                  quantize=False)
    raw = sc.recordings[0].raw
    err = raw.astype(np.float32).astype(float) - raw
    assert 0.2 < np.max(np.abs(err)) <= 0.5
    assert np.std(err) == pytest.approx(np.sqrt(np.mean(np.spacing(
        np.abs(raw).astype(np.float32)).astype(float) ** 2) / 12), rel=0.1)


def _clipped_int16(sc, b_d: float):
    """The scenario's raw clipped to int16 as a register would, and stored as int16."""
    rec = sc.recordings[0]
    raw = np.clip(rec.raw, -32768, 32767)
    return dataclasses.replace(rec, raw=raw, raw_dtype="int16", full_scale=None)


def test_values_stuck_at_int16_extremes_are_saturated(cli, tmp_path: Path) -> None:
    """B_D = 31019 puts every +1 g face above 32767 (+2048 ± 3 % ± 100 counts of bias),
    while 45° edges (≤ +1448 + 160) stay below it: exactly the three +1 g faces clip."""
    b_d = 31019.0
    sc = data_synth.make_scenario("rig26", seed=33, bias_rw_mg=0.0, hold_s=2.0, b_d=b_d)
    rec = _clipped_int16(sc, b_d)
    path = tmp_path / "r.h5"
    write_hdf5(path, [rec])
    back = read_recordings(path)[0]
    assert back.raw_dtype == "int16" and back.full_scale is None
    n_sat = int(saturated_mask(back).sum())
    at_max = set(np.unique(back.pose[(back.raw >= 32767).any(axis=1) & (back.pose >= 0)]))
    faces_up = {p for p, r in enumerate(back.reference) if np.isclose(r.max(), 1.0)}
    assert n_sat > 0 and at_max == faces_up  # the premise of the docstring
    cal, stderr = _fit(cli, path, tmp_path)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibfit: warning: ")
    m = re.search(r"(\d+) saturated sample\(s\); (\d+) static window\(s\)", lines[0])
    assert m and int(m.group(1)) == n_sat and int(m.group(2)) == 3, lines[0]
    assert cal.fit["windows_used"] == 23
    assert any("saturated" in w for w in cal.fit["warnings"])
    assert all(row["label"] not in faces_up for row in cal.fit["windows"])
    _check(cal, sc, [back], np.asarray(sc.sigma_raw))


def test_full_scale_attribute_saturation_with_offset(cli, tmp_path: Path) -> None:
    """``full_scale`` around a uint16 mid-scale offset: ``|V − B_D| ≥ full_scale`` is dropped."""
    sc = data_synth.make_scenario("rig26", seed=34, bias_rw_mg=0.0, hold_s=2.0, b_d=32768.0,
                                  full_scale_g=1.02)
    rec = dataclasses.replace(sc.recordings[0], raw_dtype="uint16")
    path = tmp_path / "r.h5"
    write_hdf5(path, [rec])
    back = read_recordings(path)[0]
    mask = saturated_mask(back)
    assert mask.any()
    dropped = {int(p) for p in np.unique(back.pose[mask & (back.pose >= 0)])}
    cal, stderr = _fit(cli, path, tmp_path)
    m = re.search(r"(\d+) saturated sample\(s\); (\d+) static window\(s\)", stderr)
    assert m and int(m.group(1)) == int(mask.sum()) and int(m.group(2)) == len(dropped), stderr
    assert cal.fit["windows_used"] == 26 - len(dropped)
    _check(cal, sc, [back], np.asarray(sc.sigma_raw))
