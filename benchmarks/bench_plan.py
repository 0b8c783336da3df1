"""Predictions that hold: ``calibfit plan`` against Monte Carlo of exactly the planned procedure.

For each plan below, ``calibfit.app.plan.make_plan`` plans the procedure and
``calibfit.app.plan_recipe.plan_recipe`` writes it as a recipe; the
recipe's ``[synth.planned]`` table (the planned pose table, holds, moves,
plateaus and noise) is simulated for many units (``unit_seed`` = ``seed`` =
the unit's number), and each unit is fitted as the recipe's fit step fits it
(``calibfit.app.pipeline.fit_recordings`` with the recipe's ``FitOptions``:
Laplace uncertainty, as ``calibfit fit --no-mcmc``).

Printed per coefficient: the plan's predicted std, the Monte Carlo RMSE of
the fitted value about the truth, their ratio (target: within 10 %), and the
median std the fit itself reported. With ``n`` units an RMSE is itself
uncertain by about ``1/√(2n)`` (7 % at 100 units), so a few of 12 ratios
outside ±10 % is expected; the pooled ratio per family (3 axes) is tighter.

Then the standard procedures (six faces and 26 poses on a rig, 18 and 26
poses by hand, equal holds; 7 uniform plateaus for the thermal plan), with
the equal holds that give the plan's accuracy, are simulated in the same way:
their measured worst RMSE over target beside the plan's, and their time over
the plan's (the same accuracy in how much more time). The ramp alternative
of a thermal plan is predicted only.

Plans (VN-100-class unit: 0.14 mg/√Hz, 2048 counts/g):

- ``rig``: any orientation, constant temperature, targets S=20ppm B=0.05mg M=0.1mrad;
- ``rig-walk``: faces26 rig, white noise and a bias random walk (5e-4 mg/√s), the same targets;
- ``hand``: hand placement (3° RMS), unknown orientation, moves 5 s, the same targets;
- ``thermal``: faces26 rig, −40…85 °C, cubic in ΔT, the same targets over the range;
- ``flicker``: any orientation, white noise and bias instability (flicker, B = 0.04 mg,
  data_synth's ``bias_instability_mg``), holds capped at 30 s (so the poses are visited
  again), targets S=10ppm B=0.02mg M=0.05mrad.

Usage::

    python benchmarks/bench_plan.py [--units 100] [--plans rig,hand] [--no-standard] [--quick]
"""

from __future__ import annotations

import argparse
import time
import tomllib
import warnings

import numpy as np

import data_synth as ds
from calibfit.app.plan import Plan, make_plan
from calibfit.app.plan_recipe import plan_recipe
from calibfit.app.recipe import parse_recipe
from calibfit.app.recipe import plan as recipe_steps
from calibfit.core import model
from calibfit.core.gravity import MG
from calibfit.core.options.planning import PlanOptions, parse_rig
from calibfit.fit.experiment import Experiment, predict, to_target_units

SCALE = 2048 / 9.80665  # counts per m/s²
NOISE_MG = 0.14  # mg/√Hz
WHITE = NOISE_MG * MG * SCALE / np.sqrt(2)  # N, raw·√s
WALK_MG = 5e-4  # mg/√s
FLICKER_MG = 0.04  # bias instability B, mg (VN-100 class: < 0.04 mg)
TARGETS = (("S", 20.0), ("B", 0.05), ("M", 0.1))
PLANS = {
    "rig": dict(rig=parse_rig("any"), targets=TARGETS),
    "rig-walk": dict(rig=parse_rig("faces26"), targets=TARGETS,
                     random_walk=WALK_MG * MG * SCALE),
    "hand": dict(rig=parse_rig("hand:3"), targets=TARGETS, move_s=5.0),
    "thermal": dict(rig=parse_rig("faces26"), targets=TARGETS, temperature_range_c=(-40.0, 85.0)),
    "flicker": dict(rig=parse_rig("any"), targets=(("S", 10.0), ("B", 0.02), ("M", 0.05)),
                    bias_instability=FLICKER_MG * MG * SCALE, max_hold_s=30.0),
}


def _procedure(text: str) -> tuple[str, dict, object]:
    """The recipe's scenario, its data_synth options and its fit step's FitOptions."""
    doc = tomllib.loads(text)
    synth = dict(doc["synth"]["planned"])
    scenario = synth.pop("scenario")
    for k in ("output", "seed", "unit_seed"):
        synth.pop(k)
    steps = recipe_steps(parse_recipe(text, base_dir="/tmp"), synth=False)
    (fit,) = (s for s in steps if s.verb == "fit")
    return scenario, synth, fit.spec


def monte_carlo(text: str, units: int, first: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Errors (units, 12, 4) of the fitted terms about the truth, and the reported std."""
    scenario, synth, fit_options = _procedure(text)
    from calibfit.app.pipeline import fit_recordings

    errs, stds = [], []
    for u in range(first, first + units):
        scen = ds.make_scenario(scenario, seed=u + 1, unit_seed=u + 1, **synth)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cal = fit_recordings(scen.recordings, fit_options)
        errs.append(cal.terms - scen.truth.terms)
        stds.append(cal.std)
    return np.array(errs), np.array(stds)


def _family_rows(plan: Plan, errs: np.ndarray, stds: np.ndarray) -> list[str]:
    pred = plan.prediction.by_name()
    k_max = 4 if plan.experiment.plateaus_c else 1
    rows, ratios = [], {}
    for i, name in enumerate(model.COEFF_NAMES):
        for k in range(k_max):
            p = pred[f"{name}.{k}"]
            if p == 0:
                continue
            rmse = float(np.sqrt(np.mean(errs[:, i, k] ** 2)))
            ratios.setdefault((name[0], k), []).append((rmse / p) ** 2)
            if k == 0:
                rows.append(f"  {name}.0  predicted {p:.4g}  RMSE {rmse:.4g}  ratio "
                            f"{rmse / p:.3f}  fit's median std {np.median(stds[:, i, k]):.4g}")
    rows.append("  pooled per family (RMSE/predicted over the axes):")
    for (fam, k), r in sorted(ratios.items()):
        rows.append(f"    {fam}.{k}: {np.sqrt(np.mean(r)):.3f} over {len(r)} terms")
    return rows


def _worst_measured(errs: np.ndarray, plan: Plan, plateaus: tuple[float, ...]) -> float:
    """Largest RMSE over target, pooled over a family's axes (C(T) over the range if thermal)."""
    return _worst(lambda i: errs[:, i, :], plan, plateaus)


def _worst_predicted(plan: Plan) -> float:
    """The same figure from the plan's covariance."""
    cov, names = plan.prediction.covariance, plan.prediction.names
    k = 4 if plan.experiment.plateaus_c else 1

    def curve_cov(i: int) -> np.ndarray:
        j = names.index(f"{model.COEFF_NAMES[i]}.0")
        c = np.zeros((4, 4))
        c[:k, :k] = cov[j:j + k, j:j + k]
        return c

    return _worst(curve_cov, plan, plan.experiment.plateaus_c, predicted=True)


def _worst(get, plan: Plan, plateaus: tuple[float, ...], predicted: bool = False) -> float:
    tg = dict(plan.options.targets)
    temps = np.linspace(min(plateaus), max(plateaus), 26) if plateaus else np.array([25.0])
    t = np.vander(temps - model.REFERENCE_TEMPERATURE_C, 4, increasing=True)
    pooled: dict[str, list[float]] = {}
    for i, name in enumerate(model.COEFF_NAMES):
        if name[0] not in tg:
            continue
        x = get(i)
        if np.all(x == 0):
            continue
        var = np.einsum("ti,ij,tj->t", t, x, t) if predicted else np.mean((x @ t.T) ** 2, axis=0)
        rmse = float(np.sqrt(var.max()))
        pooled.setdefault(name[0], []).append((to_target_units(name, rmse, SCALE)
                                               / tg[name[0]]) ** 2)
    return max(float(np.sqrt(np.mean(v))) for v in pooled.values())


def _as_plan(plan: Plan, alt) -> Plan:
    """A standard procedure (an alternative of the plan, equal holds) as a Plan to simulate."""
    o = plan.options
    holds = np.full(alt.poses, alt.hold_s)
    exp = Experiment(alt.directions, holds - 2 * o.trim_s, plan.experiment.known,
                     alt.plateaus_c)
    pred = predict(exp, plan.noise, SCALE, o.g_local)
    return Plan(o, plan.noise, exp, holds, pred, alt.chamber_s, plan.criterion, (), ())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=100, help="units per plan (default 100)")
    ap.add_argument("--plans", default=",".join(PLANS), help="comma-separated plan names")
    ap.add_argument("--no-standard", action="store_true", help="skip the standard procedures")
    ap.add_argument("--quick", action="store_true", help="smoke run: 5 units per plan")
    args = ap.parse_args(argv)
    if args.quick:
        args.units = 5
    print(f"white noise N = {WHITE:.4f} counts·√s ({NOISE_MG} mg/√Hz), scale {SCALE:.2f} "
          f"counts/(m/s²); {args.units} units per plan")
    for name in args.plans.split(","):
        t0 = time.perf_counter()
        o = PlanOptions(white_raw_sqrt_s=(WHITE,), scale=SCALE, starts=4, **PLANS[name])
        plan = make_plan(o)
        text = plan_recipe(plan)
        errs, stds = monte_carlo(text, args.units)
        e = plan.experiment
        print(f"\n== {name}: {len(e.directions)} poses, holds {plan.holds_s.min():.3g}–"
              f"{plan.holds_s.max():.3g} s" + (f", plateaus {list(e.plateaus_c)} °C"
                                              if e.plateaus_c else "")
              + f", whole procedure {plan.chamber_s / 60:.1f} min "
              f"({time.perf_counter() - t0:.0f} s to plan and simulate)")
        print("\n".join(_family_rows(plan, errs, stds)))
        worst = _worst_measured(errs, plan, e.plateaus_c)
        print(f"  worst RMSE over target, pooled per family: {worst:.3f} measured, "
              f"{_worst_predicted(plan):.3f} predicted (≤ 1 meets every target)")
        if args.no_standard:
            continue
        for alt in plan.alternatives:
            if alt.name.startswith("ramp"):
                print(f"  predicted: {alt.name}, {alt.chamber_s / 60:.1f} min (not simulated)")
                continue
            std_plan = _as_plan(plan, alt)
            s_errs, _ = monte_carlo(plan_recipe(std_plan), args.units)
            s_worst = _worst_measured(s_errs, std_plan, alt.plateaus_c)
            print(f"  standard: {alt.name}, holds {alt.hold_s:.3g} s, {alt.chamber_s / 60:.1f} "
                  f"min ({alt.chamber_s / plan.chamber_s:.2f}× the plan's time) for the same "
                  f"accuracy: worst RMSE over target {s_worst:.3f} measured, "
                  f"{_worst_predicted(std_plan):.3f} predicted")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
