"""The CSV reader: the calibfit dialect's rules, the imucal and MPU-6050 dialects, real files."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from calibfit.core.errors import RecordingError
from calibfit.io.csv import FACE_REFERENCE, IMUCAL_FACES, detect_dialect, read_csv
from calibfit.io.hdf5 import read_hdf5, write_hdf5
from calibfit.io.readers import read_recordings

# The worked example of docs/recording-format.md, verbatim.
DOC_EXAMPLE = """\
# sensor_id: VN100-0042
# sample_rate_hz: 200
# raw_units: counts
# B_D: 32768
# g_local: 9.80991
# scale_sign: -1
# reference: [[0, 0, -1], [0, 0, 1], [1, 0, 0]]
# operator: A. Lab
time,raw_x,raw_y,raw_z,temperature,pose
0.000,32770,32761,34820,24.9,0
0.005,32768,32764,34818,24.9,0
0.010,33100,32500,33000,24.9,-1
0.015,32771,32763,30716,25.0,1
0.020,32769,32765,30717,25.0,1
"""


def _write(tmp_path: Path, text: str, name: str = "x.csv") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8", newline="")
    return path


def test_documented_example(tmp_path: Path) -> None:
    (rec,) = read_csv(_write(tmp_path, DOC_EXAMPLE, "chamber_run.csv"))
    assert rec.name == "chamber_run" and rec.sensor_id == "VN100-0042"
    assert rec.sample_rate_hz == 200.0 and rec.raw_units == "counts"
    np.testing.assert_array_equal(rec.time, [0, 0.005, 0.01, 0.015, 0.02])
    np.testing.assert_array_equal(rec.raw[3], [32771, 32763, 30716])
    np.testing.assert_array_equal(rec.temperature, [24.9, 24.9, 24.9, 25.0, 25.0])
    np.testing.assert_array_equal(rec.pose, [0, 0, -1, 1, 1])
    np.testing.assert_array_equal(rec.reference, [[0, 0, -1], [0, 0, 1], [1, 0, 0]])
    np.testing.assert_array_equal(rec.b_d, [32768] * 3)
    assert rec.g_local == 9.80991
    assert rec.attrs["operator"] == "A. Lab" and rec.attrs["csv_dialect"] == "calibfit"
    assert detect_dialect(tmp_path / "chamber_run.csv") == "calibfit"


def test_csv_survives_a_trip_through_hdf5(tmp_path: Path) -> None:
    (rec,) = read_csv(_write(tmp_path, DOC_EXAMPLE))
    write_hdf5(tmp_path / "x.h5", [rec])
    (back,) = read_hdf5(tmp_path / "x.h5")
    for f in ("time", "raw", "temperature", "pose", "reference", "b_d"):
        np.testing.assert_array_equal(getattr(back, f), getattr(rec, f))
    assert back.g_local == rec.g_local


def test_names_are_case_insensitive_and_aliases_and_gyro_ignored(tmp_path: Path) -> None:
    text = "# Sample_Rate_Hz: 50\nTIME,Acc_X,AY,accel_z,gyr_x,GZ\n0,1,2,3,9,9\n0.02,4,5,6,9,9\n"
    (rec,) = read_csv(_write(tmp_path, text))
    assert rec.sample_rate_hz == 50.0
    np.testing.assert_array_equal(rec.raw, [[1, 2, 3], [4, 5, 6]])
    assert rec.sensor_id == "x" and rec.raw_units == "counts"  # documented defaults


def test_time_from_rate_and_rate_from_time(tmp_path: Path) -> None:
    text = "# sample_rate_hz: 4\nraw_x,raw_y,raw_z\n1,2,3\n1,2,3\n1,2,3\n"
    (a,) = read_csv(_write(tmp_path, text))
    np.testing.assert_array_equal(a.time, [0, 0.25, 0.5])
    (b,) = read_csv(_write(tmp_path, "time,raw_x,raw_y,raw_z\n0,1,2,3\n0.01,1,2,3\n0.03,1,2,3\n"
                                     "0.04,1,2,3\n", "b.csv"))
    assert b.sample_rate_hz == pytest.approx(100.0) and b.attrs["sample_rate_from_time"]


def test_recording_column_gives_several_recordings(tmp_path: Path) -> None:
    text = ("# sample_rate_hz: 10\n# temperature_c: -20\nrecording,time,raw_x,raw_y,raw_z\n"
            "cold,0.0,1,1,1\nwarm,0.0,2,2,2\ncold,0.1,3,3,3\nwarm,0.1,4,4,4\nwarm,0.2,5,5,5\n")
    cold, warm = read_recordings(_write(tmp_path, text))
    assert (cold.name, warm.name) == ("cold", "warm")
    np.testing.assert_array_equal(cold.raw[:, 0], [1, 3])
    np.testing.assert_array_equal(warm.raw[:, 0], [2, 4, 5])
    np.testing.assert_array_equal(warm.temperature, [-20, -20, -20])


def test_name_and_vectors_and_tsv_and_crlf_and_bom(tmp_path: Path) -> None:
    text = ("\ufeff# name: run-7\r\n# B_D: 1, 2, 3\r\n# scale_sign: [1, -1, 1]\r\n"
            "# sample_rate_hz: 1\r\n\r\nraw_x\traw_y\traw_z\r\n1\t2\t3\r\n\r\n")
    (rec,) = read_csv(_write(tmp_path, text, "x.tsv"))
    assert rec.name == "run-7"
    np.testing.assert_array_equal(rec.b_d, [1, 2, 3])
    np.testing.assert_array_equal(rec.scale_sign, [1, -1, 1])


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("# sample_rate_hz: 1\n# Sample_rate_hz: 2\nraw_x,raw_y,raw_z\n1,2,3\n", "twice"),
        ("# sample_rate_hz: 1\nraw_x,raw_y,raw_z\n1,2,3\n# late: 1\n4,5,6\n", "above the header"),
        ("# name: a\n# sample_rate_hz: 1\nrecording,raw_x,raw_y,raw_z\nb,1,2,3\n", "conflicts"),
        ("# sample_rate_hz: 1\nraw_x,acc_x,raw_y,raw_z\n1,1,2,3\n", "given twice"),
        ("# reference: [1, 0, 0]\n# sample_rate_hz: 1\nraw_x,raw_y,raw_z\n1,2,3\n", "reference"),
        ("# sample_rate_hz: 1\n# reference: [[2,0,0]]\nraw_x,raw_y,raw_z,pose\n1,2,3,0\n",
         "unit vector"),
        ("# sample_rate_hz: 1\n# raw_dtype: int16\nraw_x,raw_y,raw_z\n1,2,40000\n", "int16"),
        ("# sample_rate_hz: 0\nraw_x,raw_y,raw_z\n1,2,3\n", "positive"),
        ("# 2bad: 1\nraw_x,raw_y,raw_z\n1,2,3\n", "metadata key"),
    ],
)
def test_calibfit_dialect_refusals(text: str, words: str, tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=words) as info:
        read_csv(_write(tmp_path, text))
    assert info.value.file == str(tmp_path / "x.csv")


def test_explicit_dialect_mismatch_and_unknown(tmp_path: Path) -> None:
    path = _write(tmp_path, "Fs,10\nax,ay,az\n1,2,3\n")
    with pytest.raises(RecordingError, match="mpu6050"):
        read_csv(path, dialect="imucal")
    with pytest.raises(RecordingError, match="dialect"):
        read_csv(path, dialect="excel")


# ----------------------------------------------------------------- imucal dialect
IMUCAL_SMALL = """\
part,samples,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z
x_a,3,-2050.0,1.0,2.0,0,0,0
x_a,4,-2049.0,1.0,2.0,0,0,0
x_p,0,2040.0,1.0,2.0,0,0,0
x_p,1,2041.0,1.0,2.0,0,0,0
x_p,2,2042.0,1.0,2.0,0,0,0
z_rot,5,100.0,200.0,300.0,0,0,0
"""


def test_imucal_dialect_sorts_by_sample_and_labels_faces(tmp_path: Path) -> None:
    path = _write(tmp_path, IMUCAL_SMALL, "session.csv")
    assert detect_dialect(path) == "imucal"
    (rec,) = read_csv(path)
    np.testing.assert_array_equal(rec.raw[:, 0], [2040, 2041, 2042, -2050, -2049, 100])
    np.testing.assert_array_equal(rec.pose, [0, 0, 0, 1, 1, -1])
    np.testing.assert_allclose(rec.time, np.arange(6) / 204.8)
    assert rec.reference is None and rec.attrs["pose_names"] == list(IMUCAL_FACES)
    (with_ref,) = read_csv(_write(tmp_path, "# reference: faces\n# sample_rate_hz: 100\n"
                                  + IMUCAL_SMALL, "s2.csv"))
    np.testing.assert_array_equal(with_ref.reference, FACE_REFERENCE)
    assert with_ref.sample_rate_hz == 100.0


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda t: t.replace("z_rot", "up"), "unknown segment 'up'"),
        (lambda t: t.replace("x_p,2,", "x_p,1,"), "appears twice"),
        (lambda t: t.replace("x_p,2,", "x_p,2.5,"), "integer"),
    ],
)
def test_imucal_dialect_refusals(edit, words: str, tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=words):
        read_csv(_write(tmp_path, edit(IMUCAL_SMALL)))


# ----------------------------------------------------------------- mpu6050 dialect
def test_mpu6050_dialect(tmp_path: Path) -> None:
    text = ("Fs,100\nLogging Type,0\nInitialization time,36.5\nWaiting time,3\n"
            "ax,ay,az,gx,gy,gz\n-12,-812,15032,-447,156,-86\n8580,-252,12972,-429,150,-89\n"
            "32767,0,0,0,0,0\n")
    path = _write(tmp_path, text, "calibration_session.csv")
    assert detect_dialect(path) == "mpu6050"
    (rec,) = read_csv(path)
    assert rec.sample_rate_hz == 100.0 and rec.raw_dtype == "int16"
    np.testing.assert_array_equal(rec.time, [0, 0.01, 0.02])
    assert rec.attrs["initialization_time_s"] == 36.5 and rec.attrs["waiting_time_s"] == 3.0
    np.testing.assert_array_equal(rec.saturated, [False, False, True])  # int16 extreme
    with pytest.raises(RecordingError, match="Fs conflicts"):
        read_csv(_write(tmp_path, "# sample_rate_hz: 50\n" + text, "c.csv"))


# ----------------------------------------------------------------- real sessions
def _half_ranges(rec, windows) -> np.ndarray:
    """Per axis, half the spread of the static means: the counts per g."""
    means = np.array([rec.raw[a:b].mean(axis=0) for a, b in windows])
    return (means.max(axis=0) - means.min(axis=0)) / 2


@pytest.mark.real_data
def test_real_imucal_session(real_data_dir: Path) -> None:
    path = real_data_dir / "imucal_annotated" / "annotated_session.csv"
    before = path.read_bytes()
    (rec,) = read_recordings(path)
    assert path.read_bytes() == before
    assert rec.n_samples == 9414 and rec.sample_rate_hz == 204.8
    assert rec.sensor_id == "annotated_session" and rec.raw_units == "counts"
    assert np.all(np.diff(rec.time) == pytest.approx(1 / 204.8))
    labels, counts = np.unique(rec.pose, return_counts=True)
    assert list(labels) == [-1, 0, 1, 2, 3, 4, 5]
    # segment sizes of the file: x_p 1028, x_a 1061, y_p 734, y_a 848, z_p 881, z_a 1044
    assert list(counts[1:]) == [1028, 1061, 734, 848, 881, 1044]
    assert counts[0] == 1305 + 1093 + 1420
    # each face is one contiguous run, and the face's axis reads about ±2048 counts
    windows = []
    for p in range(6):
        idx = np.flatnonzero(rec.pose == p)
        assert np.all(np.diff(idx) == 1)
        mean = rec.raw[idx].mean(axis=0)
        axis, sign = p // 2, 1 if p % 2 == 0 else -1
        assert sign * mean[axis] == pytest.approx(2048, rel=0.06)
        windows.append((idx[0], idx[-1] + 1))
    np.testing.assert_allclose(_half_ranges(rec, windows), 2048, rtol=0.05)


@pytest.mark.real_data
def test_real_mpu6050_session(real_data_dir: Path) -> None:
    folder = real_data_dir / "mpu6050_tomisuarez2"
    (rec,) = read_recordings(folder / "calibration_session.csv")
    assert rec.n_samples == 10245 and rec.sample_rate_hz == 100.0
    assert rec.time[-1] == pytest.approx(102.44)
    assert rec.pose is None and rec.raw_dtype == "int16" and not rec.saturated.any()
    assert rec.attrs["initialization_time_s"] == 36.5
    starts, stops = np.loadtxt(folder / "author_static_intervals.csv", delimiter=",").astype(int)
    windows = list(zip(starts, stops, strict=True))
    # the author's static intervals: |raw| within 15 % of 16384 counts/g (the z bias is ~1800),
    # and the half spread per axis (±1 g faces were visited) within 3 %
    for a, b in windows:
        assert np.linalg.norm(rec.raw[a:b].mean(axis=0)) == pytest.approx(16384, rel=0.15)
    np.testing.assert_allclose(_half_ranges(rec, windows), 16384, rtol=0.03)
    # the initial still period: tiny noise compared with the motion later on
    still = rec.raw[: int(36.5 * 100) - 100]
    assert np.all(still.std(axis=0) < 100) and rec.raw.std(axis=0).min() > 1000


@pytest.mark.real_data
def test_real_session_through_hdf5(real_data_dir: Path, tmp_path: Path) -> None:
    (rec,) = read_csv(real_data_dir / "imucal_annotated" / "annotated_session.csv")
    rec = dataclasses.replace(rec, reference=FACE_REFERENCE)
    write_hdf5(tmp_path / "imucal.h5", [rec])
    (back,) = read_hdf5(tmp_path / "imucal.h5")
    np.testing.assert_array_equal(back.raw, rec.raw)
    np.testing.assert_array_equal(back.pose, rec.pose)
