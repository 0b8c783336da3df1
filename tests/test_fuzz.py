"""Fuzzing the readers: random and mutated files give a result or a CalibfitError, nothing else.

Bounded runs (80 examples each by default, no deadline) so the whole file
stays fast; ``CALIBFIT_FUZZ_EXAMPLES`` sets another number. The oracle is
:func:`conftest.result_or_calibfit_error`; the fit engineers reuse it (and
:func:`random_recording_group` below) to push random designs through the
fitters.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import h5py
import numpy as np
from conftest import good_calibration, result_or_calibfit_error, six_face_recording
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from calibfit.core.errors import CalibfitError
from calibfit.core.recording import Recording
from calibfit.io.coefficients import calibration_from_dict, calibration_to_dict, read_coefficients
from calibfit.io.csv import read_csv
from calibfit.io.hdf5 import write_hdf5
from calibfit.io.readers import read_recordings

#: Examples per fuzz test; raise it for a long hunt: CALIBFIT_FUZZ_EXAMPLES=5000 pytest ...
FUZZ_EXAMPLES = int(os.environ.get("CALIBFIT_FUZZ_EXAMPLES", "80"))
FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_DTYPES = ["int8", "int16", "uint16", "int32", "int64", "float16", "float32", ">f8", "float64",
           "bool", "complex64", "S4"]
_ATTR_KEYS = ["sensor_id", "sample_rate_hz", "raw_units", "B_D", "g_local", "latitude_deg",
              "height_m", "temperature_c", "scale_sign", "full_scale", "other"]
_DATA_KEYS = ["time", "raw", "temperature", "pose", "reference", "attitude", "extra"]

attr_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**40), 2**40),
    st.text(max_size=8),
    st.binary(max_size=8),
    st.booleans(),
    hnp.arrays(st.sampled_from(["float64", "int32", "S3"]), st.integers(0, 4)),
)


@st.composite
def dataset_values(draw: st.DrawFn, n: int) -> np.ndarray:
    dtype = np.dtype(draw(st.sampled_from(_DTYPES)))
    shape = draw(st.sampled_from([(n,), (n, 3), (n, 2), (n + 1,), (n + 1, 3), (0,), (0, 3),
                                  (3, 3), (n, 3, 3), ()]))
    return draw(hnp.arrays(dtype, shape))


@st.composite
def random_recording_group(draw: st.DrawFn) -> dict:
    """A random recording: ``{"name", "attrs", "data"}``, often nearly valid.

    Starts from a valid recording and, per field, keeps, drops or replaces it
    with random values of random dtype and shape.
    """
    n = draw(st.integers(1, 12))
    rate = 10.0
    base_attrs: dict[str, object] = {"sensor_id": "u", "sample_rate_hz": rate,
                                     "raw_units": "counts"}
    base_data: dict[str, np.ndarray] = {
        "time": np.arange(n) / rate,
        "raw": draw(hnp.arrays(np.int16, (n, 3))),
        "pose": np.zeros(n, dtype=np.int32),
        "reference": np.array([[0.0, 0.0, -1.0]]),
    }
    attrs: dict[str, object] = {}
    for key in _ATTR_KEYS:
        action = draw(st.sampled_from(["keep", "keep", "drop", "random"]))
        if action == "keep" and key in base_attrs:
            attrs[key] = base_attrs[key]
        elif action == "random":
            attrs[key] = draw(attr_values)
    data: dict[str, np.ndarray] = {}
    for key in _DATA_KEYS:
        action = draw(st.sampled_from(["keep", "keep", "drop", "random"]))
        if action == "keep" and key in base_data:
            data[key] = base_data[key]
        elif action == "random":
            data[key] = draw(dataset_values(n))
    name = draw(st.one_of(st.just("r1"), st.text(min_size=1, max_size=6).filter(
        lambda s: "/" not in s and s not in (".",) and "\x00" not in s)))
    return {"name": name, "attrs": attrs, "data": data}


def _write_groups(path: Path, groups: list[dict]) -> None:
    with h5py.File(path, "w") as fh:
        root = fh.create_group("recordings")
        for g in groups:
            if g["name"] in root:
                continue
            grp = root.create_group(g["name"])
            for k, v in g["attrs"].items():
                try:
                    grp.attrs[k] = v
                except (TypeError, ValueError):  # a value h5py cannot store
                    pass
            for k, v in g["data"].items():
                grp.create_dataset(k, data=v)


def _check_records(result: object) -> None:
    if isinstance(result, CalibfitError):
        return
    assert isinstance(result, tuple) and result
    for rec in result:
        assert isinstance(rec, Recording)
        assert rec.raw.shape == (rec.n_samples, 3) and np.all(np.isfinite(rec.raw))
        assert np.all(np.diff(rec.time) > 0)


@FUZZ
@given(st.lists(random_recording_group(), min_size=1, max_size=3))
def test_random_hdf5_structures(groups: list[dict]) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzz.h5"
        try:
            _write_groups(path, groups)
        except (ValueError, TypeError):  # h5py refused to write it: nothing to read
            return
        _check_records(result_or_calibfit_error(read_recordings, path))


_GOOD_H5: dict[str, bytes] = {}


def _good_h5_bytes() -> bytes:
    if "b" not in _GOOD_H5:
        with tempfile.TemporaryDirectory() as d:
            write_hdf5(Path(d) / "g.h5", [six_face_recording(n_per_pose=10)], compression=None)
            _GOOD_H5["b"] = (Path(d) / "g.h5").read_bytes()
    return _GOOD_H5["b"]


@FUZZ
@given(st.data())
def test_mutated_hdf5_bytes(data: st.DataObject) -> None:
    good = bytearray(_good_h5_bytes())
    kind = data.draw(st.sampled_from(["flip", "truncate", "splice"]))
    if kind == "truncate":
        good = good[: data.draw(st.integers(0, len(good) - 1))]
    elif kind == "flip":
        for _ in range(data.draw(st.integers(1, 8))):
            i = data.draw(st.integers(0, len(good) - 1))
            good[i] = data.draw(st.integers(0, 255))
    else:
        i = data.draw(st.integers(0, len(good) - 1))
        good[i:i + 16] = data.draw(st.binary(min_size=16, max_size=16))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "m.h5"
        path.write_bytes(bytes(good))
        _check_records(result_or_calibfit_error(read_recordings, path))


# ----------------------------------------------------------------- CSV
_CELLS = st.one_of(st.integers(-40000, 40000).map(str), st.floats().map(repr),
                   st.sampled_from(["", "nan", "inf", "-", "1e400", "0x10", " 3 ", "x_p", "z_rot"]))
_COLUMNS = ["time", "raw_x", "raw_y", "raw_z", "temperature", "pose", "recording", "acc_x",
            "ax", "gyr_x", "part", "samples", "bogus"]
_META = st.tuples(st.sampled_from(["sensor_id", "sample_rate_hz", "raw_units", "B_D", "g_local",
                                   "scale_sign", "reference", "name", "full_scale", "raw_dtype",
                                   "temperature_c", "x"]),
                  st.one_of(st.text(max_size=10), _CELLS, st.just("[[0,0,1]]")))


@st.composite
def csv_text(draw: st.DrawFn) -> str:
    """Structured random CSV: metadata lines, maybe an MPU preamble, a header, rows."""
    lines = [f"# {k}: {v}" for k, v in draw(st.lists(_META, max_size=4))]
    if draw(st.booleans()):
        lines.append(f"Fs,{draw(_CELLS)}")
    cols = draw(st.lists(st.sampled_from(_COLUMNS), min_size=1, max_size=6))
    lines.append(",".join(cols))
    for _ in range(draw(st.integers(0, 6))):
        width = len(cols) + draw(st.sampled_from([0, 0, 0, 1, -1]))
        lines.append(",".join(draw(_CELLS) for _ in range(max(width, 0))))
    return "\n".join(lines) + "\n"


def _read_csv_text(text: str | bytes, name: str = "f.csv") -> object:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / name
        if isinstance(text, str):
            path.write_text(text, encoding="utf-8", errors="surrogatepass")
        else:
            path.write_bytes(text)
        return result_or_calibfit_error(read_csv, path)


@FUZZ
@given(csv_text())
def test_structured_random_csv(text: str) -> None:
    _check_records(_read_csv_text(text))


@FUZZ
@given(st.one_of(st.text(max_size=300).filter(lambda s: not any(0xD800 <= ord(c) <= 0xDFFF
                                                                 for c in s)),
                 st.binary(max_size=300)))
def test_arbitrary_csv_text(text: str | bytes) -> None:
    _check_records(_read_csv_text(text))


# ----------------------------------------------------------------- coefficients
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**20), 10**400) | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner,
                                                                  max_size=4),
    max_leaves=12,
)


def _paths(doc: object, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


@FUZZ
@given(st.data())
def test_mutated_coefficient_documents(data: st.DataObject) -> None:
    doc = calibration_to_dict(good_calibration())
    doc["uncertainty"]["covariance"] = {"names": [], "matrix": []}
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths(doc) if p]
        path = data.draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        if data.draw(st.booleans()) and isinstance(parent, dict):
            del parent[path[-1]]
        else:
            parent[path[-1]] = data.draw(json_values)
    result_or_calibfit_error(calibration_from_dict, doc, file="fuzz.json")
    text = json.dumps(doc)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "c.json"
        p.write_text(text)
        result_or_calibfit_error(read_coefficients, p)


@FUZZ
@given(st.data())
def test_mutated_coefficient_text(data: st.DataObject) -> None:
    text = bytearray(json.dumps(calibration_to_dict(good_calibration()), indent=1).encode())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(text) - 1))
        op = data.draw(st.sampled_from(["set", "cut", "insert"]))
        if op == "set":
            text[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del text[i:]
        else:
            text[i:i] = data.draw(st.binary(max_size=4))
        if not text:
            break
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "c.json"
        p.write_bytes(bytes(text))
        result_or_calibfit_error(read_coefficients, p)
