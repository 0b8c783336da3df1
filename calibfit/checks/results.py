"""What a held-out check found: per window, per recording, per temperature, overall.

Frozen result types of :mod:`calibfit.checks.validate`, each with its
JSON-ready ``to_dict`` (the ``validate --json`` object, contract section 3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.checks.sensors import sensor_keys
from calibfit.core.options import AcceptanceLimits

__all__ = [
    "RecordingSummary",
    "TemperatureSummary",
    "ValidationResult",
    "WindowResidual",
    "num",
    "rms",
]

#: One milli-g in m/s².


@dataclass(frozen=True)
class WindowResidual:
    """Residuals of one held-out static window.

    Attributes
    ----------
    recording, source : str
    start, stop, label, n : int
        Sample range (half-open), pose label (−1 detected), samples used.
    temperature_c : float
        Mean temperature, NaN when unknown.
    temperature_span_c : float
    accel : ndarray, shape (3,)
        Mean calibrated specific force ``Ā``, m/s².
    norm_mg : float
        ``|Ā| − g_local``, mg.
    reference_mg : float
        ``|Ā − g_local·r|``, mg; NaN without a reference.
    expected_norm_mg : float
        Standard deviation of ``norm_mg`` under a perfect calibration with
        the stated uncertainty (window noise + calibration covariance).
    expected_reference_mg : float
        RMS of ``reference_mg`` expected likewise (``√trace`` of the
        covariance of ``Ā``); NaN without a reference.
    per_sample : bool
        ``Ā`` averaged over samples (temperature varied in the window).
    extrapolated : bool
        The window's temperature lies outside the fitted range.
    branch : float or None
        ``+½`` heating, ``−½`` cooling, 0 unknown, when the calibration
        modelled thermal hysteresis (the expected residuals then include the
        branch's offset ``μ``, :mod:`calibfit.checks.branches`); None otherwise.
    branch_norm_mg, branch_reference_mg : float
        The residuals about ``μ``: ``|Ā| − g − u·μ`` and ``|Ā − g·r − μ|``
        (NaN without modelled hysteresis or reference).
    expected_branch_norm_mg, expected_branch_reference_mg : float
        Their expected spread (the expected residuals without ``μ``).
    """

    recording: str
    source: str
    start: int
    stop: int
    label: int
    n: int
    temperature_c: float
    temperature_span_c: float
    accel: NDArray[np.float64]
    norm_mg: float
    reference_mg: float
    expected_norm_mg: float
    expected_reference_mg: float
    per_sample: bool
    extrapolated: bool
    branch: float | None = None
    branch_norm_mg: float = math.nan
    branch_reference_mg: float = math.nan
    expected_branch_norm_mg: float = math.nan
    expected_branch_reference_mg: float = math.nan

    @property
    def has_reference(self) -> bool:
        """True when the window's pose has a reference."""
        return not math.isnan(self.reference_mg)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready row."""
        return {
            "recording": self.recording,
            "start": self.start,
            "stop": self.stop,
            "label": self.label,
            "n": self.n,
            "temperature_c": num(self.temperature_c),
            "temperature_span_c": self.temperature_span_c,
            "accel_m_s2": [float(x) for x in self.accel],
            "norm_residual_mg": self.norm_mg,
            "reference_residual_mg": num(self.reference_mg),
            "expected_norm_mg": self.expected_norm_mg,
            "expected_reference_mg": num(self.expected_reference_mg),
            "per_sample": self.per_sample,
            "extrapolated": self.extrapolated,
            **({} if self.branch is None else {
                "branch": ("heating" if self.branch > 0 else
                           "cooling" if self.branch < 0 else "unknown"),
                "branch_norm_residual_mg": num(self.branch_norm_mg),
                "branch_reference_residual_mg": num(self.branch_reference_mg),
                "expected_branch_norm_mg": num(self.expected_branch_norm_mg),
                "expected_branch_reference_mg": num(self.expected_branch_reference_mg)}),
        }


@dataclass(frozen=True)
class RecordingSummary:
    """Residuals of one held-out recording, against the limits.

    Attributes
    ----------
    name, source : str
    poses : int
        Distinct orientations among the windows (by reference row, else by
        the direction of ``Ā``: one pose within about 14°).
    labels : int
        Distinct pose labels among them (detected windows count as none).
    temperature_c : (float, float) or None
        Range of the windows' temperatures; None without temperature.
    extrapolated : bool
    norm_rms_mg, reference_rms_mg : float
        RMS residuals; ``reference_rms_mg`` NaN without reference.
    expected_norm_rms_mg, expected_reference_rms_mg : float
        What a perfect calibration would give (noise + stated uncertainty).
    norm_limit_mg, reference_limit_mg : float
        Limits used (see :class:`AcceptanceLimits`).
    passed : bool
    windows : int
        Static windows validated.
    """

    name: str
    source: str
    poses: int
    labels: int
    temperature_c: tuple[float, float] | None
    extrapolated: bool
    norm_rms_mg: float
    reference_rms_mg: float
    expected_norm_rms_mg: float
    expected_reference_rms_mg: float
    norm_limit_mg: float
    reference_limit_mg: float
    passed: bool
    windows: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, with the contract's keys first."""
        return {
            "poses": self.poses,
            "windows": self.windows,
            "temperature_c": None if self.temperature_c is None else list(self.temperature_c),
            "extrapolated": self.extrapolated,
            "norm_residual_mg_rms": self.norm_rms_mg,
            "reference_residual_mg_rms": num(self.reference_rms_mg),
            "source": self.source,
            "distinct_labels": self.labels,
            "expected_norm_residual_mg_rms": self.expected_norm_rms_mg,
            "expected_reference_residual_mg_rms": num(self.expected_reference_rms_mg),
            "norm_limit_mg": self.norm_limit_mg,
            "reference_limit_mg": num(self.reference_limit_mg),
            "pass": self.passed,
        }


@dataclass(frozen=True)
class TemperatureSummary:
    """Residuals of the windows of one temperature plateau (all recordings).

    Attributes
    ----------
    temperature_c : float
        Mean of the windows' temperatures (NaN: no temperature known).
    low_c, high_c : float
    windows : int
    norm_rms_mg, reference_rms_mg : float
    expected_norm_rms_mg : float
    extrapolated : bool
    """

    temperature_c: float
    low_c: float
    high_c: float
    windows: int
    norm_rms_mg: float
    reference_rms_mg: float
    expected_norm_rms_mg: float
    extrapolated: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready row."""
        return {
            "temperature_c": num(self.temperature_c),
            "range_c": None if math.isnan(self.temperature_c) else [self.low_c, self.high_c],
            "windows": self.windows,
            "norm_residual_mg_rms": self.norm_rms_mg,
            "reference_residual_mg_rms": num(self.reference_rms_mg),
            "expected_norm_residual_mg_rms": self.expected_norm_rms_mg,
            "extrapolated": self.extrapolated,
        }


@dataclass(frozen=True)
class ValidationResult:
    """Everything a held-out check found.

    Attributes
    ----------
    windows : tuple of WindowResidual
    recordings : tuple of RecordingSummary
    temperatures : tuple of TemperatureSummary
    norm_rms_mg, reference_rms_mg : float
        Over every window (``reference_rms_mg`` over those with a reference,
        NaN when none has).
    expected_norm_rms_mg, expected_reference_rms_mg : float
    norm_limit_mg, reference_limit_mg : float
    limits : AcceptanceLimits
    passed : bool
        Every recording passes and the overall RMS is within the limits.
    warnings : tuple of str
    reference_alignment : str or None
        How the reference residuals were formed for a calibration in the
        ``sensor-x-xy`` frame (None: directly, the frames are the same).
    poses : int
        Distinct orientations among all the windows (see :class:`RecordingSummary`).
    sensor : str
        The calibration's ``sensor_type`` (the JSON keys follow it:
        :mod:`calibfit.checks.sensors`).
    dip_residual_deg : mapping or None
        A magnetometer's RMS dip residual per recording name (``''``: overall).
    hysteresis : mapping or None
        :func:`calibfit.checks.branches.branch_summary` when the calibration
        modelled thermal hysteresis (``validate --json``'s ``hysteresis``).
    """

    windows: tuple[WindowResidual, ...]
    recordings: tuple[RecordingSummary, ...]
    temperatures: tuple[TemperatureSummary, ...]
    norm_rms_mg: float
    reference_rms_mg: float
    expected_norm_rms_mg: float
    expected_reference_rms_mg: float
    norm_limit_mg: float
    reference_limit_mg: float
    limits: AcceptanceLimits
    passed: bool
    warnings: tuple[str, ...] = field(default=())
    reference_alignment: str | None = None
    poses: int = 0
    sensor: str = "accelerometer"
    dip_residual_deg: Mapping[str, float] | None = None
    hysteresis: Mapping[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The ``validate --json`` object (contract sections 3 and 5, plus extra keys)."""
        doc = self._accelerometer_dict()
        sensor_keys(doc, self.sensor, self.dip_residual_deg)
        return doc

    def _accelerometer_dict(self) -> dict[str, Any]:
        recs: dict[str, Any] = {}
        for r in self.recordings:
            key = r.name if r.name not in recs else f"{r.source}:{r.name}"
            recs[key] = r.to_dict()
        return {
            "recordings": recs,
            "overall": {
                "norm_residual_mg_rms": self.norm_rms_mg,
                "reference_residual_mg_rms": num(self.reference_rms_mg),
                "pass": self.passed,
                "poses": self.poses,
                "windows": len(self.windows),
                "expected_norm_residual_mg_rms": self.expected_norm_rms_mg,
                "expected_reference_residual_mg_rms": num(self.expected_reference_rms_mg),
                "norm_limit_mg": self.norm_limit_mg,
                "reference_limit_mg": num(self.reference_limit_mg),
                "extrapolated": any(r.extrapolated for r in self.recordings),
                "reference_alignment": self.reference_alignment,
            },
            "limits": asdict(self.limits),
            "temperatures": [t.to_dict() for t in self.temperatures],
            "windows": [w.to_dict() for w in self.windows],
            "warnings": list(self.warnings),
            **({} if self.hysteresis is None else {"hysteresis": dict(self.hysteresis)}),
        }


def num(x: float | None) -> float | None:
    """A finite float, or None (JSON null) for NaN, inf and None."""
    return None if x is None or not math.isfinite(x) else float(x)


def rms(x: Sequence[float] | NDArray[np.float64]) -> float:
    """Root mean square of the finite values (NaN when none)."""
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")
