"""Options of ``calibfit plan``: the sensor, the targets, the rig and the chamber.

A planned recipe records them as the equivalent command line
(``[procedure].planned_with``); the recipe keys (``plan.*``) name them for
the library and that record. No numpy: ``calibfit plan --help`` imports this.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from calibfit.core.options.table import Choice, Conv, Number, Numbers, Pair, Text, Whole, opt
from calibfit.core.options.values import (
    OptionValueError,
    non_negative,
    numbers,
    positive,
    whole_at_least,
)

__all__ = ["PLACEMENTS", "PlanOptions", "Rig", "parse_rig", "parse_target"]

#: How plateaus are placed over the temperature range.
PLACEMENTS = ("optimal", "chebyshev", "uniform")
#: Target units by family: S relative, B in mg, M in mrad.
_UNITS = {"S": ("ppm",), "B": ("mg",), "M": ("mrad",)}
_TARGET = re.compile(r"^\s*([SBM])\s*=\s*([0-9.eE+-]+)\s*([a-z]*)\s*$")


def parse_target(word: str) -> tuple[str, float]:
    """``S=20ppm`` → ``('S', 20.0)``; the unit is optional but must be the family's."""
    m = _TARGET.match(str(word))
    if not m:
        raise OptionValueError(f"must be FAMILY=VALUE with FAMILY S, B or M (S=20ppm, B=0.05mg, "
                               f"M=0.1mrad), got {word!r}")
    family, value, unit = m.group(1), m.group(2), m.group(3)
    if unit and unit not in _UNITS[family]:
        raise OptionValueError(f"{family} targets are in {_UNITS[family][0]}, got {word!r}")
    try:
        x = float(value)
    except ValueError:
        raise OptionValueError(f"must be a number, got {word!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise OptionValueError(f"a target must be a positive number, got {word!r}")
    return family, x


class Targets(Conv):
    """Family targets: words ``S=20ppm B=0.05mg M=0.1mrad``, or an array of them in a recipe."""

    __slots__ = ()
    kinds_default = ("array of strings",)

    def __init__(self) -> None:
        super().__init__(parse=parse_target, nargs="+")  # type: ignore[arg-type]

    def from_cli(self, value: object) -> object:
        return _targets(value)  # type: ignore[arg-type]

    def from_toml(self, value: object) -> object:
        return _targets([parse_target(str(v)) for v in value])  # type: ignore[union-attr]

    def to_cli(self, value: object) -> tuple[str, ...]:
        unit = {k: v[0] for k, v in _UNITS.items()}
        return tuple(f"{f}={x:g}{unit[f]}" for f, x in value)  # type: ignore[union-attr]


def _targets(pairs: list[tuple[str, float]]) -> tuple[tuple[str, float], ...]:
    seen = [f for f, _ in pairs]
    if len(seen) != len(set(seen)):
        raise OptionValueError(f"a family is targeted twice: {' '.join(seen)}")
    return tuple(pairs)


@dataclass(frozen=True)
class Rig:
    """What orientations the procedure can use.

    Attributes
    ----------
    kind : {'any', 'faces26', 'two-axis', 'hand'}
    az_deg, el_deg : tuple of 2 float
        ``two-axis``: ranges of the azimuth (about platform z) and elevation
        of the up-direction, degrees.
    placement_deg : float
        ``hand``: RMS placement error, degrees (the fit treats the
        orientation as unknown).
    """

    kind: str
    az_deg: tuple[float, float] = (-180.0, 180.0)
    el_deg: tuple[float, float] = (-90.0, 90.0)
    placement_deg: float = 0.0

    @property
    def known(self) -> bool:
        """Whether the fit knows each pose's orientation (a rig) or not (hand placement)."""
        return self.kind != "hand"

    def __str__(self) -> str:
        if self.kind == "two-axis":
            return "two-axis:" + ":".join(f"{v:g}" for v in (*self.az_deg, *self.el_deg))
        if self.kind == "hand":
            return f"hand:{self.placement_deg:g}"
        return self.kind


def parse_rig(text: str | Rig) -> Rig:
    """``any``, ``faces26``, ``two-axis[:AZ0:AZ1:EL0:EL1]`` (degrees) or ``hand[:DEG]``."""
    if isinstance(text, Rig):
        return text
    parts = str(text).strip().split(":")
    kind = parts[0]
    try:
        vals = [float(p) for p in parts[1:]]
    except ValueError:
        raise OptionValueError(f"rig angles must be numbers, got {text!r}") from None
    if kind in ("any", "faces26") and not vals:
        return Rig(kind)
    if kind == "hand" and len(vals) <= 1:
        deg = vals[0] if vals else 3.0
        if not (math.isfinite(deg) and 0 <= deg <= 30):
            raise OptionValueError(f"hand placement error must be 0…30 degrees, got {text!r}")
        return Rig("hand", placement_deg=deg)
    if kind == "two-axis" and len(vals) in (0, 4):
        if not vals:
            return Rig("two-axis")
        a0, a1, e0, e1 = vals
        if not (-360 <= a0 < a1 <= 360 and a1 - a0 <= 360 and -90 <= e0 < e1 <= 90):
            raise OptionValueError(f"two-axis ranges must be AZ0 < AZ1 (within 360°) and "
                                   f"−90 ≤ EL0 < EL1 ≤ 90, got {text!r}")
        return Rig("two-axis", (a0, a1), (e0, e1))
    raise OptionValueError(f"must be any, faces26, two-axis[:AZ0:AZ1:EL0:EL1] or hand[:DEG], "
                           f"got {text!r}")


@dataclass(frozen=True)
class PlanOptions:
    """Everything ``calibfit plan`` needs besides the noise file's figures.

    See docs/planning.md for what each decides.
    """

    noise: str | None = field(default=None, metadata=opt(
        conv=Text(path=True), flag="--noise", key="plan.noise", metavar="NOISE.json",
        help="noise file of a soak (calibfit noise -o NOISE.json); or --white-raw-sqrt-s"))
    noise_recording: str | None = field(default=None, metadata=opt(
        conv=Text(), flag="--noise-recording", key="plan.noise_recording", metavar="NAME",
        help="which recording of the noise file (needed when it holds several)"))
    white_raw_sqrt_s: tuple[float, ...] | None = field(default=None, metadata=opt(
        conv=Numbers(parse=numbers(positive=True)), flag="--white-raw-sqrt-s",
        key="plan.white_raw_sqrt_s", metavar="N[,NY,NZ]",
        help="white-noise coefficient N, raw units·√s (ADEV(τ) = N/√τ), one or three values; "
        "wins over the noise file's"))
    random_walk: float | None = field(default=None, metadata=opt(
        conv=Number(parse=non_negative), flag="--random-walk", key="plan.random_walk",
        metavar="K", help="bias random walk K, raw units/√s (default the noise file's, else 0)"))
    bias_instability: float | None = field(default=None, metadata=opt(
        conv=Number(parse=non_negative), flag="--bias-instability", key="plan.bias_instability",
        metavar="B", help="bias instability B (flicker; ADEV plateau 0.664·B), raw units "
        "(default the noise file's, else 0)"))
    scale: float | None = field(default=None, metadata=opt(
        conv=Number(parse=positive), flag="--scale", key="plan.scale", metavar="K",
        help="nominal scale, raw units per m/s² (required; 208.8 for 2048 counts/g)"))
    targets: tuple[tuple[str, float], ...] = field(default=(), metadata=opt(
        conv=Targets(), flag="--target", key="plan.targets", metavar="FAMILY=VALUE",
        help="target std per family: S=20ppm B=0.05mg M=0.1mrad (over the temperature range "
        "in a thermal plan); the plan meets them in the least time"))
    total_s: float | None = field(default=None, metadata=opt(
        conv=Number(parse=positive), flag="--total-s", key="plan.total_s", metavar="SECONDS",
        help="time budget for all holds (every pose, every plateau); the plan is the most "
        "accurate in it (D-optimal). Without --target this or the default 600 s"))
    poses: int | None = field(default=None, metadata=opt(
        conv=Whole(parse=whole_at_least(4)), flag="--poses", key="plan.poses", metavar="P",
        help="number of poses (default the fewest that fit the noise floor, at least 6 on a "
        "rig, 12 by hand)"))
    rig: Rig = field(default=Rig("any"), metadata=opt(
        conv=Conv(parse=parse_rig, kinds=("string",)), flag="--rig", key="plan.rig",
        metavar="RIG", help="any | faces26 | two-axis[:AZ0:AZ1:EL0:EL1] | hand[:DEG] "
        "(default any)"))
    move_s: float = field(default=10.0, metadata=opt(
        conv=Number(parse=non_negative), flag="--move-s", key="plan.move_s", metavar="SECONDS",
        help="time to move to the next pose, s (default {default:g})"))
    trim_s: float = field(default=0.2, metadata=opt(
        conv=Number(parse=non_negative), flag="--trim", key="plan.trim_s", metavar="SECONDS",
        help="what the fit trims from each end of a hold (fit --trim, default {default:g})"))
    min_hold_s: float = field(default=2.0, metadata=opt(
        conv=Number(parse=positive), flag="--min-hold-s", key="plan.min_hold_s",
        metavar="SECONDS", help="shortest hold, s (default {default:g})"))
    max_hold_s: float | None = field(default=None, metadata=opt(
        conv=Number(parse=positive), flag="--max-hold-s", key="plan.max_hold_s",
        metavar="SECONDS", help="longest hold, s (default the noise file's bias-instability "
        "averaging time plus the trim: longer averaging stops helping)"))
    temperature_range_c: tuple[float, float] | None = field(default=None, metadata=opt(
        conv=Pair(), flag="--temperature-range", key="plan.temperature_range_c",
        metavar=("LOW", "HIGH"), help="chamber range, °C: a thermal plan (cubic in ΔT); "
        "default a constant-temperature tumble"))
    plateaus: int = field(default=4, metadata=opt(
        conv=Whole(parse=whole_at_least(4)), flag="--plateaus", key="plan.plateaus",
        metavar="N", help="number of plateaus of a thermal plan (default {default})"))
    placement: str = field(default="optimal", metadata=opt(
        conv=Choice(PLACEMENTS), flag="--plateau-placement", key="plan.placement",
        help="plateau temperatures: optimal (D-optimal for the cubic), chebyshev or uniform "
        "(default {default})"))
    settle_s: float = field(default=1800.0, metadata=opt(
        conv=Number(parse=non_negative), flag="--settle-s", key="plan.settle_s",
        metavar="SECONDS", help="dwell at each plateau before the tumble, s (default {default:g})"))
    chamber_rate_c_per_min: float = field(default=2.0, metadata=opt(
        conv=Number(parse=positive), flag="--chamber-rate", key="plan.chamber_rate_c_per_min",
        metavar="C_PER_MIN", help="chamber rate between plateaus, °C/min (default {default:g})"))
    g_local: float = field(default=9.80665, metadata=opt(
        conv=Number(parse=positive), flag="--g-local", key="plan.g_local", metavar="G",
        help="local gravity, m/s² (default {default})"))
    starts: int = field(default=8, metadata=opt(
        conv=Whole(parse=whole_at_least(1)), flag="--starts", key="plan.starts", metavar="N",
        help="random starts of the optimisation (default {default})"))
    seed: int = field(default=0, metadata=opt(
        conv=Whole(parse=whole_at_least(0)), flag="--seed", key="plan.seed", metavar="N",
        help="seed of the random starts (default {default})"))

    def __post_init__(self) -> None:
        if self.white_raw_sqrt_s is not None and len(self.white_raw_sqrt_s) not in (1, 3):
            raise OptionValueError(f"--white-raw-sqrt-s takes 1 or 3 values, got "
                                   f"{len(self.white_raw_sqrt_s)}")
        r = self.temperature_range_c
        if r is not None and not (math.isfinite(r[0]) and math.isfinite(r[1]) and r[0] < r[1]):
            raise OptionValueError(f"--temperature-range must be LOW < HIGH, got {r}")
        if r is not None and not self.rig.known:
            raise OptionValueError("--rig hand plans one temperature: a thermal plan needs a "
                                   "rig whose orientations are known in the chamber")
        if self.max_hold_s is not None and self.max_hold_s < self.min_hold_s:
            raise OptionValueError(f"--max-hold-s {self.max_hold_s:g} is below --min-hold-s "
                                   f"{self.min_hold_s:g}")
        if self.min_hold_s <= 2 * self.trim_s:
            raise OptionValueError(f"--min-hold-s {self.min_hold_s:g} leaves nothing after the "
                                   f"trim ({self.trim_s:g} s at each end)")
