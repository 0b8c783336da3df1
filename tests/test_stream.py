"""Streaming long recordings (a recording read chunk by chunk) against the in-memory path.

A recording in memory is a source of one chunk (:class:`calibfit.io.chunks.MemorySource`)
and a streamed one a source of many (:class:`calibfit.io.chunks.Hdf5Source`);
the windows, detection, fit, apply and validation run one body over either,
so the two must agree exactly: the same windows, bit for bit, the same
coefficient files, the same warnings and the same error messages, whatever
the chunk size. Windows longer than the buffer are summarised from blocks in
both paths (bit for bit again); against the whole-window arithmetic of a
short-enough window they differ by rounding only, bounded by n·ε relative
(n ≤ 10⁵ samples here: < 1e-10), checked at 1e-9.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

import data_synth
from calibfit.app import pipeline
from calibfit.app.pipeline import FitOptions, collect_windows
from calibfit.checks.validate import validate_files
from calibfit.core.errors import CalibfitWarning, RecordingError
from calibfit.core.recording import Recording
from calibfit.fit.sweep import tumble_score
from calibfit.io import chunks, readers
from calibfit.io.chunks import Hdf5Source, MemorySource
from calibfit.io.coefficients import write_coefficients
from calibfit.io.hdf5 import read_hdf5, write_hdf5
from calibfit.windows.collect import source_windows
from calibfit.windows.static import WindowOptions

N = 150_000  # one 26-pose cycle at 800 Hz
SECOND_PASS_RTOL = 1e-9  # n·ε with n ≤ 1e5, with margin
BIAS_RW_MG = 0.2  # mg/√s: over a 0.29 s batch ≈ 0.11 mg, against a batch mean's white 0.19 mg
CHUNK = 997  # samples per stored chunk of the files written by _chunked (prime: cuts anywhere)


@pytest.fixture(scope="module")
def ramp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("stream") / "ramp.h5"
    # a bias random walk 400× the default: correlated noise (not a line, which the detrended
    # batch means ignore), so the windows' inflation path (factor ≈ 2.3) is exercised
    data_synth.write_long_ramp(path, n_samples=N, seed=5, unit_seed=5, chunk=30_000,
                               bias_rw_mg=BIAS_RW_MG)
    return path


@pytest.fixture(scope="module")
def ramp_rec(ramp: Path) -> Recording:
    return read_hdf5(ramp)[0]


def _quiet(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kw)


def _chunked(path: Path, recs: list[Recording], chunk: int = CHUNK) -> Path:
    """``recs`` written with every per-sample dataset stored in chunks of ``chunk`` samples."""
    write_hdf5(path, recs, compression=None)
    with h5py.File(path, "r+") as fh:
        for g in fh["recordings"].values():
            for key in ("time", "raw", "temperature", "pose", "attitude"):
                if key in g and g[key].shape[0] > chunk:
                    data = g[key][()]
                    del g[key]
                    g.create_dataset(key, data=data, chunks=(chunk, *data.shape[1:]),
                                     compression="gzip")
    return path


def _source(path: Path, name: str | None = None) -> Hdf5Source:
    with h5py.File(path) as fh:
        name = name or next(iter(fh["recordings"]))
    return Hdf5Source.open(path, name, default_chunk=1)  # the file's own chunks, one by one


def _assert_same_windows(ref, got, rtol: float = 0.0) -> None:
    assert [w.key for w in ref] == [w.key for w in got]
    for a, b in zip(ref, got, strict=True):
        assert (a.label, a.n, a.source, a.recording) == (b.label, b.n, b.source, b.recording)
        for f in ("mean", "cov_mean", "sample_cov", "b_d", "scale_sign"):
            np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=rtol, atol=0)
        for f in ("inflation", "temperature_c", "temperature_span_c", "t_start", "t_stop",
                  "g_local"):
            np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=rtol, atol=0)
        if a.reference is None:
            assert b.reference is None
        else:
            np.testing.assert_array_equal(b.reference, a.reference)


# ----------------------------------------------------------------------------- chunks
def test_chunks_cover_every_sample_once_aligned_with_the_file(ramp: Path) -> None:
    with h5py.File(ramp) as fh:
        clen = fh["recordings/long_ramp/raw"].chunks[0]
    src = Hdf5Source.open(ramp, "long_ramp")
    parts = list(src.chunks(3 * clen + 1))
    starts = [c.start for c in parts]
    assert all(s % clen == 0 for s in starts)
    assert starts == list(range(0, N, 3 * clen))
    t = np.concatenate([c.time for c in parts])
    np.testing.assert_array_equal(t, read_hdf5(ramp)[0].time)
    whole = read_hdf5(ramp)[0].header
    for f in dataclasses.fields(whole):
        a, b = getattr(src.header, f.name), getattr(whole, f.name)
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b, f.name


def test_in_memory_recording_is_one_chunk(ramp_rec) -> None:
    parts = list(MemorySource(ramp_rec).chunks(1000))
    assert len(parts) == 1 and parts[0].n == ramp_rec.n_samples
    assert np.shares_memory(parts[0].raw, ramp_rec.raw)  # views, no copy


# ----------------------------------------------------------------------------- windows
@pytest.mark.parametrize("buffer", [None, 1500], ids=["buffered", "second-pass"])
def test_labelled_windows_equal_in_memory(ramp: Path, ramp_rec, buffer: int | None) -> None:
    ref = _quiet(source_windows, MemorySource(ramp_rec), buffer_samples=buffer)
    # the fixture's bias random walk is correlated noise: the inflation path is tested
    assert ref[0].inflation > 1.0
    got = _quiet(source_windows, _source(ramp), buffer_samples=buffer)
    # boundaries fall inside windows (and between them)
    cuts = [c.start for c in _source(ramp).chunks()][1:]
    assert any(w.start < c < w.stop for w in ref for c in cuts)
    assert any(all(not w.start <= c < w.stop for w in ref) for c in cuts)
    _assert_same_windows(ref, got)
    if buffer is not None:  # blocks against whole windows: rounding only
        _assert_same_windows(_quiet(collect_windows, [ramp_rec]), got, SECOND_PASS_RTOL)


def test_runs_split_at_time_gaps_and_saturated_windows_dropped(tmp_path: Path, ramp_rec) -> None:
    rec = ramp_rec
    windows = _quiet(collect_windows, [rec])
    w = windows[5]
    mid = (w.start + w.stop) // 2
    time = rec.time.copy()
    time[mid:] += 3.0  # a gap inside a labelled run
    raw = rec.raw.copy()
    raw[windows[8].start + 10: windows[8].start + 40, 2] = 1e6  # saturated, full_scale below
    rec2 = dataclasses.replace(rec, time=time, raw=raw, full_scale=5e5, source="")
    path = tmp_path / "gap.h5"
    write_hdf5(path, [rec2])
    msg = "30 saturated sample.*1 static window"
    with pytest.warns(CalibfitWarning, match=msg):
        ref = collect_windows(read_hdf5(path))
    with pytest.warns(CalibfitWarning, match=msg):
        got = source_windows(_source(path))
    keys = {x.key for x in ref}
    assert w.key not in keys and windows[8].key not in keys  # split in two; dropped
    assert len(ref) == len(windows)
    _assert_same_windows(ref, got)


@pytest.mark.parametrize("detector", [{}, {"noise_sd": "measured"}, {"initial_s": 1.0},
                                      {"drift_sigma": None}],
                         ids=["quantile", "given", "initial", "no-drift"])
def test_detected_windows_equal_in_memory(tmp_path: Path, ramp_rec, detector: dict) -> None:
    if detector.get("noise_sd") == "measured":  # the per-sample sd of the first hold
        first = _quiet(collect_windows, [ramp_rec])[0]
        detector = {"noise_sd": np.sqrt(np.diag(first.sample_cov)).tolist()}
    rec = dataclasses.replace(ramp_rec, pose=None, reference=None, source="")
    path = _chunked(tmp_path / "nolabels.h5", [rec])
    opts = WindowOptions(detector=detector)
    mem = read_hdf5(path)[0]
    ref = _quiet(collect_windows, [mem], opts)
    assert len(ref) >= 20
    _assert_same_windows(ref, _quiet(source_windows, _source(path), opts))
    # pieces longer than the buffer: summarised from blocks, in memory as streamed
    got = _quiet(source_windows, _source(path), opts, buffer_samples=2000)
    _assert_same_windows(ref, got, SECOND_PASS_RTOL)
    if not detector:
        _assert_same_windows(_quiet(source_windows, MemorySource(mem), opts,
                                    buffer_samples=2000), got)


def test_sweep_streams_and_equals_in_memory(tmp_path: Path) -> None:
    """threshold='sweep' re-reads the source once per threshold, in memory or in chunks."""
    sc = data_synth.make_scenario("hand18-unlabelled", seed=3)
    path = _chunked(tmp_path / "hand.h5", [dataclasses.replace(sc.recordings[0], source="")],
                    chunk=499)
    opts = WindowOptions(detector={"threshold": "sweep", "sweep_thresholds": [3.0, 5.0, 10.0]})
    ref = _quiet(source_windows, MemorySource(read_hdf5(path)[0]), opts, score=tumble_score)
    got = _quiet(source_windows, _source(path), opts, score=tumble_score)
    assert len(ref) >= 15
    _assert_same_windows(ref, got)


def test_axis_below_the_resolution_same_streamed(tmp_path: Path) -> None:
    """A window whose axis never moves takes q²/12 from the recording's smallest step."""
    from conftest import six_face_recording

    rec = six_face_recording(n_per_pose=3000, noise_counts=0.08)
    path = _chunked(tmp_path / "quiet.h5", [rec], chunk=211)
    ref = _quiet(collect_windows, read_hdf5(path))
    q2 = [np.diff(np.unique(rec.raw[:, j])).min() ** 2 / 12 for j in range(3)]
    flat = [(w, j) for w in ref for j in range(3) if w.sample_cov[j, j] == q2[j]
            and not np.any(np.delete(w.sample_cov[j], j))]
    assert flat  # some windows have an axis that never moved
    _assert_same_windows(ref, _quiet(source_windows, _source(path)))


# ----------------------------------------------------------------------------- fit, apply
def test_streamed_fit_equals_in_memory(ramp: Path) -> None:
    opts = FitOptions(mcmc=False, progress=False)
    ref = _quiet(pipeline.fit_files, [ramp], opts, streaming=False)
    got = _quiet(pipeline.fit_files, [ramp], opts, streaming=True, chunk_samples=1)
    np.testing.assert_array_equal(got.terms, ref.terms)
    np.testing.assert_array_equal(got.std, ref.std)
    assert got.valid_temperature_c == ref.valid_temperature_c
    assert got.fit == ref.fit
    assert got.provenance["inputs"] == ref.provenance["inputs"]
    assert got.provenance["reader"] == "streaming" and "reader" not in ref.provenance


def test_streamed_apply_equals_in_memory(tmp_path: Path, ramp: Path) -> None:
    coeffs = tmp_path / "c.json"
    cal = _quiet(pipeline.fit_files, [ramp], FitOptions(mcmc=False, progress=False))
    write_coefficients(cal, coeffs)
    a, b = tmp_path / "mem.h5", tmp_path / "stream.h5"
    _quiet(pipeline.apply_file, coeffs, ramp, a, streaming=False)
    _quiet(pipeline.apply_file, coeffs, ramp, b, streaming=True, chunk_samples=1)
    with h5py.File(a) as fa, h5py.File(b) as fb:
        assert dict(fa.attrs) == dict(fb.attrs)
        ga, gb = fa["recordings/long_ramp"], fb["recordings/long_ramp"]
        assert sorted(ga) == sorted(gb) == ["accel", "pose", "reference", "temperature", "time"]
        assert dict(ga.attrs) == dict(gb.attrs)
        for k in ga:
            assert ga[k].dtype == gb[k].dtype
            np.testing.assert_array_equal(gb[k][()], ga[k][()])


# ----------------------------------------------------------------------------- every verb
@pytest.fixture(scope="module")
def verb_files(tmp_path_factory: pytest.TempPathFactory, ramp_rec) -> dict[str, Path]:
    """A thermal ramp, a room-temperature tumble with a saturated window, and a CSV file."""
    d = tmp_path_factory.mktemp("verbs")
    rig = data_synth.make_scenario("rig26", seed=4, unit_seed=5).recordings[0]
    raw = rig.raw.copy()
    raw[rig.pose == 3, 0] = 2.0e5  # every sample of pose 3 saturated
    room = dataclasses.replace(rig, raw=raw, full_scale=1.5e5, source="")
    half = ramp_rec.n_samples // 2
    early = dataclasses.replace(ramp_rec, name="early", time=ramp_rec.time[:half],
                                raw=ramp_rec.raw[:half], temperature=ramp_rec.temperature[:half],
                                pose=ramp_rec.pose[:half], source="")
    from data_synth.csv_out import recording_csv

    csv = d / "room.csv"
    csv.write_text(recording_csv(dataclasses.replace(rig, name="room_csv", source="")))
    return {"ramp": _chunked(d / "ramp.h5", [ramp_rec, early]),
            "room": _chunked(d / "room.h5", [room], chunk=1009), "csv": csv}


def _h5_content(path: Path) -> dict:
    out = {}
    with h5py.File(path) as fh:
        out["/"] = sorted((k, str(v)) for k, v in fh.attrs.items())
        for name, g in fh["recordings"].items():
            out[name] = sorted((k, str(v)) for k, v in g.attrs.items())
            for k, ds in g.items():
                out[f"{name}/{k}"] = (ds.dtype.str, ds.shape, ds[()].tobytes())
    return out


def test_every_verb_same_warnings_and_numbers_streamed(tmp_path: Path, verb_files, cli,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """fit, apply and validate at the command line: the same stderr and output, bit for bit.

    Streaming is forced by the threshold, in the files' own chunks (997 and 1009 samples).
    """
    monkeypatch.setattr(chunks, "DEFAULT_CHUNK_SAMPLES", 1)
    monkeypatch.setattr(pipeline, "APPLY_CHUNK_SAMPLES", 1)

    def run(streamed: bool, *args: object) -> tuple[str, str]:
        monkeypatch.setattr(readers, "STREAM_THRESHOLD", 0 if streamed else 10**12)
        status, out, err = cli(*args)
        assert status == 0, err
        return out, err

    ramp, room, csv = verb_files["ramp"], verb_files["room"], verb_files["csv"]
    coeffs = {}
    for label, inputs in (("thermal", [ramp]), ("constant", [room]), ("csv", [csv, room])):
        docs, errs = [], []
        for streamed in (False, True):
            path = tmp_path / f"{label}_{streamed}.json"
            errs.append(run(streamed, "fit", *inputs, "--no-mcmc", "-o", path)[1])
            docs.append(json.loads(path.read_text()))
        assert docs[1]["provenance"].pop("reader") == "streaming"
        for d in docs:  # named after the output file
            d["provenance"]["options"]["thermal"].pop("samples")
        assert docs[0] == docs[1]
        assert errs[0] == errs[1]
        if label == "constant":
            assert "saturated sample" in errs[0]
        coeffs[label] = tmp_path / f"{label}_False.json"
    for label in ("constant", "thermal"):
        errs, contents = [], []
        for streamed in (False, True):
            out = tmp_path / f"apply_{label}_{streamed}.h5"
            errs.append(run(streamed, "apply", coeffs[label], ramp, "-o", out)[1])
            contents.append(_h5_content(out))
        assert contents[0] == contents[1]
        assert errs[0] == errs[1]
        if label == "constant":  # outside the range it saw, in the in-memory wording
            assert "a constant calibration does not follow" in errs[0]
            assert "polynomials are extrapolated" not in errs[0]
        mem, streamed_out = (run(s, "validate", coeffs[label], ramp, room, "--json")
                             for s in (False, True))
        assert mem == streamed_out
        assert json.loads(mem[0])["overall"]["poses"] > 0


def test_validate_files_equal_in_memory(verb_files, ramp) -> None:
    """Per-sample averaging of windows whose temperature varies reads the samples again."""
    cal = _quiet(pipeline.fit_files, [ramp], FitOptions(mcmc=False, progress=False))
    files = [verb_files["ramp"], verb_files["room"]]
    ref = _quiet(validate_files, cal, files, streaming=False)
    got = _quiet(validate_files, cal, files, streaming=True, chunk_samples=1)
    assert any(w.per_sample for w in ref.windows)
    assert json.dumps(got.to_dict(), default=str) == json.dumps(ref.to_dict(), default=str)


def test_holdout_validated_per_sample_streamed(ramp: Path) -> None:
    from calibfit.checks.holdout import HoldoutSpec

    opts = FitOptions(mcmc=False, progress=False, holdout=HoldoutSpec(every=3))
    ref = _quiet(pipeline.fit_files, [ramp], opts, streaming=False)
    got = _quiet(pipeline.fit_files, [ramp], opts, streaming=True, chunk_samples=1)
    assert got.fit["holdout"] == ref.fit["holdout"]
    np.testing.assert_array_equal(got.terms, ref.terms)


# ----------------------------------------------------------------------------- bad input
def _write(path: Path, rec, **changes) -> None:
    """A recording file written with h5py directly (small chunks), defects allowed."""
    data = {"time": rec.time, "raw": rec.raw, "temperature": rec.temperature,
            "pose": rec.pose.astype(np.int32), "reference": rec.reference}
    attrs = {"sensor_id": rec.sensor_id, "sample_rate_hz": rec.sample_rate_hz,
             "raw_units": rec.raw_units, "g_local": rec.g_local}
    for k, v in changes.items():
        (attrs if k.startswith("attr_") else data)[k.removeprefix("attr_")] = v
    with h5py.File(path, "w") as fh:
        g = fh.create_group("recordings/late")
        g.attrs.update(attrs)
        for k, v in data.items():
            g.create_dataset(k, data=v, chunks=(2000, *np.shape(v)[1:]) if k != "reference"
                             else None)


def _late(rec, what: str) -> dict:
    n = rec.n_samples
    late = n - 2000 * 3 - 7
    if what == "raw-nan":
        raw = rec.raw.copy()
        raw[late, 1], raw[n - 2, 2] = np.nan, np.inf
        return {"raw": raw}
    if what == "time-repeat":
        t = rec.time.copy()
        t[late] = t[late - 1]
        return {"time": t}
    if what == "time-at-boundary":
        t = rec.time.copy()
        t[2000 * 70] = t[2000 * 70 - 1] - 1e-3  # first sample of a chunk goes back
        return {"time": t}
    if what == "pose-label":
        p = rec.pose.astype(np.int32)
        p[late] = 40
        return {"pose": p}
    if what == "temperature-nan":
        temp = rec.temperature.copy()
        temp[late] = np.nan
        return {"temperature": temp}
    if what == "order":  # a bad attribute and a late NaN: the in-memory reader names the NaN
        raw = rec.raw.copy()
        raw[late, 0] = np.nan
        return {"raw": raw, "attr_g_local": 12.0}
    raise AssertionError(what)


BAD = ["raw-nan", "time-repeat", "time-at-boundary", "pose-label", "temperature-nan", "order"]


@pytest.mark.parametrize("what", BAD)
def test_late_errors_have_the_in_memory_message(tmp_path: Path, ramp_rec, what: str) -> None:
    path = tmp_path / "bad.h5"
    _write(path, ramp_rec, **_late(ramp_rec, what))
    with pytest.raises(RecordingError) as mem:
        read_hdf5(path)
    with pytest.raises(RecordingError) as streamed:
        for _ in Hdf5Source.open(path, "late").chunks(2000):
            pass
    with pytest.raises(RecordingError) as fit:
        _quiet(pipeline.fit_files, [path], streaming=True, chunk_samples=2000)
    assert str(streamed.value) == str(mem.value) == str(fit.value)
    assert str(path) in str(mem.value) and "recording 'late'" in str(mem.value)


@pytest.mark.parametrize("what", ["raw-nan", "pose-label"])
def test_late_errors_exit_2_and_write_nothing(tmp_path: Path, ramp_rec, ramp: Path, cli,
                                              monkeypatch: pytest.MonkeyPatch, what: str) -> None:
    monkeypatch.setattr(readers, "STREAM_THRESHOLD", 0)  # stream even this small file
    monkeypatch.setattr(chunks, "DEFAULT_CHUNK_SAMPLES", 2000)
    bad = tmp_path / "bad.h5"
    _write(bad, ramp_rec, **_late(ramp_rec, what))
    with pytest.raises(RecordingError) as mem:
        read_hdf5(bad)
    out = tmp_path / "c.json"
    status, _, err = cli("fit", bad, "--no-mcmc", "-o", out)
    assert status == 2 and err == f"calibfit: error: {mem.value}\n"
    assert not out.exists()
    good = tmp_path / "good.json"
    assert cli("fit", ramp, "--no-mcmc", "--quiet", "-o", good)[0] == 0
    before = sorted(p.name for p in tmp_path.iterdir())
    status, _, err = cli("apply", good, bad, "-o", tmp_path / "out.h5")
    assert status == 2 and err == f"calibfit: error: {mem.value}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no output, no temporary
    status, _, err = cli("validate", good, bad, "--json")
    assert status == 2 and err == f"calibfit: error: {mem.value}\n"


def test_progress_bar_on_a_terminal_only(ramp: Path, monkeypatch, capsys) -> None:
    """Big files show a progress bar over their samples on a terminal, nothing otherwise."""
    quiet = source_windows(_source(ramp), progress=True)  # pytest's stderr is not a terminal
    assert "calibfit reading" not in capsys.readouterr().err
    monkeypatch.setattr("sys.stderr.isatty", lambda: True, raising=False)
    shown = source_windows(_source(ramp), progress=True)
    assert "calibfit reading long_ramp" in capsys.readouterr().err
    assert len(shown) == len(quiet)
