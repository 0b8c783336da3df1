"""``calibfit plan``: from the noise, the targets and the rig to a procedure.

:func:`make_plan` chooses the poses (directions and hold shares,
:func:`calibfit.fit.optimal.design_poses`), the plateaus of a thermal plan
(:func:`calibfit.fit.optimal.optimal_plateaus`), and the hold times: long
enough to meet the targets (or to fill the time budget), each no longer than
the noise's bias-instability averaging time (more poses instead), no
shorter than the shortest hold. The prediction is the Cramér–Rao bound of
the resulting procedure (:func:`calibfit.fit.experiment.predict`), and the
same targets are priced for the standard procedures (six faces, 26 poses,
7 uniform plateaus) and for a chamber ramp.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.errors import CalibfitError
from calibfit.core.options.planning import PlanOptions
from calibfit.fit import optimal as opt
from calibfit.fit.experiment import (
    Experiment,
    NoiseModel,
    Prediction,
    predict,
    thermal_gain,
    to_target_units,
)
from calibfit.io.noise_file import AxisFigures, read_noise_file
from data_synth.schedules import schedule

__all__ = ["Alternative", "Plan", "make_plan", "noise_model", "plan_json"]

_F = NDArray[np.float64]
#: Budget for holds when neither a target nor --total-s is given, s.
DEFAULT_TOTAL_S = 600.0
_MAX_ROUNDS = 6


@dataclass(frozen=True)
class Alternative:
    """Another procedure priced the same way, for comparison.

    Attributes
    ----------
    name : str
    poses : int
    plateaus_c : tuple of float
    hold_s : float
        Each pose's hold (equal holds).
    chamber_s : float
        The whole procedure's time, s.
    worst : float
        Largest predicted std over target (targets) or over the plan's std.
    directions : ndarray, shape (P, 3)
        Its pose table (the schedule, repeated for revisits).
    """

    name: str
    poses: int
    plateaus_c: tuple[float, ...]
    hold_s: float
    chamber_s: float
    worst: float
    directions: _F


@dataclass(frozen=True)
class Plan:
    """A planned procedure with its predicted uncertainty.

    Attributes
    ----------
    options : PlanOptions
    noise : NoiseModel
    experiment : Experiment
    holds_s : ndarray, shape (P,)
        What the lab holds each pose (the averaging time plus the trim).
    prediction : Prediction
    chamber_s : float
        Total time: holds, moves, plateau dwells and ramps between plateaus.
    criterion : str
        ``'d'`` or ``'targets'``.
    alternatives : tuple of Alternative
        Standard procedures meeting the same targets (same accuracy) or in the
        same time, and a ramp for a thermal plan.
    notes : tuple of str
        What the plan had to decide or could not meet.
    """

    options: PlanOptions
    noise: NoiseModel
    experiment: Experiment
    holds_s: _F
    prediction: Prediction
    chamber_s: float
    criterion: str
    alternatives: tuple[Alternative, ...]
    notes: tuple[str, ...]


def noise_model(o: PlanOptions) -> NoiseModel:
    """The noise the plan assumes: the noise file's figures, overridden by the options."""
    white: tuple[float, ...] | None = None
    walk: list[float] = [0.0] * 3
    flicker: list[float] = [0.0] * 3
    floor: float | None = None
    if o.noise is not None:
        axes = _noise_axes(o.noise, o.noise_recording)
        if all(a.white_raw_sqrt_s is not None for a in axes):
            white = tuple(float(a.white_raw_sqrt_s) for a in axes)  # type: ignore[arg-type]
        walk = [a.random_walk_raw_per_sqrt_s or 0.0 for a in axes]
        flicker = [a.bias_instability_raw or 0.0 for a in axes]
        # where more averaging stops helping: the noise command's optimal τ, else the
        # bias-instability minimum's
        taus = [a.optimal_tau_s if a.optimal_tau_s is not None else a.bias_instability_tau_s
                for a in axes]
        floor = min((t for t in taus if t is not None), default=None)
    if o.white_raw_sqrt_s is not None:
        white = o.white_raw_sqrt_s
    if white is None:
        raise CalibfitError("give the noise: --noise NOISE.json (with a resolved white noise "
                            "on every axis) or --white-raw-sqrt-s N", field="--noise")
    if o.random_walk is not None:
        walk = [o.random_walk] * 3
    if o.bias_instability is not None:
        flicker = [o.bias_instability] * 3
    return NoiseModel(np.broadcast_to(np.asarray(white, float), (3,)).copy(), np.asarray(walk),
                      floor, np.asarray(flicker))


def _noise_axes(path: str, recording: str | None) -> list[AxisFigures]:
    """The x, y, z figures of one recording of a noise file (named, or the only one)."""
    nf = read_noise_file(path)
    if recording is None:
        if len(nf.recordings) > 1:
            raise CalibfitError(f"the noise file holds {len(nf.recordings)} recordings "
                                f"({', '.join(sorted(nf.recordings))}); name one with "
                                "--noise-recording", file=path, field="recordings")
        recording = next(iter(nf.recordings))
    if recording not in nf.recordings:
        raise CalibfitError(f"no recording {recording!r} (known: "
                            f"{', '.join(sorted(nf.recordings))})", file=path, field="recordings")
    rec = nf.recordings[recording]
    if rec.sensor != "accelerometer":
        raise CalibfitError(f"recording {recording!r} is a {rec.sensor}; calibfit plan plans "
                            "accelerometer tumbles", file=path, field=f"recordings.{recording}")
    return [rec.axes[a] for a in "xyz"]


def _bounds(o: PlanOptions) -> tuple[float, float, float, float]:
    r = o.rig
    az, el = np.deg2rad(r.az_deg), np.deg2rad(r.el_deg)
    return float(az[0]), float(az[1]), float(el[0]), float(el[1])


def _criterion(o: PlanOptions, noise: NoiseModel) -> opt.Criterion:
    kind = "targets" if o.targets else "d"
    tg = opt.families_targets(dict(o.targets), o.scale or 1.0, o.g_local)
    return opt.Criterion(kind, o.rig.known, noise.white, float(o.scale or 1.0), o.g_local, tg)


def _worst(pred: Prediction, o: PlanOptions) -> float:
    """Largest predicted std over its family's target (C(T) over the range if thermal)."""
    tg = dict(o.targets)
    worst = 0.0
    for i, name in enumerate(model.COEFF_NAMES):
        if name[0] not in tg:
            continue
        std = pred.curve_max[name] if pred.curve_max else pred.std[i * (4 if pred.curve_max
                                                                         else 1)]
        worst = max(worst, to_target_units(name, std, float(o.scale)) / tg[name[0]])
    return worst


def max_hold(o: PlanOptions, noise: NoiseModel) -> float | None:
    """The longest useful hold, s: ``--max-hold-s``, else the noise floor's τ plus the trim."""
    if o.max_hold_s is not None:
        return o.max_hold_s
    if noise.floor_tau_s is None:
        return None
    return max(noise.floor_tau_s + 2 * o.trim_s, o.min_hold_s)


def _tumble_s(holds: _F, o: PlanOptions) -> float:
    return float(np.sum(holds) + len(holds) * o.move_s)


def chamber_time(holds: _F, plateaus: tuple[float, ...], o: PlanOptions) -> float:
    """Seconds of the whole procedure: tumbles, dwells and ramps between plateaus."""
    if not plateaus:
        return _tumble_s(holds, o)
    ramps = sum(abs(b - a) for a, b in itertools.pairwise(plateaus))
    tumbles = len(plateaus) * (o.settle_s + _tumble_s(holds, o))
    return tumbles + ramps / o.chamber_rate_c_per_min * 60


def _plateaus(o: PlanOptions, rng: np.random.Generator) -> tuple[float, ...]:
    if o.temperature_range_c is None:
        return ()
    lo, hi = o.temperature_range_c
    if o.placement == "uniform":
        return opt.uniform_plateaus(o.plateaus, lo, hi)
    if o.placement == "chebyshev":
        return opt.chebyshev_plateaus(o.plateaus, lo, hi)
    return opt.optimal_plateaus(o.plateaus, lo, hi, rng, starts=o.starts)


def _gain(plateaus: tuple[float, ...]) -> float:
    if not plateaus:
        return 1.0
    return float(thermal_gain(plateaus, np.linspace(min(plateaus), max(plateaus), 251)).max())


def make_plan(o: PlanOptions) -> Plan:
    """Plan the procedure ``o`` asks for.

    Raises
    ------
    CalibfitError
        No scale or noise, a bad noise file, or a design that cannot
        determine the coefficients.
    """
    if o.scale is None:
        raise CalibfitError("--scale K (nominal raw units per m/s²) is required", field="--scale")
    noise = noise_model(o)
    rng = np.random.default_rng(o.seed)
    crit = _criterion(o, noise)
    plateaus = _plateaus(o, rng)
    per_tumble = 1.0 / max(len(plateaus), 1)
    gain = _gain(plateaus)
    notes: list[str] = []
    h_avg_min = o.min_hold_s - 2 * o.trim_s
    h_max = max_hold(o, noise)
    if o.max_hold_s is None and h_max is not None:
        notes.append(f"holds capped at {h_max:.4g} s: the noise file's Allan deviation stops "
                     f"falling at {noise.floor_tau_s:.4g} s (the poses are visited again instead)")
    P = o.poses or (6 if crit.known else 12)
    allowed = opt.faces26() if o.rig.kind == "faces26" else None
    cap = np.inf if h_max is None else h_max - 2 * o.trim_s
    shape = opt.design_poses(crit, P, rng, starts=o.starts, bounds=_bounds(o), allowed=allowed)
    if not np.isfinite(shape.value):
        raise CalibfitError(f"no design of {P} poses on rig {o.rig} determines every "
                            "coefficient (widen the rig's ranges or add poses)", field="--rig")
    # The information is additive and the shape's optimum scale-free: a design visited r
    # times with 1/r of each hold is as good, so holds past the noise floor become visits.
    visits, inflate = 1, 1.0  # inflate: what flicker and walk add over the white-noise length
    for _ in range(4 * _MAX_ROUNDS):
        if o.targets:  # total averaging per tumble that meets every target
            t_avg = shape.value * gain * inflate
        else:
            t_avg = (o.total_s or DEFAULT_TOTAL_S) * per_tumble - 2 * o.trim_s * P * visits
            if t_avg < h_avg_min * P * visits:
                raise CalibfitError(f"--total-s {o.total_s or DEFAULT_TOTAL_S:g} s is too short "
                                    f"for {P * visits} poses of at least {o.min_hold_s:g} s",
                                    field="--total-s")
        avg = np.maximum(np.tile(t_avg * shape.shares / visits, visits), h_avg_min)
        if np.max(avg) > cap + 1e-9 and o.poses is None:
            visits = math.ceil(visits * np.max(avg) / cap)
            continue
        exp = Experiment(np.tile(shape.directions, (visits, 1)), avg, crit.known, plateaus)
        pred = _predict(exp, noise, o)
        worst = _worst(pred, o) if o.targets else 0.0
        if worst <= 1.0 + 1e-6:
            break
        inflate *= worst**2 * 1.001
    if np.any(noise.flicker > 0):
        notes.append("with bias instability the fit finds the bias of the day: B's prediction is "
                     "its scatter between windows; no averaging brings it nearer a long-run bias "
                     "than the bias instability itself")
    if np.max(exp.averaging_s) > cap + 1e-9:
        notes.append(f"holds up to {np.max(avg) + 2 * o.trim_s:.4g} s pass the noise floor's "
                     f"{h_max:.4g} s: allow more poses (leave out --poses) for this accuracy")
    if o.targets and _worst(pred, o) > 1.0 + 1e-6:
        notes.append(f"the targets are not met (worst std/target {_worst(pred, o):.3g}): the "
                     "bias instability and random walk do not average down")
    holds = exp.averaging_s + 2 * o.trim_s
    alts = _alternatives(o, noise, crit, exp, pred, plateaus, chamber_time(holds, plateaus, o))
    return Plan(o, noise, exp, holds, pred, chamber_time(holds, plateaus, o), crit.kind, alts,
                tuple(notes))


def _predict(exp: Experiment, noise: NoiseModel, o: PlanOptions) -> Prediction:
    try:
        return predict(exp, noise, float(o.scale), o.g_local)  # type: ignore[arg-type]
    except ValueError as e:
        raise CalibfitError(str(e), field="--rig") from None


def _alternatives(o: PlanOptions, noise: NoiseModel, crit: opt.Criterion, exp: Experiment,
                  pred: Prediction, plateaus: tuple[float, ...],
                  chamber: float) -> tuple[Alternative, ...]:
    """Standard procedures: equal holds meeting the same targets, or in the same time."""
    std_plateaus: tuple[tuple[str, tuple[float, ...]], ...] = (("", plateaus),)
    if plateaus:
        lo, hi = o.temperature_range_c  # type: ignore[misc]
        std_plateaus = (("7 uniform plateaus", opt.uniform_plateaus(7, lo, hi)),)
    out = []
    sets = [("six faces", "faces6"), ("26 poses", "faces26")] if crit.known else \
        [("18 poses (faces and edges)", "faces18"), ("26 poses", "faces26")]
    ref = _worst(pred, o) if o.targets else None
    for label, sched in sets:
        for plabel, temps in std_plateaus:
            dirs = schedule(sched)
            name = f"{label}, {plabel}" if plabel else label
            P = len(dirs)
            if o.targets:
                probe = Experiment(dirs, np.full(P, 60.0), crit.known, temps)
                try:
                    w = _worst(_predict(probe, noise, o), o)
                except CalibfitError:
                    continue
                avg = np.full(P, max(60.0 * w**2, o.min_hold_s - 2 * o.trim_s))
                h_max = max_hold(o, noise)
                if h_max is not None and avg[0] > h_max - 2 * o.trim_s:  # visit the poses again
                    reps = math.ceil(avg[0] / (h_max - 2 * o.trim_s))
                    dirs, avg = np.tile(dirs, (reps, 1)), np.tile(avg / reps, reps)
                    name += f", visited {reps}×"
                for _ in range(_MAX_ROUNDS):  # the same accuracy as the plan, or better
                    w2 = _worst(_predict(Experiment(dirs, avg, crit.known, temps), noise, o), o)
                    avg = np.maximum(avg * (w2 / max(ref, 1e-12)) ** 2,
                                     o.min_hold_s - 2 * o.trim_s)
                holds = avg + 2 * o.trim_s
                P = len(dirs)
                worst = _worst(_predict(Experiment(dirs, avg, crit.known, temps), noise, o), o)
            else:  # the same time as the plan
                per = (chamber - chamber_time(np.zeros(P), temps, o)) / max(len(temps), 1) / P
                if per <= 2 * o.trim_s:
                    continue
                holds = np.full(P, per)
                try:
                    alt = _predict(Experiment(dirs, holds - 2 * o.trim_s, crit.known, temps),
                                   noise, o)
                except CalibfitError:
                    continue
                worst = _ratio(alt, pred)
            out.append(Alternative(name, P, temps, float(holds[0]),
                                   chamber_time(holds, temps, o), float(worst), dirs))
    if plateaus:
        out.append(_ramp(o, noise, exp, pred))
    return tuple(out)


def _ratio(alt: Prediction, plan: Prediction) -> float:
    """Largest std ratio alternative/plan over the fitted terms (C(T) for thermal)."""
    if plan.curve_max:
        r = [alt.curve_max[n] / plan.curve_max[n] for n in plan.curve_max if plan.curve_max[n] > 0]
    else:
        r = [a / p for a, p in zip(alt.std, plan.std, strict=True) if p > 0]
    return float(max(r))


def _ramp(o: PlanOptions, noise: NoiseModel, exp: Experiment, pred: Prediction) -> Alternative:
    """The same tumble repeated back to back through one ramp over the range.

    The rate is the slowest that meets the targets (or the plan's accuracy),
    never faster than the chamber rate: each tumble sits at its mid
    temperature, the cubic's moment matrix is that of the tumbles'
    temperatures (the sensor's lag behind the chamber is not modelled).
    """
    lo, hi = o.temperature_range_c  # type: ignore[misc]
    tumble = _tumble_s(exp.averaging_s + 2 * o.trim_s, o)
    target = _worst(pred, o) if o.targets else 1.0
    rate = o.chamber_rate_c_per_min
    for _ in range(30):
        n = max(int((hi - lo) / rate * 60 // tumble), 4)
        temps = tuple(np.linspace(lo, hi, n + 1)[:-1] + (hi - lo) / n / 2)
        alt = predict(Experiment(exp.directions, exp.averaging_s, exp.known, temps), noise,
                      float(o.scale), o.g_local)  # type: ignore[arg-type]
        worst = _worst(alt, o) if o.targets else _ratio(alt, pred)
        faster = min(rate * (target / worst) ** 2, o.chamber_rate_c_per_min)
        if abs(faster / rate - 1) < 0.02 or (n == 4 and worst < target):
            break
        rate = faster
    return Alternative(f"ramp at {rate:.3g} °C/min, the plan's tumble repeated",
                       len(exp.averaging_s), temps, float(exp.averaging_s[0] + 2 * o.trim_s),
                       o.settle_s + (hi - lo) / rate * 60, float(worst), exp.directions)


def plan_json(p: Plan) -> dict[str, object]:
    """The ``calibfit plan --json`` object (docs/planning.md)."""
    o, e = p.options, p.experiment
    doc: dict[str, object] = {
        "schema": "calibfit-plan/1",
        "orientation": "known" if e.known else "unknown",
        "rig": str(o.rig),
        "criterion": {"d": "D-optimal", "targets": "targets"}[p.criterion],
        "poses": [{"reference": [round(float(v), 6) + 0.0 for v in d], "hold_s": round(float(h), 3)}
                  for d, h in zip(e.directions, p.holds_s, strict=True)],
        "hold_total_s": float(np.sum(p.holds_s)) * max(len(e.plateaus_c), 1),
        "chamber_s": p.chamber_s,
        "predicted_std": p.prediction.by_name(),
        "predicted_std_target_units": {
            n: to_target_units(n, s, float(o.scale)) for n, s in p.prediction.by_name().items()},
        "noise": {"white_raw_sqrt_s": p.noise.white.tolist(),
                  "bias_instability_raw": p.noise.flicker.tolist(),
                  "random_walk_raw_per_sqrt_s": p.noise.random_walk.tolist(),
                  "floor_tau_s": p.noise.floor_tau_s},
        "targets": dict(o.targets),
        "alternatives": [
            {"name": a.name, "poses": a.poses, "plateaus_c": list(a.plateaus_c),
             "hold_s": a.hold_s, "chamber_s": a.chamber_s,
             ("worst_over_target" if o.targets else "worst_std_over_plan"): a.worst}
            for a in p.alternatives],
        "notes": list(p.notes),
    }
    if e.plateaus_c:
        doc["plateaus_c"] = list(e.plateaus_c)
        doc["settle_s"] = o.settle_s
        doc["predicted_curve_max_std"] = p.prediction.curve_max
    return doc
