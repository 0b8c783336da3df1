"""Model error: does calibfit tell the truth about its uncertainty when the model is not all?

Monte Carlo over simulated units (``data_synth``, white noise: ``bias_rw_mg=0``)
of scenarios whose data depart from calibfit's model in the ways real
recordings do, and a white-noise control:

============== ================================================================
``white``       18-pose rig, nothing wrong (control)
``white-hand``  18 hand poses, unknown orientation, nothing wrong (control)
``trusted``     six hand-placed faces (2° RMS) given as exact reference faces
``bumped``      18-pose rig, one hold bumped by 0.1° and 0.5 mg (too small to be
                dropped as an outlier in most units; the held-out session is
                not bumped: a bumped held-out hold is for validate to flag)
``jitter``      18-pose rig, every hold off by a fresh 0.1° RMS (pose jitter)
``hysteresis``  9 plateaus −20→80→−20 °C, an 18-pose rig tumble at each, the
                bias 2 mg apart on the heating and cooling branches
                (two-stage fit, MCMC; the branch offset modelled, the default
                ``--hysteresis auto``)
``hysteresis-off`` the same with ``--hysteresis off`` (the extra scatter alone
                carries the branches: the behaviour before the offset was
                modelled)
``ramp``        one ramp −40→85 °C with rig tumbles (joint fit, joint MCMC)
``ramp-jitter`` the ramp with 0.1° RMS pose jitter (joint fit, joint MCMC)
============== ================================================================

Tumble sessions are both simulated at 25 °C (a constant-coefficient fit is
then valid on the held-out one). Every unit is fitted by ``calibfit fit``'s
defaults (``extra_scatter`` auto, MCMC for thermal fits) and scored on:

- **coef 95 %**: coverage of the 95 % intervals (value ± 1.96·std) of every
  fitted coefficient (tumbles) or of C(T) at each temperature group (thermal)
  against the truth, pooled;
- **validate 95 %**: coverage of ``validate``'s expectation on held-out holds
  (a second session of the same unit, fresh placement and noise): a held-out
  window is covered when its reference residual ``|A − g·r|`` is within the
  95 % quantile of validate's covariance ``C`` of it (known orientation:
  ``dᵀC⁻¹d ≤ χ²₀.₉₅(3)``, or when τ was estimated from ν degrees of freedom
  the predictive Student-t quantile ``3·F₀.₉₅(3, ν)/t_factor``,
  :func:`calibfit.checks.residuals.predictive_limit`) or its norm residual
  within ±1.96 expected (unknown orientation: one dimension, where the t
  factor in ``C`` is already the predictive); column *χ²(3)*: the known
  case against ``χ²₀.₉₅(3)`` always. With hysteresis modelled the residual
  is taken about validate's expected branch offset ``μ`` and ``C`` carries
  the offset's uncertainty (:mod:`calibfit.checks.branches`);
- **obs/exp**: the held-out RMS residual over the RMS validate expects (1:
  the expectation is right on average, whatever the shape of the error);
- **held-out RMS**: RMS of those residuals (reference, or norm) under
  calibfit's fit and under an **unweighted** fit of the same windows (every
  window covariance replaced by the identity: ordinary least squares on the
  window means for a rig, an equal-weight gravity-norm fit by hand, the
  joint thermal fit unweighted), and their ratio (≤ 1: calibfit at least
  as accurate on unseen holds);
- τ: fraction of units where the extra scatter was switched on, and the
  median of the larger of τ and τ_t (mg) when on.

Usage::

    nice python benchmarks/bench_model_error.py [--units 100] [--seed 2000]
        [--scenarios white,trusted,...]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings

import numpy as np

from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.checks.branches import branch_offset, held_out_branches
from calibfit.checks.residuals import predictive_limit, t_factor, window_accel, window_residual
from calibfit.core import model
from calibfit.core.errors import CalibfitWarning
from calibfit.core.gravity import MG
from calibfit.core.options import ThermalOptions, TumbleOptions
from calibfit.fit.joint import fit_joint
from calibfit.fit.tumble import fit_tumble
from data_synth import make_scenario

SCENARIOS = {
    "white": ("rig18", {}),
    "white-hand": ("hand18", {}),
    "trusted": ("hand-faces6-trusted", {}),
    "bumped": ("rig18", {"bumped_hold": 7, "bump_deg": 0.1, "bump_mg": 0.5}),
    "jitter": ("rig18", {"jitter_deg": 0.1}),
    "hysteresis": ("thermal-hysteresis", {}),
    "hysteresis-off": ("thermal-hysteresis", {}),
    "ramp": ("thermal-ramp", {}),
    "ramp-jitter": ("thermal-ramp", {"jitter_deg": 0.1}),
}
#: Fit options other than the defaults, by scenario (the side-by-side "before").
THERMAL = {"hysteresis-off": {"hysteresis": "off"}}
Z95 = 1.959963984540054
CHI2_3_95 = 7.814727903251178
HELD_OUT = 500_000  # seed offset of the held-out session


def _unweighted(windows):
    """The same windows, every covariance the identity (scaled to the median noise)."""
    c = float(np.median([np.trace(w.cov_mean) / 3 for w in windows]))
    return [dataclasses.replace(w, cov_mean=np.eye(3) * c) for w in windows]


def _residuals(terms, b_d, windows, known, offsets=None):
    """Reference (known) or norm residual of every window, mg, about ``g·r + μ``.

    ``offsets`` (m/s², one per window) are the expected branch offsets ``μ`` of a
    calibration with modelled hysteresis; none: about gravity.
    """
    out = []
    for i, w in enumerate(windows):
        t = None if np.isnan(w.temperature_c) else w.temperature_c
        a = model.forward(w.mean, terms, t, b_d)
        mu = np.zeros(3) if offsets is None else offsets[i]
        out.append(np.linalg.norm(a - w.g_local * w.reference - mu) if known
                   else np.linalg.norm(a) - w.g_local - a @ mu / np.linalg.norm(a))
    return np.array(out) / MG


def _mahalanobis(cal, w, branch: float) -> float:
    """``(d − μ)ᵀ·C⁻¹·(d − μ)`` of a window's reference residual ``d`` under validate's
    expectation: mean ``μ`` (the branch offset when hysteresis is modelled) and covariance ``C``."""
    accel, cov, _ = window_accel(cal, w, None)
    mu, cov_mu = branch_offset(cal, w, branch)
    d = accel - w.g_local * w.reference - mu
    return float(d @ np.linalg.solve(cov + cov_mu, d))


def _coef_cover(cal, sc, windows):
    """Coverage flags of the fitted coefficients (tumble) or of C(T) at the groups (thermal)."""
    if cal.fit.get("estimate") == "tumble":
        truth = sc.truth_at()
        est, sd = cal.terms[:, 0], cal.std[:, 0]
        free = sd > 0
        return np.abs(est - truth)[free] <= Z95 * sd[free]
    temps = [g["temperature_c"] for g in cal.fit["groups"]]
    flags = []
    cov = np.asarray(cal.covariance)
    for t in temps:
        p = np.vander([t - model.REFERENCE_TEMPERATURE_C], 4, increasing=True)[0]
        for c in range(12):
            sl = slice(4 * c, 4 * c + 4)
            sd = float(np.sqrt(max(p @ cov[sl, sl] @ p, 0.0)))
            if sd > 0:
                flags.append(abs((cal.terms[c] - sc.truth.terms[c]) @ p) <= Z95 * sd)
    return np.array(flags)


def _unweighted_terms(cal, windows, known):
    """Terms of the unweighted fit of the windows calibfit used."""
    used = {(row["recording"], row["start"]) for row in cal.fit.get("windows", [])}
    ws = [w for w in windows if not used or (w.recording, w.start) in used]
    uw = _unweighted(ws)
    if cal.fit.get("estimate") == "tumble":
        f = fit_tumble(uw, TumbleOptions(orientation="known" if known else "unknown",
                                         extra_scatter="off", drop_outliers=False))
        terms = np.zeros((12, 4))
        terms[:, 0] = f.values
        return terms
    orders = [cal.fit["order"][n] if n not in model.GAUGE_FIXED or known else -1
              for n in model.COEFF_NAMES]
    return fit_joint(uw, np.asarray(cal.terms), orders, known=known, scatter="off").terms


def one_unit(key: str, seed: int) -> dict:
    """Fit one unit, score it against the truth and a held-out session."""
    name, kw = SCENARIOS[key]
    if not name.startswith("thermal"):  # both sessions at one temperature: a constant fit holds
        kw = {"temperature_c": 25.0, **kw}
    sc = make_scenario(name, seed=seed, unit_seed=seed, bias_rw_mg=0.0, **kw)
    kw_held = {k: v for k, v in kw.items() if not k.startswith("bump")}
    held = make_scenario(name, seed=seed + HELD_OUT, unit_seed=seed, bias_rw_mg=0.0, **kw_held)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibfitWarning)
        cal = fit_recordings(sc.recordings, FitOptions(
            progress=False, seed=seed,
            thermal=ThermalOptions(samples=None, **THERMAL.get(key, {}))))
        seconds = time.perf_counter() - t0
        known = cal.frame == "reference"
        windows = collect_windows(sc.recordings)
        terms_u = _unweighted_terms(cal, windows, known)
    hw = collect_windows(held.recordings)
    labels = held_out_branches(cal, hw)  # hysteresis modelled: each window's branch
    labels = np.zeros(len(hw)) if labels is None else labels
    shifts = [branch_offset(cal, w, b) for w, b in zip(hw, labels, strict=True)]
    ours = _residuals(cal.terms, cal.b_d, hw, known, [mu for mu, _c in shifts])
    midline = _residuals(cal.terms, cal.b_d, hw, known)  # the coefficient file alone
    theirs = _residuals(terms_u, cal.b_d, hw, known)
    rows = [window_residual(cal, w, None, b if b else None) for w, b in zip(hw, labels,
                                                                            strict=True)]
    # validate's expected spread about μ: √trace C (known), √(uᵀCu) (norm), offset's part in
    exp_rms = np.array([np.sqrt(max(r.expected_reference_mg**2 if known else
                                    r.expected_norm_mg**2, 0.0)
                                - (np.sum(mu**2) if known else
                                   (r.accel @ mu / np.linalg.norm(r.accel)) ** 2) / MG**2)
                        for r, (mu, _c) in zip(rows, shifts, strict=True)])
    if known:  # the residual vector against validate's covariance of it: χ²(3), or with
        # τ estimated the predictive (Student-t) quantile, 3·F(3, ν)/t_factor
        limit = CHI2_3_95 if t_factor(cal) <= 1.0 else predictive_limit(cal, 3)
        maha = np.array([_mahalanobis(cal, w, b) for w, b in zip(hw, labels, strict=True)])
        covered, covered_chi2 = maha <= limit, maha <= CHI2_3_95
    else:
        covered = covered_chi2 = np.abs(ours) <= Z95 * exp_rms  # 1-D: the t factor is exact
    info = cal.fit.get("extra_scatter", {})
    # a joint fit's stage-1 bins only start it (they misfit by design): its own τ counts
    stages = ([info] if "stage1" not in info else
              [info["joint"]] if info.get("joint") else info["stage1"])
    taus = [max(float(s.get("tau_mg") or 0.0), float(s.get("tilt_mg") or 0.0))
            for s in stages if s.get("on")]
    if info.get("coefficient_scatter"):
        taus.append(float("nan"))  # a stage-2 scatter (coefficient units) counts as on
    return {"coef": _coef_cover(cal, sc, windows), "validate": covered,
            "validate_chi2": covered_chi2, "ours2": ours**2, "mid2": midline**2,
            "exp2": exp_rms**2,
            "theirs2": theirs**2, "on": bool(taus), "tau": max(taus) if taus else 0.0,
            "seconds": seconds, "method": cal.uncertainty_method}


def run(key: str, units: int, seed0: int) -> dict:
    """Aggregate ``units`` units of one scenario."""
    acc: dict[str, list] = {}
    t0 = time.time()
    for u in range(units):
        r = one_unit(key, seed0 + u)
        for k, v in r.items():
            acc.setdefault(k, []).append(v)
        if (u + 1) % 10 == 0:
            print(f"  {key}: {u + 1}/{units} units, {time.time() - t0:.0f} s", file=sys.stderr,
                  flush=True)
    ours = np.sqrt(np.array([np.mean(x) for x in acc["ours2"]]))
    theirs = np.sqrt(np.array([np.mean(x) for x in acc["theirs2"]]))
    taus = np.array([t for t, on in zip(acc["tau"], acc["on"], strict=True) if on])
    return {
        "coef": float(np.mean(np.concatenate(acc["coef"]))),
        "validate": float(np.mean(np.concatenate(acc["validate"]))),
        "validate_chi2": float(np.mean(np.concatenate(acc["validate_chi2"]))),
        "rms_ours": float(np.sqrt(np.mean(np.concatenate(acc["ours2"])))),
        "rms_midline": float(np.sqrt(np.mean(np.concatenate(acc["mid2"])))),
        "rms_expected": float(np.sqrt(np.mean(np.concatenate(acc["exp2"])))),
        "rms_unweighted": float(np.sqrt(np.mean(np.concatenate(acc["theirs2"])))),
        "better_units": float(np.mean(ours <= theirs * (1 + 1e-9))),
        "on": float(np.mean(acc["on"])),
        "tau": float(np.nanmedian(taus)) if taus.size and np.any(np.isfinite(taus)) else 0.0,
        "seconds": float(np.mean(acc["seconds"])), "method": acc["method"][0],
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=100, help="units per scenario (default 100)")
    ap.add_argument("--seed", type=int, default=2000, help="first unit's seed")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS),
                    help=f"comma-separated, from {', '.join(SCENARIOS)}")
    args = ap.parse_args(argv)
    keys = [k for k in args.scenarios.split(",") if k]
    bad = [k for k in keys if k not in SCENARIOS]
    if bad:
        ap.error(f"unknown scenario(s) {', '.join(bad)}")
    print(f"Model-error benchmark: {args.units} units per scenario, seeds {args.seed}…")
    head = (f"{'scenario':<12} {'method':<7} {'τ on':>5} {'τ mg':>6} {'coef 95%':>8} "
            f"{'valid 95%':>9} {'χ²(3)':>6} {'obs/exp':>7} {'held-out mg':>11} "
            f"{'unweighted':>10} {'ratio':>6} {'mid':>6} "
            f"{'≤ unw.':>6} {'s/fit':>6}")
    print(head)
    for k in keys:
        r = run(k, args.units, args.seed)
        print(f"{k:<12} {r['method']:<7} {r['on']:>5.0%} {r['tau']:>6.3g} {r['coef']:>8.1%} "
              f"{r['validate']:>9.1%} {r['validate_chi2']:>6.1%} "
              f"{r['rms_ours'] / r['rms_expected']:>7.3f} "
              f"{r['rms_ours']:>11.4g} {r['rms_unweighted']:>10.4g} "
              f"{r['rms_ours'] / r['rms_unweighted']:>6.4f} "
              f"{r['rms_midline'] / r['rms_unweighted']:>6.4f} {r['better_units']:>6.0%} "
              f"{r['seconds']:>6.2f}", flush=True)
    print("coef 95 %: coverage of the 95 % intervals of the coefficients (C(T) at the groups "
          "for thermal fits); valid 95 %: of validate's expectation on held-out holds; "
          "χ²(3): the same against χ²₀.₉₅(3) whatever τ (the Gaussian quantile); "
          "held-out mg: RMS reference (rig) or norm (hand) residual on them, calibfit and an "
          "unweighted fit of the same windows, calibfit's about its expected branch offset when it "
          "models hysteresis; ratio = calibfit / unweighted; mid: the same ratio for the "
          "coefficient file's mid-line alone (what a firmware applies; = ratio without "
          "hysteresis); ≤ unw.: units "
          "where calibfit is at least as accurate; obs/exp: held-out RMS over the RMS validate "
          "expects; τ mg: median extra scatter (larger of τ and τ_t) when on.")


if __name__ == "__main__":
    main()
