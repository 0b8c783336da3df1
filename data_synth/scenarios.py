"""Named scenarios: a unit, a procedure, its recordings and the truth.

Two seeds: ``unit_seed`` draws the unit (its true coefficients and noise
factors) and ``seed`` the procedure (site gravity, room temperature, pose
placement, moves, shaking, bumps) and the noise. A held-out recording of the
same unit is the same ``unit_seed`` with another ``seed``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit import __version__ as calibfit_version
from calibfit.core.calibration import Calibration
from calibfit.core.gravity import STANDARD_GRAVITY, normal_gravity
from calibfit.core.recording import Recording
from data_synth import navigation as nav
from data_synth.options import resolve_options
from data_synth.schedules import pose_table, rotate, schedule, tilt
from data_synth.sensor import RawRenderer, noise_terms_raw, white_sigma_raw
from data_synth.thermal import ChamberProfile
from data_synth.timeline import TimelineBuilder
from data_synth.truth import MG, draw_noise_factors, draw_truth, nominal_scale

__all__ = ["SCENARIOS", "Scenario", "make_scenario"]

# independent random streams of one seed
_SITE, _PROC, _NOISE, _TEMP = 1, 2, 3, 4
_JITTER, _HYSTERESIS = 5, 6
_UNIT = 7919


@dataclass(frozen=True)
class Scenario:
    """A simulated experiment: recordings of one unit with its true coefficients.

    Attributes
    ----------
    name : str
    recordings : tuple of Recording
    truth : Calibration
        ``uncertainty_method='truth'``; frame ``sensor-x-xy`` for hand placement.
    sigma_raw : ndarray, shape (3,)
        True per-sample white noise in raw units per axis, quantization
        included (``√(σ_white² + lsb²/12)``).
    options : mapping
        Every option as used.
    seed, unit_seed : int
    extra : mapping
        Per recording, datasets beyond the contract: ``specific_force`` (true,
        platform frame, m/s²), ``true_temperature`` (°C, without read-out
        noise), ``chamber_temperature``, and for navigation ``true_position``
        and ``true_velocity`` (NED, m and m/s).
    """

    name: str
    recordings: tuple[Recording, ...]
    truth: Calibration
    sigma_raw: NDArray[np.float64]
    options: Mapping[str, Any]
    seed: int
    unit_seed: int
    extra: Mapping[str, Mapping[str, NDArray[np.float64]]] = field(default_factory=dict)

    def truth_at(self, temperature_c: float | None = None) -> NDArray[np.float64]:
        """The 12 true coefficient values at a temperature.

        Parameters
        ----------
        temperature_c : float, optional
            Default: the mean true sensor temperature of all recordings (the
            value a constant-term fit of this scenario estimates), or 25 °C.

        Returns
        -------
        ndarray, shape (12,)
        """
        if temperature_c is None:
            temps = [e["true_temperature"] for e in self.extra.values() if "true_temperature" in e]
            temperature_c = float(np.mean(np.concatenate(temps))) if temps else 25.0
        return self.truth.values_at(temperature_c)


@dataclass
class _Ctx:
    """What a builder needs: options, streams, the unit, gravity and the renderer."""

    name: str
    opts: dict[str, Any]
    seed: int
    unit_seed: int
    site: np.random.Generator
    proc: np.random.Generator
    noise: np.random.Generator
    temp_noise: np.random.Generator
    truth: Calibration
    g: float
    sigma_white: NDArray[np.float64]
    lsb: float | None
    full_scale: float | None
    noise_density: NDArray[np.float64]
    hold_count: int = 0
    recs: list[Recording] = field(default_factory=list)
    #: Streams of the model-error options, made only when asked (the others stay as they were).
    _jitter: np.random.Generator | None = None
    _branch: float = 0.0
    _last_extreme: float | None = None
    extra: dict[str, dict[str, NDArray[np.float64]]] = field(default_factory=dict)

    @property
    def rate(self) -> float:
        return float(self.opts["rate_hz"])

    def renderer(self) -> RawRenderer:
        return RawRenderer(self.truth, self.noise, self.rate, self.sigma_white,
                           float(self.opts["bias_rw_mg"]), self.lsb, self.full_scale,
                           float(self.opts["bias_instability_mg"]),
                           float(self.opts["bias_instability_tau_s"]))

    def builder(self, shake: float | None = None) -> TimelineBuilder:
        return TimelineBuilder(self.rate, self.g, self.proc, float(self.opts["transition_s"]),
                               float(self.opts["shake_ms2"] if shake is None else shake))

    def room_temperature(self) -> float | None:
        if not self.opts["record_temperature"]:
            return None
        t = self.opts["temperature_c"]
        return float(25.0 + self.site.uniform(-0.5, 0.5) if t is None else t)

    def directions(self) -> NDArray[np.float64]:
        if self.opts["directions"] is not None:
            return pose_table(self.opts["directions"])
        name, n = self.opts["schedule"], self.opts["poses"]
        if n is not None and name != "random":
            n = int(n)
            counts = {"faces6": 6, "faces18": 18, "faces26": 26}
            if counts.get(name) != n:
                name = {6: "faces6", 18: "faces18", 26: "faces26"}.get(n, "random")
        return schedule(name, n if name == "random" else None, self.proc)

    def holds(self, n: int) -> list[float]:
        """The hold of each of ``n`` poses, s: ``holds_s`` when given, else ``hold_s``."""
        given = self.opts["holds_s"]
        if given is None:
            return [float(self.opts["hold_s"])] * n
        holds = [float(h) for h in given]
        if len(holds) != n or not all(np.isfinite(h) and h > 0 for h in holds):
            raise ValueError(f"holds_s must be {n} positive numbers (one per pose), got {given!r}")
        return holds

    def tumble(self, b: TimelineBuilder, nominal: NDArray[np.float64],
               true: NDArray[np.float64], labelled: bool = True) -> None:
        """Add one hold per pose (nominal → label index), bumping the chosen one."""
        holds = self.holds(nominal.shape[0])
        for p in range(nominal.shape[0]):
            u, off = true[p], np.zeros(3)
            if self.opts["bumped_hold"] is not None and self.hold_count == int(
                self.opts["bumped_hold"]
            ):
                perp = np.cross(u, self.proc.normal(size=3))
                perp /= np.linalg.norm(perp)
                u = rotate(u, perp * np.deg2rad(float(self.opts["bump_deg"])))
                d = self.proc.normal(size=3)
                off = float(self.opts["bump_mg"]) * MG * d / np.linalg.norm(d)
            if float(self.opts["jitter_deg"]) > 0:  # a fresh small orientation error per hold
                if self._jitter is None:
                    self._jitter = np.random.default_rng([self.seed, _JITTER])
                u = tilt(u[None, :], float(self.opts["jitter_deg"]), self._jitter)[0]
            b.hold(u, holds[p], p if labelled else -1, off)
            self.hold_count += 1

    def hysteresis(self, temp: NDArray[np.float64]) -> NDArray[np.float64]:
        """Extra specific force of thermal hysteresis along the unit's direction, (n, 3).

        A play operator on the true sensor temperature: the branch is heating
        (+h/2) after the temperature rose ``hysteresis_width_c`` above its last
        minimum, cooling (−h/2) after it fell that far below its last maximum;
        it carries over between recordings, in the order they are made.
        """
        h = float(self.opts["hysteresis_mg"]) * MG / 2.0
        width = float(self.opts["hysteresis_width_c"])
        d = np.random.default_rng([self.unit_seed, _HYSTERESIS]).normal(size=3)
        d /= np.linalg.norm(d)
        out = np.empty(temp.shape[0])
        ext = float(temp[0]) if self._last_extreme is None else self._last_extreme
        br = self._branch or 1.0
        for i, t in enumerate(temp):
            if br > 0:
                ext = max(ext, float(t))
                if t < ext - width:
                    br, ext = -1.0, float(t)
            else:
                ext = min(ext, float(t))
                if t > ext + width:
                    br, ext = 1.0, float(t)
            out[i] = br
        self._branch, self._last_extreme = br, ext
        return h * out[:, None] * d[None, :]

    def add(self, name: str, t0: float, f: NDArray[np.float64], temp_true: Any,
            *, pose=None, reference=None, attitude=None, extra=None,
            thermal_dataset: bool = False) -> None:
        """Render raw for ``f`` and append the recording."""
        n = f.shape[0]
        time = t0 + np.arange(n) / self.rate
        sensed = f
        if float(self.opts["hysteresis_mg"]) > 0 and temp_true is not None:
            tt = np.broadcast_to(np.asarray(temp_true, dtype=float), (n,))
            sensed = f + self.hysteresis(tt)  # what the sensor reads; "specific_force" stays true
        raw, _ = self.renderer().render(sensed, 25.0 if temp_true is None else temp_true)
        attrs: dict[str, Any] = {"scenario": self.name, "seed": self.seed,
                                 "unit_seed": self.unit_seed, "generator": "data_synth"}
        temperature = None
        ex = dict(extra or {})
        ex["specific_force"] = f
        if temp_true is not None:
            tt = np.broadcast_to(np.asarray(temp_true, dtype=float), (n,)).copy()
            ex["true_temperature"] = tt
            if thermal_dataset:
                sd = float(self.opts["temperature_noise_c"])
                temperature = tt + (self.temp_noise.normal(0, sd, n) if sd > 0 else 0.0)
            else:
                attrs["temperature_c"] = float(tt[0])
                temperature = tt
        self.recs.append(Recording(
            name=name, sensor_id=self.truth.sensor_id, sample_rate_hz=self.rate,
            raw_units=self.truth.raw_units, time=time, raw=raw, temperature=temperature,
            pose=pose, reference=reference, b_d=self.truth.b_d, g_local=self.g,
            scale_sign=np.sign(self.truth.terms[6:9, 0]), attitude=attitude,
            full_scale=self.full_scale, attrs=attrs,
        ))
        self.extra[name] = ex


# ------------------------------------------------------------------ builders
def _build_tumble(ctx: _Ctx, *, hand: bool, labelled: bool = True, reference: bool = True) -> None:
    nominal = ctx.directions()
    if hand:
        true = tilt(nominal, float(ctx.opts["placement_deg"]), ctx.proc)
    else:
        rig = float(ctx.opts["rig_error_deg"])
        true = tilt(nominal, rig, ctx.proc) if rig > 0 else nominal
    b = ctx.builder()
    ctx.tumble(b, nominal, true, labelled)
    f, lab = b.build().specific_force()
    ctx.add("tumble", 0.0, f, ctx.room_temperature(), pose=lab if labelled else None,
            reference=nominal if reference else None)


def _rig_true(ctx: _Ctx, nominal: NDArray[np.float64]) -> NDArray[np.float64]:
    rig = float(ctx.opts["rig_error_deg"])
    return tilt(nominal, rig, ctx.proc) if rig > 0 else nominal


def _soak_s(ctx: _Ctx) -> float:
    s = ctx.opts["soak_s"]
    return 5.0 * float(ctx.opts["tau_s"]) if s is None else float(s)


def _temp_tag(t: float) -> str:
    return f"{'m' if t < 0 else 'p'}{abs(t):g}C".replace(".", "_")


def _build_plateaus(ctx: _Ctx) -> None:
    temps = [float(t) for t in ctx.opts["temperatures"]]
    rate = ctx.opts["chamber_rate_c_per_min"]
    soak, tau = _soak_s(ctx), float(ctx.opts["tau_s"])
    nominal = ctx.directions()
    plans, times, vals, t = [], [0.0], [temps[0]], 0.0
    for i, temp in enumerate(temps):
        leave = t
        if i > 0:
            t += 0.0 if rate is None else abs(temp - temps[i - 1]) / float(rate) * 60.0
            times.append(t)
            vals.append(temp)
        b = ctx.builder()
        true = _rig_true(ctx, nominal)
        if ctx.opts["record_soak"]:  # still in the first pose through the ramp and soak
            b.hold(true[0], (t - leave) + soak, -1)
            start = leave
        else:
            start = t + soak
        ctx.tumble(b, nominal, true)
        tl = b.build()
        plans.append((i, temp, start, tl))
        t = start + tl.n_samples / ctx.rate
        times.append(t)
        vals.append(temp)
    profile = ChamberProfile(np.array(times), np.array(vals))
    for i, temp, start, tl in plans:
        f, lab = tl.specific_force()
        tt = start + np.arange(tl.n_samples) / ctx.rate
        ctx.add(f"plateau{i}_{_temp_tag(temp)}", start, f, profile.sensor(tt, tau), pose=lab,
                reference=nominal, thermal_dataset=True,
                extra={"chamber_temperature": profile.chamber(tt)})


def _build_ramp(ctx: _Ctx) -> None:
    t0c, t1c = (float(x) for x in ctx.opts["ramp_c"])
    tau = float(ctx.opts["tau_s"])
    nominal = ctx.directions()
    b = ctx.builder()
    rate = ctx.opts["ramp_rate_c_per_min"]
    n_tumbles = int(ctx.opts["n_tumbles"])
    if rate is not None:
        ramp_s = abs(t1c - t0c) / float(rate) * 60.0
    for k in range(10**6):
        ctx.tumble(b, nominal, _rig_true(ctx, nominal))
        if rate is None and k + 1 >= n_tumbles:
            break
        if rate is not None and b.n_samples / ctx.rate >= ramp_s + 3 * tau:
            break
    tl = b.build()
    dur = tl.n_samples / ctx.rate
    if rate is None:
        ramp_s = dur
    profile = ChamberProfile(np.array([0.0, ramp_s]), np.array([t0c, t1c]))
    f, lab = tl.specific_force()
    tt = np.arange(tl.n_samples) / ctx.rate
    ctx.add("ramp", 0.0, f, profile.sensor(tt, tau), pose=lab, reference=nominal,
            thermal_dataset=True, extra={"chamber_temperature": profile.chamber(tt)})


def _build_bias_soak(ctx: _Ctx) -> None:
    _build_tumble(ctx, hand=False)
    _build_soak(ctx, float(ctx.recs[-1].time[-1]) + 10.0)  # after the tumble


def _soak_labels(rel: NDArray[np.float64], windows: list[tuple[float, float]],
                 every: Any) -> NDArray[np.int64]:
    """Pose 0 on the settled plateau windows, or (``every`` s) on windows all along the soak."""
    pose = np.full(rel.size, -1, dtype=np.int64)
    if every is None:
        for lo, hi in windows:
            pose[(rel >= lo) & (rel < hi)] = 0
    else:  # windows of `every` s separated by 1 s, through the ramps too
        pose[(rel % (float(every) + 1.0)) < float(every)] = 0
    return pose


def _build_soak(ctx: _Ctx, start: float = 0.0) -> None:
    temps = [float(t) for t in ctx.opts["temperatures"]]
    rate = ctx.opts["chamber_rate_c_per_min"]
    soak, tau, win = _soak_s(ctx), float(ctx.opts["tau_s"]), float(ctx.opts["soak_window_s"])
    times, vals, windows, t = [0.0], [temps[0]], [], 0.0
    for i, temp in enumerate(temps):
        if i > 0:
            t += 0.0 if rate is None else abs(temp - temps[i - 1]) / float(rate) * 60.0
            times.append(t)
            vals.append(temp)
        windows.append((t + soak, t + soak + win))
        t += soak + win
        times.append(t)
        vals.append(temp)
    profile = ChamberProfile(np.array(times), np.array(vals))
    n = round(t * ctx.rate)
    tt = start + np.arange(n) / ctx.rate
    rel = tt - tt[0]
    pose = _soak_labels(rel, windows, ctx.opts["soak_ramp_window_s"])
    ref = np.array([[0.0, 0.0, -1.0]])
    u = _rig_true(ctx, ref)[0]
    f = np.broadcast_to(ctx.g * u, (n, 3)).copy()
    ctx.add("soak", float(tt[0]), f, profile.sensor(rel, tau), pose=pose, reference=ref,
            thermal_dataset=True, extra={"chamber_temperature": profile.chamber(rel)})


def _build_static_soak(ctx: _Ctx) -> None:
    n = round(float(ctx.opts["duration_s"]) * ctx.rate)
    sd = np.deg2rad(float(ctx.opts["tilt_deg"])) / np.sqrt(2.0)
    yaw = ctx.proc.uniform(-np.pi, np.pi)
    pitch, roll = ctx.proc.normal(0, sd), ctx.proc.normal(0, sd)
    k = nav.static_kinematics(n, ctx.rate, ctx.g, yaw, pitch, roll)
    ref = (k.specific_force[:1] / ctx.g)
    ref /= np.linalg.norm(ref)
    ctx.add("static", 0.0, k.specific_force, ctx.room_temperature(), pose=np.zeros(n, np.int64),
            reference=ref, attitude=k.attitude,
            extra={"true_position": k.position, "true_velocity": k.velocity})


def _build_trajectory(ctx: _Ctx) -> None:
    n = round(float(ctx.opts["duration_s"]) * ctx.rate)
    k = nav.trajectory_kinematics(
        n, ctx.rate, ctx.g, ctx.proc, static_s=float(ctx.opts["static_s"]),
        amplitude_m=float(ctx.opts["amplitude_m"]), attitude_deg=float(ctx.opts["attitude_deg"]))
    ctx.add("trajectory", 0.0, k.specific_force, ctx.room_temperature(), attitude=k.attitude,
            extra={"true_position": k.position, "true_velocity": k.velocity})


@dataclass(frozen=True)
class _Spec:
    description: str
    frame: str
    build: Callable[[_Ctx], None]
    defaults: Mapping[str, Any] = field(default_factory=dict)


#: The scenarios: name → (description, truth frame, builder, default options).
SCENARIOS: Mapping[str, _Spec] = MappingProxyType({
    "rig26": _Spec("26-pose rig tumble (faces, edges, corners) at room temperature",
                   "reference", lambda c: _build_tumble(c, hand=False)),
    "rig18": _Spec("18-pose rig tumble (faces and edges) at room temperature", "reference",
                   lambda c: _build_tumble(c, hand=False), {"schedule": "faces18"}),
    "rig6": _Spec("six faces on a rig at room temperature", "reference",
                  lambda c: _build_tumble(c, hand=False), {"schedule": "faces6"}),
    "hand18": _Spec("18 hand-placed poses (orientation unknown), pose labels, no reference",
                    "sensor-x-xy", lambda c: _build_tumble(c, hand=True, reference=False),
                    {"schedule": "faces18", "shake_ms2": 1.0}),
    "hand18-unlabelled": _Spec(
        "18 hand-placed poses, no pose dataset at all (static windows must be detected)",
        "sensor-x-xy", lambda c: _build_tumble(c, hand=True, labelled=False, reference=False),
        {"schedule": "faces18", "shake_ms2": 1.0}),
    "hand-faces6-trusted": _Spec(
        "six faces placed by hand (2° RMS error) but given as exact reference faces",
        "reference", lambda c: _build_tumble(c, hand=True),
        {"schedule": "faces6", "placement_deg": 2.0, "shake_ms2": 1.0}),
    "thermal-plateaus": _Spec(
        "chamber plateaus −40…85 °C (7), a 26-pose rig tumble at each, one recording each",
        "reference", _build_plateaus),
    "thermal-hysteresis": _Spec(
        "plateaus up −20→80 °C and back down, a rig tumble at each; the bias has a heating and "
        "a cooling branch 2 mg apart (thermal hysteresis)", "reference", _build_plateaus,
        {"temperatures": (-20.0, 5.0, 30.0, 55.0, 80.0, 55.0, 30.0, 5.0, -20.0),
         "schedule": "faces18", "hysteresis_mg": 2.0}),
    "thermal-ramp": _Spec(
        "one slow chamber ramp −40→85 °C with rig tumbles repeated during it",
        "reference", _build_ramp, {"schedule": "faces18", "hold_s": 2.0}),
    "bias-soak": _Spec(
        "six-face rig tumble at room temperature plus a level soak through the plateaus",
        "reference", _build_bias_soak,
        {"schedule": "faces6", "soak_s": 60.0, "chamber_rate_c_per_min": 10.0}),
    "soak": _Spec(
        "level single-orientation soak through the plateaus alone (no tumble)", "reference",
        _build_soak, {"soak_s": 60.0, "chamber_rate_c_per_min": 10.0}),
    "static-soak": _Spec(
        "sensor held still near level for a long time, with attitude (navigation check)",
        "reference", _build_static_soak),
    "trajectory": _Spec(
        "known smooth trajectory with true attitude, NED position and velocity",
        "reference", _build_trajectory),
})


def _check_seed(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def make_scenario(name: str, *, seed: int = 0, unit_seed: int | None = None,
                  **overrides: Any) -> Scenario:
    """Simulate a named scenario.

    Parameters
    ----------
    name : str
        One of :data:`SCENARIOS`.
    seed : int
        The procedure and noise.
    unit_seed : int, optional
        The unit (its truth); defaults to ``seed``.
    **overrides
        Options of :data:`data_synth.options.OPTIONS`.

    Returns
    -------
    Scenario

    Raises
    ------
    ValueError
        Unknown scenario or option, or an impossible value.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    spec = SCENARIOS[name]
    ctx = setup(name, seed, unit_seed, spec.frame, spec.defaults, overrides)
    spec.build(ctx)
    temps = [e["true_temperature"] for e in ctx.extra.values() if "true_temperature" in e]
    if temps:
        allt = np.concatenate(temps)
        truth = finish_truth(ctx, (float(allt.min()), float(allt.max())))
    else:
        truth = finish_truth(ctx, None)
    return Scenario(name=name, recordings=tuple(ctx.recs), truth=truth,
                    sigma_raw=ctx.renderer().sigma_raw,
                    options=MappingProxyType(truth.provenance["options"]), seed=ctx.seed,
                    unit_seed=ctx.unit_seed, extra=MappingProxyType(ctx.extra))


def setup(name: str, seed: int, unit_seed: int | None, frame: str,
          defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> _Ctx:
    """Options, random streams, the unit's truth, gravity and noise of a run (internal)."""
    seed = _check_seed(seed, "seed")
    unit_seed = seed if unit_seed is None else _check_seed(unit_seed, "unit_seed")
    opts = resolve_options(defaults, overrides, name)
    raw_units = str(opts["raw_units"])
    unit_rng = np.random.default_rng([unit_seed, _UNIT])
    sensor_id = opts["sensor_id"] or f"SYN-{unit_seed:06d}"
    truth = draw_truth(unit_rng, frame=frame, thermal=bool(opts["thermal_truth"]),
                       raw_units=raw_units, b_d=opts["b_d"], scale_sign=opts["scale_sign"],
                       sensor_id=sensor_id)
    factors = draw_noise_factors(unit_rng)
    site = np.random.default_rng([seed, _SITE])
    if opts["g_local"] is None:
        g = normal_gravity(float(site.uniform(-60.0, 65.0)), float(site.uniform(0.0, 1500.0)))
    else:
        g = float(opts["g_local"])
    rate = float(opts["rate_hz"])
    if not rate > 0:
        raise ValueError(f"rate_hz must be positive, got {rate}")
    s_nom = nominal_scale(raw_units)
    quantize = opts["quantize"] if opts["quantize"] is not None else raw_units == "counts"
    lsb = None
    if quantize:
        lsb = float(opts["lsb"]) if opts["lsb"] is not None else (
            1.0 if raw_units == "counts" else STANDARD_GRAVITY / 2048.0)
    full_scale = None
    if opts["full_scale_g"] is not None:
        full_scale = float(opts["full_scale_g"]) * STANDARD_GRAVITY * s_nom
        if lsb is not None:
            full_scale = float(np.round(full_scale / lsb) * lsb)
    nd = float(opts["noise_density_mg"]) * factors
    sigma_white = white_sigma_raw(truth, nd, rate)
    ctx = _Ctx(name, opts, seed, unit_seed, site, np.random.default_rng([seed, _PROC]),
               np.random.default_rng([seed, _NOISE]), np.random.default_rng([seed, _TEMP]),
               truth, g, sigma_white, lsb, full_scale, nd)
    return ctx


def finish_truth(ctx: _Ctx, t_range: tuple[float, float] | None) -> Calibration:
    """The truth with its valid range, diagnostics and provenance (internal)."""
    sigma_raw = ctx.renderer().sigma_raw
    valid = None
    if t_range is not None:
        valid = (float(np.floor(t_range[0] * 100) / 100), float(np.ceil(t_range[1] * 100) / 100))
    options = {k: (list(v) if isinstance(v, tuple) else v) for k, v in ctx.opts.items()}
    record = {
        "scenario": ctx.name, "seed": ctx.seed, "unit_seed": ctx.unit_seed, "options": options,
        "sigma_raw": sigma_raw.tolist(), "sigma_white_raw": ctx.sigma_white.tolist(),
        "noise_density_mg_per_rthz": ctx.noise_density.tolist(), "quantization_step": ctx.lsb,
        "g_local": ctx.g, "recordings": [r.name for r in ctx.recs],
        "n_holds": ctx.hold_count, "full_scale": ctx.full_scale,
        "noise_terms_raw": noise_terms_raw(ctx.truth, ctx.opts, sigma_raw, ctx.rate),
    }
    return dataclasses.replace(
        ctx.truth, valid_temperature_c=valid, fit=record,
        provenance={"generator": "data_synth", "calibfit_version": calibfit_version,
                    "scenario": ctx.name, "seed": ctx.seed, "unit_seed": ctx.unit_seed,
                    "options": options},
    )
