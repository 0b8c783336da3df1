"""Streaming long recordings (calibfit.app.stream) against the in-memory path.

The streamed and the in-memory paths run the same arithmetic on the same
samples, so buffered windows must agree exactly; windows summarised by the
second pass (longer than the buffer) merge chunk statistics, whose rounding
is bounded by n·ε relative (n ≤ 10⁵ samples here: < 1e-10), checked at 1e-9.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

import data_synth
from calibfit.app import pipeline, stream
from calibfit.app.pipeline import FitOptions, collect_windows
from calibfit.core.errors import CalibfitWarning, RecordingError
from calibfit.io.hdf5 import read_hdf5, write_hdf5
from calibfit.windows.static import WindowOptions

N = 150_000  # one 26-pose cycle at 800 Hz
SECOND_PASS_RTOL = 1e-9  # n·ε with n ≤ 1e5, with margin
BIAS_RW_MG = 0.2  # mg/√s: over a 0.29 s batch ≈ 0.11 mg, against a batch mean's white 0.19 mg


@pytest.fixture(scope="module")
def ramp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("stream") / "ramp.h5"
    # a bias random walk 400× the default: correlated noise (not a line, which the detrended
    # batch means ignore), so the windows' inflation path (factor ≈ 2.3) is exercised
    data_synth.write_long_ramp(path, n_samples=N, seed=5, unit_seed=5, chunk=30_000,
                               bias_rw_mg=BIAS_RW_MG)
    return path


@pytest.fixture(scope="module")
def ramp_rec(ramp: Path):
    return read_hdf5(ramp)[0]


def _quiet(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kw)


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


def _stream(path: Path, opts: WindowOptions | None = None, **kw):
    hdr = stream.read_header(path, stream.recording_names(path)[0])
    return _quiet(stream.stream_windows, hdr, opts, **kw)


def _boundaries(path: Path, chunk: int) -> list[int]:
    return [c.start for c in stream.iter_chunks(path, stream.recording_names(path)[0],
                                                ("time",), chunk)][1:]


# ----------------------------------------------------------------------------- chunks
def test_chunks_cover_every_sample_once_aligned_with_the_file(ramp: Path) -> None:
    with h5py.File(ramp) as fh:
        clen = fh["recordings/long_ramp/raw"].chunks[0]
    chunks = list(stream.iter_chunks(ramp, "long_ramp", ("time", "raw"), 3 * clen + 1))
    starts = [c.start for c in chunks]
    assert all(s % clen == 0 for s in starts)
    assert starts == list(range(0, N, 3 * clen))
    t = np.concatenate([c.data["time"] for c in chunks])
    np.testing.assert_array_equal(t, read_hdf5(ramp)[0].time)


# ----------------------------------------------------------------------------- windows
@pytest.mark.parametrize("buffer", [None, 1500], ids=["buffered", "second-pass"])
def test_labelled_windows_equal_in_memory(ramp: Path, ramp_rec, buffer: int | None) -> None:
    ref = _quiet(collect_windows, [ramp_rec])
    # the fixture's bias random walk is correlated noise: the inflation path is tested
    assert ref[0].inflation > 1.0
    got = _stream(ramp, chunk_samples=1, buffer_samples=buffer)
    # boundaries fall inside windows (and between them)
    cuts = _boundaries(ramp, 1)
    assert any(w.start < c < w.stop for w in ref for c in cuts)
    assert any(all(not w.start <= c < w.stop for w in ref) for c in cuts)
    _assert_same_windows(ref, got, 0.0 if buffer is None else SECOND_PASS_RTOL)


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
        got = stream.stream_windows(stream.read_header(path, rec.name), chunk_samples=1)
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
    path = tmp_path / "nolabels.h5"
    write_hdf5(path, [dataclasses.replace(ramp_rec, pose=None, reference=None, source="")])
    opts = WindowOptions(detector=detector)
    ref = _quiet(collect_windows, read_hdf5(path), opts)
    assert len(ref) >= 20
    got = _stream(path, opts, chunk_samples=1, buffer_samples=2000)
    _assert_same_windows(ref, got, SECOND_PASS_RTOL)


# ----------------------------------------------------------------------------- fit, apply
def test_streamed_fit_equals_in_memory(ramp: Path) -> None:
    opts = FitOptions(mcmc=False, progress=False)
    ref = _quiet(pipeline.fit_files, [ramp], opts, streaming=False)
    got = _quiet(pipeline.fit_files, [ramp], opts, streaming=True)
    np.testing.assert_array_equal(got.terms, ref.terms)
    np.testing.assert_array_equal(got.std, ref.std)
    assert got.valid_temperature_c == ref.valid_temperature_c
    assert got.provenance["inputs"] == ref.provenance["inputs"]
    assert got.provenance["reader"] == "streaming"


def test_streamed_apply_equals_in_memory(tmp_path: Path, ramp: Path) -> None:
    coeffs = tmp_path / "c.json"
    from calibfit.io.coefficients import write_coefficients

    cal = _quiet(pipeline.fit_files, [ramp], FitOptions(mcmc=False, progress=False))
    write_coefficients(cal, coeffs)
    a, b = tmp_path / "mem.h5", tmp_path / "stream.h5"
    _quiet(pipeline.apply_file, coeffs, ramp, a, streaming=False)
    _quiet(stream.apply_file, coeffs, ramp, b, chunk_samples=1)
    with h5py.File(a) as fa, h5py.File(b) as fb:
        assert dict(fa.attrs) == dict(fb.attrs)
        ga, gb = fa["recordings/long_ramp"], fb["recordings/long_ramp"]
        assert sorted(ga) == sorted(gb) == ["accel", "pose", "reference", "temperature", "time"]
        assert dict(ga.attrs) == dict(gb.attrs)
        for k in ga:
            assert ga[k].dtype == gb[k].dtype
            np.testing.assert_array_equal(gb[k][()], ga[k][()])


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
    with pytest.raises(RecordingError) as chunks:
        for _ in stream.iter_chunks(path, "late", chunk_samples=2000):
            pass
    with pytest.raises(RecordingError) as fit:
        _quiet(stream.fit_files, [path], chunk_samples=2000)
    assert str(chunks.value) == str(mem.value) == str(fit.value)
    assert str(path) in str(mem.value) and "recording 'late'" in str(mem.value)


@pytest.mark.parametrize("what", ["raw-nan", "pose-label"])
def test_late_errors_exit_2_and_write_nothing(tmp_path: Path, ramp_rec, ramp: Path, cli,
                                              monkeypatch: pytest.MonkeyPatch, what: str) -> None:
    monkeypatch.setattr(stream, "STREAM_THRESHOLD", 0)  # stream even this small file
    monkeypatch.setattr(stream, "DEFAULT_CHUNK_SAMPLES", 2000)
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


def test_progress_bar_on_a_terminal_only(ramp: Path, monkeypatch, capsys) -> None:
    """Big files show a progress bar over their samples on a terminal, nothing otherwise."""
    hdr = stream.read_header(ramp, stream.recording_names(ramp)[0])
    quiet = stream.stream_windows(hdr, progress=True)  # pytest's stderr is not a terminal
    assert "calibfit reading" not in capsys.readouterr().err
    monkeypatch.setattr("sys.stderr.isatty", lambda: True, raising=False)
    shown = stream.stream_windows(hdr, progress=True)
    assert f"calibfit reading {hdr.name}" in capsys.readouterr().err
    assert len(shown) == len(quiet)
