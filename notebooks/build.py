"""Write the walk-through notebooks of calibfit from the cells below (outputs stripped).

    python notebooks/build.py            # rewrites notebooks/*.ipynb
    python notebooks/build.py --check    # exit 1 when a notebook differs from this script

The notebooks are generated so that a review reads this file, not JSON; they
are stored without outputs and executed by ``tests/test_notebooks.py``. Each
runs in a few seconds on simulated data (``data_synth``), in memory.
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

SETUP = """\
import warnings

import matplotlib.pyplot as plt
import numpy as np

import data_synth as ds
from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.core import model

np.set_printoptions(precision=4, suppress=True)"""

TUMBLE = [
    new_markdown_cell("""\
# A tumble fit, step by step

A unit is held still in many known orientations (a *tumble*) and calibfit fits the
12 coefficients of `A = M · diag(1/S) · (B_D + B − V)`. This notebook simulates a
26-pose rig tumble of a VN-100-class unit (`data_synth`, known truth), finds its
static windows, fits, and looks at what the residuals say. Everything here is what
`calibfit fit tumble.h5 -o coeffs.json` does."""),
    new_code_cell(SETUP),
    new_markdown_cell("""\
## The recording

`rig26`: 26 poses (faces, edges, corners), 3 s holds at 200 Hz, moves with shaking in
between. `pose` labels each sample (−1 while moving) and `reference` gives each pose's
specific-force direction in g."""),
    new_code_cell("""\
scen = ds.make_scenario("rig26", seed=1, unit_seed=3)
rec = scen.recordings[0]
print(f"{rec.name}: {rec.n_samples} samples at {rec.sample_rate_hz:g} Hz, "
      f"g_local = {rec.g_local:.5f} m/s², {rec.reference.shape[0]} reference directions")"""),
    new_markdown_cell("""\
## Static windows

Each run of one label is a window; 0.2 s are trimmed at both ends (settling) and the
window's mean raw output and the covariance of that mean are what the fit uses."""),
    new_code_cell("""\
windows = collect_windows([rec])
fig, ax = plt.subplots(figsize=(10, 3))
ax.plot(rec.time, rec.raw, lw=0.6)
for w in windows:
    ax.axvspan(w.t_start, w.t_stop, color="tab:green", alpha=0.15, lw=0)
ax.set(xlabel="time, s", ylabel="raw, counts", title=f"{len(windows)} static windows (green)")
plt.show()
w = windows[0]
print("first window: samples", w.start, "to", w.stop, "; mean", w.mean,
      "; std of the mean", np.sqrt(np.diag(w.cov_mean)))"""),
    new_markdown_cell("""\
## The fit

With known orientation the model is linear in `L = diag(S)·M⁻¹` and `B_D + B`:
generalised least squares on the window means, each weighted by the inverse covariance
of its mean, is the maximum-likelihood fit. The result is a `Calibration` (what the
coefficient file holds); in a notebook it shows as a table."""),
    new_code_cell("""\
cal = fit_recordings([rec], FitOptions(progress=False))
cal"""),
    new_code_cell("""\
fit = cal.fit
print(f"frame {cal.frame}, {fit['windows_used']} windows, χ²/dof = {fit['chi2_per_dof']:.2f}, "
      f"condition number {fit['condition_number']:.1f}")
print(f"norm residual {fit['norm_residual_mg_rms']:.3f} mg RMS, "
      f"reference residual {fit['reference_residual_mg_rms']:.3f} mg RMS")"""),
    new_markdown_cell("""\
## Residuals

Per window: `|Ā| − g` (the norm residual) and `|Ā − g·r|` (against the rig's
direction), in mg. With white noise they scatter at the noise of a window mean
(about 1.4 mg per sample / √520 samples ≈ 0.06 mg); χ²/dof ≈ 1 says the same."""),
    new_code_cell("""\
rows = fit["windows"]
fig, ax = plt.subplots(figsize=(10, 3))
i = np.arange(len(rows))
ax.bar(i - 0.2, [r["norm_residual_mg"] for r in rows], 0.4, label="|A| − g")
ax.bar(i + 0.2, [r["reference_residual_mg"] for r in rows], 0.4, label="|A − g·r|")
ax.set(xlabel="window", ylabel="mg", title="residual per static window")
ax.legend()
plt.show()"""),
    new_markdown_cell("""\
## Against the truth

The simulated unit's true coefficients are known. The error of each coefficient,
divided by the standard deviation the fit reports, should look like a standard normal
draw: within ±3 nearly always. (The fit ran at the room's temperature, so the truth is
evaluated there.)"""),
    new_code_cell("""\
t_fit = fit["temperature_c"]
z = (cal.values_at(t_fit) - scen.truth.values_at(t_fit)) / cal.std[:, 0]
for name, zi in zip(model.COEFF_NAMES, z, strict=True):
    print(f"{name:5s} error / std = {zi:+.2f}")
assert np.all(np.abs(z) < 5), "the fit disagrees with the truth beyond its uncertainty"
"""),
    new_markdown_cell("""\
## A bumped hold

One hold knocked by 3° (`bumped_hold=7`): the χ² test fails, the worst window is
refitted without, and dropped because its residual is far above the others'."""),
    new_code_cell("""\
bumped = ds.make_scenario("rig26", seed=2, unit_seed=3, bumped_hold=7)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    cal_b = fit_recordings(bumped.recordings, FitOptions(progress=False))
for w in caught:
    print("warning:", w.message)
print("dropped:", cal_b.fit["windows_dropped"], "; χ²/dof after:",
      round(cal_b.fit["chi2_per_dof"], 2))
assert len(cal_b.fit["windows_dropped"]) == 1"""),
]

THERMAL = [
    new_markdown_cell("""\
# Thermal fit, MCMC, and what the uncertainty means

In a thermal chamber the unit is tumbled at several plateaus; every coefficient becomes
a cubic in `ΔT = T − 25 °C`. Stage 1 fits a tumble per plateau (with its covariance),
stage 2 fits each coefficient's cubic through the stage-1 values and samples its
posterior with emcee. This is `calibfit fit plateaus.h5 -o coeffs.json --seed 1`."""),
    new_code_cell(SETUP),
    new_code_cell("""\
scen = ds.make_scenario("thermal-plateaus", seed=1, unit_seed=42,
                        temperatures=[-40.0, -10.0, 25.0, 55.0, 85.0], hold_s=1.5)
print([r.name for r in scen.recordings])
cal = fit_recordings(scen.recordings, FitOptions(seed=1, progress=False))
print(cal.fit["estimate"], "fit,", cal.fit["n_temperatures"], "temperatures, uncertainty:",
      cal.uncertainty_method, "; valid", cal.valid_temperature_c, "°C")"""),
    new_markdown_cell("""\
## Stage 1 and the fitted cubic

Dots: one tumble fit per plateau, with ±2σ bars. Line and band: the posterior median of
the cubic and its 95 % band (from the MCMC draws). Dashed: the truth."""),
    new_code_cell("""\
groups = cal.fit["groups"]
band = cal.fit["band"]
tg = np.array([g["temperature_c"] for g in groups])
grid = np.array(band["temperature_c"])
fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
for ax, name in zip(axes, ["S_X", "B_Z", "M_YX"], strict=True):
    i = model.COEFF_NAMES.index(name)
    v = np.array([g["values"][i] for g in groups])
    s = np.array([g["std"][i] for g in groups])
    ax.errorbar(tg, v, 2 * s, fmt="o", ms=4, label="stage 1 (±2σ)")
    ax.plot(grid, cal.values_at(grid)[:, i], label="fit")
    ax.fill_between(grid, band[name]["q025"], band[name]["q975"], alpha=0.3, label="95 % band")
    ax.plot(grid, scen.truth.values_at(grid)[:, i], "k--", lw=1, label="truth")
    ax.set(title=name, xlabel="sensor temperature, °C")
axes[0].legend(fontsize=7)
fig.tight_layout()
plt.show()"""),
    new_markdown_cell("""\
## Did the chains converge?

For each coefficient emcee runs until the chain is many integrated autocorrelation
times τ long (`tau_factor`, 50); the burn-in is 2·max τ. `converged` is False (with a
warning) when `max_steps` ran out first."""),
    new_code_cell("""\
for name in ["S_X", "B_Z", "M_YX"]:
    d = cal.fit["mcmc"][name]
    print(f"{name}: τ = {np.round(d['tau'], 1)}, {d['n_steps']} steps × {d['n_walkers']} "
          f"walkers, acceptance {d['acceptance']:.2f}, converged {d['converged']}")"""),
    new_markdown_cell("""\
## What the uncertainty means

`uncertainty.std` is one standard deviation of the posterior of each term. It is
*calibrated* when, over many units, the 95 % interval holds the truth 95 % of the time
(the benchmarks check that). On one unit we can look at the error of each coefficient's
value at the plateau temperatures against its stated standard deviation, propagated
from the terms with the covariance: it should rarely exceed 3."""),
    new_code_cell("""\
def sigma_at(cal, t):
    x = (t - 25.0) ** np.arange(4)
    cov = cal.covariance
    return np.array([np.sqrt(x @ cov[4 * i:4 * i + 4, 4 * i:4 * i + 4] @ x) for i in range(12)])

z = np.array([(cal.values_at(t) - scen.truth.values_at(t)) / sigma_at(cal, t) for t in tg])
print("largest |error| / std over the plateaus, per coefficient:")
for name, zi in zip(model.COEFF_NAMES, np.abs(z).max(axis=0), strict=True):
    print(f"  {name:5s} {zi:.2f}")
assert np.abs(z).max() < 5"""),
    new_markdown_cell("""\
Outside the fitted range the cubic is extrapolated: `Calibration.correct` warns
(`ExtrapolationWarning`), and the band widens fast."""),
    new_code_cell("""\
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    cal.correct(scen.recordings[0].raw[:5], 100.0)
print(caught[0].message)"""),
]

VALIDATION = [
    new_markdown_cell("""\
# Held-out validation and navigation drift

A calibration is believed when it works on data it did not see. This notebook fits a
26-pose tumble, checks it on a held-out 18-pose tumble of the same unit (another day,
`calibfit validate`), then runs the seed page's navigation chain on a held-out static
soak: rotate `A` into North-East-Down with the orientation matrix, remove gravity and
integrate twice with the trapezoidal rule. The drift of velocity and position, before
and after calibration, is the check a navigation engineer believes."""),
    new_code_cell(SETUP + """
from calibfit.checks import navigation
from calibfit.checks.validate import format_validation, validate_recordings
from calibfit.core.calibration import Calibration"""),
    new_code_cell("""\
unit = 5
fit_rec = ds.make_scenario("rig26", seed=1, unit_seed=unit).recordings
held = ds.make_scenario("rig18", seed=2, unit_seed=unit).recordings
cal = fit_recordings(fit_rec, FitOptions(progress=False))
result = validate_recordings(cal, held)
print(format_validation(result))
assert result.passed"""),
    new_markdown_cell("""\
`expect mg` is the RMS the held-out residuals would have if the calibration were
perfect up to its stated uncertainty (window noise plus the fit's covariance). A
residual well above it means something the calibration does not model differs between
the two days. A constant (one-temperature) fit is one candidate: the simulated unit has
realistic tempcos (bias up to 1 mg/°C), and the two tumbles ran at slightly different
room temperatures. A miss of several mg would point to a wrong `B_D`, a bumped hold, or
the wrong unit."""),
    new_code_cell("""\
t_fit = cal.fit["temperature_c"]
t_held = result.windows[0].temperature_c
print(f"fit at {t_fit:.2f} °C, held-out at {t_held:.2f} °C; residual / expected = "
      f"{result.norm_rms_mg / result.expected_norm_rms_mg:.1f}")"""),
    new_code_cell("""\
fig, ax = plt.subplots(figsize=(8, 3))
ax.plot([w.norm_mg for w in result.windows], "o", label="|A| − g")
ax.plot([w.reference_mg for w in result.windows], "s", label="|A − g·r|")
ax.plot([w.expected_norm_mg for w in result.windows], "k_", label="expected σ of |A| − g")
ax.set(xlabel="held-out window", ylabel="mg")
ax.legend()
plt.show()"""),
    new_markdown_cell("""\
## Navigation drift on a static soak

`static-soak`: the unit still for 60 s near level, with its true attitude. With a
perfect calibration the NED acceleration is zero and the drift is noise only (a random
walk in velocity). An uncalibrated unit (datasheet scale, no bias, no misalignment)
drifts quadratically: a bias `b` gives `½·b·t²` of position."""),
    new_code_cell("""\
soak = ds.make_scenario("static-soak", seed=3, unit_seed=unit, duration_s=30.0)
srec = soak.recordings[0]
nominal = Calibration(sensor_id=cal.sensor_id, raw_units=cal.raw_units, frame="reference",
                      b_d=cal.b_d, terms=model.identity_terms(scale=-2048 / 9.80665),
                      std=np.zeros((12, 4)), uncertainty_method="nominal")
runs = {}
for label, c in (("nominal (datasheet)", nominal), ("calibrated", cal)):
    accel = c.correct(srec.raw, srec.temperature)
    runs[label] = navigation.navigate(srec.time, accel, srec.attitude, srec.g_local)
fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
for label, sol in runs.items():
    axes[0].semilogy(sol.time, np.linalg.norm(sol.velocity, axis=1) + 1e-9, label=label)
    axes[1].semilogy(sol.time, np.linalg.norm(sol.position, axis=1) + 1e-9, label=label)
axes[0].set(xlabel="s", ylabel="|velocity error|, m/s")
axes[1].set(xlabel="s", ylabel="|position error|, m")
axes[0].legend()
fig.tight_layout()
plt.show()
for label, sol in runs.items():
    print(f"{label:20s} after {sol.time[-1]:.0f} s: velocity {np.linalg.norm(sol.velocity[-1]):.4f}"
          f" m/s, position {np.linalg.norm(sol.position[-1]):.3f} m")"""),
    new_markdown_cell("""\
The same check from the command line: `calibfit validate coeffs.json soak.h5 --attitude
dataset --nominal datasheet.json`, or `calibfit.checks.navigation.drift_check` in Python, which
also reports the drift expected from noise alone."""),
    new_code_cell("""\
drift = navigation.drift_check(cal, srec, attitude="dataset", times=(10.0, 29.0),
                               nominal=nominal)
print(navigation.format_drift(drift))
after = runs["calibrated"].position[-1]
before = runs["nominal (datasheet)"].position[-1]
assert np.linalg.norm(after) < 0.1 * np.linalg.norm(before)"""),
]

NOTEBOOKS = {
    "tumble_fit.ipynb": TUMBLE,
    "thermal_mcmc.ipynb": THERMAL,
    "validation_navigation.ipynb": VALIDATION,
}


def build(name: str) -> nbformat.NotebookNode:
    """The notebook ``name`` (no outputs), with a python3 kernelspec."""
    nb = new_notebook(cells=[nbformat.from_dict(dict(c)) for c in NOTEBOOKS[name]])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    for i, cell in enumerate(nb.cells):  # stable ids: the files only change with the cells
        cell["id"] = f"{Path(name).stem}-{i:02d}"
    return nb


def main(argv: list[str]) -> int:
    """Write (or with ``--check`` compare) every notebook."""
    from calibfit.io.atomic import atomic_write_text

    stale = []
    for name in NOTEBOOKS:
        text = nbformat.writes(build(name)) + "\n"
        path = HERE / name
        if "--check" in argv:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                stale.append(name)
        else:
            atomic_write_text(path, text)
    if stale:
        print("out of date (run python notebooks/build.py):", ", ".join(stale))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
