"""``calibfit batch``: fleet fits on Dask equal single fits; resume, failures, outliers.

One module-scoped LocalCluster (2 single-threaded worker processes) serves the
tests that fit; the command-line tests use paths that need no cluster
(every unit up to date, or only unreadable inputs), so they stay fast.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

import data_synth as ds
from calibfit.app import batch
from calibfit.app.batch import unit as batch_unit
from calibfit.app.pipeline import FitOptions, file_sha256, fit_files
from calibfit.io.coefficients import calibration_to_dict, read_coefficients
from calibfit.io.hdf5 import write_hdf5
from calibfit.outputs import fleet

SEED = 11
#: Nominal |S| of data_synth's counts sensor: 2048 counts/g.
S_NOM = 2048 / 9.80665
#: data_synth's true biases lie within ±50 mg (docs/synthetic-data.md).
B_MAX_COUNTS = 50e-3 * 9.80665 * S_NOM * 1.03


def _unit(folder: Path, i: int, name: str = "rig26", **kw) -> Path:
    scen = ds.make_scenario(name, seed=100 + i, unit_seed=i, **kw)
    path = folder / f"unit{i:02d}.h5"
    ds.write_scenario(scen, path)
    return path


@pytest.fixture(scope="module")
def client():
    distributed = pytest.importorskip("dask.distributed")
    with warnings.catch_warnings():  # another engineer's cluster may hold port 8787
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=40)  # fmt: skip
    cl = distributed.Client(cluster)
    yield cl
    cl.close()
    cluster.close()


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory) -> Path:
    """2 good rig units, a corrupt file, a truncated-data unit and a degenerate (3-pose) unit."""
    d = tmp_path_factory.mktemp("fleet")
    for i in range(2):
        _unit(d, i)
    (d / "corrupt.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"garbage" * 50)
    scen = ds.make_scenario("rig6", seed=5, unit_seed=50, sensor_id="DEGEN/01")
    rec = scen.recordings[0]
    pose = np.where(rec.pose >= 3, -1, rec.pose)  # three faces only: 12 coefficients unknowable
    write_hdf5(d / "degenerate.h5", [dataclasses.replace(rec, pose=pose)])
    return d


def _doc(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


# ----------------------------------------------------------------------------- pure helpers
def test_unit_seed_is_deterministic_distinct_and_json_exact():
    s = batch.unit_seed(7, "VN100-0042")
    assert s == batch.unit_seed(7, "VN100-0042")
    assert s != batch.unit_seed(8, "VN100-0042")
    assert s != batch.unit_seed(7, "VN100-0043")
    assert batch.unit_seed(None, "VN100-0042") is None
    assert 0 <= s < 2**53 and float(s) == s


def test_safe_folder_rule():
    assert batch.safe_folder("VN100-0042") == "VN100-0042"
    for bad in ("a/b", "../etc", ".hidden", "", "CON", "nul.txt", "x" * 200, "é"):
        name = batch.safe_folder(bad)
        assert name != bad and len(name) <= 96 + 9
        assert all(c.isascii() and (c.isalnum() or c in "._-") for c in name)
        assert not name.startswith((".", "-"))
    assert batch.safe_folder("a/b") != batch.safe_folder("a_b")
    assert batch.safe_folder("a/b") == batch.safe_folder("a/b")


def test_scan_groups_by_sensor_across_files_and_separates_case(tmp_path):
    a = ds.make_scenario("rig6", seed=1, unit_seed=1, sensor_id="abc").recordings[0]
    write_hdf5(tmp_path / "one.h5", [a])
    write_hdf5(tmp_path / "two.h5", [dataclasses.replace(a, name="again")])
    write_hdf5(tmp_path / "three.h5", [dataclasses.replace(a, sensor_id="ABC")])
    (tmp_path / "four.csv").write_text("# sensor_id: abc\ntime,raw_x,raw_y,raw_z\n0,1,2,3\n")
    specs = batch.scan_inputs([tmp_path])
    by_id = {s.sensor_id: s for s in specs}
    assert set(by_id) == {"abc", "ABC"}
    assert [Path(p).name for p in by_id["abc"].inputs] == ["four.csv", "one.h5", "two.h5"]
    assert by_id["abc"].folder.casefold() != by_id["ABC"].folder.casefold()


def test_robust_z_matches_definition():
    z, med, mad = fleet.robust_z([1.0, 2.0, 3.0, 4.0, 100.0])
    assert (med, mad) == (3.0, 1.0)
    assert z[4] == pytest.approx(0.6744897501960817 * 97.0)
    assert np.all(np.isnan(fleet.robust_z([2.0, 2.0, 2.0])[0]))


# ----------------------------------------------------------------------------- on the cluster
def test_batch_matches_single_fits_and_reports_failures(client, fleet_dir, tmp_path):
    out = tmp_path / "out"
    res = batch.fit_fleet([fleet_dir], out, FitOptions(), seed=SEED, client=client,
                          progress=False)  # fmt: skip
    status = {u.sensor_id: u.status for u in res.units}
    assert status == {"SYN-000000": "ok", "SYN-000001": "ok", "DEGEN/01": "failed",
                      "": "failed"}  # fmt: skip
    errors = {u.sensor_id: u.error for u in res.units if u.status == "failed"}
    assert "corrupt.h5" in errors[""] and "HDF5" in errors[""]
    assert "degenerate.h5" in errors["DEGEN/01"] and "internal error" not in errors["DEGEN/01"]
    assert not (out / batch.safe_folder("DEGEN/01") / "coefficients.json").exists()

    for u in res.units:
        if u.status != "ok":
            continue
        assert u.report == "written" and (out / u.folder / "report.html").stat().st_size > 0
        (path,) = (p for p, _ in u.inputs)
        opts = batch.unit_options(FitOptions(), out / u.folder, batch.unit_seed(SEED, u.sensor_id))
        single = fit_files([path], opts)
        alone = calibration_to_dict(single)
        got = _doc(out / u.folder / "coefficients.json")
        assert got["provenance"].pop("batch")["seed"] == SEED
        alone = json.loads(json.dumps(alone))  # the file's JSON round trip (floats are exact)
        assert got == alone  # coefficients, std, covariance, fit and provenance, bit for bit
        cal = read_coefficients(out / u.folder / "coefficients.json")
        for key in ("terms", "std", "covariance"):
            assert np.array_equal(getattr(cal, key), getattr(single, key))

    rows = list(csv.DictReader((out / "fleet.csv").open(encoding="utf-8")))
    assert [r["status"] for r in rows].count("failed") == 2 and len(rows) == 4
    ok = [r for r in rows if r["status"] == "ok"]
    assert all(float(r["S_X.0"]) < 0 and int(r["windows"]) == 26 for r in ok)
    assert all(r["input_sha256"] == file_sha256(r["inputs"]) for r in rows)
    doc = _doc(out / "fleet.json")
    assert doc["format"] == "calibfit.fleet" and doc["counts"] == {"ok": 2, "skipped": 0,
                                                                   "failed": 2}  # fmt: skip
    page = (out / "fleet.html").read_text(encoding="utf-8")
    assert "data:image/png;base64," in page and "src='http" not in page
    assert "degenerate.h5" in page and "corrupt.h5" in page
    assert not list(out.rglob("*.tmp"))


def test_rerun_skips_unchanged_units_and_refits_changed_ones(client, fleet_dir, tmp_path):
    units = tmp_path / "in"
    units.mkdir()
    paths = [_unit(units, i) for i in range(2)]
    out = tmp_path / "out"
    kw = {"seed": SEED, "client": client, "progress": False, "report": False}
    first = batch.fit_fleet([units], out, FitOptions(), **kw)
    assert [u.status for u in first.units] == ["ok", "ok"]
    coeffs0 = out / first.units[0].folder / "coefficients.json"
    stamp = coeffs0.stat().st_mtime_ns

    os.utime(paths[0], ns=(1, 1))  # a new mtime, the same bytes: still up to date
    again = batch.fit_fleet([units], out, FitOptions(), **kw)
    assert [u.status for u in again.units] == ["skipped", "skipped"]
    assert coeffs0.stat().st_mtime_ns == stamp
    assert [u.summary["terms"] for u in again.units] == [u.summary["terms"] for u in first.units]

    import h5py

    with h5py.File(paths[1], "a") as fh:  # the bytes change: that unit is refitted
        fh.attrs["note"] = "re-recorded"
    third = batch.fit_fleet([units], out, FitOptions(), **kw)
    assert [u.status for u in third.units] == ["skipped", "ok"]
    assert third.units[1].inputs[0][1] == file_sha256(paths[1])

    other = batch.fit_fleet([units], out, FitOptions(), **{**kw, "seed": SEED + 1})
    assert [u.status for u in other.units] == ["ok", "ok"]  # another seed is another fit
    forced = batch.fit_fleet([units], out, FitOptions(), **{**kw, "seed": SEED + 1}, force=True)
    assert [u.status for u in forced.units] == ["ok", "ok"]


def test_planted_outlier_unit_is_flagged(client, tmp_path):
    units = tmp_path / "in"
    units.mkdir()
    for i in range(7):
        _unit(units, i, "rig18")
    scen = ds.make_scenario("rig18", seed=200, unit_seed=99, sensor_id="PLANTED")
    # Every other unit has |B_X| ≤ B_MAX, so |x − median| ≤ 2·B_MAX for all of them and the
    # fleet's MAD ≤ 2·B_MAX. An extra offset δ on raw x moves the fitted B_X by δ; with
    # δ = 15·B_MAX the planted unit's z ≥ 0.6745·(δ − 2·B_MAX)/(2·B_MAX) = 4.4 > 3.5.
    delta = 15 * B_MAX_COUNTS
    z_min = 0.6744897501960817 * (delta - 2 * B_MAX_COUNTS) / (2 * B_MAX_COUNTS)
    assert z_min > fleet.DEFAULT_OUTLIER_Z
    rec = scen.recordings[0]
    planted = dataclasses.replace(rec, raw=rec.raw + np.array([delta, 0.0, 0.0]))
    write_hdf5(units / "planted.h5", [planted])
    res = batch.fit_fleet([units], tmp_path / "out", FitOptions(), seed=SEED, client=client,
                          progress=False, report=False)  # fmt: skip
    assert res.count("ok") == 8
    flags = dict((t, z) for t, _, _, z in res.outliers["PLANTED"])
    assert flags["B_X.0"] > z_min
    row = next(r for r in csv.DictReader((tmp_path / "out" / "fleet.csv").open()) if
               r["sensor_id"] == "PLANTED")  # fmt: skip
    assert row["outlier"] == "True" and "B_X.0" in row["outlier_terms"]
    assert "PLANTED" in (tmp_path / "out" / "fleet.html").read_text(encoding="utf-8")


def test_report_failing_keeps_the_coefficients(monkeypatch, tmp_path):
    units = tmp_path / "in"
    units.mkdir()
    _unit(units, 0, "rig6")
    (spec,) = batch.scan_inputs([units])
    out = tmp_path / "out"
    opts = batch.unit_options(FitOptions(), out / spec.folder, None)

    def broken(*args, **kwargs):
        raise RuntimeError("no figure today")

    (out / spec.folder).mkdir(parents=True)
    (out / spec.folder / "report.html").write_text("old report")
    monkeypatch.setattr(batch_unit, "write_report", broken)
    res = batch.fit_unit(spec, opts, str(out), report=True)
    assert (out / spec.folder / "coefficients.json").is_file()
    assert res.status == "ok"
    assert res.report == "failed: internal error: RuntimeError: no figure today"
    assert not (out / spec.folder / "report.html").exists()  # it described older coefficients


# ----------------------------------------------------------------------------- interrupt
class _InterruptingClient:
    """Stands in for a Dask client: the first unit's worker dies mid-write, then Ctrl-C."""

    def __init__(self, outdir: Path) -> None:
        self.outdir = outdir
        self.cancelled = False

    def submit(self, fn, spec, *args, **kwargs):
        folder = self.outdir / spec.folder
        folder.mkdir(parents=True, exist_ok=True)
        (folder / ".coefficients.json.abc123.tmp").write_text("{half")
        raise KeyboardInterrupt

    def cancel(self, futures) -> None:
        self.cancelled = True


def test_interrupt_leaves_no_partial_file(tmp_path):
    units = tmp_path / "in"
    units.mkdir()
    _unit(units, 0, "rig6")
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        batch.fit_fleet([units], out, FitOptions(), client=_InterruptingClient(out),
                        progress=False)  # fmt: skip
    assert not list(out.rglob("*.tmp"))
    assert not any((out / n).exists() for n in fleet.FLEET_NAMES)


def test_cli_interrupt_exits_130(cli, monkeypatch, tmp_path):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(batch, "fit_fleet", interrupted)
    status, _, err = cli("batch", tmp_path, "-o", tmp_path / "out")
    assert status == 130 and "interrupted" in err


# ----------------------------------------------------------------------------- command line
def test_cli_exit_status(cli, tmp_path, client):
    units = tmp_path / "in"
    units.mkdir()
    _unit(units, 0, "rig6")
    out = tmp_path / "out"
    argv = ["batch", str(units), "-o", str(out), "--seed", "3", "--no-report"]
    from calibfit.cli import build_parser
    from calibfit.cli.commands.batch import options_from_args

    options = options_from_args(build_parser().parse_args(argv))
    batch.fit_fleet([units], out, options, client=client, seed=3, progress=False, report=False)
    # the same run from the command line: every unit is up to date, so no cluster is started
    status, stdout, err = cli(*argv)
    assert status == 0, err
    assert "1 up to date" in stdout and "0 failed" in stdout

    (units / "broken.h5").write_bytes(b"not hdf5 at all")
    status, stdout, err = cli("batch", units, "-o", out, "--seed", "3", "--no-report")
    assert status == batch_exit_failed()
    assert "calibfit: input failed:" in err and "broken.h5" in err

    assert cli("batch", tmp_path / "missing", "-o", out)[0] == 2
    assert cli("batch", units, "-o", out, "--scheduler", "tcp://x:1", "--workers", "2")[0] == 2
    assert cli("batch", units, "-o", out, "--outlier-z", "-1")[0] == 2
    assert cli("batch", units, "-o", out, "--samples", tmp_path / "one.h5")[0] == 2
    status, _, err = cli("batch", units, "-o", units / "unit00.h5")
    assert status == 2 and "not a folder" in err


def batch_exit_failed() -> int:
    from calibfit.cli.commands.batch import EXIT_UNIT_FAILED

    return EXIT_UNIT_FAILED


def test_help_does_not_import_dask():
    import subprocess
    import sys

    code = ("import sys; from calibfit.cli import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]"


@pytest.mark.slow
def test_thermal_mcmc_unit_matches_single_fit_with_its_seed(client, tmp_path):
    """The per-unit seed reaches emcee: a thermal MCMC fit equals ``fit --seed <unit seed>``."""
    units = tmp_path / "in"
    units.mkdir()
    scen = ds.make_scenario("thermal-plateaus", seed=3, unit_seed=5, hold_s=1.0, rate_hz=50.0,
                            temperatures=(-20.0, 10.0, 40.0, 70.0))  # fmt: skip
    ds.write_scenario(scen, units / "thermal.h5")
    out = tmp_path / "out"
    opts = FitOptions()
    res = batch.fit_fleet([units], out, opts, seed=SEED, client=client, progress=False,
                          report=False)  # fmt: skip
    (u,) = res.units
    assert u.status == "ok" and u.summary["uncertainty_method"] == "mcmc"
    assert (out / u.folder / batch.SAMPLES_NAME).is_file()
    single = fit_files([units / "thermal.h5"],
                       batch.unit_options(opts, out / u.folder, u.seed))  # fmt: skip
    cal = read_coefficients(out / u.folder / "coefficients.json")
    for key in ("terms", "std"):
        assert np.array_equal(getattr(cal, key), getattr(single, key))
