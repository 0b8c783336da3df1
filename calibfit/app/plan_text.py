"""The plan as text for a terminal: the pose table, the prediction, the alternatives."""

from __future__ import annotations

from calibfit.app.plan import Plan
from calibfit.core import model
from calibfit.fit.experiment import TARGET_UNITS, to_target_units

__all__ = ["plan_text"]


def _minutes(s: float) -> str:
    return f"{s / 60:.1f} min" if s < 3 * 3600 else f"{s / 3600:.2f} h"


def plan_text(p: Plan) -> str:
    """A few dozen lines: what to do, how well it will determine each coefficient, and why."""
    o, e = p.options, p.experiment
    scale = float(o.scale)  # type: ignore[arg-type]
    crit = "meets the targets in the least time" if p.criterion == "targets" else \
        "D-optimal for the time budget"
    out = [f"plan: {len(e.directions)} poses on rig {o.rig} "
           f"({'known' if e.known else 'unknown'} orientation), {crit}"]
    out.append(f"  {'pose':>4}  {'reference (g)':>26}  {'hold s':>8}")
    for i, (d, h) in enumerate(zip(e.directions, p.holds_s, strict=True)):
        out.append(f"  {i:>4}  [{d[0]:+.4f}, {d[1]:+.4f}, {d[2]:+.4f}]  {h:>8.2f}")
    if e.plateaus_c:
        out.append("plateaus °C: " + ", ".join(f"{t:g}" for t in e.plateaus_c)
                   + f" (the same tumble at each; dwell {o.settle_s:g} s)")
    out.append(f"time: holds {sum(p.holds_s) * max(len(e.plateaus_c), 1):.0f} s, whole "
               f"procedure {_minutes(p.chamber_s)} (moves {o.move_s:g} s each)")
    std = p.prediction.by_name()
    out.append("predicted std (Cramér–Rao bound of this procedure):")
    for fam in "MSB":
        names = [n for n in model.COEFF_NAMES if n[0] == fam]
        unit = TARGET_UNITS[fam]
        row = "  ".join(f"{n} {to_target_units(n, std[n + '.0'], scale):.3g}" for n in names)
        out.append(f"  C0  [{unit}]  {row}")
        if e.plateaus_c:
            worst = max(to_target_units(n, p.prediction.curve_max[n], scale) for n in names)
            out.append(f"  C(T) worst over {min(e.plateaus_c):g}…{max(e.plateaus_c):g} °C "
                       f"[{unit}]  {worst:.3g}")
    if o.targets:
        out.append("targets: " + "  ".join(f"{f}={v:g}{TARGET_UNITS[f]}" for f, v in o.targets))
    if p.alternatives:
        same = "the same accuracy" if o.targets else "the same time"
        out.append(f"standard procedures at {same} (a ramp: the slowest rate the chamber "
                   "allows or the targets need):")
        for a in p.alternatives:
            extra = (f", worst std/target {a.worst:.2f}" if o.targets
                     else f", worst std ×{a.worst:.2f} of the plan's")
            out.append(f"  {a.name}: {a.poses} poses, holds {a.hold_s:.3g} s, "
                       f"{_minutes(a.chamber_s)} ({a.chamber_s / p.chamber_s:.2f}× the plan's)"
                       + extra)
    out += [f"note: {n}" for n in p.notes]
    return "\n".join(out)
