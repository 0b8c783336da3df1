"""Bad input at the command line (contract section 4), data-driven.

Every case of :data:`RECORDING_CASES` is a bad recording file and every case
of :data:`COEFF_CASES` a bad coefficient file. Each is fed to every verb that
reads it (``apply``, ``fit``, ``validate``, ``export``, ``report --data``; a
verb whose module is absent is skipped) and must give: exit status 2;
exactly one stderr line, starting ``calibfit: error:``, naming the file and
(where it applies) the recording and field; no traceback; no output file;
an existing output left byte for byte; the inputs untouched; no temporary
files left behind.

To add a case, append ``Case(id, builder, words)``: ``builder(folder)``
writes the bad file into ``folder`` and returns its path; ``words`` must all
appear in the error line (the file's name is always checked).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import (
    assert_unchanged,
    good_calibration,
    six_face_recording,
    snapshot_file,
    write_recording_file,
)

from calibfit.core.errors import CoefficientFileError, RecordingError
from calibfit.io.coefficients import calibration_to_dict, read_coefficients
from calibfit.io.readers import read_recordings


@dataclass(frozen=True)
class Case:
    """One bad file: its id, how to build it, the words its error line must hold."""

    id: str
    build: Callable[[Path], Path]
    words: tuple[str, ...]
    verbs: tuple[str, ...] | None = None  # None: every verb that reads this kind of file


# ----------------------------------------------------------------- recordings
def _h5(mutate: Callable[[h5py.Group], None], name: str = "bad.h5") -> Callable[[Path], Path]:
    """A builder: a good one-recording file, then ``mutate(group)`` on /recordings/tumble."""

    def build(folder: Path) -> Path:
        path = write_recording_file(folder / name, [six_face_recording()])
        with h5py.File(path, "r+") as fh:
            mutate(fh["recordings/tumble"])
        return path

    return build


def _replace(key: str, fn: Callable[[np.ndarray], np.ndarray]) -> Callable[[h5py.Group], None]:
    def mutate(g: h5py.Group) -> None:
        data = fn(np.asarray(g[key][()]))
        del g[key]
        g.create_dataset(key, data=data)

    return mutate


def _delete(key: str) -> Callable[[h5py.Group], None]:
    def mutate(g: h5py.Group) -> None:
        del g[key]

    return mutate


def _del_attr(key: str) -> Callable[[h5py.Group], None]:
    def mutate(g: h5py.Group) -> None:
        del g.attrs[key]

    return mutate


def _set_attr(key: str, value: object) -> Callable[[h5py.Group], None]:
    def mutate(g: h5py.Group) -> None:
        g.attrs[key] = value

    return mutate


def _set(a: np.ndarray, index: object, value: float) -> np.ndarray:
    a = a.astype(float)
    a[index] = value
    return a


def _file(content: bytes, name: str = "bad.h5") -> Callable[[Path], Path]:
    def build(folder: Path) -> Path:
        (folder / name).write_bytes(content)
        return folder / name

    return build


def _raw_file(fill: Callable[[h5py.File], None], name: str = "bad.h5") -> Callable[[Path], Path]:
    def build(folder: Path) -> Path:
        with h5py.File(folder / name, "w") as fh:
            fill(fh)
        return folder / name

    return build


def _truncated(folder: Path) -> Path:
    path = write_recording_file(folder / "bad.h5", [six_face_recording(n_per_pose=400)])
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _renamed(folder: Path) -> Path:
    path = write_recording_file(folder / "bad.h5", [six_face_recording()])
    with h5py.File(path, "r+") as fh:
        fh.move("recordings/tumble", "recordings/tumble run")
    return path


def _csv(text: str, name: str = "bad.csv") -> Callable[[Path], Path]:
    return _file(text.encode(), name)


_CSV_HEAD = "# sensor_id: unit-1\n# sample_rate_hz: 100\ntime,raw_x,raw_y,raw_z\n"

RECORDING_CASES: list[Case] = [
    Case("missing-time", _h5(_delete("time")), ("'tumble'", "'time'", "missing")),
    Case("missing-raw", _h5(_delete("raw")), ("'tumble'", "'raw'", "missing")),
    Case("missing-sensor_id", _h5(_del_attr("sensor_id")), ("'tumble'", "'sensor_id'")),
    Case("missing-sample_rate", _h5(_del_attr("sample_rate_hz")), ("'sample_rate_hz'",)),
    Case("missing-raw_units", _h5(_del_attr("raw_units")), ("'raw_units'", "missing")),
    Case("raw-two-columns", _h5(_replace("raw", lambda a: a[:, :2])), ("'raw'", "shape")),
    Case("raw-longer", _h5(_replace("raw", lambda a: np.vstack([a, a[:1]]))), ("'raw'", "shape")),
    Case("time-2d", _h5(_replace("time", lambda a: a[:, None])), ("'time'", "shape")),
    Case("temperature-short", _h5(_replace("temperature", lambda a: a[:-1])),
         ("'temperature'", "shape")),
    Case("pose-short", _h5(_replace("pose", lambda a: a[:-3])), ("'pose'", "shape")),
    Case("time-nan", _h5(_replace("time", lambda a: _set(a, 7, np.nan))), ("'time'", "NaN")),
    Case("raw-inf", _h5(_replace("raw", lambda a: _set(a, (3, 1), np.inf))), ("'raw'", "infinite")),
    Case("temperature-nan", _h5(_replace("temperature", lambda a: _set(a, 0, np.nan))),
         ("'temperature'", "NaN")),
    Case("reference-nan", _h5(_replace("reference", lambda a: _set(a, (2, 2), np.nan))),
         ("'reference'", "NaN")),
    Case("pose-nan", _h5(_replace("pose", lambda a: _set(a, 4, np.nan))), ("'pose'", "integer")),
    Case("b_d-nan", _h5(_set_attr("B_D", np.nan)), ("'B_D'", "finite")),
    Case("time-decreasing", _h5(_replace("time", lambda a: _set(a, 10, a[8]))),
         ("'time'", "strictly increasing")),
    Case("time-repeated", _h5(_replace("time", lambda a: _set(a, 10, a[9]))),
         ("'time'", "strictly increasing")),
    Case("pose-without-reference-row", _h5(_replace("pose", lambda a: _set(a, 0, 6))),
         ("'pose'", "label 6", "reference")),
    Case("reference-in-m/s2", _h5(_replace("reference", lambda a: 9.80665 * a)),
         ("'reference'", "unit vector")),
    Case("reference-without-pose", _h5(_delete("pose")), ("'reference'", "pose")),
    Case("empty-recording", _h5(lambda g: [_replace("time", lambda a: a[:0])(g),
                                           _replace("raw", lambda a: a[:0])(g)]),
         ("'tumble'", "empty")),
    Case("raw-strings", _h5(_replace("raw", lambda a: a.astype("S8"))), ("'raw'", "numeric")),
    Case("raw-bool", _h5(_replace("raw", lambda a: a > 0)), ("'raw'", "numeric")),
    Case("time-complex", _h5(_replace("time", lambda a: a.astype(complex))), ("'time'", "numeric")),
    Case("pose-fraction", _h5(_replace("pose", lambda a: a + 0.5)), ("'pose'", "integer")),
    Case("sensor_id-number", _h5(_set_attr("sensor_id", 42)), ("'sensor_id'", "string")),
    Case("sample_rate-negative", _h5(_set_attr("sample_rate_hz", -100.0)), ("'sample_rate_hz'",)),
    Case("sample_rate-text", _h5(_set_attr("sample_rate_hz", "fast")), ("'sample_rate_hz'",)),
    Case("scale_sign-2", _h5(_set_attr("scale_sign", 2.0)), ("'scale_sign'", "±1")),
    Case("g_local-wrong-units", _h5(_set_attr("g_local", 980.665)), ("'g_local'",)),
    Case("latitude-out-of-range", _h5(_set_attr("latitude_deg", 100.0)), ("'latitude_deg'",)),
    Case("bad-name", _renamed, ("'tumble run'", "'name'")),
    Case("not-hdf5", _file(b"this is a text file, not a recording\n"),
         ("not a readable HDF5", "signature")),
    Case("empty-file", _file(b""), ("empty", "0 bytes")),
    Case("truncated", _truncated, ("truncated",)),
    Case("no-recordings-group", _raw_file(lambda fh: fh.create_group("data")), ("/recordings",)),
    Case("recordings-empty", _raw_file(lambda fh: fh.create_group("recordings")),
         ("no recordings",)),
    Case("recording-is-dataset",
         _raw_file(lambda fh: fh.create_dataset("recordings/tumble", data=np.zeros(3))),
         ("'tumble'", "group")),
    Case("nonexistent", lambda folder: folder / "missing.h5", ("no such file",)),
    Case("folder", lambda folder: (folder / "dir.h5").mkdir() or folder / "dir.h5", ("folder",)),
    Case("raw_units-mismatch", _h5(_set_attr("raw_units", "V")), ("'raw_units'", "counts"),
         verbs=("apply",)),
    Case("csv-nan", _csv(_CSV_HEAD + "0,1,2,3\n0.01,nan,2,3\n"), ("'raw_x'", "line 5")),
    Case("csv-empty-cell", _csv(_CSV_HEAD + "0,1,2,3\n0.01,,2,3\n"), ("'raw_x'", "line 5")),
    Case("csv-time-backwards", _csv(_CSV_HEAD + "0,1,2,3\n0.02,1,2,3\n0.01,1,2,3\n"),
         ("'time'", "line 6", "increasing")),
    Case("csv-missing-column", _csv(_CSV_HEAD.replace(",raw_z", "") + "0,1,2\n"), ("'raw_z'",)),
    Case("csv-ragged-row", _csv(_CSV_HEAD + "0,1,2,3\n0.01,1,2\n"), ("line 5", "fields")),
    Case("csv-no-header", _csv("0,1,2,3\n0.01,1,2,3\n"), ("header row",)),
    Case("csv-no-time-no-rate", _csv("raw_x,raw_y,raw_z\n1,2,3\n"), ("'time'", "sample_rate_hz")),
    Case("csv-pose-text", _csv(_CSV_HEAD.replace("raw_z", "raw_z,pose") + "0,1,2,3,up\n"),
         ("'pose'", "line 4")),
    Case("csv-unknown-column", _csv(_CSV_HEAD.replace("raw_z", "raw_z,temprature") + "0,1,2,3,4\n"),
         ("'temprature'", "unknown column")),
    Case("csv-empty", _csv(""), ("empty",)),
    Case("csv-header-only", _csv(_CSV_HEAD), ("no samples",)),
    Case("csv-not-utf8", _file(b"time,raw_x,raw_y,raw_z\n\xff\xfe\x00\x01\n", "bad.csv"),
         ("UTF-8",)),
    Case("csv-bad-recording-name", _csv(_CSV_HEAD.replace("time,", "recording,time,")
                                        + "a b,0,1,2,3\n"), ("'recording'", "a b")),
    Case("csv-bad-metadata", _csv("# B_D: lots\n" + _CSV_HEAD + "0,1,2,3\n"), ("'B_D'", "line 1")),
]


# ----------------------------------------------------------------- coefficients
def _coeffs(edit: Callable[[dict], object]) -> Callable[[Path], Path]:
    def build(folder: Path) -> Path:
        doc = calibration_to_dict(good_calibration())
        edit(doc)
        path = folder / "bad.json"
        path.write_text(json.dumps(doc, indent=1))
        return path

    return build


def _coeff_text(text: str) -> Callable[[Path], Path]:
    return _file(text.encode(), "bad.json")


def _truncated_json(folder: Path) -> Path:
    text = json.dumps(calibration_to_dict(good_calibration()), indent=1)
    (folder / "bad.json").write_text(text[: len(text) // 2])
    return folder / "bad.json"


def _gauge(doc: dict) -> None:
    doc["frame"] = "sensor-x-xy"
    doc["coefficients"]["M_YZ"][0] = 1e-3
    for n in ("M_XY", "M_XZ"):
        doc["coefficients"][n] = [0.0] * 4
        doc["uncertainty"]["std"][n] = [0.0] * 4
    doc["uncertainty"]["std"]["M_YZ"] = [0.0] * 4


COEFF_CASES: list[Case] = [
    Case("coeff-other-format", _coeffs(lambda d: d.update(format="imucal.calibration")),
         ("'format'", "calibfit.coefficients")),
    Case("coeff-newer-version", _coeffs(lambda d: d.update(format_version=2)),
         ("'format_version'", "upgrade")),
    Case("coeff-missing-coefficient", _coeffs(lambda d: d["coefficients"].pop("B_Y")),
         ("'coefficients.B_Y'", "missing")),
    Case("coeff-three-terms", _coeffs(lambda d: d["coefficients"]["S_Z"].pop()),
         ("'coefficients.S_Z'", "4 numbers")),
    Case("coeff-nan", _coeffs(lambda d: d["coefficients"]["M_ZX"].__setitem__(1, float("nan"))),
         ("'coefficients.M_ZX'", "non-finite")),
    Case("coeff-inf-std", _coeffs(lambda d: d["uncertainty"]["std"]["B_X"].__setitem__(0, 1e999)),
         ("'uncertainty.std.B_X'", "non-finite")),
    Case("coeff-zero-scale", _coeffs(lambda d: d["coefficients"]["S_Y"].__setitem__(0, 0.0)),
         ("'coefficients.S_Y'", "zero")),
    Case("coeff-unknown-frame", _coeffs(lambda d: d.update(frame="body")), ("'frame'", "body")),
    Case("coeff-gauge-nonzero", _coeffs(_gauge), ("'coefficients.M_YZ'", "sensor-x-xy")),
    Case("coeff-malformed-json", _coeff_text('{"format": "calibfit.coefficients",, }'),
         ("not valid JSON",)),
    Case("coeff-truncated", _truncated_json, ("not valid JSON",)),
    Case("coeff-empty-file", _coeff_text(""), ("not valid JSON",)),
    Case("coeff-json-list", _coeff_text("[1, 2, 3]"), ("not a JSON object",)),
    Case("coeff-nonexistent", lambda folder: folder / "missing.json", ("no such file",)),
    Case("coeff-negative-std",
         _coeffs(lambda d: d["uncertainty"]["std"]["S_X"].__setitem__(0, -1.0)),
         ("'uncertainty.std.S_X'", "negative")),
    Case("coeff-no-uncertainty", _coeffs(lambda d: d.pop("uncertainty")), ("'uncertainty'",)),
    Case("coeff-huge-int", _coeffs(lambda d: d["coefficients"]["B_Z"].__setitem__(0, 10**400)),
         ("'coefficients.B_Z'",)),
]


# ----------------------------------------------------------------- verbs
# verb -> (reads recordings?, reads coefficients?, argv builder(coeffs, recordings, out))
VERBS: dict[str, tuple[bool, bool, Callable[[Path, Path, Path], list[str]]]] = {
    "apply": (True, True, lambda c, r, o: ["apply", c, r, "-o", o]),
    "fit": (True, False, lambda c, r, o: ["fit", r, "-o", o, "--no-mcmc"]),
    "validate": (True, True, lambda c, r, o: ["validate", c, r, "--json"]),
    "export": (False, True, lambda c, r, o: ["export", c, "--format", "csv", "-o", o]),
    "report": (True, True, lambda c, r, o: ["report", c, "--data", r, "-o", o]),
    "noise": (True, False, lambda c, r, o: ["noise", r, "-o", o, "--bootstrap", "10"]),
}
#: Verbs that write an output file named by -o.
WRITES = ("apply", "fit", "export", "report", "noise")


def _params() -> list[object]:
    out = []
    for verb, (reads_rec, reads_coeff, _) in VERBS.items():
        for kind, cases, reads in (("rec", RECORDING_CASES, reads_rec),
                                   ("coeff", COEFF_CASES, reads_coeff)):
            for case in cases:
                if reads and (case.verbs is None or verb in case.verbs):
                    out.append(pytest.param(verb, kind, case, id=f"{verb}-{case.id}"))
    return out


def _check_error(status: int, out: str, err: str, bad: Path, case: Case) -> None:
    assert status == 2, f"exit status {status}, stderr: {err!r}"
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got {lines!r}"
    line = lines[0]
    assert line.startswith("calibfit: error: "), line
    assert "Traceback" not in err
    assert bad.name in line, f"the message does not name the file: {line}"
    for word in case.words:
        assert word in line, f"{word!r} missing from: {line}"


@pytest.mark.parametrize(("verb", "kind", "case"), _params())
def test_bad_file_is_refused(verb: str, kind: str, case: Case, cli, tmp_path: Path) -> None:
    good = tmp_path / "good"
    bad_dir = tmp_path / "bad"
    good.mkdir()
    bad_dir.mkdir()
    from calibfit.io.coefficients import write_coefficients

    coeffs = good / "coeffs.json"
    write_coefficients(good_calibration(), coeffs)
    rec = write_recording_file(good / "rec.h5", [six_face_recording()])
    bad = case.build(bad_dir)
    if kind == "rec":
        rec = bad
    else:
        coeffs = bad
    inputs = [p for p in (coeffs, rec) if p.is_file()]
    before = {p: snapshot_file(p) for p in inputs}
    out = tmp_path / "out" / "result.out"
    out.parent.mkdir()
    argv = VERBS[verb][2](coeffs, rec, out)

    status, stdout, stderr = cli(*argv)
    _check_error(status, stdout, stderr, bad, case)
    assert not out.exists(), "an output file appeared although the command failed"
    assert list(out.parent.iterdir()) == [], "temporary files were left behind"

    if verb in WRITES:  # an existing output is left exactly as it was
        out.write_bytes(b"previous result\n")
        kept = snapshot_file(out)
        status, stdout, stderr = cli(*argv)
        _check_error(status, stdout, stderr, bad, case)
        assert_unchanged(out, kept)
        assert list(out.parent.iterdir()) == [out]
    for p, snap in before.items():
        assert_unchanged(p, snap)


@pytest.mark.parametrize("case", RECORDING_CASES, ids=lambda c: c.id)
def test_bad_recording_api_error(case: Case, tmp_path: Path) -> None:
    """The readers raise a RecordingError naming the file (never another exception)."""
    bad = case.build(tmp_path)
    if case.verbs == ("apply",):  # valid on its own; bad only against the coefficients
        assert read_recordings(bad)
        return
    with pytest.raises(RecordingError) as info:
        read_recordings(bad)
    assert info.value.file is not None and Path(info.value.file).name == bad.name
    for word in case.words:
        assert word in str(info.value)


@pytest.mark.parametrize("case", COEFF_CASES, ids=lambda c: c.id)
def test_bad_coefficient_api_error(case: Case, tmp_path: Path) -> None:
    bad = case.build(tmp_path)
    with pytest.raises(CoefficientFileError) as info:
        read_coefficients(bad)
    assert Path(info.value.file).name == bad.name
    fields = [w.strip("'") for w in case.words if w.startswith("'")]
    if fields:
        assert info.value.field == fields[0]


def test_good_files_pass(cli, good_files, tmp_path: Path) -> None:
    """The baseline the bad cases are mutated from is accepted (so they fail for their reason)."""
    coeffs, rec = good_files
    out = tmp_path / "out.h5"
    status, _, err = cli("apply", coeffs, rec, "-o", out)
    assert status == 0, err
    with h5py.File(out, "r") as fh:
        accel = fh["recordings/tumble/accel"][()]
    truth = six_face_recording()
    static = truth.pose >= 0
    g_ref = 9.80665 * truth.reference[truth.pose[static]]
    # noise 2 counts per sample at 2048 counts/g: ≈ 1 mg per sample; 6 σ bound
    assert np.max(np.abs(accel[static] - g_ref)) < 6 * 2.0 / 2048 * 9.80665 * 1.01


@pytest.mark.parametrize("case_id", ["missing-time", "not-hdf5", "truncated", "csv-nan"])
def test_bad_recording_subprocess(case_id: str, run_cli, good_files, tmp_path: Path) -> None:
    """The real console path: no traceback, one line, status 2."""
    case = next(c for c in RECORDING_CASES if c.id == case_id)
    coeffs, _ = good_files
    bad_dir = tmp_path / "bad"
    bad_dir.mkdir()
    bad = case.build(bad_dir)
    before = snapshot_file(bad)
    out = tmp_path / "out.h5"
    status, stdout, stderr = run_cli("apply", coeffs, bad, "-o", out)
    _check_error(status, stdout, stderr, bad, case)
    assert not out.exists()
    assert_unchanged(bad, before)


def test_bad_coefficients_subprocess(run_cli, good_files, tmp_path: Path) -> None:
    _, rec = good_files
    case = next(c for c in COEFF_CASES if c.id == "coeff-newer-version")
    bad_dir = tmp_path / "bad"
    bad_dir.mkdir()
    bad = case.build(bad_dir)
    out = tmp_path / "out.h5"
    status, stdout, stderr = run_cli("apply", bad, rec, "-o", out)
    _check_error(status, stdout, stderr, bad, case)
    assert not out.exists()
