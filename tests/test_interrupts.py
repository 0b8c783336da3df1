"""Ctrl-C (SIGINT) while calibfit works: exit 130, one line, no partial or temporary output.

A real subprocess runs a long ``calibfit fit`` (a thermal scenario whose MCMC
is made long with ``--walkers``); once it has used a few CPU seconds (so it
is past reading and the tumble fits, inside the sampler) it gets SIGINT.
Python's default SIGINT handler raises KeyboardInterrupt in the main thread,
where calibfit's work runs (emcee is used without a pool, so there are no
worker threads or processes to orphan); :func:`calibfit.cli.main` turns it
into exit status 130 and one ``calibfit: error: interrupted`` line.

In-process, KeyboardInterrupt is raised at the worst moment for each writer:
inside :func:`calibfit.io.atomic.atomic_path`, after the temporary file has
been written and before the rename.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import assert_unchanged, snapshot_file

data_synth = pytest.importorskip("data_synth")

#: CPU seconds the child must have used before it is interrupted (imports, reading and the
#: stage-1 fits take about one; the long MCMC takes tens).
CPU_BEFORE_INTERRUPT_S = 2.5


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of ``pid`` and its descendants (Dask workers) from /proc.

    None where /proc is absent.
    """
    own = _stat(pid)
    if own is None:
        return None
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and (st := _stat(int(d.name))) is not None:
            parents[int(d.name)] = st
    tree, todo = {pid}, [pid]
    while todo:
        p = todo.pop()
        for child, st in parents.items():
            if int(st[1]) == p and child not in tree:
                tree.add(child)
                todo.append(child)
    ticks = sum(int(parents[p][11]) + int(parents[p][12]) for p in tree if p in parents)
    return ticks / os.sysconf("SC_CLK_TCK")


def _interrupt_when_busy(proc: subprocess.Popen, timeout: float = 60.0,
                         sig: int = signal.SIGINT) -> None:
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        cpu = _cpu_seconds(proc.pid)
        if cpu is None and time.monotonic() - t0 > 6.0:  # no /proc: wait on the wall clock
            break
        if cpu is not None and cpu >= CPU_BEFORE_INTERRUPT_S:
            break
        time.sleep(0.05)
    if proc.poll() is not None:
        _out, err = proc.communicate()
        raise AssertionError(f"the command finished (status {proc.returncode}) before it could "
                             f"be interrupted; stderr: {err!r}")
    proc.send_signal(sig)


@pytest.fixture(scope="module")
def thermal_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("interrupt-input")
    sc = data_synth.make_scenario("thermal-plateaus", seed=3, poses=18, hold_s=2.0,
                                  temperatures=[-20, 10, 40, 70], bias_rw_mg=0.0)
    path = d / "thermal.h5"
    data_synth.write_scenario(sc, path)
    return path


def _run_and_interrupt(argv: list[str], cwd: Path,
                       sig: int = signal.SIGINT) -> tuple[int, str, str]:
    proc = subprocess.Popen([sys.executable, "-m", "calibfit.cli", *argv], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _interrupt_when_busy(proc, sig=sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out, err


@pytest.mark.parametrize("existing", [False, True], ids=["no-output-yet", "existing-output"])
def test_sigint_during_mcmc_fit(existing: bool, thermal_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "c.json"
    if existing:
        out.write_text('{"previous": "result"}\n')
        (tmp_path / "c.samples.h5").write_bytes(b"previous samples\n")
    before = {p.name: snapshot_file(p) for p in tmp_path.iterdir()}
    snap_in = snapshot_file(thermal_file)

    status, stdout, stderr = _run_and_interrupt(
        ["fit", str(thermal_file), "-o", "c.json", "--walkers", "4000", "--seed", "1"],
        cwd=tmp_path)

    assert status == 130, f"exit status {status}; stderr: {stderr!r}"
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibfit: error: interrupted"), lines
    assert "Traceback" not in stderr and stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before), "temp or partial files"
    for name, snap in before.items():
        assert_unchanged(tmp_path / name, snap)
    assert_unchanged(thermal_file, snap_in)


def test_sigterm_during_mcmc_fit(thermal_file: Path, tmp_path: Path) -> None:
    """SIGTERM (timeout, systemd, a scheduler) cleans up like Ctrl-C, with status 143."""
    out = tmp_path / "c.json"
    out.write_text('{"previous": "result"}\n')
    before = {p.name: snapshot_file(p) for p in tmp_path.iterdir()}
    status, _stdout, stderr = _run_and_interrupt(
        ["fit", str(thermal_file), "-o", "c.json", "--walkers", "4000", "--seed", "1"],
        cwd=tmp_path, sig=signal.SIGTERM)
    assert status == 143, f"exit status {status}; stderr: {stderr!r}"
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibfit: error: terminated"), lines
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before), "temp or partial files"
    for name, snap in before.items():
        assert_unchanged(tmp_path / name, snap)


# ----------------------------------------------------------------- in-process, mid-write
def _interrupt_before_rename(monkeypatch: pytest.MonkeyPatch) -> None:
    """KeyboardInterrupt once a temporary file is complete and about to be renamed."""
    import calibfit.io.atomic as atomic

    def fsync(fd: int) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic.os, "fsync", fsync)


def _writers(base: Path) -> dict[str, list[str]]:
    return {
        "fit": ["fit", str(base / "rig.h5"), "-o", "{out}", "--quiet"],
        "apply": ["apply", str(base / "rig.json"), str(base / "rig.h5"), "-o", "{out}"],
        "export-json": ["export", str(base / "rig.json"), "--format", "json", "-o", "{out}"],
        "export-hdf5": ["export", str(base / "rig.json"), "--format", "hdf5", "-o", "{out}"],
        "export-c-header": ["export", str(base / "rig.json"), "--format", "c-header", "-o",
                            "{out}"],
        "report-html": ["report", str(base / "rig.json"), "-o", "{out}"],
        "synth": ["synth", "--scenario", "rig6", "-o", "{out}"],
    }


@pytest.fixture(scope="module")
def rig_base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from calibfit.cli import main

    d = tmp_path_factory.mktemp("interrupt-rig")
    sc = data_synth.make_scenario("rig18", seed=4, hold_s=2.0, bias_rw_mg=0.0)
    data_synth.write_scenario(sc, d / "rig.h5")
    assert main(["fit", str(d / "rig.h5"), "-o", str(d / "rig.json"), "--quiet"]) == 0
    return d


@pytest.mark.parametrize("verb", ["fit", "apply", "export-json", "export-hdf5",
                                  "export-c-header", "report-html", "synth"])
@pytest.mark.parametrize("existing", [False, True], ids=["new", "existing"])
def test_interrupt_mid_write_leaves_nothing(verb: str, existing: bool, rig_base: Path, cli,
                                            tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "result.out"
    if existing:
        out.write_bytes(b"previous result\n")
    before = {p.name: snapshot_file(p) for p in tmp_path.iterdir()}
    inputs = {p: snapshot_file(p) for p in rig_base.iterdir()}
    argv = [a.replace("{out}", str(out)) for a in _writers(rig_base)[verb]]
    _interrupt_before_rename(monkeypatch)
    status, _stdout, stderr = cli(*argv)
    assert status == 130, stderr
    assert stderr.splitlines() == ["calibfit: error: interrupted; no output was written"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before)
    for name, snap in before.items():
        assert_unchanged(tmp_path / name, snap)
    for p, snap in inputs.items():
        assert_unchanged(p, snap)


@pytest.mark.xfail(strict=False, reason="intermittent: on Ctrl-C, distributed sometimes logs a "
                   "traceback (comm/tcp.py read) on stderr while the cluster closes; see the "
                   "reliability report")
def test_sigint_during_batch(thermal_file: Path, tmp_path: Path) -> None:
    """``calibfit batch`` interrupted: 130, one line, nothing half-written in its output folder."""
    from calibfit.cli import build_parser

    help_text = build_parser()._subparsers._group_actions[0].choices["batch"].format_help()
    if "-o" not in help_text:
        pytest.skip("batch has no -o output; this test does not know its interface")
    status, _, stderr = _run_and_interrupt(
        ["batch", str(thermal_file), "-o", str(tmp_path / "out"), "--walkers", "4000"],
        cwd=tmp_path)
    assert status == 130, stderr
    assert "Traceback" not in stderr
    lines = stderr.splitlines()
    assert all(line.startswith("calibfit: ") for line in lines), lines
    errors = [line for line in lines if line.startswith("calibfit: error:")]
    assert len(errors) == 1 and "interrupted" in errors[0], lines
    leftovers = [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []
    assert not (tmp_path / "out" / "fleet.json").exists()
