"""Text recordings a lab has: imu_tk whitespace text, TSV, header-less files, units not stated."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from calibfit.core import model
from calibfit.core.errors import CalibfitWarning, RecordingError
from calibfit.core.recording import Recording
from calibfit.io.csv import detect_dialect, read_csv
from calibfit.io.hdf5 import write_hdf5

G = 9.80665


def _write(tmp_path: Path, text: str, name: str = "x.txt") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _read_warned(path: Path) -> tuple[tuple[Recording, ...], list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        recs = read_csv(path)
    return recs, [str(w.message) for w in caught if issubclass(w.category, CalibfitWarning)]


def _tumble_ms2(seed: int = 3, n_poses: int = 14, hold_s: float = 3.0, rate: float = 100.0
                ) -> tuple[Recording, np.ndarray]:
    """A hand tumble of a sensor whose raw output is in m/s² (|S| ≈ 1), with moves between holds."""
    rng = np.random.default_rng(seed)
    terms = model.identity_terms(scale=-1.0, bias=[0.05, -0.03, 0.08])
    terms[0:6, 0] = [1e-3, -2e-3, 0.5e-3, 1.5e-3, -1e-3, 2e-3]
    terms[6:9, 0] = [-1.002, -0.997, -1.004]
    dirs = rng.normal(size=(n_poses, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    rows = []
    for d in dirs:
        rows += [np.tile(G * d, (int(hold_s * rate), 1)),
                 G * d + rng.normal(0, 3.0, (int(0.8 * rate), 3))]  # a move: far from still
    accel = np.vstack(rows)
    raw = model.inverse(accel, terms, 25.0, np.zeros(3)) + rng.normal(0, 0.004, accel.shape)
    n = raw.shape[0]
    rec = Recording(name="tumble", sensor_id="unit-ms2", sample_rate_hz=rate, raw_units="m/s^2",
                    time=np.arange(n) / rate, raw=raw, temperature=np.full(n, 25.0), pose=None,
                    reference=None, b_d=np.zeros(3), g_local=G)
    return rec, terms


def _imu_tk_text(rec: Recording, time_factor: float = 1.0, extra: bool = True) -> str:
    lines = []
    for t, (x, y, z) in zip(rec.time, rec.raw, strict=True):
        more = "   0.001 -0.002 0.0005" if extra else ""
        lines.append(f"{t * time_factor:.10g}  {x:.9g} {y:.9g}\t{z:.9g}{more}")
    return "\n".join(lines) + "\n"


def test_imu_tk_text_is_read_and_its_units_inferred_with_a_warning(tmp_path: Path) -> None:
    rec, _ = _tumble_ms2()
    path = _write(tmp_path, _imu_tk_text(rec))
    assert detect_dialect(path) == "imu_tk"
    (back,), said = _read_warned(path)
    assert back.attrs["csv_dialect"] == "imu_tk" and back.attrs["csv_delimiter"] == "whitespace"
    assert back.raw_units == "m/s^2" and back.attrs["raw_units_inferred"] is True
    assert len(said) == 1 and "raw_units not given: read as 'm/s^2'" in said[0]
    np.testing.assert_allclose(back.raw, rec.raw, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(back.time, rec.time, rtol=0, atol=1e-12)
    assert back.sample_rate_hz == pytest.approx(100.0, rel=1e-9)


@pytest.mark.parametrize(("unit", "factor"), [("ms", 1e3), ("us", 1e6), ("ns", 1e9)])
def test_imu_tk_time_unit_inferred_or_stated(tmp_path: Path, unit: str, factor: float) -> None:
    rec, _ = _tumble_ms2(n_poses=2, hold_s=1.0)
    text = _imu_tk_text(rec, factor, extra=False)
    (back,), said = _read_warned(_write(tmp_path, text))
    assert back.sample_rate_hz == pytest.approx(100.0, rel=1e-6)
    assert any(f"time read in {unit}" in s for s in said)
    (stated,), said = _read_warned(_write(tmp_path, f"# time_unit: {unit}\n# raw_units: m/s^2\n"
                                          + text, "y.txt"))
    assert stated.sample_rate_hz == pytest.approx(100.0, rel=1e-6) and said == []


def test_imu_tk_refusals(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"line 2: has 3 fields, the first row has 4"):
        read_csv(_write(tmp_path, "0 1 2 9.8\n0.01 1 2\n"))
    with pytest.raises(RecordingError, match=r"time_unit.*must be one of s, ms, us, ns"):
        read_csv(_write(tmp_path, "# time_unit: minutes\n0 1 2 9.8\n0.01 1 2 9.8\n"))


def test_headerless_comma_file_names_the_dialects(tmp_path: Path) -> None:
    path = _write(tmp_path, "10.221587,-38,16500,200\n10.231587,-37,16502,201\n", "x.csv")
    with pytest.raises(RecordingError) as err:
        read_csv(path)
    msg = str(err.value)
    assert "a header row is required" in msg and "4 comma-separated number(s)" in msg
    for dialect in ("calibfit", "imucal", "mpu6050", "imu_tk"):
        assert dialect in msg
    assert "separate the numbers by spaces or tabs" in msg


def test_whitespace_headerless_file_is_not_read_as_one_column(tmp_path: Path) -> None:
    # the file of the issue: "unknown column '10.221587  -38 …'" before
    (rec,), _ = _read_warned(_write(tmp_path, "10.221587  -38  16500  200\n"
                                    "10.231587  -37  16502  201\n", "x.csv"))
    np.testing.assert_array_equal(rec.raw[0], [-38, 16500, 200])
    assert rec.raw_units == "counts"


def test_tab_separated_csv_and_whitespace_header_read_like_commas(tmp_path: Path) -> None:
    body = [("time", "ax", "ay", "az"), ("0", "1", "2", "9.7"), ("0.01", "1", "2", "9.9")]
    comma, _ = _read_warned(_write(tmp_path, "\n".join(",".join(r) for r in body), "c.csv"))
    tab, _ = _read_warned(_write(tmp_path, "\n".join("\t".join(r) for r in body), "t.csv"))
    space, _ = _read_warned(_write(tmp_path, "\n".join("  ".join(r) for r in body), "s.txt"))
    assert tab[0].attrs["csv_delimiter"] == "tab" and space[0].attrs["csv_delimiter"] == \
        "whitespace"
    for other in (tab, space):
        np.testing.assert_array_equal(other[0].raw, comma[0].raw)
        np.testing.assert_array_equal(other[0].time, comma[0].time)


def test_one_column_header_says_which_separators_are_read(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="the header is one column"):
        read_csv(_write(tmp_path, "time;ax;ay;az\n0;1;2;3\n", "x.csv"))


@pytest.mark.parametrize(("scale", "units"), [(1.0, "m/s^2"), (1 / G, "g"), (2048 / G, "counts")])
def test_raw_units_inferred_never_silently_counts(tmp_path: Path, scale: float, units: str
                                                  ) -> None:
    rows = "\n".join(f"{i * 0.01:.2f},{0.1 * scale:.6g},{0.2 * scale:.6g},{9.79 * scale:.6g}"
                     for i in range(5))
    (rec,), said = _read_warned(_write(tmp_path, "time,ax,ay,az\n" + rows, "x.csv"))
    assert rec.raw_units == units and len(said) == 1 and f"read as {units!r}" in said[0]
    (rec,), said = _read_warned(_write(tmp_path, "# raw_units: counts\ntime,ax,ay,az\n" + rows,
                                       "y.csv"))
    assert rec.raw_units == "counts" and said == []


def test_integer_raw_dtype_means_counts_without_a_warning(tmp_path: Path) -> None:
    (rec,), said = _read_warned(_write(tmp_path, "# raw_dtype: int16\n# sample_rate_hz: 10\n"
                                       "ax,ay,az\n0,0,16384\n1,0,16383\n", "x.csv"))
    assert rec.raw_units == "counts" and said == []


def test_fit_of_imu_tk_text_equals_the_fit_of_the_same_samples_in_hdf5(
        tmp_path: Path, cli) -> None:
    rec, terms = _tumble_ms2()
    text = tmp_path / "tumble.txt"
    text.write_text(_imu_tk_text(rec), encoding="utf-8")
    (back,), _ = _read_warned(text)
    write_hdf5(tmp_path / "tumble.h5", [back])
    st1, _, err1 = cli("fit", text, "-o", tmp_path / "a.json", "--no-mcmc")
    st2, _, err2 = cli("fit", tmp_path / "tumble.h5", "-o", tmp_path / "b.json", "--no-mcmc")
    assert st1 == 0 and st2 == 0, err1 + err2
    assert "raw_units not given: read as 'm/s^2'" in err1
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert a["raw_units"] == b["raw_units"] == "m/s^2"
    ta = np.array([a["coefficients"][k] for k in sorted(a["coefficients"])])
    tb = np.array([b["coefficients"][k] for k in sorted(b["coefficients"])])
    np.testing.assert_array_equal(ta, tb)  # the very same samples, the very same fit
    # and the fit is right: the scales (frame-free) within 5 stated stds of the truth
    for i, axis in enumerate("XYZ"):
        fitted, std = a["coefficients"][f"S_{axis}"][0], a["uncertainty"]["std"][f"S_{axis}"][0]
        assert 0 < std < 1e-3 and abs(fitted - terms[6 + i, 0]) < 5 * std
