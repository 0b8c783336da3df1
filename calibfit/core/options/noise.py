"""Options of a noise characterisation (``calibfit noise``).

:mod:`calibfit.windows.soak` and :mod:`calibfit.app.noise` use :class:`NoiseOptions`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from calibfit.core.options.fitting import WindowOptions
from calibfit.core.options.table import Choice, Switch, Whole, opt
from calibfit.core.options.values import whole_at_least

__all__ = ["NOISE_SENSORS", "NOISE_STRETCHES", "NoiseOptions"]

NOISE_SENSORS = ("accelerometer", "gyroscope", "magnetometer")
NOISE_STRETCHES = ("auto", "whole")


@dataclass(frozen=True)
class NoiseOptions:
    """Everything a noise characterisation can be told.

    Parameters
    ----------
    windows : WindowOptions
        How static windows are found (as for ``fit``); the stretch is the longest.
    sensor : {'accelerometer', 'gyroscope', 'magnetometer'}
        The triad characterised: dataset ``raw``, ``gyro`` or ``mag``.
    stretch : {'auto', 'whole'}
        'auto': the longest static window; 'whole': every sample (the longest
        gap-free piece, ends trimmed).
    bootstrap : int
        Parametric-bootstrap replicates per axis for the terms' uncertainty.
    seed : int
        Seed of the bootstrap.
    ramp : bool
        Also fit a rate ramp (a steady drift) term.
    """

    windows: WindowOptions = field(default_factory=WindowOptions)
    sensor: str = field(default="accelerometer", metadata=opt(
        conv=Choice(NOISE_SENSORS), flag="--sensor", key="noise.sensor",
        help="the triad characterised: accelerometer (raw), gyroscope (gyro) or magnetometer "
        "(mag) (default {default})"))
    stretch: str = field(default="auto", metadata=opt(
        conv=Choice(NOISE_STRETCHES), flag="--stretch", key="noise.stretch",
        help="static stretch: 'auto' the longest static window (labels or detected), 'whole' "
        "every sample of the recording (default {default})"))
    bootstrap: int = field(default=100, metadata=opt(
        conv=Whole(parse=whole_at_least(10)), flag="--bootstrap", key="noise.bootstrap",
        metavar="N", help="parametric-bootstrap replicates per axis for the terms' "
        "uncertainty (default {default})"))
    seed: int = field(default=0, metadata=opt(
        conv=Whole(), flag="--seed", key="noise.seed", metavar="N",
        help="seed of the bootstrap (default {default})"))
    ramp: bool = field(default=False, metadata=opt(
        conv=Switch(on=True), flag="--ramp", key="noise.ramp",
        help="also fit a rate ramp R (ADEV slope +1): only for a soak known to drift"))

    def __post_init__(self) -> None:
        if self.sensor not in NOISE_SENSORS:
            raise ValueError(f"sensor must be one of {NOISE_SENSORS}, got {self.sensor!r}")
        if self.stretch not in NOISE_STRETCHES:
            raise ValueError(f"stretch must be one of {NOISE_STRETCHES}, got {self.stretch!r}")
        if self.bootstrap < 10:
            raise ValueError(f"bootstrap must be ≥ 10, got {self.bootstrap!r}")
