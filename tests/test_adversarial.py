"""The adversarial suite (issue 13): hostile strings, colliding paths, full disks, singular files.

Table-driven, as a hostile user and an unlucky lab would try calibfit:

1. every output of every writing verb (companions included: ``fit``'s samples
   file, ``report --pdf``, a recipe's steps) pointed at every input and at
   every other output, by the same path, a symbolic link, a hard link or a
   ``..`` detour: refused with exit 2 and one line naming both, before any
   work, every file left as it was;
2. hostile strings (line breaks that would be live parameter lines, HTML,
   spreadsheet formulas, terminal escape sequences, bidirectional overrides,
   a C comment end, mathtext) as ``sensor_id`` and ``raw_units`` through every
   export format, the HTML/PDF/text reports, ``fleet.csv`` and
   ``fleet.html``, and a coefficient file whose every ``fit`` string is hostile;
3. a full disk (a patched writer, and a real file-size limit under libhdf5),
   a read-only folder and a pseudo file system: exit 4 with one line, no
   temporary file left, an existing output unchanged; an interrupt while the
   set of a fit's outputs is written leaves neither;
4. coefficient files whose scale or misalignment is singular somewhere in the
   valid range, that repeat a key, or have an empty ``sensor_id``: exit 2;
5. a ``sensor_id`` named like a fleet file gets another unit folder.

Each case failed before the fixes of issue 13 and passes now (see
``docs/reliability.md``). The whole module runs in well under two minutes.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tokenize
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import h5py
import pytest
from conftest import good_calibration, six_face_recording, snapshot_file, write_recording_file

from calibfit.io.coefficients import calibration_to_dict, read_coefficients, write_coefficients
from calibfit.io.safe_text import FORMULA_STARTS
from calibfit.outputs.export import FORMATS, ExportOptions, export_calibration

data_synth = pytest.importorskip("data_synth")

REPO = Path(__file__).resolve().parents[1]
CC = shutil.which("gcc") or shutil.which("cc")
DRIVER = ("px4", "ardupilot", "vectornav")  # formats that need --nominal-scale for counts
K = "208.8"

#: name -> a string a hostile file could carry
HOSTILE: dict[str, str] = {
    "px4-line": "X\n1\t1\tSYS_AUTOSTART\t4001\t6\n",
    "parm-line": "X\r\nINS_ACCOFFS_X 99\r\n",
    "vn-command": "X\n$VNWRG,06,0*XX\n",
    "script": "<script>alert(1)</script>",
    "attribute": "\" onmouseover=\"alert(1)",
    "formula": '=HYPERLINK("http://evil.example","x")',
    "at": "@SUM(1)",
    "plus": "+1+1",
    "minus": "-1+1",
    "tab": "\t=1",
    "escape": "\x1b]0;pwned\x07\x1b[2J",
    "bidi": "abc\u202edcba\u2066",
    "c-comment": "*/ int evil; /*",
    "mathtext": "$\\frac{1}{0}$ $^",
    "quotes": "'\"&amp;",
}
#: what must never appear raw in an HTML page for each of them
RAW_HTML = ("<script", "onmouseover=\"", "\x1b", "'\"&amp;")


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A rig recording and its fit; a small thermal run fitted with a short MCMC."""
    from calibfit.cli import main

    d = tmp_path_factory.mktemp("adversarial")
    small = {"bias_rw_mg": 0.0, "hold_s": 1.5}
    data_synth.write_scenario(data_synth.make_scenario("rig6", seed=1, unit_seed=5, **small),
                              d / "rig.h5")
    data_synth.write_scenario(data_synth.make_scenario("rig6", seed=2, unit_seed=5, **small),
                              d / "held.h5")
    assert main(["fit", str(d / "rig.h5"), "-o", str(d / "rig.json"), "--quiet"]) == 0
    data_synth.write_scenario(data_synth.make_scenario(
        "thermal-plateaus", seed=1, unit_seed=5, poses=6, temperatures=[0, 30, 60], rate_hz=50,
        soak_s=5, tau_s=1, **small), d / "th.h5")
    assert main(["fit", str(d / "th.h5"), "-o", str(d / "th.json"), "--quiet", "--seed", "1",
                 "--walkers", "16", "--max-steps", "300"]) == 0
    assert (d / "th.samples.h5").is_file()
    return d


def _files(folder: Path) -> dict[Path, object]:
    return {p: snapshot_file(p) for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_error(status: int, stderr: str, code: int = 2) -> str:
    """The one error line (after any warnings), checking the exit status."""
    assert status == code, f"exit status {status}, stderr: {stderr!r}"
    lines = [ln for ln in stderr.splitlines() if not ln.startswith("calibfit: warning: ")]
    assert len(lines) == 1 and lines[0].startswith("calibfit: error: "), lines
    assert "Traceback" not in stderr and "internal error" not in stderr
    return lines[0]


# ----------------------------------------------------------------------------- 1. collisions
@dataclass(frozen=True)
class Verb:
    """A writing verb: the files it reads and writes, by role, and its argv."""

    id: str
    inputs: dict[str, str]  # role -> file of the base folder copied into the work folder
    outputs: dict[str, str]  # role -> default name in the work folder
    argv: Callable[[dict[str, Path]], list[object]]


RECIPE = """
[inputs]
fit = ["{fit}"]
heldout = ["{heldout}"]
[mcmc]
seed = 1
samples = "{samples}"
[outputs]
coefficients = "{coefficients}"
report = "{report}"
[[outputs.exports]]
format = "csv"
path = "{export}"
"""

VERBS = [
    Verb("fit", {"INPUT": "th.h5"}, {"-o": "c.json", "--samples": "s.h5"},
         lambda p: ["fit", p["INPUT"], "-o", p["-o"], "--samples", p["--samples"]]),
    Verb("apply", {"COEFFS": "rig.json", "INPUT": "held.h5"}, {"-o": "a.h5"},
         lambda p: ["apply", p["COEFFS"], p["INPUT"], "-o", p["-o"]]),
    *(Verb(f"export-{fmt}", {"COEFFS": "rig.json"}, {"-o": f"e.{fmt}"},
           lambda p, fmt=fmt: ["export", p["COEFFS"], "--format", fmt, "-o", p["-o"],
                               *(["--nominal-scale", K] if fmt in DRIVER else [])])
      for fmt in FORMATS),
    Verb("export-hdf5-samples", {"COEFFS": "th.json", "--samples": "th.samples.h5"},
         {"-o": "e.h5"},
         lambda p: ["export", p["COEFFS"], "--format", "hdf5", "--samples", p["--samples"],
                    "-o", p["-o"]]),
    Verb("export-hdf5-named-samples", {"COEFFS": "th.json", "NAMED": "th.samples.h5"},
         {"-o": "e.h5"}, lambda p: ["export", p["COEFFS"], "--format", "hdf5", "-o", p["-o"]]),
    Verb("report", {"COEFFS": "rig.json", "--data": "rig.h5", "--validate": "held.h5"},
         {"-o": "r.html", "--pdf": "r.pdf"},
         lambda p: ["report", p["COEFFS"], "--data", p["--data"], "--validate", p["--validate"],
                    "-o", p["-o"], "--pdf", p["--pdf"]]),
    Verb("run", {"RECIPE": "", "fit": "th.h5", "heldout": "held.h5"},
         {"coefficients": "c.json", "samples": "s.h5", "report": "r.html", "export": "e.csv"},
         lambda p: ["run", p["RECIPE"], "--no-synth"]),
]


def _collisions() -> list[tuple[str, str, str, str]]:
    out = []
    for v in VERBS:
        for o in v.outputs:
            for i in v.inputs:
                if not (v.id == "export-hdf5-named-samples" and i == "NAMED"):
                    modes = ("same", "symlink", "hardlink", "dotdot")
                else:  # the coefficient file names it relative to itself: same path only
                    modes = ("same",)
                out += [(v.id, o, i, m) for m in modes]
            for o2 in v.outputs:
                if o2 != o and (v.id, o) != ("report", "-o"):  # -o X.pdf --pdf X.pdf: one PDF
                    out += [(v.id, o, o2, m) for m in ("same", "dotdot", "symlink")]
    return out


def _alias(target: Path, mode: str, work: Path) -> Path:
    if mode == "same":
        return target
    if mode == "dotdot":
        return work / "sub" / ".." / target.name
    link = work / f"alias-{mode}{target.suffix}"
    if mode == "symlink":
        link.symlink_to(target.name)
    else:
        os.link(target, link)
    return link


def _prepare(v: Verb, base: Path, work: Path) -> dict[str, Path]:
    (work / "sub").mkdir(parents=True)
    paths: dict[str, Path] = {}
    for role, name in v.inputs.items():
        if role == "RECIPE":
            continue
        dest = work / name
        shutil.copy2(base / name, dest)
        paths[role] = dest
    paths.update({role: work / name for role, name in v.outputs.items()})
    return paths


def _write_recipe(paths: dict[str, Path], work: Path) -> None:
    """``work/recipe.toml`` with the paths of ``paths``; ``paths["RECIPE"]`` names it."""
    recipe = work / "recipe.toml"
    recipe.write_text(RECIPE.format(**{k: str(paths[k]) for k in (
        "fit", "heldout", "samples", "coefficients", "report", "export")}))
    paths["RECIPE"] = recipe


@pytest.mark.parametrize(("verb", "out_role", "victim", "mode"), _collisions(),
                         ids=["-".join(c) for c in _collisions()])
def test_every_output_colliding_with_every_input_or_output_is_refused_before_work(
        verb: str, out_role: str, victim: str, mode: str, base: Path, cli, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Case 1: exit 2, one line naming both files, nothing written, nothing read for work."""
    import calibfit.app.pipeline as pipeline

    def no_work(*a: object, **k: object) -> None:
        raise AssertionError("the work started before the outputs were checked")

    monkeypatch.setattr(pipeline, "fit_recordings", no_work)
    monkeypatch.setattr(pipeline, "fit_files", no_work)
    v = next(x for x in VERBS if x.id == verb)
    work = tmp_path / "w"
    paths = _prepare(v, base, work)
    if "RECIPE" in v.inputs:
        _write_recipe(paths, work)  # exists before an output is aliased to it
    target = paths[victim]
    if victim in v.outputs and mode == "symlink":
        paths[out_role] = work / f"alias{target.suffix}"
        paths[out_role].symlink_to(target.name)  # a dangling link to the other output
    else:
        paths[out_role] = _alias(target, mode, work)
    if "RECIPE" in v.inputs:
        _write_recipe(paths, work)
    before = _files(work)
    listing = sorted(work.rglob("*"))
    status, _, stderr = cli(*v.argv(paths))
    line = _one_error(status, stderr)
    assert "overwrite an input" in line or "two outputs" in line, line
    assert sorted(work.rglob("*")) == listing, "a file appeared or vanished"
    assert _files(work) == before, "a file was modified"


def test_default_samples_companion_that_is_an_input_is_refused(base: Path, cli,
                                                               tmp_path: Path) -> None:
    """Case 1: ``fit X.samples.h5 -o X.json`` would write the samples over the input."""
    shutil.copy2(base / "th.h5", tmp_path / "X.samples.h5")
    before = _files(tmp_path)
    status, _, err = cli("fit", tmp_path / "X.samples.h5", "-o", tmp_path / "X.json")
    line = _one_error(status, err)
    assert "X.samples.h5" in line and "--no-samples" in line
    assert _files(tmp_path) == before


def test_fit_outputs_are_one_set_an_interrupt_leaves_neither(base: Path, cli, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:  # fmt: skip
    """Case 1 (and 8's "new samples beside old coefficients"): both files, or neither."""
    import calibfit.io.atomic as atomic

    (tmp_path / "c.json").write_text("old coefficients\n")
    (tmp_path / "c.samples.h5").write_bytes(b"old samples\n")
    before = _files(tmp_path)
    calls = []
    real = os.fsync

    def fsync(fd: int) -> None:  # the samples file is complete; Ctrl-C on the coefficients
        calls.append(fd)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    status, _, err = cli("fit", base / "th.h5", "-o", tmp_path / "c.json", "--seed", "1",
                         "--walkers", "16", "--max-steps", "300", "--quiet")
    assert status == 130, err
    assert len(calls) == 2
    assert _files(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == [
        "c.json", "c.samples.h5"]


# ----------------------------------------------------------------------------- 2. strings
def _hostile_cal(field: str, text: str):
    cal = good_calibration()
    return replace(cal, **{field: text})


def _check_px4(text: str) -> None:
    for line in text.splitlines():
        if line.startswith("#") or not line:
            continue
        m = re.fullmatch(r"1\t1\t((?:CAL_ACC|TC_A)[A-Z0-9_]+)\t-?[0-9.]+\t[69]", line)
        assert m is not None, repr(line)


def _check_ardupilot(text: str) -> None:
    for line in text.splitlines():
        if line.startswith("#") or not line:
            continue
        assert re.fullmatch(r"INS_[A-Z0-9_]+ -?[0-9.]+", line), line


def _check_vectornav(text: str) -> None:
    live = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    assert len(live) == 2 and live[0].startswith("$VNWRG,25,") and live[1] == "$VNWNV*57", live


def _check_c_header(text: str, tmp: Path) -> None:
    code = re.sub(r'#define CALIBFIT_SENSOR_ID "(?:[^"\\\n]|\\.)*"\n', "", text)  # the string
    code = re.sub(r"/\*.*?\*/", "", code, flags=re.S)  # then the comments
    assert "evil" not in code and "CALIBFIT_SENSOR_ID" not in code, code[:400]
    if CC is not None:
        (tmp / "calib.h").write_text(text, encoding="utf-8")
        (tmp / "t.c").write_text('#include "calib.h"\nconst char *id(void);\n'
                                 "const char *id(void) { return CALIBFIT_SENSOR_ID; }\n")
        res = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c",
                              "t.c", "-o", "t.o"], cwd=tmp, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr


def _check_csv(text: str) -> None:
    rows = list(csv.reader(io.StringIO(text)))
    assert len(rows) == 49 and all(len(r) == 8 for r in rows)
    for r in rows[1:]:
        for cell in r[6:]:  # the text cells; the others are numbers
            assert not cell.startswith(FORMULA_STARTS), r
            assert cell.isprintable(), r


@pytest.mark.parametrize("name", HOSTILE)
@pytest.mark.parametrize("field", ["sensor_id", "raw_units"])
@pytest.mark.parametrize("fmt", FORMATS)
def test_hostile_string_through_every_export_format(fmt: str, field: str, name: str,
                                                    tmp_path: Path) -> None:
    """Case 2 and 4: no live parameter line, no formula, the data formats keep the string."""
    text = HOSTILE[name]
    cal = _hostile_cal(field, text)
    out = tmp_path / f"out.{fmt}"
    opts = ExportOptions(nominal_scale=float(K)) if fmt in DRIVER else ExportOptions()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the notes of lossy formats
        export_calibration(cal, fmt, out, opts)
    if fmt == "json":
        assert getattr(read_coefficients(out), field) == text
        assert out.read_text(encoding="utf-8").isascii()
        return
    if fmt == "hdf5":
        with h5py.File(out, "r") as fh:
            assert fh.attrs[field] == text
        return
    body = out.read_text(encoding="utf-8")
    {"px4": _check_px4, "ardupilot": _check_ardupilot, "vectornav": _check_vectornav,
     "csv": _check_csv}.get(fmt, lambda t: _check_c_header(t, tmp_path))(body)
    for line in body.splitlines():
        assert line.isprintable() or "\t" in line, repr(line)  # PX4 rows are tab-separated


def _poisoned(doc: object) -> object:
    """Every string, bool and null of a JSON tree replaced by a script tag."""
    if isinstance(doc, dict):
        return {k: _poisoned(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_poisoned(v) for v in doc]
    if isinstance(doc, str) or isinstance(doc, bool) or doc is None:
        return HOSTILE["script"]
    return doc


@pytest.mark.parametrize("source", ["th.json", "rig.json"])
def test_hostile_coefficient_file_through_the_reports(source: str, base: Path, cli,
                                                      tmp_path: Path) -> None:
    """Case 3: every string of ``fit`` and ``provenance`` hostile; HTML and PDF and text."""
    doc = json.loads((base / source).read_text())
    doc["fit"] = _poisoned(doc["fit"])
    doc["provenance"] = _poisoned(doc["provenance"])
    doc["fit"]["mcmc"] = {**(doc["fit"].get("mcmc") or {}), "S_X": {
        "acceptance": HOSTILE["script"], "converged": HOSTILE["attribute"],
        "n_effective": HOSTILE["quotes"], "tau": [HOSTILE["script"]], "n_steps": "<b>"}}
    doc["fit"][HOSTILE["script"]] = HOSTILE["attribute"]
    doc["sensor_id"], doc["raw_units"] = HOSTILE["script"], HOSTILE["quotes"]
    doc["uncertainty"]["method"] = HOSTILE["attribute"]
    hostile = tmp_path / "hostile.json"
    hostile.write_text(json.dumps(doc))
    status, _, err = cli("report", hostile, "--data", base / "rig.h5", "-o", tmp_path / "r.html",
                         "--pdf")
    assert status == 0, err
    assert "internal error" not in err and "Traceback" not in err
    page = (tmp_path / "r.html").read_text(encoding="utf-8")
    for raw in RAW_HTML:
        assert raw not in page
    assert "&lt;script&gt;" in page
    assert (tmp_path / "r.pdf").read_bytes()[:5] == b"%PDF-"
    status, out, err = cli("report", hostile)
    assert status == 0 and "\x1b" not in out


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_sensor_id_of_a_recording_through_fit_report_and_exports(
        name: str, cli, tmp_path: Path) -> None:  # fmt: skip
    """Cases 2-4 and Low: from an HDF5 attribute to every output and the terminal."""
    cal = good_calibration(sensor_id=HOSTILE[name])
    rec = write_recording_file(tmp_path / "in.h5", [six_face_recording(cal=cal, n_per_pose=300)])
    c = tmp_path / "c.json"
    status, out, err = cli("fit", rec, "-o", c)
    assert status == 0, err
    assert read_coefficients(c).sensor_id == HOSTILE[name]
    status, out, err = cli("validate", c, rec)
    assert status == 0, err
    for stream in (out, err):
        assert "\x1b" not in stream and "\u202e" not in stream and "\r" not in stream
    status, _, err = cli("report", c, "-o", tmp_path / "r.html", "--pdf")
    assert status == 0, err
    page = (tmp_path / "r.html").read_text(encoding="utf-8")
    assert not any(raw in page for raw in RAW_HTML)
    for fmt in FORMATS:
        status, _, err = cli("export", c, "--format", fmt, "-o", tmp_path / f"e.{fmt}",
                             *(["--nominal-scale", K] if fmt in DRIVER else []))
        assert status == 0, err
    _check_px4((tmp_path / "e.px4").read_text())
    _check_ardupilot((tmp_path / "e.ardupilot").read_text())
    _check_vectornav((tmp_path / "e.vectornav").read_text())


def test_fleet_files_neutralise_hostile_sensor_ids(tmp_path: Path) -> None:
    """Case 4 (and 3 for fleet.html): ``=...``, ``@SUM(1)`` never a formula, never markup."""
    from calibfit.outputs.fleet import FleetResult, UnitResult, write_fleet

    units = tuple(UnitResult(text, f"u{i}", "failed", inputs=((f"{text}.h5", "0" * 64),),
                             error=text) for i, text in enumerate(HOSTILE.values()))
    fleet = FleetResult(tmp_path, units, {}, 3.5, (HOSTILE["script"],))
    write_fleet(fleet, {"inputs": list(HOSTILE.values())})
    rows = list(csv.reader(io.StringIO((tmp_path / "fleet.csv").read_text(encoding="utf-8"))))
    assert len(rows) == 1 + len(HOSTILE)
    for r in rows[1:]:
        for cell in r:
            assert not cell.startswith(FORMULA_STARTS) and cell.isprintable(), r
    assert rows[1 + list(HOSTILE).index("formula")][0] == "'" + HOSTILE["formula"]
    page = (tmp_path / "fleet.html").read_text(encoding="utf-8")
    assert not any(raw in page for raw in RAW_HTML)
    doc = json.loads((tmp_path / "fleet.json").read_text())
    assert [u["sensor_id"] for u in doc["units"]] == list(HOSTILE.values())


@pytest.mark.parametrize("module", ["calibfit/outputs/report/html.py",
                                    "calibfit/outputs/report/html_tables.py",
                                    "calibfit/outputs/fleet.py"])
def test_html_is_built_only_from_escaping_templates(module: str) -> None:
    """Case 3: no f-string holds markup and nothing is declared markup but literals."""
    src = (REPO / module).read_text(encoding="utf-8")
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.STRING and re.match(r"(?i)[rb]*f", tok.string):
            assert not re.search(r"<[a-z/!]", tok.string), (module, tok.start, tok.string)
    for m in re.finditer(r"\bHtml\((?!\)|\s*[\"'])", src):
        raise AssertionError(f"{module}: Html(...) of a variable at offset {m.start()}")


# ----------------------------------------------------------------------------- 3. the machine
WRITERS: dict[str, Callable[[Path, Path], list[object]]] = {
    "fit": lambda b, o: ["fit", b / "rig.h5", "-o", o / "c.json"],
    "fit-samples": lambda b, o: ["fit", b / "th.h5", "-o", o / "c.json", "--walkers", "16",
                                 "--max-steps", "300", "--seed", "1"],
    "apply": lambda b, o: ["apply", b / "rig.json", b / "held.h5", "-o", o / "a.h5"],
    "synth": lambda b, o: ["synth", "--scenario", "rig6", "--hold", "1", "-o", o / "s.h5"],
    **{f"export-{fmt}": (lambda b, o, fmt=fmt: ["export", b / "th.json", "--format", fmt,
                                                  "-o", o / f"e.{fmt}",
                                                  *(["--nominal-scale", K] if fmt in DRIVER
                                                    else [])]) for fmt in FORMATS},
    "report-html-pdf": lambda b, o: ["report", b / "rig.json", "-o", o / "r.html", "--pdf"],
}


@pytest.mark.parametrize("verb", [v for v in WRITERS if v != "fit-samples"])
@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT])
def test_full_disk_is_one_line_exit_4_and_leaves_nothing(verb: str, code: int, base: Path, cli,
                                                         tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:  # fmt: skip
    """Case 5: a write that fails for want of room; an existing output is kept."""
    import calibfit.io.atomic as atomic

    def fsync(fd: int) -> None:
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    argv = WRITERS[verb](base, tmp_path)
    out = Path(argv[argv.index("-o") + 1])
    out.write_text("old\n")
    status, _, err = cli(*argv)
    line = _one_error(status, err, code=4)
    assert os.strerror(code) in line
    assert [p.name for p in tmp_path.iterdir()] == [out.name] and out.read_text() == "old\n"


@pytest.mark.parametrize("verb", ["apply", "synth", "export-hdf5", "export-json",
                                  "report-html-pdf", "fit-samples"])
def test_file_size_limit_under_libhdf5_is_exit_4_not_a_crash(verb: str, base: Path,
                                                             tmp_path: Path) -> None:
    """Case 5: a real failing write (RLIMIT_FSIZE: EFBIG) where libhdf5 used to segfault."""
    script = ("import resource, signal, sys\n"
              "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
              "resource.setrlimit(resource.RLIMIT_FSIZE, (2000, resource.RLIM_INFINITY))\n"
              "from calibfit.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    argv = [str(a) for a in WRITERS[verb](base, tmp_path)]
    res = subprocess.run([sys.executable, "-c", script, *argv], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    _one_error(res.returncode, res.stderr, code=4)
    assert "File too large" in res.stderr
    assert list(tmp_path.iterdir()) == []


def test_file_size_limit_under_the_streamed_apply_is_exit_4_not_a_crash(base: Path,
                                                                       tmp_path: Path) -> None:
    """Case 5: the chunked writer (no in-memory image) keeps libhdf5 away from the failure."""
    script = ("import resource, signal, sys\n"
              "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
              "resource.setrlimit(resource.RLIMIT_FSIZE, (3000, resource.RLIM_INFINITY))\n"
              "from calibfit.app import pipeline\nfrom calibfit.core.errors import CalibfitError\n"
              "try:\n    pipeline.apply_file(*sys.argv[1:4], streaming=True, chunk_samples=500)\n"
              "except CalibfitError as exc:\n    print(exc.exit_status, exc)\n")
    res = subprocess.run([sys.executable, "-c", script, str(base / "rig.json"),
                          str(base / "held.h5"), str(tmp_path / "a.h5")], capture_output=True,
                         text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert res.returncode == 0 and res.stderr == "", res.stderr
    assert res.stdout.startswith("4 ") and "File too large" in res.stdout
    assert list(tmp_path.iterdir()) == []


def test_read_only_folder_is_refused_before_the_work(base: Path, cli, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """Case 5: the folder is probed first (as root, chmod cannot make one read-only)."""
    import calibfit.app.pipeline as pipeline
    import calibfit.io.outputs as outputs

    def make_temporary(folder: object, name: str) -> Path:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(folder))

    def no_work(*a: object, **k: object) -> None:
        raise AssertionError("the fit started before the output folder was checked")

    monkeypatch.setattr(outputs, "make_temporary", make_temporary)
    monkeypatch.setattr(pipeline, "fit_files", no_work)
    status, _, err = cli("fit", base / "rig.h5", "-o", tmp_path / "c.json")
    assert "Read-only file system" in _one_error(status, err, code=4)


@pytest.mark.skipif(not Path("/sys/kernel").is_dir(), reason="no /sys")
@pytest.mark.parametrize("folder", ["/sys/kernel", "/proc/self"])
def test_pseudo_file_system_output_is_refused_before_the_work(folder: str, base: Path,
                                                              cli) -> None:
    """Case 5: ``-o /sys/...`` or ``/proc/...`` is one line before the fit, exit 2 or 4."""
    status, _, err = cli("fit", base / "rig.h5", "-o", f"{folder}/calibfit-test.json")
    assert status in (2, 4), err
    _one_error(status, err, code=status)


# ----------------------------------------------------------------------------- 4. files
def _singular(kind: str) -> dict:
    doc = calibration_to_dict(good_calibration())
    c = doc["coefficients"]
    if kind == "subnormal-scale":
        c["S_X"] = [1e-320, 0.0, 0.0, 0.0]
    elif kind == "scale-crosses-zero":
        c["S_Y"] = [-10.0, -1.0, 0.0, 0.0]  # 0 at 15 °C, inside -10 … 60 °C
    elif kind == "scale-cubic-root":
        c["S_Z"] = [-200.0, 0.0, 0.0, 1e-2]  # 0 at 25 + 27.1 °C
    elif kind == "misalignment-singular":
        c["M_XY"], c["M_YX"] = [1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
        c["M_XZ"], c["M_YZ"] = [0.0] * 4, [0.0] * 4
    elif kind == "axis-near-zero":
        c["S_X"] = [-1e-9, 0.0, 0.0, 0.0]
    return doc


BAD_FILES = {
    "subnormal-scale": ("S_X", lambda d: json.dumps(_singular("subnormal-scale"))),
    "scale-crosses-zero": ("15 °C", lambda d: json.dumps(_singular("scale-crosses-zero"))),
    "scale-cubic-root": ("S_Z", lambda d: json.dumps(_singular("scale-cubic-root"))),
    "misalignment-singular": ("singular", lambda d: json.dumps(_singular("misalignment-singular"))),
    "axis-near-zero": ("condition number", lambda d: json.dumps(_singular("axis-near-zero"))),
    "duplicate-key": ("twice", lambda d: json.dumps(d).replace(
        '"frame": "reference"', '"frame": "reference", "frame": "sensor-x-xy"')),
    "empty-sensor-id": ("sensor_id", lambda d: json.dumps({**d, "sensor_id": ""})),
    "blank-sensor-id": ("sensor_id", lambda d: json.dumps({**d, "sensor_id": "  "})),
}


@pytest.mark.parametrize("kind", BAD_FILES)
@pytest.mark.parametrize("verb", ["apply", "validate", "export", "report"])
def test_bad_coefficient_file_is_refused_by_every_reader(kind: str, verb: str, base: Path, cli,
                                                         tmp_path: Path) -> None:
    """Case 9 and Low: refused with exit 2, saying where, no inf written, no numpy warning."""
    words, make = BAD_FILES[kind]
    bad = tmp_path / "bad.json"
    bad.write_text(make(calibration_to_dict(good_calibration())))
    argv = {"apply": ["apply", bad, base / "rig.h5", "-o", tmp_path / "a.h5"],
            "validate": ["validate", bad, base / "rig.h5"],
            "export": ["export", bad, "--format", "c-header", "-o", tmp_path / "e.h"],
            "report": ["report", bad, "-o", tmp_path / "r.html"]}[verb]
    status, _, err = cli(*argv)
    assert words in _one_error(status, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]


def test_good_files_pass_the_invertibility_check(base: Path, tmp_path: Path) -> None:
    """The check refuses nothing a fit writes (thermal and constant)."""
    for name in ("rig.json", "th.json"):
        read_coefficients(base / name)
    write_coefficients(good_calibration(), tmp_path / "g.json")
    read_coefficients(tmp_path / "g.json")


# ----------------------------------------------------------------------------- 5. batch
@pytest.mark.parametrize("sid", ["fleet.csv", "FLEET.JSON", "fleet.html", "Fleet.Csv"])
def test_unit_folder_never_named_like_a_fleet_file(sid: str) -> None:
    """Case 12: the unit folder of such a sensor_id is hashed, so the fleet files fit beside."""
    from calibfit.app.batch import safe_folder
    from calibfit.outputs.fleet import FLEET_NAMES

    folder = safe_folder(sid)
    assert folder.casefold() not in {n.casefold() for n in FLEET_NAMES}
    assert folder.startswith(sid + "-")


def test_batch_with_a_unit_named_fleet_csv_writes_every_file(tmp_path: Path) -> None:
    """Case 12 end to end: used to fit every unit, then exit 2 without fleet files."""
    distributed = pytest.importorskip("dask.distributed")
    from calibfit.app.batch import fit_fleet
    from calibfit.app.pipeline import FitOptions

    inp = tmp_path / "in"
    inp.mkdir()
    cal = good_calibration(sensor_id="fleet.csv")
    write_recording_file(inp / "u.h5", [six_face_recording(cal=cal, n_per_pose=300)])
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        client = distributed.Client(processes=False, n_workers=1, threads_per_worker=1,
                                    dashboard_address=None)
    try:
        fleet = fit_fleet([inp], tmp_path / "out", FitOptions(mcmc=False, progress=False),
                          client=client, report=False, progress=False)
    finally:
        client.close()
    assert fleet.n_failed == 0
    out = tmp_path / "out"
    assert all((out / n).is_file() for n in ("fleet.csv", "fleet.json", "fleet.html"))
    assert (out / fleet.units[0].folder / "coefficients.json").is_file()


# ----------------------------------------------------------------------------- the set
def test_a_set_is_renamed_whole_even_when_a_signal_arrives_meanwhile(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """SIGINT during the renames waits until every file of the set is in place, then counts."""
    import calibfit.io.atomic as atomic
    from calibfit.io.atomic import atomic_write_text, output_set

    real = os.replace
    renamed: list[str] = []

    def replace_(src: object, dst: object) -> None:
        if not renamed:
            os.kill(os.getpid(), signal.SIGINT)  # held back: delivered after the last rename
        real(src, dst)
        renamed.append(Path(dst).name)

    monkeypatch.setattr(atomic.os, "replace", replace_)
    # Ctrl-C as at a terminal: a process started in the background by a
    # non-interactive shell (as CI may be) inherits SIGINT ignored
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        before = signal.pthread_sigmask(signal.SIG_BLOCK, [])
        with pytest.raises(KeyboardInterrupt), output_set([tmp_path / "a", tmp_path / "b"]):
            atomic_write_text(tmp_path / "a", "a")
            atomic_write_text(tmp_path / "b", "b")
            assert not (tmp_path / "a").exists()  # nothing renamed before the set ends
        assert renamed == ["a", "b"]
        assert (tmp_path / "a").read_text() == "a" and (tmp_path / "b").read_text() == "b"
        assert signal.pthread_sigmask(signal.SIG_BLOCK, []) == before
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    finally:
        signal.signal(signal.SIGINT, inherited)
    with pytest.raises(RuntimeError, match="not planned"), output_set([tmp_path / "a"]):
        atomic_write_text(tmp_path / "c", "c")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]


# ----------------------------------------------------------------------------- 7. memory
def _rewrite(src: Path, dst: Path, edit: Callable[[h5py.Group], None]) -> Path:
    """A copy of ``src`` with ``edit`` applied to its first recording group."""
    shutil.copy2(src, dst)
    with h5py.File(dst, "r+") as fh:
        recs = fh["recordings"]
        edit(recs[next(iter(recs))])
    return dst


def _declare(key: str, shape: tuple[int, ...]) -> Callable[[h5py.Group], None]:
    """Replace dataset ``key`` by one declaring ``shape``, no chunk written (a few KB)."""
    def edit(g: h5py.Group) -> None:
        if key in g:
            del g[key]
        g.create_dataset(key, shape=shape, dtype="f8", chunks=(min(shape[0], 4096), *shape[1:]))
    return edit


def _run_limited(argv: list[object], limit_gib: float = 3.0, timeout: float = 60.0
                 ) -> tuple[int, str]:
    """``calibfit ARGV`` in a subprocess under an address-space limit; (status, stderr)."""
    code = ("import resource, sys\n"
            f"lim = int({limit_gib} * 2**30)\n"
            "resource.setrlimit(resource.RLIMIT_AS, (lim, lim))\n"
            "from calibfit.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    proc = subprocess.run([sys.executable, "-c", code, *map(str, argv)], capture_output=True,
                          text=True, timeout=timeout, check=False, cwd=REPO,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    return proc.returncode, proc.stderr


HUGE = {
    "raw-1e9": ("raw", (10**9, 3)),
    "reference-1e9": ("reference", (10**9, 3)),
    "raw-1e8": ("raw", (10**8, 3)),
    "time-1e8": ("time", (10**8,)),
}


@pytest.mark.parametrize("case", sorted(HUGE))
@pytest.mark.parametrize("verb", ["fit", "apply"])
def test_huge_declared_shape_is_refused_before_any_allocation(case: str, verb: str, base: Path,
                                                              tmp_path: Path) -> None:
    """Case 7: a small file declaring (1e9, 3) is refused from its metadata, under 3 GiB."""
    key, shape = HUGE[case]
    bad = _rewrite(base / "rig.h5", tmp_path / "huge.h5", _declare(key, shape))
    assert bad.stat().st_size < 2 << 20
    argv: list[object] = (["fit", bad, "-o", tmp_path / "o.json", "--quiet"] if verb == "fit"
                          else ["apply", base / "rig.json", bad, "-o", tmp_path / "o.h5"])
    status, err = _run_limited(argv)
    line = _one_error(status, err)
    assert "huge.h5" in line and key in line
    assert not (tmp_path / "o.json").exists() and not (tmp_path / "o.h5").exists()


@pytest.mark.parametrize("kind", ["dev-zero", "dev-urandom", "zero-as-csv", "fifo-csv",
                                  "fifo-h5"])
@pytest.mark.parametrize("verb", ["fit", "validate"])
def test_device_or_fifo_input_is_refused_at_once(kind: str, verb: str, base: Path,
                                                 tmp_path: Path) -> None:
    """Case 7: /dev/zero, /dev/urandom (as is or behind a .csv link) and FIFOs: exit 2, no hang."""
    if kind.startswith("dev-"):
        path = Path("/dev/" + kind[4:])
    elif kind == "zero-as-csv":
        path = tmp_path / "zero.csv"
        path.symlink_to("/dev/zero")
    else:
        path = tmp_path / ("f.csv" if kind == "fifo-csv" else "f.h5")
        os.mkfifo(path)
    argv: list[object] = (["fit", path, "-o", tmp_path / "o.json"] if verb == "fit"
                          else ["validate", base / "rig.json", path])
    status, err = _run_limited(argv, timeout=30)
    line = _one_error(status, err)
    assert str(path) in line and ("device" in line or "FIFO" in line)


@pytest.mark.parametrize("kind", ["dev-zero", "fifo"])
def test_device_or_fifo_coefficient_file_or_recipe_is_refused(kind: str, base: Path,
                                                              tmp_path: Path) -> None:
    """Case 7: a coefficient file or a recipe that never ends is refused too."""
    path = tmp_path / "c.json"
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/zero")
    recipe = tmp_path / "r.toml"
    recipe.symlink_to(path)
    for argv in (["validate", path, base / "rig.h5"], ["export", path, "--format", "csv",
                                                         "-o", tmp_path / "e.csv"],
                 ["run", recipe]):
        status, err = _run_limited(argv, timeout=30)
        assert str(path.name if argv[0] != "run" else recipe.name) in _one_error(status, err)


# ----------------------------------------------------------------------------- 11. links
def _link_edits(other: Path) -> dict[str, Callable[[h5py.Group], None]]:
    import numpy as np

    def borrow(g: h5py.Group) -> None:  # the outside file holds this recording's own samples
        with h5py.File(other, "a") as fh:
            fh["raw"] = g["raw"][()]

    def external(g: h5py.Group) -> None:
        borrow(g)
        del g["raw"]
        g["raw"] = h5py.ExternalLink(str(other), "/raw")

    def soft_to_external(g: h5py.Group) -> None:
        borrow(g)
        g.file["elsewhere"] = h5py.ExternalLink(str(other), "/raw")
        del g["raw"]
        g["raw"] = h5py.SoftLink("/elsewhere")

    def virtual(g: h5py.Group) -> None:
        borrow(g)
        n = g["raw"].shape[0]
        del g["raw"]
        layout = h5py.VirtualLayout((n, 3), "f8")
        layout[:] = h5py.VirtualSource(str(other), "raw", shape=(n, 3))
        g.create_virtual_dataset("raw", layout, fillvalue=0.0)

    def external_storage(g: h5py.Group) -> None:
        data = np.asarray(g["raw"][()], dtype="f8")
        data.tofile(other.with_suffix(".bin"))
        del g["raw"]
        g.create_dataset("raw", data.shape, "f8",
                         external=[(str(other.with_suffix(".bin")), 0, data.nbytes)])

    def soft_loop(g: h5py.Group) -> None:
        del g["raw"]
        g["raw"] = h5py.SoftLink(g.name + "/raw")

    def group_external(g: h5py.Group) -> None:
        with h5py.File(other, "a") as fh:
            g.file.copy(g, fh, name="rec")
        g.parent["linked"] = h5py.ExternalLink(str(other), "/rec")

    return {"external-link": external, "soft-link-to-external": soft_to_external,
            "virtual-dataset": virtual, "external-storage": external_storage,
            "soft-link-loop": soft_loop, "recording-is-external": group_external}


LINKS = ["external-link", "soft-link-to-external", "virtual-dataset", "external-storage",
         "soft-link-loop", "recording-is-external"]


@pytest.mark.parametrize("kind", LINKS)
@pytest.mark.parametrize("verb", ["fit", "apply", "validate"])
def test_links_that_leave_the_file_are_refused(kind: str, verb: str, base: Path, cli,
                                               tmp_path: Path) -> None:
    """Case 11: external links, links through them, outside virtual sources: exit 2, named."""
    other = tmp_path / "other.h5"
    bad = _rewrite(base / "rig.h5", tmp_path / "bad.h5", _link_edits(other)[kind])
    argv: list[object] = {"fit": ["fit", bad, "-o", tmp_path / "o.json", "--quiet"],
                          "apply": ["apply", base / "rig.json", bad, "-o", tmp_path / "o.h5"],
                          "validate": ["validate", base / "rig.json", bad]}[verb]
    status, _, err = cli(*argv)
    line = _one_error(status, err)
    assert "bad.h5" in line
    assert ("linked" if kind == "recording-is-external" else "raw") in line


def test_good_internal_soft_link_is_still_read(base: Path, cli, tmp_path: Path) -> None:
    """A soft link inside the file (a logger's alias) is data of the file: read as before."""
    def alias(g: h5py.Group) -> None:
        g.file["store/raw"] = g["raw"][()]
        del g["raw"]
        g["raw"] = h5py.SoftLink("/store/raw")

    good = _rewrite(base / "rig.h5", tmp_path / "alias.h5", alias)
    status, _, err = cli("fit", good, "-o", tmp_path / "o.json", "--quiet")
    assert status == 0, err
    assert json.loads((tmp_path / "o.json").read_text())["coefficients"] == json.loads(
        (base / "rig.json").read_text())["coefficients"]


# ----------------------------------------------------------------------------- 13. exit 2
def _non_utf8_name(g: h5py.Group) -> None:
    g.parent.move(g.name.rsplit("/", 1)[1], b"tu\xffmble")


def _recursive_link(g: h5py.Group) -> None:
    g.parent["loop"] = h5py.SoftLink(g.parent.name + "/loop")


HOSTILE_HDF5 = {"non-utf8-name": (_non_utf8_name, "tu\\xffmble"),
                "recursive-soft-link": (_recursive_link, "loop")}


@pytest.mark.parametrize("kind", sorted(HOSTILE_HDF5))
@pytest.mark.parametrize("verb", ["fit", "apply", "validate", "report"])
def test_hostile_recording_names_are_exit_2(kind: str, verb: str, base: Path, cli,
                                            tmp_path: Path) -> None:
    """Case 13: a recording name that is not UTF-8, a soft link to itself: one line, exit 2."""
    edit, shown = HOSTILE_HDF5[kind]
    bad = _rewrite(base / "rig.h5", tmp_path / "bad.h5", edit)
    argv: list[object] = {"fit": ["fit", bad, "-o", tmp_path / "o.json"],
                          "apply": ["apply", base / "rig.json", bad, "-o", tmp_path / "o.h5"],
                          "validate": ["validate", base / "rig.json", bad],
                          "report": ["report", base / "rig.json", "--data", bad, "-o",
                                     tmp_path / "r.html"]}[verb]
    status, _, err = cli(*argv)
    line = _one_error(status, err)
    assert "bad.h5" in line and shown in line


CSV_DOC = """# sensor_id: unit-1
# sample_rate_hz: 100
# raw_units: counts
# reference: [[0, 0, -1], [0, 0, 1]]
time,raw_x,raw_y,raw_z,temperature,pose
0.00,10,20,2000,25.0,0
0.01,11,21,2001,25.0,0
0.02,12,22,-2000,25.0,1
"""
HOSTILE_CSV = {
    "reference-nested-1e5": ("[[0, 0, -1], [0, 0, 1]]", "[" * 100_000 + "]" * 100_000,
                             "reference"),
    "reference-5000-digits": ("[[0, 0, -1]", "[[0, 0, " + "1" * 5000 + "]", "reference"),
    "pose-1e20": ("25.0,1\n", "25.0,100000000000000000000\n", "pose"),
    "pose-50M-digits": ("25.0,1\n", "25.0," + "1" * 50_000_000 + "\n", "pose"),
    "cell-50M-digits": ("0.02,12,", "0.02," + "9" * 50_000_000 + ",", "raw_x"),
    "vector-5000-digits": ("# raw_units", "# B_D: [" + "1" * 5000 + ", 0, 0]\n# raw_units",
                           "B_D"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_CSV))
def test_hostile_csv_cells_are_exit_2_with_a_short_line(case: str, cli, tmp_path: Path) -> None:
    """Case 13: nested, huge or overlong CSV values: exit 2, a line of bounded length."""
    old, new, fld = HOSTILE_CSV[case]
    assert old in CSV_DOC
    path = tmp_path / "bad.csv"
    path.write_text(CSV_DOC.replace(old, new, 1))
    status, _, err = cli("fit", path, "-o", tmp_path / "o.json")
    line = _one_error(status, err)
    assert f"field '{fld}'" in line and len(line) < 400


def _huge_number(doc: dict) -> str:
    return json.dumps(doc, indent=1).replace('"format_version": 1', '"format_version": '
                                             + "1" * 5000, 1)


@pytest.mark.parametrize("verb", ["validate", "apply", "export", "report"])
def test_coefficient_number_over_4300_digits_is_exit_2(verb: str, base: Path, cli,
                                                       tmp_path: Path) -> None:
    """Case 13: Python refuses int('1' * 5000); every verb says so as bad input."""
    bad = tmp_path / "big.json"
    bad.write_text(_huge_number(json.loads((base / "rig.json").read_text())))
    argv: list[object] = {"validate": ["validate", bad, base / "held.h5"],
                          "apply": ["apply", bad, base / "rig.h5", "-o", tmp_path / "o.h5"],
                          "export": ["export", bad, "--format", "csv", "-o", tmp_path / "e.csv"],
                          "report": ["report", bad, "-o", tmp_path / "r.html"]}[verb]
    status, _, err = cli(*argv)
    assert "big.json" in _one_error(status, err)


@pytest.mark.parametrize("text", ["a = " + "[" * 100_000 + "]" * 100_000 + "\n",
                                  "a = " + "1" * 5000 + "\n"], ids=["nested-1e5", "5000-digits"])
def test_hostile_toml_recipe_is_exit_2(text: str, cli, tmp_path: Path) -> None:
    """Case 13: a recipe nested 1e5 deep (RecursionError in tomllib), or an overlong number."""
    recipe = tmp_path / "deep.toml"
    recipe.write_text(text)
    status, _, err = cli("run", recipe)
    assert "deep.toml" in _one_error(status, err)


@pytest.mark.parametrize("address", ["not a url", "http://127.0.0.1:9"])
def test_bad_scheduler_address_is_exit_2(address: str, base: Path, cli, tmp_path: Path) -> None:
    """Case 13: ``batch --scheduler`` that is not a Dask address: usage error, exit 2."""
    status, _, err = cli("batch", base / "rig.h5", "-o", tmp_path / "out", "--scheduler",
                         address)
    assert "--scheduler" in _one_error(status, err)


# ----------------------------------------------------------------------------- 10. numbers
def _offset_2_60(g: h5py.Group) -> None:
    import numpy as np

    raw = np.asarray(g["raw"][()], dtype=np.int64) + 2**60
    del g["raw"]
    g["raw"] = raw
    g.attrs["B_D"] = float(2**60)


def _temperature(value: float) -> Callable[[h5py.Group], None]:
    def edit(g: h5py.Group) -> None:
        import numpy as np

        n = g["time"].shape[0]
        if "temperature" in g:
            del g["temperature"]
        g["temperature"] = np.full(n, value)
    return edit


def _temperature_attr(g: h5py.Group) -> None:
    if "temperature" in g:
        del g["temperature"]
    g.attrs["temperature_c"] = 1e308


WRONG_NUMBERS = {
    "int64-above-2^53": (_offset_2_60, "raw", "2^53"),
    "temperature-1e308": (_temperature(1e308), "temperature", "1000"),
    "temperature-1001": (_temperature(1001.0), "temperature", "1000"),
    "temperature_c-1e308": (_temperature_attr, "temperature", "1000"),
}


@pytest.mark.parametrize("case", sorted(WRONG_NUMBERS))
@pytest.mark.parametrize("streaming", [False, True], ids=["memory", "streamed"])
def test_numbers_float64_cannot_hold_or_absurd_temperatures_are_refused(
        case: str, streaming: bool, base: Path, cli, tmp_path: Path) -> None:
    """Case 10: a 2^60 offset in int64 raw, temperatures of 1e308 °C: exit 2 at read time."""
    from calibfit.core.errors import RecordingError
    from calibfit.io.chunks import drain
    from calibfit.io.readers import open_sources

    edit, fld, said = WRONG_NUMBERS[case]
    bad = _rewrite(base / "rig.h5", tmp_path / "bad.h5", edit)
    if streaming:  # the chunked reader (recordings over 4 M samples) applies the same rule
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(RecordingError, match=f"field '{fld}'.*{re.escape(said)}"):
                drain(open_sources(bad, streaming=True, chunk_samples=100))
        return
    status, _, err = cli("fit", bad, "-o", tmp_path / "o.json")
    line = _one_error(status, err)
    assert f"field '{fld}'" in line and said in line
    assert "overflow" not in err and not (tmp_path / "o.json").exists()


def test_noise_far_above_the_signal_is_refused(cli, tmp_path: Path) -> None:
    """Case 10: 3e5 counts of noise per sample fit S_X of either sign: refused, as documented."""
    path = write_recording_file(tmp_path / "noisy.h5",
                                [six_face_recording(noise_counts=3e5, n_per_pose=200)])
    status, _, err = cli("fit", path, "-o", tmp_path / "o.json", "--quiet")
    line = _one_error(status, err)
    assert "noise is far above the signal" in line and "S_" in line
    assert not (tmp_path / "o.json").exists()


# ----------------------------------------------------------------------------- 8. signals
STREAMED_APPLY = """
import os, signal, sys
import calibfit.io.atomic as atomic
import calibfit.io.readers as readers
from calibfit.cli import main

readers.STREAM_THRESHOLD = 100  # the streamed apply (> 4 M samples) on a small recording
real, calls = atomic._GuardedFile.write, []

def write(self, data):  # Ctrl-C arrives while libhdf5 is calling back into Python
    calls.append(1)
    if len(calls) == 3:
        os.kill(os.getpid(), signal.SIG{sig})
    return real(self, data)

atomic._GuardedFile.write = write
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig,code", [("INT", 130), ("TERM", 143)])
def test_signal_inside_the_streamed_writer_is_not_swallowed(sig: str, code: int, base: Path,
                                                            tmp_path: Path) -> None:
    """Case 8: a signal while libhdf5 writes through Python stops the command, exit 130/143.

    Before, the KeyboardInterrupt raised inside libhdf5's callback was printed as
    "Exception ignored" and the apply carried on to exit 0 with its output (or crashed).
    """
    out = tmp_path / "a.h5"
    proc = subprocess.run([sys.executable, "-c", STREAMED_APPLY.replace("{sig}", sig), "apply",
                           str(base / "rig.json"), str(base / "rig.h5"), "-o", str(out)],
                          capture_output=True, text=True, timeout=120, check=False, cwd=REPO,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == code, proc.stderr
    assert proc.stderr.splitlines() == [
        f"calibfit: error: {'terminated' if sig == 'TERM' else 'interrupted'}; "
        "no output was written"]
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_ctrl_c_while_the_parser_is_built_is_one_line(cli, monkeypatch: pytest.MonkeyPatch
                                                     ) -> None:  # fmt: skip
    """Case 8: Ctrl-C during ``build_parser`` (importing the verbs): 130, no traceback."""
    import calibfit.cli as cli_module

    def interrupted(name: str) -> object:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_module.importlib, "import_module", interrupted)
    status, _, err = cli("fit", "x.h5", "-o", "x.json")
    assert status == 130 and err == "calibfit: error: interrupted; no output was written\n"


def test_batch_on_sigterm_exits_143(base: Path, cli, tmp_path: Path,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """Case 8: ``batch`` terminated (SIGTERM, as ``timeout`` or systemd send it): 143, not 130."""
    import calibfit.app.batch as batch_app
    from calibfit.core.errors import Terminated

    def terminated(*args: object, **kwargs: object) -> None:
        raise Terminated

    monkeypatch.setattr(batch_app, "fit_fleet", terminated)
    status, _, err = cli("batch", base / "rig.h5", "-o", tmp_path / "out")
    assert status == 143, err
    assert _one_error(status, err, 143).startswith("calibfit: error: terminated; ")


def test_signal_after_the_outputs_are_in_place_says_they_are_complete(
        base: Path, cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Case 8: Ctrl-C during the renames: 130, and the line says the outputs are complete."""
    import calibfit.io.atomic as atomic

    real = os.replace

    def replace_(src: object, dst: object) -> None:
        os.kill(os.getpid(), signal.SIGINT)  # held back until the set is in place
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace_)
    out = tmp_path / "c.json"
    status, _, err = cli("export", base / "rig.json", "--format", "json", "-o", out)
    assert status == 130
    assert err == ("calibfit: error: interrupted; after its outputs were written (they are "
                   "complete)\n")
    assert json.loads(out.read_text())["sensor_id"]


# ----------------------------------------------------------------------------- 6. endless loops
def _hang_like_libhdf5(path: Path) -> None:
    """What a byte-flipped attribute heap does to libhdf5: loop forever, deaf to signals."""
    import time

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    while True:
        time.sleep(0.01)


@pytest.mark.parametrize("verb", ["fit", "validate", "batch"])
def test_a_reader_that_never_returns_costs_seconds_not_the_command(
        verb: str, base: Path, cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Case 6: metadata are read in a child with a deadline; a looping file is refused.

    No looping file could be made by flipping bytes (300 tries, and the issue's
    own), so the reader is made to hang on purpose.
    """
    import time

    import calibfit.io.hdf5_guard as guard

    monkeypatch.setattr(guard, "_walk_metadata", _hang_like_libhdf5)
    monkeypatch.setattr(guard, "METADATA_TIMEOUT_S", 1.0)
    monkeypatch.setattr(guard, "_PROBED", set())
    bad = tmp_path / "loops.h5"
    shutil.copy2(base / "rig.h5", bad)
    argv: list[object] = {"fit": ["fit", bad, "-o", tmp_path / "o.json"],
                          "validate": ["validate", base / "rig.json", bad],
                          "batch": ["batch", bad, "-o", tmp_path / "out", "--no-report"]}[verb]
    t0 = time.monotonic()
    status, _, err = cli(*argv)
    assert time.monotonic() - t0 < 30
    if verb == "batch":  # the unit fails; the fleet is not blocked
        assert status == 3 and "did not finish within 1 s" in err, err
        return
    line = _one_error(status, err)
    assert "loops.h5" in line and "did not finish within 1 s" in line


def test_metadata_probe_is_cheap_and_once_per_file(base: Path) -> None:
    """Case 6: the child costs milliseconds, and a file is probed once per process."""
    import time

    import calibfit.io.hdf5_guard as guard

    guard._PROBED.clear()
    t0 = time.perf_counter()
    guard.probe_metadata(base / "rig.h5")
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(100):
        guard.probe_metadata(base / "rig.h5")
    assert first < 0.5 and time.perf_counter() - t0 < 0.05


# ----------------------------------------------------------------------------- low: poses
def _pose_as(dtype: str, value: float) -> Callable[[h5py.Group], None]:
    def edit(g: h5py.Group) -> None:
        import numpy as np

        pose = np.asarray(g["pose"][()]).astype(dtype)
        pose[len(pose) // 2] = value
        del g["pose"]
        g["pose"] = pose
    return edit


POSES = {"uint64-2^64-1": ("uint64", 2**64 - 1), "int64-2^40": ("int64", 2**40),
         "float-1e20": ("float64", 1e20), "uint32-2^31": ("uint32", 2**31)}


@pytest.mark.parametrize("case", sorted(POSES))
def test_pose_labels_beyond_int32_are_refused_not_wrapped(case: str, base: Path, cli,
                                                          tmp_path: Path) -> None:
    """Low: a uint64 label 2^64 − 1 used to become −1 (moving); labels above 2^31 − 1 refused."""
    bad = _rewrite(base / "rig.h5", tmp_path / "bad.h5", _pose_as(*POSES[case]))
    status, _, err = cli("fit", bad, "-o", tmp_path / "o.json")
    line = _one_error(status, err)
    assert "field 'pose'" in line and "2^31" in line
