"""A plan written down as a recipe: the lab's procedure and its simulated version.

The recipe's ``[procedure]`` section is the procedure for the lab (the pose
table with reference vectors and hold times, the plateaus, the predicted
standard deviations); ``[synth.planned]`` is the same procedure as a
``data_synth`` scenario, so ``calibfit run PLAN.toml`` simulates it, fits it
as ``calibfit fit`` would, and checks the fit against the truth. For a real
unit, delete ``[synth.planned]`` and point ``[inputs]`` at the recordings.
"""

from __future__ import annotations

import json
import shlex

from calibfit.app.plan import Plan
from calibfit.core.gravity import MG
from calibfit.core.options.planning import PlanOptions
from calibfit.core.options.table import argv_of, leaves

__all__ = ["plan_recipe"]


def _num(x: float) -> str:
    return repr(float(round(x, 9)))


def _vec(v) -> str:
    return "[" + ", ".join(_num(x) for x in v) + "]"


def _argv(o: PlanOptions) -> str:
    values = {leaf.path: getattr(o, leaf.path) for leaf in leaves(PlanOptions)
              if getattr(o, leaf.path) != leaf.default}
    if "rig" in values:
        values["rig"] = str(values["rig"])
    return shlex.join(["calibfit", "plan", *argv_of(PlanOptions, values)])


def plan_recipe(p: Plan, *, name: str = "planned", data: str | None = None,
                out: str | None = None, seed: int = 1, unit_seed: int = 1) -> str:
    """The TOML text of the recipe for plan ``p`` (docs/planning.md, "The recipe").

    Parameters
    ----------
    p : Plan
    name : str
        The recipe's ``name``.
    data, out : str, optional
        The simulated recording file and the coefficient file, relative to the
        recipe (default ``data/NAME/planned.h5`` and ``out/NAME/unit.json``).
    seed, unit_seed : int
        Seeds of the simulated version.
    """
    o, e = p.options, p.experiment
    data = data or f"data/{name}/planned.h5"
    out = out or f"out/{name}/unit.json"
    thermal = bool(e.plateaus_c)
    white = float(p.noise.white.mean())
    lines = [
        f"# {name}.toml — a procedure planned by calibfit plan (docs/planning.md).",
        "#",
        f"# Rig: {o.rig}; orientation {'known (reference rows)' if e.known else 'unknown'}.",
        f"# {len(e.directions)} poses, holds {min(p.holds_s):.3g}–{max(p.holds_s):.3g} s "
        f"(the fit trims {o.trim_s:g} s at each end), moves {o.move_s:g} s.",
    ]
    if thermal:
        lines.append(f"# Plateaus {', '.join(f'{t:g}' for t in e.plateaus_c)} °C, "
                     f"dwell {o.settle_s:g} s each, chamber {o.chamber_rate_c_per_min:g} °C/min; "
                     "the same tumble at every plateau.")
    lines += [
        f"# Whole procedure: {p.chamber_s / 60:.1f} min.",
        "# Assumes white noise N = " + ", ".join(f"{w:.4g}" for w in p.noise.white)
        + " raw·√s, bias instability B = " + ", ".join(f"{b:.3g}" for b in p.noise.flicker)
        + " raw, a random walk K = " + ", ".join(f"{k:.3g}" for k in p.noise.random_walk)
        + " raw/√s,",
        "# the linear model, and a cubic in ΔT.",
        "# The [synth.planned] table simulates exactly this procedure; for a real unit delete",
        "# it and point [inputs] at your recordings.",
        f'name = "{name}"',
        f'description = "planned: {len(e.directions)} poses'
        + (f", {len(e.plateaus_c)} plateaus" if thermal else "") + '"',
        "recipe_version = 1",
        "",
        "[procedure]",
        f'orientation = "{"known" if e.known else "unknown"}"',
        f'rig = "{o.rig}"',
        "poses = [",
        *[f"  {_vec(d)}," for d in e.directions],
        "]",
        "hold_s = " + _vec(p.holds_s),
        f"move_s = {_num(o.move_s)}",
        f"trim_s = {_num(o.trim_s)}",
    ]
    if thermal:
        lines += [f"plateaus_c = {_vec(e.plateaus_c)}", f"settle_s = {_num(o.settle_s)}",
                  f"chamber_rate_c_per_min = {_num(o.chamber_rate_c_per_min)}"]
    lines += [f"chamber_s = {_num(p.chamber_s)}",
              f"planned_with = {json.dumps(_argv(o), ensure_ascii=False)}",
              "", "[procedure.predicted_std]   # raw units (S, B) or as is (M), as the fit reports",
              *[f'"{k}" = {v:.6g}' for k, v in p.prediction.by_name().items()], ""]
    scenario = ("thermal-plateaus" if thermal else "rig26") if e.known else "hand18"
    noise_mg = white * 2**0.5 / (float(o.scale) * MG)  # N = n·|S|/√2 with n in m/s²/√Hz
    walk_mg = float(p.noise.random_walk.mean()) / (float(o.scale) * MG)
    flicker_mg = float(p.noise.flicker.mean()) / (float(o.scale) * MG)
    lines += [
        "[synth.planned]            # the same procedure, simulated (a VN-100-class unit)",
        f'scenario = "{scenario}"',
        f'output = "{data}"',
        f"seed = {seed}",
        f"unit_seed = {unit_seed}",
        "directions = [",
        *[f"  {_vec(d)}," for d in e.directions],
        "]",
        "holds_s = " + _vec(p.holds_s),
        f"transition_s = {_num(max(o.move_s, 0.5))}",
        f"noise_density_mg = {noise_mg:.6g}",
        f"bias_rw_mg = {walk_mg:.6g}",
        f"bias_instability_mg = {flicker_mg:.6g}",
        "quantize = false",
        f"g_local = {_num(o.g_local)}",
    ]
    if thermal:
        lines += [f"temperatures = {_vec(e.plateaus_c)}", f"soak_s = {_num(o.settle_s)}",
                  f"chamber_rate_c_per_min = {_num(o.chamber_rate_c_per_min)}"]
    else:
        lines.append("temperature_c = 25.0")
    if not e.known:
        lines.append(f"placement_deg = {_num(o.rig.placement_deg)}")
    check = data.rsplit("/", 1)[0] + "/check.h5" if "/" in data else "check.h5"
    lines += [
        "",
        "[synth.check]              # a held-out tumble of the same unit, between the plateaus",
        f'scenario = "{"rig18" if e.known else "hand18"}"',
        f'output = "{check}"',
        f"seed = {seed + 1}",
        f"unit_seed = {unit_seed}",
        f"noise_density_mg = {noise_mg:.6g}",
        "quantize = false",
        f"g_local = {_num(o.g_local)}",
        f"temperature_c = {_num(35.0 if thermal else 25.0)}",
    ]
    lines += [
        "", "[inputs]", f'fit = ["{data}"]', f'heldout = ["{check}"]', "",
        "[windows]", f"trim_s = {_num(o.trim_s)}", "",
        "[model]", f'orientation = "{"known" if e.known else "unknown"}"',
        f"thermal = {'true' if thermal else 'false'}",
    ]
    if thermal:
        lines += ['grouping = "plateaus"', "order = 3"]
    lines += ["", "[mcmc]", "enabled = false            # Laplace: the bound the plan predicts",
              "", "[acceptance]", "max_norm_mg = 1.0", "max_reference_mg = 2.0",
              "", "[outputs]", f'coefficients = "{out}"', ""]
    return "\n".join(lines)
