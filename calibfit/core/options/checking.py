"""Options of a held-out check: acceptance limits and the ``validate`` step.

:mod:`calibfit.checks.validate` re-exports :class:`AcceptanceLimits`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from calibfit.core.options.fitting import WindowOptions
from calibfit.core.options.reading import LogOptions
from calibfit.core.options.table import Number, opt
from calibfit.core.options.values import non_negative

__all__ = ["AcceptanceLimits", "InspectOptions", "ValidateOptions"]


@dataclass(frozen=True)
class AcceptanceLimits:
    """Acceptance limits of a held-out check.

    The defaults suit a VN-100-class MEMS lab. Such a unit's white noise
    (0.14 mg/√Hz) puts the mean of a 10 s window at about 0.01–0.03 mg, and
    a good thermal calibration leaves well under 1 mg of bias and of
    scale × g, so a calibration that holds to 1 mg on ``|A|`` is one a
    navigation engineer accepts, while a miss of several mg (an unmodelled
    tempco, a wrong fixed offset, a bumped hold) is not. The reference
    residual also contains the rig's own orientation error (0.05° is
    0.9 mg) and misalignment, so its default limit is twice as wide.

    Parameters
    ----------
    max_norm_mg : float
        Largest accepted RMS of ``|Ā| − g``, mg (default 1.0).
    max_reference_mg : float
        Largest accepted RMS of ``|Ā − g·r|``, mg (default 2.0).
    noise_factor : float
        The limit actually used is ``max(max_*, noise_factor × expected RMS)``:
        when the held-out data's noise (and the calibration's stated
        uncertainty) alone is expected to exceed the absolute limit, a
        calibration consistent with that noise passes (with a warning that
        the data cannot test the absolute limit). 0 disables this.

    Raises
    ------
    ValueError
        A limit that is not a finite number ≥ 0.
    """

    max_norm_mg: float = field(default=1.0, metadata=opt(
        conv=Number(parse=non_negative), flag="--max-norm-mg", key="acceptance.max_norm_mg",
        metavar="MG", help="acceptance limit on the RMS of |A| - g (default {default:g} mg)"))
    max_reference_mg: float = field(default=2.0, metadata=opt(
        conv=Number(parse=non_negative), flag="--max-reference-mg",
        key="acceptance.max_reference_mg", metavar="MG",
        help="acceptance limit on the RMS of |A - g·reference| (default {default:g} mg)"))
    noise_factor: float = field(default=3.0, metadata=opt(
        conv=Number(parse=non_negative), flag="--noise-factor",
        key="acceptance.noise_factor", metavar="K",
        help="a limit never lies below K × the RMS expected from the data's noise and the "
        "stated uncertainty (default {default:g}; 0: off)"))

    def __post_init__(self) -> None:
        for name in ("max_norm_mg", "max_reference_mg", "noise_factor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number ≥ 0, got {value!r}")

    def norm_limit(self, expected_rms_mg: float) -> float:
        """The norm limit used for data whose expected RMS is ``expected_rms_mg``."""
        return max(self.max_norm_mg, self.noise_factor * expected_rms_mg)

    def reference_limit(self, expected_rms_mg: float) -> float:
        """The reference limit used for data whose expected RMS is ``expected_rms_mg``."""
        return max(self.max_reference_mg, self.noise_factor * expected_rms_mg)


@dataclass(frozen=True)
class ValidateOptions:
    """Everything the check of held-out recordings (``calibfit validate``) can be told.

    Parameters
    ----------
    windows : WindowOptions
        Static windows, found exactly as ``fit`` finds them.
    log : LogOptions
        How flight logs are read (instance, topic, the vehicle's calibration).
    limits : AcceptanceLimits
    temperature_tolerance_c : float
        Windows within this many °C form one plateau in the per-temperature rows.
    """

    windows: WindowOptions = field(default_factory=WindowOptions)
    log: LogOptions = field(default_factory=LogOptions)
    limits: AcceptanceLimits = field(default_factory=AcceptanceLimits)
    temperature_tolerance_c: float = field(default=2.0, metadata=opt(
        conv=Number(parse=non_negative), flag="--temperature-tolerance",
        key="acceptance.temperature_tolerance_c", metavar="DEG_C",
        help="windows within this many °C form one plateau in the per-temperature rows "
        "(default {default:g})"))


@dataclass(frozen=True)
class InspectOptions:
    """Everything ``calibfit inspect`` can be told.

    Parameters
    ----------
    windows : WindowOptions
        Still periods are found exactly as ``fit`` finds static windows.
    log : LogOptions
        Which stream of a flight log is read for the still periods.
    """

    windows: WindowOptions = field(default_factory=WindowOptions)
    log: LogOptions = field(default_factory=LogOptions)
