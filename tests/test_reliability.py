"""Reliability on good input: inputs read-only, outputs only where asked, usage errors clean.

Every verb runs on valid files (``synth``, ``fit`` with and
without MCMC, ``apply``, ``validate`` with and without ``--json``,
``export`` to every format, ``report`` to HTML, PDF and text, ``run`` and
``batch`` when their modules exist). Afterwards every input file has its
bytes and mtime (:func:`conftest.snapshot_file`), and the working folder and
the output folder hold exactly the files the command was asked to write (a
documented companion such as ``synth``'s ``OUT.truth.json`` or ``fit``'s
``OUT.samples.h5`` counts as asked): no temporary ``.<name>.*.tmp`` left,
nothing written beside an input.

Then the output path problems every writing verb must refuse with exit 2 and
one ``calibfit: error:`` line: a missing output folder, an output that is a
folder, an output that is an input.

Last, the real sessions of ``../shared/real_data`` (skipped when absent),
intact and damaged (truncated, cut mid-line, bytes flipped, a column dropped,
a NaN cell, a repeated header): a fit or a clean refusal, never exit 1.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import assert_unchanged, snapshot_file

from calibfit.io.coefficients import read_coefficients
from calibfit.outputs.export import FORMATS

data_synth = pytest.importorskip("data_synth")


REPO = Path(__file__).resolve().parents[1]
RECIPES = REPO / "recipes"


# ----------------------------------------------------------------- shared good inputs
@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Good inputs, built once: a rig tumble, a held-out tumble, a thermal run and two fits."""
    from calibfit.cli import main

    d = tmp_path_factory.mktemp("reliability-base")
    small = {"bias_rw_mg": 0.0, "hold_s": 2.0}
    data_synth.write_scenario(data_synth.make_scenario("rig26", seed=1, unit_seed=5, **small),
                              d / "rig.h5")
    data_synth.write_scenario(data_synth.make_scenario("rig18", seed=2, unit_seed=5, **small),
                              d / "held.h5")
    data_synth.write_scenario(
        data_synth.make_scenario("thermal-plateaus", seed=3, unit_seed=5, poses=18,
                                 temperatures=[-20, 10, 40, 70], **small), d / "thermal.h5")
    assert main(["fit", str(d / "thermal.h5"), "-o", str(d / "lap.json"), "--no-mcmc",
                 "--quiet"]) == 0
    assert main(["fit", str(d / "thermal.h5"), "-o", str(d / "mcmc.json"), "--quiet",
                 "--seed", "1"]) == 0
    assert (d / "mcmc.samples.h5").is_file()
    assert main(["fit", str(d / "rig.h5"), "-o", str(d / "rig.json"), "--quiet"]) == 0
    return d


@dataclass(frozen=True)
class Job:
    """One good-input command: the inputs it reads, its argv, the files it may write."""

    id: str
    inputs: tuple[str, ...]  # names in the base folder, copied into in/
    argv: Callable[[], list[str]]  # relative to the work folder (in/..., out/...)
    writes: tuple[str, ...]  # names in out/
    stdout_json: bool = False
    marks: tuple = ()
    writes_under: str | None = None  # a folder of out/ the verb fills (run, batch)


def _export_jobs() -> list[Job]:
    jobs = []
    for fmt in FORMATS:
        extra = ["--nominal-scale", "208.8"] if fmt in ("px4", "ardupilot", "vectornav") else []
        name = f"e-{fmt}.out"
        jobs.append(Job(f"export-{fmt}", ("lap.json",),
                        lambda fmt=fmt, extra=extra, name=name:
                        ["export", "in/lap.json", "--format", fmt, "-o", f"out/{name}", *extra],
                        (name,)))
    # the MCMC fit names its samples file; the hdf5 export copies the posterior in
    jobs.append(Job("export-hdf5-mcmc", ("mcmc.json", "mcmc.samples.h5"),
                    lambda: ["export", "in/mcmc.json", "--format", "hdf5", "-o", "out/e.h5"],
                    ("e.h5",)))
    return jobs


JOBS: list[Job] = [
    Job("synth", (), lambda: ["synth", "-o", "out/s.h5", "--scenario", "rig6", "--seed", "4"],
        ("s.h5", "s.truth.json")),
    Job("synth-csv", (), lambda: ["synth", "-o", "out/s.h5", "--scenario", "rig6", "--csv"],
        ("s.csv", "s.truth.json")),
    Job("fit-rig", ("rig.h5",), lambda: ["fit", "in/rig.h5", "-o", "out/c.json"], ("c.json",)),
    Job("fit-two-files", ("rig.h5", "thermal.h5"),
        lambda: ["fit", "in/rig.h5", "in/thermal.h5", "-o", "out/c.json", "--no-mcmc"],
        ("c.json",)),
    Job("fit-thermal-mcmc", ("thermal.h5",),
        lambda: ["fit", "in/thermal.h5", "-o", "out/c.json", "--seed", "2"],
        ("c.json", "c.samples.h5")),
    Job("fit-thermal-no-mcmc", ("thermal.h5",),
        lambda: ["fit", "in/thermal.h5", "-o", "out/c.json", "--no-mcmc"], ("c.json",)),
    Job("apply", ("rig.json", "held.h5"),
        lambda: ["apply", "in/rig.json", "in/held.h5", "-o", "out/a.h5"], ("a.h5",)),
    Job("apply-thermal", ("lap.json", "thermal.h5"),
        lambda: ["apply", "in/lap.json", "in/thermal.h5", "-o", "out/a.h5"], ("a.h5",)),
    Job("validate", ("rig.json", "held.h5"), lambda: ["validate", "in/rig.json", "in/held.h5"],
        ()),
    Job("validate-json", ("lap.json", "thermal.h5", "held.h5"),
        lambda: ["validate", "in/lap.json", "in/thermal.h5", "in/held.h5", "--json"], (),
        stdout_json=True),
    *_export_jobs(),
    Job("report-html", ("rig.json", "rig.h5", "held.h5"),
        lambda: ["report", "in/rig.json", "--data", "in/rig.h5", "--validate", "in/held.h5",
                 "-o", "out/r.html"], ("r.html",)),
    # the MCMC report reads the samples file too (corner plots); slow (~10 s), so marked
    Job("report-html-mcmc", ("mcmc.json", "mcmc.samples.h5"),
        lambda: ["report", "in/mcmc.json", "-o", "out/r.html"], ("r.html",),
        marks=(pytest.mark.slow, pytest.mark.skipif(
            os.environ.get("CALIBFIT_FULL") != "1", reason="slow: set CALIBFIT_FULL=1"))),
    Job("report-html-and-pdf", ("rig.json",),
        lambda: ["report", "in/rig.json", "-o", "out/r.html", "--pdf"], ("r.html", "r.pdf")),
    Job("report-text", ("rig.json",), lambda: ["report", "in/rig.json"], ()),
    Job("run-recipe", ("six_face_check.toml",),
        lambda: ["run", "in/six_face_check.toml", "--base-dir", "out/recipe"], (),
        writes_under="recipe"),
    Job("batch", ("rig.h5", "thermal.h5"),
        lambda: ["batch", "in/rig.h5", "in/thermal.h5", "-o", "out/fleet", "--no-mcmc",
                 "--workers", "1", "--quiet", "--no-report"], (), writes_under="fleet"),
]


def _listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize("job", [pytest.param(j, id=j.id, marks=j.marks) for j in JOBS])
def test_good_input_untouched_and_outputs_only_where_asked(
    job: Job, base: Path, cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    work = tmp_path / "work"
    (work / "in").mkdir(parents=True)
    (work / "out").mkdir()
    for name in job.inputs:
        src = base / name if (base / name).exists() else RECIPES / name
        shutil.copy2(src, work / "in" / name)
    (work / "out" / "unrelated.txt").write_text("a file the command must leave alone\n")
    monkeypatch.chdir(work)  # relative paths: output folder '.'-style resolution is exercised
    before = {p: snapshot_file(p) for p in work.rglob("*") if p.is_file()}
    listing = _listing(work)

    status, stdout, stderr = cli(*job.argv())

    assert status == 0, stderr
    assert "Traceback" not in stderr and "internal error" not in stderr
    for line in stderr.splitlines():  # whatever is said on stderr is calibfit's one-liners
        assert line.startswith("calibfit: "), line
    expected = listing | {f"out/{n}" for n in job.writes}
    now = _listing(work)
    if job.writes_under is not None:  # the verb owns that folder; nothing hidden or temporary
        mine = {p for p in now if p.startswith(f"out/{job.writes_under}")}
        assert mine, f"nothing written under out/{job.writes_under}"
        assert not [p for p in mine if Path(p).name.startswith(".") or p.endswith(".tmp")]
        now -= mine
    assert now == expected, "files appeared or vanished that were not asked for"
    for p, snap in before.items():
        assert_unchanged(p, snap)
    for n in job.writes:
        assert (work / "out" / n).stat().st_size > 0
    if job.stdout_json:
        doc = json.loads(stdout)
        assert set(doc) >= {"recordings", "overall"}


def test_inputs_opened_read_only(base: Path, cli, tmp_path: Path) -> None:
    """Read-only input files (mode 0444, as a lab archive keeps them) are read without trouble.

    Running as root this cannot catch an ``r+`` open, but it does catch a
    verb that tries to chmod, lock or rewrite an input and fails on it.
    """
    import os

    inp = tmp_path / "in"
    inp.mkdir()
    for name in ("rig.h5", "rig.json", "held.h5"):
        shutil.copy2(base / name, inp / name)
        os.chmod(inp / name, 0o444)
    out = tmp_path / "out"
    out.mkdir()
    snaps = {p: snapshot_file(p) for p in inp.iterdir()}
    assert cli("fit", inp / "rig.h5", "-o", out / "c.json", "--quiet")[0] == 0
    assert cli("apply", inp / "rig.json", inp / "held.h5", "-o", out / "a.h5")[0] == 0
    assert cli("validate", inp / "rig.json", inp / "held.h5")[0] == 0
    for p, snap in snaps.items():
        assert_unchanged(p, snap)
        assert (p.stat().st_mode & 0o777) == 0o444


def test_rerun_over_existing_output_replaces_it_whole(base: Path, cli, tmp_path: Path) -> None:
    """A second fit over an existing output replaces it atomically and keeps its mode."""
    import os

    out = tmp_path / "c.json"
    out.write_text("old\n")
    os.chmod(out, 0o640)
    assert cli("fit", base / "rig.h5", "-o", out, "--quiet")[0] == 0
    assert json.loads(out.read_text())["format"] == "calibfit.coefficients"
    assert (out.stat().st_mode & 0o777) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]


# ----------------------------------------------------------------- output path problems
#: verb id -> argv builder(base folder, output path); every one writes the output
WRITERS: dict[str, Callable[[Path, Path], list[object]]] = {
    "synth": lambda b, o: ["synth", "-o", o, "--scenario", "rig6"],
    "fit": lambda b, o: ["fit", b / "rig.h5", "-o", o, "--no-mcmc"],
    "apply": lambda b, o: ["apply", b / "rig.json", b / "held.h5", "-o", o],
    "report-html": lambda b, o: ["report", b / "rig.json", "-o", o],
    "report-pdf": lambda b, o: ["report", b / "rig.json", "-o", Path(str(o) + ".pdf")],
    **{f"export-{fmt}": (lambda b, o, fmt=fmt: ["export", b / "rig.json", "--format", fmt, "-o",
                                                  o, "--nominal-scale", "208.8"])
       for fmt in FORMATS},
}


def _one_error_line(status: int, stderr: str, *words: str) -> str:
    assert status == 2, f"exit status {status}, stderr: {stderr!r}"
    lines = stderr.splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("calibfit: error: "), lines[0]
    assert "Traceback" not in stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("verb", list(WRITERS))
def test_missing_output_folder(verb: str, base: Path, cli, tmp_path: Path) -> None:
    out = tmp_path / "no-such-folder" / "result.out"
    status, _, stderr = cli(*WRITERS[verb](base, out))
    _one_error_line(status, stderr, "no-such-folder")
    assert not out.parent.exists()


@pytest.mark.parametrize("verb", list(WRITERS))
def test_output_is_a_folder(verb: str, base: Path, cli, tmp_path: Path) -> None:
    out = tmp_path / "result.out"
    argv = WRITERS[verb](base, out)
    target = Path(argv[argv.index("-o") + 1])
    target.mkdir()
    (target / "keep.txt").write_text("inside\n")
    status, _, stderr = cli(*argv)
    _one_error_line(status, stderr, target.name, "folder")
    assert target.is_dir() and (target / "keep.txt").read_text() == "inside\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]


@pytest.mark.parametrize(("verb", "which"), [("fit", 1), ("apply", 2), ("apply", 1),
                                             ("export-json", 1), ("report-html", 1)])
def test_output_that_is_an_input_is_refused(verb: str, which: int, base: Path, cli,
                                            tmp_path: Path) -> None:
    for name in ("rig.h5", "rig.json", "held.h5"):
        shutil.copy2(base / name, tmp_path / name)
    argv = WRITERS[verb](tmp_path, tmp_path / "x")
    victim = Path(argv[which])
    argv[argv.index("-o") + 1] = victim
    snap = snapshot_file(victim)
    status, _, stderr = cli(*argv)
    _one_error_line(status, stderr, "overwrite an input")
    assert_unchanged(victim, snap)


def test_samples_folder_missing_is_refused_before_work(base: Path, cli, tmp_path: Path) -> None:
    out = tmp_path / "c.json"
    status, _, stderr = cli("fit", base / "thermal.h5", "-o", out,
                            "--samples", tmp_path / "nowhere" / "s.h5")
    _one_error_line(status, stderr, "nowhere")
    assert list(tmp_path.iterdir()) == []


def test_apply_output_is_a_valid_hdf5_with_one_group_per_recording(base: Path, cli,
                                                                   tmp_path: Path) -> None:
    out = tmp_path / "a.h5"
    assert cli("apply", base / "lap.json", base / "thermal.h5", "-o", out)[0] == 0
    with h5py.File(out, "r") as fh, h5py.File(base / "thermal.h5", "r") as src:
        assert sorted(fh["recordings"]) == sorted(src["recordings"])
        for name in fh["recordings"]:
            n = src[f"recordings/{name}/time"].shape[0]
            assert fh[f"recordings/{name}/accel"].shape == (n, 3)


# ----------------------------------------------------------------- real data, damaged
# The two real sessions of ../shared/real_data, intact and damaged, through ``calibfit fit``.
# A logger's file can be cut short (a full disk, a pulled cable), carry flipped bytes, lose a
# column, hold a NaN cell or repeat its header (two captures concatenated). Whatever the
# damage, ``calibfit fit`` must either fit (exit 0, a coefficient file that passes the strict
# reader) or refuse with exit 2 and one ``calibfit: error:`` line naming the file; never exit
# 1 (an internal error), never a traceback; the damaged copy (in tmp_path; the shared files
# are never touched) is left as it was. Damage comes from fixed seeds: reproducible.

#: session id -> (file, text prepended): imucal as published (refused: 6 faces, unknown
#: orientation) and declared as exact faces (fits, see test_real_data_fit)
SESSIONS = {
    "imucal": (Path("imucal_annotated") / "annotated_session.csv", b""),
    "imucal-faces": (Path("imucal_annotated") / "annotated_session.csv",
                     b"# reference: faces\n"),
    "mpu6050": (Path("mpu6050_tomisuarez2") / "calibration_session.csv", b""),
}


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def _header_index(lines: list[bytes]) -> int:
    """The column-header line: the first line whose fields are not all numbers."""
    for i, line in enumerate(lines):
        cells = line.split(b",")
        if len(cells) >= 3 and not any(_is_number(c) for c in cells[-3:]):
            return i
    raise AssertionError("no header line")


def _is_number(cell: bytes) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _truncate(seed: int) -> Callable[[bytes], bytes]:
    def f(data: bytes) -> bytes:
        return data[: int(np.random.default_rng(seed).integers(1, len(data)))]
    return f


def _cut_mid_line(data: bytes) -> bytes:
    lines = _lines(data)
    k = len(lines) * 2 // 3
    return b"\n".join(lines[:k]) + b"\n" + lines[k][: max(1, len(lines[k]) // 2)]


def _flip(seed: int, n: int) -> Callable[[bytes], bytes]:
    def f(data: bytes) -> bytes:
        rng = np.random.default_rng(seed)
        b = bytearray(data)
        for i in rng.integers(0, len(b), n):
            b[i] = int(rng.integers(0, 256))
        return bytes(b)
    return f


def _drop_column(data: bytes) -> bytes:
    lines = _lines(data)
    h = _header_index(lines)
    col = len(lines[h].split(b",")) - 1 - 3  # the z accelerometer column (before 3 gyro columns)
    out = lines[:h]
    for line in lines[h:]:
        cells = line.split(b",")
        out.append(b",".join(cells[:col] + cells[col + 1:]) if len(cells) > col else line)
    return b"\n".join(out)


def _nan_cell(data: bytes) -> bytes:
    lines = _lines(data)
    k = _header_index(lines) + len(lines) // 2
    cells = lines[k].split(b",")
    cells[-4] = b"nan"
    lines[k] = b",".join(cells)
    return b"\n".join(lines)


def _duplicate_header(data: bytes) -> bytes:
    lines = _lines(data)
    h = _header_index(lines)
    k = h + (len(lines) - h) // 2
    return b"\n".join([*lines[:k], lines[h], *lines[k:]])


DAMAGE: dict[str, Callable[[bytes], bytes] | None] = {
    "intact": None,
    "truncated-a": _truncate(1),
    "truncated-b": _truncate(2),
    "truncated-c": _truncate(3),
    "cut-mid-line": _cut_mid_line,
    "bytes-flipped-1": _flip(4, 1),
    "bytes-flipped-8": _flip(5, 8),
    "column-dropped": _drop_column,
    "nan-cell": _nan_cell,
    "header-duplicated": _duplicate_header,
}


@pytest.mark.real_data
@pytest.mark.parametrize("damage", list(DAMAGE))
@pytest.mark.parametrize("session", list(SESSIONS))
def test_damaged_real_session_fits_or_is_refused_cleanly(session: str, damage: str, cli,
                                                         real_data_dir: Path,
                                                         tmp_path: Path) -> None:
    rel, head = SESSIONS[session]
    src = real_data_dir / rel
    original = snapshot_file(src)
    data = head + src.read_bytes()
    fn = DAMAGE[damage]
    bad = tmp_path / src.name
    bad.write_bytes(data if fn is None else fn(data))
    snap = snapshot_file(bad)
    out = tmp_path / "out" / "c.json"
    out.parent.mkdir()

    status, _stdout, stderr = cli("fit", bad, "-o", out, "--no-mcmc")

    assert status in (0, 2), f"exit {status} (1 is an internal error): {stderr}"
    assert "Traceback" not in stderr
    if status == 0:
        read_coefficients(out)
        assert all(line.startswith("calibfit: warning: ") for line in stderr.splitlines())
    else:
        lines = stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("calibfit: error: "), lines
        assert bad.name in lines[0]
        assert not out.exists() and list(out.parent.iterdir()) == []
    assert_unchanged(bad, snap)
    assert_unchanged(src, original)


# ----------------------------------------------------------------- run and batch, bad input
def _bad_recipe(folder: Path) -> Path:
    p = folder / "bad.toml"
    p.write_text('name = "x"\n[inputs\nfit = ["a.h5"]\n')
    return p


def _recipe_missing_input(folder: Path) -> Path:
    p = folder / "missing.toml"
    p.write_text('name = "x"\n[inputs]\nfit = ["nowhere.h5"]\n'
                 '[outputs]\ncoefficients = "out/unit.json"\n')
    return p


RUN_BATCH_BAD: dict[str, Callable[[Path, Path], list[object]]] = {
    "run-nonexistent-recipe": lambda b, d: ["run", d / "none.toml"],
    "run-malformed-toml": lambda b, d: ["run", _bad_recipe(d)],
    "run-recipe-input-missing": lambda b, d: ["run", _recipe_missing_input(d)],
    "batch-nonexistent-input": lambda b, d: ["batch", d / "none.h5", "-o", d / "fleet"],
    "batch-output-is-a-file": lambda b, d: ["batch", b / "rig.h5", "-o",
                                            (d / "f.txt").write_text("x") and d / "f.txt"],
    "batch-output-parent-missing": lambda b, d: ["batch", b / "rig.h5", "-o",
                                                 d / "no" / "fleet"],
}


@pytest.mark.parametrize("case", list(RUN_BATCH_BAD))
def test_run_and_batch_bad_input(case: str, base: Path, cli, tmp_path: Path) -> None:
    argv = RUN_BATCH_BAD[case](base, tmp_path)
    before = {p: snapshot_file(p) for p in tmp_path.rglob("*") if p.is_file()}
    listing = _listing(tmp_path)
    status, _, stderr = cli(*argv)
    _one_error_line(status, stderr)
    assert _listing(tmp_path) == listing
    for p, snap in before.items():
        assert_unchanged(p, snap)
