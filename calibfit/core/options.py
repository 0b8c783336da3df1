"""Options of the window, tumble and validation steps: plain frozen dataclasses, no numpy.

They live apart from :mod:`calibfit.windows.static` and :mod:`calibfit.fit.tumble` so
that the command line can build its parser (and print ``--help``) without
importing numerical libraries. Both modules re-export them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["AcceptanceLimits", "TumbleOptions", "WindowOptions"]


@dataclass(frozen=True)
class WindowOptions:
    """How static windows are found and summarised.

    Parameters
    ----------
    trim_s : float
        Seconds cut from each end of a labelled or detected window (settling).
    min_duration_s : float
        Shorter windows (after trimming) are dropped.
    n_batches : int
        Batches per window for the noise-correlation estimate.
    detect : bool or None
        Detect windows from the data; None: only when there is no ``pose``.
    detector : dict
        Options passed to :func:`calibfit.windows.detect.detect_static`.
    """

    trim_s: float = 0.2
    min_duration_s: float = 0.5
    n_batches: int = 16
    detect: bool | None = None
    detector: dict = field(default_factory=dict)



@dataclass(frozen=True)
class TumbleOptions:
    """Options of the tumble fit.

    Parameters
    ----------
    orientation : {'auto', 'known', 'unknown'}
        'auto': known when every window has a reference.
    drop_outliers : bool
        Drop clear outlier windows (at most ``max_outlier_fraction``, and at
        least one when the rest stays identifiable).
    max_outlier_fraction : float
    outlier_alpha : float
        False-drop rate of the outlier test over a whole fit. Only when the
        global χ² test fails is the window with the largest studentized
        deleted residual ``eᵀ·(Σ_w + J_w·Cov₍₋w₎·J_wᵀ)⁻¹·e`` (χ²(3) known, χ²(1)
        unknown orientation) tested, against the fit of the others: it is
        dropped when that p-value is below ``outlier_alpha / W`` (Bonferroni
        over the W windows), and also when scaled by the others' own χ²/dof
        (an F test), so a misfit shared by every window drops nothing.
    chi2_p_warn : float
        Warn when the χ² test's p-value is below this.
    condition_warn : float
        Warn when the condition number of the Fisher information, in
        relative units (misalignment in rad, scale relative, bias in g), is
        above this: some combination of coefficients is that many times
        less well determined than the best one (1.7 for a 26-pose rig).
    scale_covariance : bool
        Inflate the covariance by χ²/dof when the χ² test fails.
    bias_drift : {'none', 'linear'}
        'linear': the bias drifts linearly in time within each recording
        (3 nuisance rates per recording with at least two windows); ``B`` is
        then the bias at the start of the recording's first window, and the
        covariance of the coefficients includes the rates' uncertainty.
    """

    orientation: str = "auto"
    drop_outliers: bool = True
    max_outlier_fraction: float = 0.1
    outlier_alpha: float = 1e-3
    chi2_p_warn: float = 1e-3
    condition_warn: float = 100.0
    scale_covariance: bool = True
    bias_drift: str = "none"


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
    """

    max_norm_mg: float = 1.0
    max_reference_mg: float = 2.0
    noise_factor: float = 3.0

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
