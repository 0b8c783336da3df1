"""Recording files (HDF5): round trips, raw dtypes, saturation, dispatch, in-memory checks.

The refusals of malformed files are the data-driven table of
``test_bad_input.py`` (run through the readers and the command line).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import six_face_recording, write_recording_file

from calibfit.core.errors import RecordingError
from calibfit.core.gravity import normal_gravity
from calibfit.core.recording import Recording, saturated_mask
from calibfit.io.chunks import Hdf5Source
from calibfit.io.hdf5 import read_hdf5, write_hdf5
from calibfit.io.readers import read_recordings


def _write_raw(path: Path, raw: np.ndarray, **attrs: object) -> Path:
    n = raw.shape[0]
    with h5py.File(path, "w") as fh:
        g = fh.create_group("recordings/r1")
        g.attrs["sensor_id"] = "u1"
        g.attrs["sample_rate_hz"] = 100.0
        g.attrs["raw_units"] = "counts"
        for k, v in attrs.items():
            g.attrs[k] = v
        g.create_dataset("time", data=np.arange(n) / 100.0)
        g.create_dataset("raw", data=raw)
    return path


def test_round_trip_keeps_every_field(tmp_path: Path) -> None:
    a = six_face_recording("a", seed=1)
    b = dataclasses.replace(six_face_recording("b.2", seed=2, with_reference=False),
                            pose=None, temperature=None, full_scale=30000.0)
    write_hdf5(tmp_path / "x.h5", [a, b])
    got = read_hdf5(tmp_path / "x.h5")
    assert [r.name for r in got] == ["a", "b.2"]
    for want, have in zip((a, b), got, strict=True):
        for f in ("time", "raw", "temperature", "pose", "reference", "b_d", "scale_sign"):
            w, h = getattr(want, f), getattr(have, f)
            assert (w is None) == (h is None), f
            if w is not None:
                np.testing.assert_array_equal(w, h, err_msg=f)
        assert (have.sensor_id, have.sample_rate_hz, have.raw_units, have.g_local) == (
            want.sensor_id, want.sample_rate_hz, want.raw_units, want.g_local)
        assert have.full_scale == want.full_scale
        assert have.source == str(tmp_path / "x.h5")


@pytest.mark.parametrize("dtype", ["int16", "uint16", "int32", "float32", "float64"])
def test_raw_dtypes_read_exactly(dtype: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    info = np.iinfo(dtype) if dtype.startswith(("int", "uint")) else None
    lo, hi = (info.min, info.max) if info else (-1e4, 1e4)
    raw = rng.uniform(lo, hi, (200, 3)).astype(dtype)
    (rec,) = read_hdf5(_write_raw(tmp_path / "r.h5", raw))
    np.testing.assert_array_equal(rec.raw, raw.astype(np.float64))
    assert rec.raw_dtype == dtype
    # and they survive a rewrite in the same type
    write_hdf5(tmp_path / "w.h5", [rec])
    with h5py.File(tmp_path / "w.h5") as fh:
        assert fh["recordings/r1/raw"].dtype == np.dtype(dtype)


def test_big_endian_and_large_offsets(tmp_path: Path) -> None:
    """A 24-bit offset-binary ADC: B_D = 2**23, counts near 2**24 in big-endian int32."""
    rng = np.random.default_rng(6)
    raw = (2**23 + rng.integers(-2**22, 2**22, (100, 3))).astype(">i4")
    (rec,) = read_hdf5(_write_raw(tmp_path / "r.h5", raw, B_D=float(2**23)))
    np.testing.assert_array_equal(rec.raw, raw.astype(np.float64))
    np.testing.assert_array_equal(rec.b_d, [2**23] * 3)
    assert rec.raw_dtype == "int32"
    assert not saturated_mask(rec).any()


def test_vector_attributes_and_defaults(tmp_path: Path) -> None:
    raw = np.zeros((10, 3), dtype=np.int16)
    (rec,) = read_hdf5(_write_raw(tmp_path / "r.h5", raw, B_D=[1.0, 2.0, 3.0],
                                  scale_sign=[-1.0, 1.0, -1.0], temperature_c=40.0,
                                  latitude_deg=48.0, height_m=500.0))
    np.testing.assert_array_equal(rec.b_d, [1, 2, 3])
    np.testing.assert_array_equal(rec.scale_sign, [-1, 1, -1])
    np.testing.assert_array_equal(rec.temperature, np.full(10, 40.0))
    assert rec.g_local == normal_gravity(48.0, 500.0)
    (plain,) = read_hdf5(_write_raw(tmp_path / "p.h5", raw))
    assert plain.g_local == 9.80665 and plain.temperature is None
    np.testing.assert_array_equal(plain.b_d, [0, 0, 0])
    np.testing.assert_array_equal(plain.scale_sign, [-1, -1, -1])


def test_time_gaps_are_allowed(tmp_path: Path) -> None:
    rec = six_face_recording()
    t = rec.time.copy()
    t[100:] += 30.0  # a 30 s gap: two captures appended
    (got,) = read_hdf5(write_recording_file(tmp_path / "g.h5",
                                            [dataclasses.replace(rec, time=t)]))
    np.testing.assert_array_equal(got.time, t)


def test_file_is_opened_read_only(tmp_path: Path) -> None:
    path = write_recording_file(tmp_path / "x.h5", [six_face_recording()])
    path.chmod(0o444)
    before = path.read_bytes()
    assert read_recordings(path)
    assert path.read_bytes() == before


# ----------------------------------------------------------------- saturation
def test_saturation_at_integer_extremes(tmp_path: Path) -> None:
    raw = np.zeros((6, 3), dtype=np.int16)
    raw[1, 0] = 32767
    raw[3, 2] = -32768
    raw[4, 1] = 32766  # one count below: not saturated
    (rec,) = read_hdf5(_write_raw(tmp_path / "r.h5", raw))
    np.testing.assert_array_equal(saturated_mask(rec), [0, 1, 0, 1, 0, 0])
    per_axis = saturated_mask(rec, per_axis=True)
    assert per_axis.shape == (6, 3) and per_axis.sum() == 2 and per_axis[1, 0] and per_axis[3, 2]
    np.testing.assert_array_equal(rec.saturated, saturated_mask(rec))


def test_saturation_uint16_and_float_has_none(tmp_path: Path) -> None:
    raw = np.full((4, 3), 32768, dtype=np.uint16)
    raw[0, 0], raw[2, 1] = 0, 65535
    (rec,) = read_hdf5(_write_raw(tmp_path / "u.h5", raw, B_D=32768.0))
    np.testing.assert_array_equal(rec.saturated, [1, 0, 1, 0])
    (f,) = read_hdf5(_write_raw(tmp_path / "f.h5", raw.astype(np.float64)))
    assert not f.saturated.any()  # a float file has no register limits


def test_saturation_from_full_scale_about_b_d(tmp_path: Path) -> None:
    raw = np.array([[2**23 + 100, 0, 0], [2**23 + 4000, 0, 0], [2**23 - 4000, 0, 0]], float)
    raw[:, 1:] = 2**23
    (rec,) = read_hdf5(_write_raw(tmp_path / "r.h5", raw, B_D=float(2**23), full_scale=4000.0))
    np.testing.assert_array_equal(rec.saturated, [0, 1, 1])


def test_raw_dtype_must_hold_the_values() -> None:
    with pytest.raises(RecordingError, match="int16"):
        Recording(name="r", sensor_id="u", sample_rate_hz=1.0, raw_units="counts",
                  time=[0.0], raw=[[40000.0, 0, 0]], raw_dtype="int16")
    with pytest.raises(RecordingError, match="raw_dtype"):
        Recording(name="r", sensor_id="u", sample_rate_hz=1.0, raw_units="counts",
                  time=[0.0], raw=[[0.0, 0, 0]], raw_dtype="int12")


# ----------------------------------------------------------------- dispatch
def test_hdf5_content_is_read_whatever_the_suffix(tmp_path: Path) -> None:
    h5 = write_recording_file(tmp_path / "x.h5", [six_face_recording()])
    renamed = tmp_path / "x.csv"
    renamed.write_bytes(h5.read_bytes())
    (rec,) = read_recordings(renamed)
    assert rec.name == "tumble"


def test_same_name_and_sensor_in_two_files_is_ambiguous(tmp_path: Path) -> None:
    a = write_recording_file(tmp_path / "a.h5", [six_face_recording()])
    b = write_recording_file(tmp_path / "b.h5", [six_face_recording(seed=3)])
    with pytest.raises(RecordingError, match="rename one") as info:
        read_recordings([a, b])
    assert info.value.recording == "tumble" and info.value.file == str(b)
    assert len(read_recordings([a])) == 1


# ----------------------------------------------------------------- in-memory checks
@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("raw", [["a", "b", "c"]], "numeric"),
        ("time", [True], "booleans"),
        ("sample_rate_hz", "fast", "number"),
        ("g_local", [9.8, 9.8], "one number"),
        ("full_scale", -1.0, "positive"),
        ("pose", np.array([True]), "integer"),
        ("name", "has space", "letters"),
        ("sensor_id", "", "non-empty"),
        ("temperature", [-300.0], "absolute zero"),
    ],
)
def test_in_memory_recording_refuses_with_recording_error(field: str, value: object,
                                                          words: str) -> None:
    kw: dict[str, object] = dict(name="r", sensor_id="u", sample_rate_hz=1.0, raw_units="counts",
                                 time=[0.0], raw=[[1.0, 2.0, 3.0]])
    kw[field] = value
    with pytest.raises(RecordingError, match=words) as info:
        Recording(**kw)
    assert info.value.field == ("name" if field == "name" else field)


# ------------------------------------------------------ one order of the rules, any chunking
def _faulty(path: Path, **changes: object) -> Path:
    """A six-face file with defects, every per-sample dataset in chunks of 200 samples."""
    rec = six_face_recording(n_per_pose=400)
    data = {"time": rec.time, "raw": rec.raw, "temperature": rec.temperature,
            "pose": rec.pose, "reference": rec.reference}
    attrs = {"sensor_id": rec.sensor_id, "sample_rate_hz": rec.sample_rate_hz,
             "raw_units": rec.raw_units}
    for k, v in changes.items():
        if k.startswith("attr_"):
            attrs[k[5:]] = v
        elif v is None:
            del data[k]
        else:
            data[k] = v
    with h5py.File(path, "w") as fh:
        g = fh.create_group("recordings/r")
        g.attrs.update(attrs)
        for k, v in data.items():
            long = np.ndim(v) and np.shape(v)[0] > 200 and k != "reference"
            g.create_dataset(k, data=v, chunks=(200, *np.shape(v)[1:]) if long else None)
    return path


def _with(base: np.ndarray, *edits: tuple[object, float]) -> np.ndarray:
    out = np.array(base, dtype=float)
    for index, value in edits:
        out[index] = value
    return out


_REC = six_face_recording(n_per_pose=400)
#: Two or three defects each, in different chunks: the message is the first rule broken.
_FAULTS = {
    "time-back-then-raw-nan": {"time": _with(_REC.time, (1000, _REC.time[999])),
                               "raw": _with(_REC.raw, ((500, 0), np.nan))},
    "time-nan-counted": {"time": _with(_REC.time, (5, np.nan), (2000, np.inf))},
    "raw-nan-counted": {"raw": _with(_REC.raw, ((1500, 0), np.nan), ((2200, 2), np.inf))},
    "raw-then-temperature": {"raw": _with(_REC.raw, ((2300, 1), np.nan)),
                             "temperature": _with(_REC.temperature, (10, np.nan))},
    "temperature-then-label": {"temperature": _with(_REC.temperature, (1700, -300.0)),
                               "pose": _with(_REC.pose, (100, 9)).astype(int)},
    "label-max-over-chunks": {"pose": _with(_REC.pose, (100, 7), (2100, 9)).astype(int)},
    "gravity-after-late-nan": {"raw": _with(_REC.raw, ((2400, 0), np.nan)),
                               "attr_g_local": 12.0},
    "gravity-before-nothing": {"attr_g_local": 12.0, "attr_B_D": 1.0},
    "offset-after-label": {"pose": _with(_REC.pose, (2100, 9)).astype(int),
                           "attr_B_D": np.nan},
    "reference-unit-after-temperature": {"temperature": _with(_REC.temperature, (2000, np.nan)),
                                         "reference": 2 * np.asarray(_REC.reference)},
    "shape-after-time": {"time": _with(_REC.time, (1200, 0.0)), "raw": _REC.raw[:-1]},
    "no-pose-after-raw": {"raw": _with(_REC.raw, ((2000, 1), np.inf)), "pose": None},
}


@pytest.mark.parametrize("fault", sorted(_FAULTS))
def test_whole_and_chunked_reads_report_the_same_first_problem(tmp_path: Path,
                                                              fault: str) -> None:
    """The rules are walked in one order over a reduction of the samples, whatever the chunks."""
    path = _faulty(tmp_path / "bad.h5", **_FAULTS[fault])
    with pytest.raises(RecordingError) as whole:
        read_hdf5(path)
    with pytest.raises(RecordingError) as chunked:
        for _ in Hdf5Source.open(path, "r").chunks(1):  # 200-sample chunks
            pass
    assert str(chunked.value) == str(whole.value)
