"""Record and compare a snapshot of calibfit's command-line outputs.

A regression guard for refactors: ``record`` runs a fixed list of cases
through the public command line only (``python -m calibfit.cli ...`` as
subprocesses, never calibfit's modules), so the same script works before and
after modules move; ``compare`` then proves two snapshots equal, bit for bit
where the arithmetic is unchanged.

Run from the repository root with the project's Python (about 2 minutes on
2 cores, 70 s with ``--quick``; about 400 MB of output, 70 MB with
``--quick``)::

    python benchmarks/snapshot.py record OUTDIR [--quick] [--only CASE ...] [--force]
    python benchmarks/snapshot.py record --list
    python benchmarks/snapshot.py compare DIR_A DIR_B [--ignore FIELD ...] [--strict-layout]

``record`` writes ``OUTDIR/<case>/`` for every case: each command's output files
(recordings, truth files, coefficient files, MCMC samples, every export format,
``apply`` outputs) and its ``NN_step.stdout`` / ``NN_step.stderr`` (stderr holds
the warnings and error messages; ``validate --json`` stdout is saved as
``NN_step.json``). Each case also gets ``commands.json`` (the argument lists and
exit statuses, compared) and ``timings.json`` (wall seconds, not compared); the
top level gets ``snapshot.json`` (the case list and mode, compared) and
``run_info.json`` (date, interpreter, ``calibfit --version``, total time; not
compared). Commands run one at a time with the case folder as working
directory and relative file names, so no absolute path enters an output. A
command whose exit status is not the expected one is reported and makes
``record`` exit 1, after the other cases have run.

The cases (``--quick`` leaves out the two marked *heavy*):

- ``rig26``: 26-pose rig tumble; validation on a held-out tumble of the same
  unit, the navigation drift check on a static soak (``--attitude dataset``),
  every export format, ``apply``, the text report.
- ``rig6-ms2``: six faces of a sensor already in m/s² (autopilot exports with
  the default nominal scale), ``fit --no-mcmc``, export options (instance,
  device id, temperature).
- ``rig26-bumped``: ``B_D = 32768``, saturation at 1.05 g and one bumped hold
  (dropped as an outlier); ``--holdout-every 5 --bias-drift linear``, and
  ``--no-drop-outliers``.
- ``hand18``: hand-placed labelled poses, unknown orientation; also ``--detect``.
- ``hand18-unlabelled``: no pose labels at all, static windows detected.
- ``hand-faces6-trusted``: hand faces given as exact references (the
  consistency warning).
- ``rig18-csv``: CSV recordings in, HDF5 out.
- ``thermal-plateaus``: 7 plateaus x 26 poses, two-stage fit with MCMC
  (``--seed``), samples file, every export (hdf5 with the samples), report.
- ``thermal-plateaus-laplace``: 5 plateaus, ``--no-mcmc`` with a held-out
  plateau and ``--order auto-bic``; ``--estimate joint``.
- ``thermal-ramp``: one ramp, the joint fit; two-stage on bins with MCMC.
- ``bias-soak``: ``--bias-only`` (base tumble plus a level soak), MCMC.
- ``stream-ramp`` (*heavy*): a 4,233,722-sample 800 Hz ramp, above the
  4,000,000-sample threshold at which ``fit`` and ``apply`` stream on their own
  (docs/streaming.md; there is no flag): a labelled streamed fit, a streamed
  detection fit (``--detect``: several passes), a streamed ``apply``.
- ``stream-soak`` (*heavy*): bias-soak with 2700 s soak windows at 800 Hz
  (4,532,080 samples): streamed ``--bias-only`` fit with MCMC whose holds
  exceed the 2,097,152-sample buffer (read again alone), streamed ``apply``.
- ``errors``: refused commands (exit status 2; ``validate --strict`` failing: 1)
  and their messages.

Notes
-----
**Normalisation in compare.** Established by recording twice on the same
code: nothing differed, bit for bit (MCMC included: emcee is seeded by
``fit --seed``; the HDF5 files carry no timestamps, and the coefficient files
no date, host, timing or absolute path). The only fields that are dropped or
rewritten are those that legitimately change across versions or machines:

- ``calibfit_version`` (JSON key at any depth, HDF5 attribute, and inside JSON
  text held by an HDF5 attribute or embedded in an export's header line):
  changes with a version bump, not with the numbers. The text report's
  ``calibfit version = X`` line is rewritten the same way.
- absolute paths of the snapshot folder and of the case folder (replaced by
  ``<OUT>`` and ``<CASE>`` in every string): no command is given one, so they
  are not expected, but a message quoting one must not make two folders
  differ.
- ``timings.json`` and ``run_info.json`` are not compared at all (wall
  times, date, interpreter path).

Kept on purpose: the ``sha256`` digests of inputs and of the coefficient file
(``provenance.inputs[].sha256``, the apply output's
``calibfit_coefficients_sha256``) are identical run to run; they cover the
exact bytes of the synthesized HDF5 files, whose root attributes include
``calibfit_version``, so a version bump changes them too: pass
``--ignore sha256 --ignore calibfit_coefficients_sha256`` then (``--ignore``
drops any JSON key or HDF5 attribute of that name, and blanks ``"NAME": "..."``
in text, e.g. the provenance JSON in export headers).

**Comparison.** JSON after normalisation, leaf by leaf; HDF5 group by group,
attribute by attribute and dataset by dataset (shape, dtype, values; storage
layout differences are noted, and counted only with ``--strict-layout``); every
other file as text, line by line. For each file one line: ``identical``, or the
number of differing values with the largest absolute and relative difference
of the numbers (and the first difference); then ``N identical, M differ``. Exit
status 0 only when every file is identical. A file whose bytes are equal is
``identical`` without parsing; ``identical (after normalisation)`` says that
only the fields above differed.

Examples
--------
Before and after a refactor, on the same machine and environment::

    python benchmarks/snapshot.py record /tmp/snap_before      # on the old commit
    python benchmarks/snapshot.py record /tmp/snap_after       # on the new commit
    python benchmarks/snapshot.py compare /tmp/snap_before /tmp/snap_after
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# ----------------------------------------------------------------------------- the cases

#: a calibfit sensor in counts: 2048 counts/g, i.e. counts per m/s² of the driver's output
NOMINAL_SCALE = "208.85"
LOSSY = ("px4", "ardupilot", "vectornav")
ALL_FORMATS = ("json", "hdf5", "csv", "c-header", "px4", "ardupilot", "vectornav")
SUFFIX = {"json": "json", "hdf5": "h5", "csv": "csv", "c-header": "h", "px4": "params",
          "ardupilot": "parm", "vectornav": "vectornav.txt"}


@dataclass
class Step:
    """One command: ``calibfit ARGS`` run in the case folder."""

    name: str
    args: list[str]
    expect: int = 0
    #: stdout saved with this suffix (``json`` for ``validate --json``)
    stdout_suffix: str = "stdout"


@dataclass
class Case:
    """A named list of steps; ``heavy`` cases are left out by ``--quick``."""

    name: str
    steps: list[Step] = field(default_factory=list)
    heavy: bool = False

    def add(self, name: str, *args: str, expect: int = 0, suffix: str = "stdout") -> Case:
        """Append a step (chainable)."""
        self.steps.append(Step(name, list(args), expect, suffix))
        return self

    def synth(self, name: str, out: str, scenario: str, unit: int, seed: int,
              *extra: str) -> Case:
        """``calibfit synth``."""
        return self.add(name, "synth", "-o", out, "--scenario", scenario,
                        "--unit-seed", str(unit), "--seed", str(seed), *extra)

    def validate_json(self, name: str, coeffs: str, *inputs_and_opts: str) -> Case:
        """``calibfit validate --json``, stdout kept as ``NN_name.json``."""
        return self.add(name, "validate", "--json", coeffs, *inputs_and_opts, suffix="json")

    def exports(self, coeffs: str, formats: tuple[str, ...] = ALL_FORMATS,
                nominal: str | None = NOMINAL_SCALE, samples: str | None = None) -> Case:
        """``calibfit export`` to each format, ``export.<suffix>``."""
        for fmt in formats:
            extra: list[str] = []
            if fmt in LOSSY and nominal is not None:
                extra = ["--nominal-scale", nominal]
            if fmt == "hdf5" and samples is not None:
                extra = ["--samples", samples]
            self.add(f"export_{fmt}", "export", coeffs, "--format", fmt,
                     "-o", f"export.{SUFFIX[fmt]}", *extra)
        return self


def build_cases() -> list[Case]:
    """The fixed list of cases (seeds fixed: the same files every run)."""
    cases: list[Case] = []

    c = Case("rig26")
    c.synth("synth", "unit.h5", "rig26", 101, 1)
    c.synth("synth_heldout", "heldout.h5", "rig26", 101, 2)
    c.synth("synth_soak", "soak.h5", "static-soak", 101, 3)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7")
    c.add("fit_unknown", "fit", "unit.h5", "-o", "coeffs_unknown.json", "--seed", "7",
          "--orientation", "unknown")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.add("validate_table", "validate", "--windows", "coeffs.json", "heldout.h5")
    c.validate_json("validate_drift", "coeffs.json", "soak.h5", "--attitude", "dataset")
    c.exports("coeffs.json")
    c.add("apply", "apply", "coeffs.json", "heldout.h5", "-o", "applied.h5")
    c.add("report", "report", "coeffs.json")
    cases.append(c)

    c = Case("rig6-ms2")
    c.synth("synth", "unit.h5", "rig6", 102, 1, "--raw-units", "m/s^2")
    c.synth("synth_heldout", "heldout.h5", "rig6", 102, 2, "--raw-units", "m/s^2")
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--no-mcmc", "--seed", "7")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json", nominal=None)
    c.add("export_px4_slot1", "export", "coeffs.json", "--format", "px4", "-o",
          "export_slot1.params", "--instance", "1", "--device-id", "1310988")
    c.add("export_ardupilot_imu2", "export", "coeffs.json", "--format", "ardupilot", "-o",
          "export_imu2.parm", "--instance", "2")
    c.add("export_vectornav_30c", "export", "coeffs.json", "--format", "vectornav", "-o",
          "export_30c.vectornav.txt", "--temperature", "30")
    c.add("apply", "apply", "coeffs.json", "heldout.h5", "-o", "applied.h5")
    cases.append(c)

    c = Case("rig26-bumped")
    opts = ("--b-d", "32768", "--full-scale-g", "1.05")
    c.synth("synth", "unit.h5", "rig26", 103, 1, *opts, "--bumped-hold", "5")
    c.synth("synth_heldout", "heldout.h5", "rig26", 103, 2, *opts)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7",
          "--holdout-every", "5", "--bias-drift", "linear")
    c.add("fit_keep", "fit", "unit.h5", "-o", "coeffs_keep.json", "--seed", "7",
          "--no-drop-outliers")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json", ("json", "csv", "c-header", "px4", "vectornav"))
    c.add("apply", "apply", "coeffs.json", "heldout.h5", "-o", "applied.h5")
    cases.append(c)

    c = Case("hand18")
    c.synth("synth", "unit.h5", "hand18", 104, 1)
    c.synth("synth_heldout", "heldout.h5", "hand18", 104, 2)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7")
    c.add("fit_detect", "fit", "unit.h5", "-o", "coeffs_detect.json", "--seed", "7",
          "--detect")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.validate_json("validate_detect", "coeffs.json", "heldout.h5", "--detect")
    c.exports("coeffs.json", ("json", "csv"))
    cases.append(c)

    c = Case("hand18-unlabelled")
    c.synth("synth", "unit.h5", "hand18-unlabelled", 105, 1)
    c.synth("synth_heldout", "heldout.h5", "hand18-unlabelled", 105, 2)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json")
    c.add("apply", "apply", "coeffs.json", "heldout.h5", "-o", "applied.h5")
    c.add("report", "report", "coeffs.json")
    cases.append(c)

    c = Case("hand-faces6-trusted")
    c.synth("synth", "unit.h5", "hand-faces6-trusted", 106, 1)
    c.synth("synth_heldout", "heldout.h5", "hand-faces6-trusted", 106, 2)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json", ("json", "vectornav"))
    c.add("report", "report", "coeffs.json")
    cases.append(c)

    c = Case("rig18-csv")
    c.synth("synth", "unit.h5", "rig18", 107, 1, "--csv")
    c.synth("synth_heldout", "heldout.h5", "rig18", 107, 2, "--csv")
    c.add("fit", "fit", "unit.csv", "-o", "coeffs.json", "--seed", "7")
    c.validate_json("validate", "coeffs.json", "heldout.csv")
    c.exports("coeffs.json", ("json", "csv", "c-header"))
    c.add("apply", "apply", "coeffs.json", "heldout.csv", "-o", "applied.h5")
    cases.append(c)

    c = Case("thermal-plateaus")
    c.synth("synth", "unit.h5", "thermal-plateaus", 108, 1)
    c.synth("synth_heldout", "heldout.h5", "thermal-plateaus", 108, 2)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json", samples="coeffs.samples.h5")
    c.add("apply", "apply", "coeffs.json", "heldout.h5", "-o", "applied.h5")
    c.add("report", "report", "coeffs.json")
    cases.append(c)

    c = Case("thermal-plateaus-laplace")
    temps = "--temperatures=-40,0,25,45,85"
    c.synth("synth", "unit.h5", "thermal-plateaus", 109, 1, temps)
    c.synth("synth_heldout", "heldout.h5", "thermal-plateaus", 109, 2, temps)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--no-mcmc", "--seed", "7",
          "--holdout-temperatures", "45", "--order", "auto-bic")
    c.add("fit_joint", "fit", "unit.h5", "-o", "coeffs_joint.json", "--no-mcmc",
          "--estimate", "joint")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.validate_json("validate_joint", "coeffs_joint.json", "heldout.h5")
    c.exports("coeffs.json", ("json", "hdf5", "csv", "px4"))
    c.add("export_px4_range", "export", "coeffs_joint.json", "--format", "px4", "-o",
          "export_joint_range.params", "--nominal-scale", NOMINAL_SCALE,
          "--temperature-range", "-20", "60")
    c.add("apply", "apply", "coeffs_joint.json", "heldout.h5", "-o", "applied.h5")
    cases.append(c)

    c = Case("thermal-ramp")
    c.synth("synth", "unit.h5", "thermal-ramp", 110, 1)
    c.synth("synth_heldout", "heldout.h5", "thermal-ramp", 110, 2)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7")
    c.add("fit_two_stage", "fit", "unit.h5", "-o", "coeffs_two_stage.json", "--seed", "7",
          "--estimate", "two-stage")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json")
    c.add("apply", "apply", "coeffs.json", "heldout.h5", "-o", "applied.h5")
    c.add("report", "report", "coeffs.json")
    cases.append(c)

    c = Case("bias-soak")
    c.synth("synth", "unit.h5", "bias-soak", 111, 1)
    c.synth("synth_heldout", "heldout.h5", "bias-soak", 111, 2)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7", "--bias-only")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json", samples="coeffs.samples.h5")
    c.add("apply", "apply", "coeffs.json", "heldout.h5", "-o", "applied.h5")
    cases.append(c)

    c = Case("stream-ramp", heavy=True)
    long_ramp = ("--rate", "800", "--tumbles", "84")  # 4,231,868 samples > 4,000,000
    c.synth("synth_long", "long.h5", "thermal-ramp", 112, 1, *long_ramp)
    c.synth("synth_heldout", "heldout.h5", "thermal-ramp", 112, 2, "--rate", "800")
    c.add("fit", "fit", "long.h5", "-o", "coeffs.json", "--seed", "7")
    c.add("fit_detect", "fit", "long.h5", "-o", "coeffs_detect.json", "--seed", "7",
          "--no-mcmc", "--detect")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json", ("json", "csv", "c-header", "px4"))
    c.add("apply_long", "apply", "coeffs.json", "long.h5", "-o", "applied_long.h5")
    c.add("apply", "apply", "coeffs.json", "heldout.h5", "-o", "applied.h5")
    cases.append(c)

    c = Case("stream-soak", heavy=True)
    long_soak = ("--rate", "800", "--set", "temperatures=[25,45]",
                 "--set", "soak_window_s=2700")  # soak recording 4.5 M samples, holds 2.16 M
    c.synth("synth_long", "long.h5", "bias-soak", 113, 1, *long_soak)
    c.synth("synth_heldout", "heldout.h5", "bias-soak", 113, 2)
    c.add("fit", "fit", "long.h5", "-o", "coeffs.json", "--seed", "7", "--bias-only")
    c.validate_json("validate", "coeffs.json", "heldout.h5")
    c.exports("coeffs.json", ("json", "hdf5", "px4"))
    c.add("apply_long", "apply", "coeffs.json", "long.h5", "-o", "applied_long.h5")
    cases.append(c)

    c = Case("errors")
    c.synth("synth", "unit.h5", "rig6", 114, 1)
    c.add("fit", "fit", "unit.h5", "-o", "coeffs.json", "--seed", "7")
    c.add("export_unknown_format", "export", "coeffs.json", "--format", "nope", "-o",
          "x.out", expect=2)
    c.add("export_px4_no_scale", "export", "coeffs.json", "--format", "px4", "-o",
          "x.params", expect=2)
    c.add("export_json_scale", "export", "coeffs.json", "--format", "json", "-o", "x.json",
          "--nominal-scale", "1", expect=2)
    c.add("synth_unknown_scenario", "synth", "-o", "x.h5", "--scenario", "nope", expect=2)
    c.add("synth_unknown_option", "synth", "-o", "x.h5", "--set", "nope=1", expect=2)
    c.add("fit_missing", "fit", "missing.h5", "-o", "x.json", expect=2)
    c.add("fit_known_detect", "fit", "unit.h5", "-o", "x.json", "--detect",
          "--orientation", "known", expect=2)
    c.add("apply_missing", "apply", "coeffs.json", "missing.h5", "-o", "x.h5", expect=2)
    c.add("validate_not_hdf5", "validate", "coeffs.json", "unit.truth.json", expect=2)
    c.add("validate_strict_fail", "validate", "--strict", "--max-norm-mg", "0.001",
          "--noise-factor", "0", "coeffs.json", "unit.h5", expect=1)
    cases.append(c)
    return cases


# ----------------------------------------------------------------------------- record

def _cli() -> list[str]:
    return [sys.executable, "-m", "calibfit.cli"]


def record(outdir: Path, quick: bool, only: list[str] | None, force: bool) -> int:
    """Run every case into ``outdir``; 0 when every exit status was the expected one."""
    cases = [c for c in build_cases() if not (quick and c.heavy)]
    if only:
        unknown = set(only) - {c.name for c in build_cases()}
        if unknown:
            raise SystemExit(f"unknown case(s): {', '.join(sorted(unknown))}")
        cases = [c for c in cases if c.name in only]
    if outdir.exists() and any(outdir.iterdir()):
        if not force:
            raise SystemExit(f"{outdir} exists and is not empty (give --force to replace it)")
        shutil.rmtree(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    version = subprocess.run([*_cli(), "--version"], capture_output=True, text=True)
    problems: list[str] = []
    for case in cases:
        folder = outdir / case.name
        folder.mkdir()
        commands, timings = [], {}
        t_case = time.perf_counter()
        for i, step in enumerate(case.steps, start=1):
            stem = f"{i:02d}_{step.name}"
            t0 = time.perf_counter()
            proc = subprocess.run([*_cli(), *step.args], cwd=folder, capture_output=True,
                                  stdin=subprocess.DEVNULL)
            timings[stem] = round(time.perf_counter() - t0, 3)
            (folder / f"{stem}.{step.stdout_suffix}").write_bytes(proc.stdout)
            (folder / f"{stem}.stderr").write_bytes(proc.stderr)
            commands.append({"step": stem, "argv": ["calibfit", *step.args],
                             "returncode": proc.returncode, "expected": step.expect})
            if proc.returncode != step.expect:
                tail = proc.stderr.decode(errors="replace").strip().splitlines()[-3:]
                problems.append(f"{case.name}/{stem}: exit {proc.returncode}, expected "
                                f"{step.expect}: {' | '.join(tail)}")
        timings["total"] = round(time.perf_counter() - t_case, 3)
        (folder / "commands.json").write_text(json.dumps(commands, indent=2) + "\n")
        (folder / "timings.json").write_text(json.dumps(timings, indent=2) + "\n")
        print(f"{case.name:<26} {len(case.steps):3d} commands {timings['total']:7.1f} s",
              flush=True)
    total = time.perf_counter() - t_start
    manifest = {"format": "calibfit.snapshot", "format_version": 1, "quick": quick,
                "only": only, "cases": [c.name for c in cases]}
    (outdir / "snapshot.json").write_text(json.dumps(manifest, indent=2) + "\n")
    info = {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "python": sys.executable,
            "python_version": sys.version, "calibfit_version": version.stdout.strip(),
            "cwd": os.getcwd(), "total_s": round(total, 1)}
    (outdir / "run_info.json").write_text(json.dumps(info, indent=2) + "\n")
    print(f"recorded {len(cases)} case(s) into {outdir} in {total:.1f} s")
    for p in problems:
        print(f"UNEXPECTED: {p}")
    return 1 if problems else 0


# ----------------------------------------------------------------------------- compare

#: files never compared (wall times, date, interpreter path)
NOT_COMPARED = ("timings.json", "run_info.json")
#: JSON keys / HDF5 attributes dropped wherever they occur (see the module docstring)
DROP_KEYS = frozenset({"calibfit_version"})
#: text rewrites besides the ``"KEY": "..."`` of every dropped key
_TEXT_SUBS = [
    (re.compile(r"(calibfit version\s*=\s*)\S+"), r"\1<VERSION>"),
]
_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)\b")


class Diff:
    """Accumulates the differences found in one file."""

    def __init__(self) -> None:
        self.n_values = 0  # differing numbers
        self.n_other = 0  # differing non-numeric items (text, structure, dtype, shape)
        self.max_abs = 0.0
        self.max_rel = 0.0
        self.first: str | None = None
        self.notes: list[str] = []

    def number(self, a: float, b: float, where: str) -> None:
        """Record two numbers (nothing when they are the same bits)."""
        if _same_number(a, b):
            return
        self.n_values += 1
        if math.isfinite(a) and math.isfinite(b):
            d = abs(a - b)
            scale = max(abs(a), abs(b))
            self.max_abs = max(self.max_abs, d)
            self.max_rel = max(self.max_rel, d / scale if scale else 0.0)
        else:
            self.max_abs = self.max_rel = math.inf
        self.first = self.first or f"{where}: {a!r} vs {b!r}"

    def other(self, where: str) -> None:
        """Record a non-numeric difference."""
        self.n_other += 1
        self.first = self.first or where

    @property
    def identical(self) -> bool:
        """True when nothing differed."""
        return self.n_values == 0 and self.n_other == 0

    def summary(self) -> str:
        """One-line description."""
        if self.identical:
            return "identical" + (f" ({'; '.join(self.notes)})" if self.notes else "")
        parts = []
        if self.n_values:
            parts.append(f"{self.n_values} number(s) differ, max abs {self.max_abs:.3g}, "
                         f"max rel {self.max_rel:.3g}")
        if self.n_other:
            parts.append(f"{self.n_other} other difference(s)")
        parts.extend(self.notes)
        return "DIFFER: " + "; ".join(parts) + f"; first: {self.first}"


def _same_number(a: float, b: float) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b and (type(a) is type(b) or not (isinstance(a, bool) or isinstance(b, bool)))


class Normaliser:
    """Rewrites the run-dependent parts of one snapshot tree's strings."""

    def __init__(self, root: Path, case_dir: Path) -> None:
        self.subs = [(str(case_dir.resolve()), "<CASE>"), (str(root.resolve()), "<OUT>")]

    def text(self, s: str) -> str:
        """Normalise a string (a text line, a JSON string value, a string attribute)."""
        for old, new in self.subs:
            s = s.replace(old, new)
        for key in DROP_KEYS:
            if key in s:
                s = re.sub(rf'("{re.escape(key)}"\s*:\s*)"[^"]*"', r'\1"<DROPPED>"', s)
        for pattern, repl in _TEXT_SUBS:
            s = pattern.sub(repl, s)
        return s

    def json(self, obj: Any) -> Any:
        """Drop :data:`DROP_KEYS` at any depth and normalise the strings."""
        if isinstance(obj, dict):
            return {k: self.json(v) for k, v in obj.items() if k not in DROP_KEYS}
        if isinstance(obj, list):
            return [self.json(v) for v in obj]
        if isinstance(obj, str):
            return self.text(obj)
        return obj


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _json_diff(a: Any, b: Any, where: str, diff: Diff) -> None:
    if _is_number(a) and _is_number(b):
        diff.number(a, b, where)
    elif isinstance(a, dict) and isinstance(b, dict):
        for k in a.keys() | b.keys():
            if k not in a or k not in b:
                diff.other(f"{where}/{k}: only in {'A' if k in a else 'B'}")
            else:
                _json_diff(a[k], b[k], f"{where}/{k}", diff)
        if [k for k in a if k in b] != [k for k in b if k in a]:
            diff.notes.append(f"key order differs at {where or '/'}")
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            diff.other(f"{where}: length {len(a)} vs {len(b)}")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            _json_diff(x, y, f"{where}[{i}]", diff)
    elif type(a) is not type(b) or a != b:
        diff.other(f"{where}: {_short(a)} vs {_short(b)}")


def _short(x: Any) -> str:
    s = repr(x)
    return s if len(s) <= 80 else s[:77] + "..."


def compare_json(pa: Path, pb: Path, na: Normaliser, nb: Normaliser) -> Diff:
    """Two JSON files after normalisation, leaf by leaf."""
    diff = Diff()
    try:
        a, b = json.loads(pa.read_text()), json.loads(pb.read_text())
    except ValueError:
        return compare_text(pa, pb, na, nb)
    _json_diff(na.json(a), nb.json(b), "", diff)
    return diff


def _split_numbers(line: str) -> tuple[str, list[str]]:
    return _NUMBER.sub("#", line), _NUMBER.findall(line)


def _text_lines_diff(la: list[str], lb: list[str], diff: Diff, where: str) -> None:
    if len(la) != len(lb):
        diff.other(f"{where or 'file'}: {len(la)} vs {len(lb)} lines")
    for i, (x, y) in enumerate(zip(la, lb, strict=False), start=1):
        if x == y:
            continue
        (sx, nx), (sy, ny) = _split_numbers(x), _split_numbers(y)
        if sx == sy and len(nx) == len(ny):
            for u, v in zip(nx, ny, strict=True):
                if u != v:
                    fu, fv = float(u), float(v)
                    if fu == fv:  # same value, other spelling
                        diff.other(f"{where}line {i}: {u!r} vs {v!r}")
                    else:
                        diff.number(fu, fv, f"{where}line {i}")
        else:
            diff.other(f"{where}line {i}: {_short(x)} vs {_short(y)}")


def compare_text(pa: Path, pb: Path, na: Normaliser, nb: Normaliser) -> Diff:
    """Two text files line by line; numbers in otherwise equal lines are compared as numbers."""
    diff = Diff()
    ba, bb = pa.read_bytes(), pb.read_bytes()
    if ba == bb:
        return diff
    la = [na.text(s) for s in ba.decode("utf-8", errors="replace").splitlines()]
    lb = [nb.text(s) for s in bb.decode("utf-8", errors="replace").splitlines()]
    _text_lines_diff(la, lb, diff, "")
    if diff.identical and ba.endswith(b"\n") != bb.endswith(b"\n"):
        diff.other("final newline")
    return diff


def _attr_value(value: Any, norm: Normaliser) -> Any:
    """An HDF5 attribute as comparable Python: JSON text parsed and normalised."""
    import numpy as np

    if isinstance(value, bytes):
        value = value.decode("utf-8", errors="replace")
    if isinstance(value, str):
        s = value.strip()
        if s[:1] in "{[":
            try:
                return {"<json>": norm.json(json.loads(s))}
            except ValueError:
                pass
        return norm.text(value)
    arr = np.asarray(value)
    if arr.dtype.kind in "OSU":
        return [_attr_value(v, norm) for v in arr.ravel().tolist()]
    return arr


def _array_diff(a: Any, b: Any, where: str, diff: Diff) -> None:
    import numpy as np

    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        diff.other(f"{where}: shape {a.shape} vs {b.shape}")
        return
    if a.dtype != b.dtype:
        diff.other(f"{where}: dtype {a.dtype} vs {b.dtype}")
    if a.dtype.kind in "OSUV" or b.dtype.kind in "OSUV":
        if a.dtype.kind == "V" or b.dtype.kind == "V":  # compound: compare the bytes
            if a.tobytes() != b.tobytes():
                diff.other(f"{where}: compound values differ")
            return
        for i, (x, y) in enumerate(zip(a.ravel().tolist(), b.ravel().tolist(), strict=True)):
            if x != y:
                diff.other(f"{where}[{i}]: {_short(x)} vs {_short(y)}")
        return
    if a.dtype.kind == "b" or b.dtype.kind == "b":
        bad = np.flatnonzero(a.ravel() != b.ravel())
        for i in bad[:1]:
            diff.other(f"{where}[{i}]: {a.ravel()[i]} vs {b.ravel()[i]}")
        diff.n_other += max(0, len(bad) - 1)
        return
    fa, fb = a.astype(np.float64, copy=False).ravel(), b.astype(np.float64, copy=False).ravel()
    same = (fa == fb) | (np.isnan(fa) & np.isnan(fb))
    if a.dtype.kind == "f" and a.dtype == b.dtype:  # bit for bit, -0.0 against 0.0 too
        same &= a.ravel().view(f"u{a.dtype.itemsize}") == b.ravel().view(f"u{b.dtype.itemsize}")
    bad = np.flatnonzero(~same)
    if not len(bad):
        return
    x, y = fa[bad], fb[bad]
    finite = np.isfinite(x) & np.isfinite(y)
    d = np.abs(x[finite] - y[finite])
    scale = np.maximum(np.abs(x[finite]), np.abs(y[finite]))
    rel = np.divide(d, scale, out=np.zeros_like(d), where=scale > 0)
    diff.n_values += len(bad)
    diff.max_abs = max(diff.max_abs, float(d.max()) if len(d) else 0.0,
                       math.inf if not finite.all() else 0.0)
    diff.max_rel = max(diff.max_rel, float(rel.max()) if len(rel) else 0.0,
                       math.inf if not finite.all() else 0.0)
    i = int(bad[0])
    diff.first = diff.first or f"{where}[flat {i}]: {fa[i]!r} vs {fb[i]!r}"


def _attrs_diff(oa: Any, ob: Any, where: str, na: Normaliser, nb: Normaliser,
                diff: Diff) -> None:
    ka = {k for k in oa.attrs if k not in DROP_KEYS}
    kb = {k for k in ob.attrs if k not in DROP_KEYS}
    for k in sorted(ka ^ kb):
        diff.other(f"{where}@{k}: only in {'A' if k in ka else 'B'}")
    for k in sorted(ka & kb):
        va, vb = _attr_value(oa.attrs[k], na), _attr_value(ob.attrs[k], nb)
        if isinstance(va, (dict, list, str)) or isinstance(vb, (dict, list, str)):
            _json_diff(va, vb, f"{where}@{k}", diff)
        else:
            _array_diff(va, vb, f"{where}@{k}", diff)


def compare_hdf5(pa: Path, pb: Path, na: Normaliser, nb: Normaliser,
                 strict_layout: bool) -> Diff:
    """Two HDF5 files: the same objects, attributes and dataset values."""
    import h5py

    diff = Diff()
    with h5py.File(pa, "r") as fa, h5py.File(pb, "r") as fb:
        names_a: list[str] = ["/"]
        names_b: list[str] = ["/"]
        fa.visit(names_a.append)
        fb.visit(names_b.append)
        for n in sorted(set(names_a) ^ set(names_b)):
            diff.other(f"{n}: only in {'A' if n in names_a else 'B'}")
        layout = 0
        for n in [x for x in names_a if x in set(names_b)]:
            oa, ob = fa[n], fb[n]
            _attrs_diff(oa, ob, n, na, nb, diff)
            if isinstance(oa, h5py.Dataset) != isinstance(ob, h5py.Dataset):
                diff.other(f"{n}: dataset in one file, group in the other")
            elif isinstance(oa, h5py.Dataset):
                _array_diff(oa[()], ob[()], n, diff)
                la = (oa.chunks, oa.compression, oa.compression_opts, oa.shuffle)
                lb = (ob.chunks, ob.compression, ob.compression_opts, ob.shuffle)
                if la != lb:
                    layout += 1
                    if strict_layout:
                        diff.other(f"{n}: layout {la} vs {lb}")
        if layout and not strict_layout:
            diff.notes.append(f"storage layout (chunks/filters) differs for {layout} "
                              f"dataset(s), values compared")
    return diff


def _same_bytes(pa: Path, pb: Path) -> bool:
    if pa.stat().st_size != pb.stat().st_size:
        return False
    with pa.open("rb") as fa, pb.open("rb") as fb:
        while True:
            ba, bb = fa.read(1 << 20), fb.read(1 << 20)
            if ba != bb:
                return False
            if not ba:
                return True


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


def compare(dir_a: Path, dir_b: Path, ignore: list[str], strict_layout: bool) -> int:
    """Compare two snapshot trees; 0 when every file is identical."""
    global DROP_KEYS
    DROP_KEYS = DROP_KEYS | frozenset(ignore)
    files_a, files_b = _files(dir_a), _files(dir_b)
    n_same = n_diff = 0
    width = max((len(f) for f in files_a | files_b), default=10)
    for rel in sorted(files_a | files_b):
        if Path(rel).name in NOT_COMPARED:
            continue
        if rel not in files_a or rel not in files_b:
            print(f"{rel:<{width}}  DIFFER: only in {'A' if rel in files_a else 'B'}")
            n_diff += 1
            continue
        pa, pb = dir_a / rel, dir_b / rel
        case = Path(rel).parts[0] if len(Path(rel).parts) > 1 else "."
        na, nb = Normaliser(dir_a, dir_a / case), Normaliser(dir_b, dir_b / case)
        suffix = pa.suffix.lower()
        if _same_bytes(pa, pb):
            print(f"{rel:<{width}}  identical")
            n_same += 1
            continue
        try:
            if suffix == ".json":
                d = compare_json(pa, pb, na, nb)
            elif suffix in (".h5", ".hdf5") and pa.read_bytes()[:8] == b"\x89HDF\r\n\x1a\n":
                d = compare_hdf5(pa, pb, na, nb, strict_layout)
            else:
                d = compare_text(pa, pb, na, nb)
        except Exception as exc:  # an unreadable file is a difference
            d = Diff()
            d.other(f"could not compare: {type(exc).__name__}: {exc}")
        if d.identical:
            d.notes.insert(0, "after normalisation")
        print(f"{rel:<{width}}  {d.summary()}")
        if d.identical:
            n_same += 1
        else:
            n_diff += 1
    print(f"{n_same} identical, {n_diff} differ")
    return 0 if n_diff == 0 else 1


# ----------------------------------------------------------------------------- main

def main(argv: list[str] | None = None) -> int:
    """Command line: ``record`` or ``compare``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="run the cases and save every output")
    rec.add_argument("outdir", type=Path, nargs="?")
    rec.add_argument("--quick", action="store_true",
                     help="leave out the heavy streaming cases (compare quick with quick)")
    rec.add_argument("--only", nargs="+", metavar="CASE", help="run only these cases")
    rec.add_argument("--force", action="store_true", help="replace a non-empty OUTDIR")
    rec.add_argument("--list", action="store_true", help="list the cases and exit")
    cmp_ = sub.add_parser("compare", help="compare two snapshot folders")
    cmp_.add_argument("dir_a", type=Path)
    cmp_.add_argument("dir_b", type=Path)
    cmp_.add_argument("--ignore", action="append", default=[], metavar="FIELD",
                      help="also drop this JSON key / HDF5 attribute (repeatable)")
    cmp_.add_argument("--strict-layout", action="store_true",
                      help="count HDF5 chunk/filter differences as differences")
    args = ap.parse_args(argv)
    if args.command == "record":
        if args.list:
            for c in build_cases():
                print(f"{c.name:<26} {len(c.steps):3d} commands{'  (heavy)' if c.heavy else ''}")
            return 0
        if args.outdir is None:
            ap.error("record: OUTDIR is required")
        return record(args.outdir, args.quick, args.only, args.force)
    for d in (args.dir_a, args.dir_b):
        if not d.is_dir():
            raise SystemExit(f"{d}: not a folder")
    return compare(args.dir_a, args.dir_b, args.ignore, args.strict_layout)


if __name__ == "__main__":
    raise SystemExit(main())
