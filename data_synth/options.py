"""Options of the scenarios: defaults, one-line meanings, and checking overrides."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

__all__ = ["OPTIONS", "resolve_options"]

#: Every option: (default, meaning). Scenarios change some defaults.
OPTIONS: Final[dict[str, tuple[Any, str]]] = {
    "rate_hz": (200.0, "sample rate, Hz"),
    "hold_s": (3.0, "duration of each static hold, s"),
    "transition_s": (1.5, "mean duration of a move between holds (each U(2/3, 4/3)× it), s"),
    "shake_ms2": (0.5, "typical linear acceleration while moving (shaking), m/s²"),
    "noise_density_mg": (0.14, "white noise density, mg/√Hz (one-sided; σ = n·√(rate/2))"),
    "bias_rw_mg": (5e-4, "bias random walk, mg/√s (0: none)"),
    "bias_instability_mg": (0.0, "bias instability B (flicker; ADEV plateau 0.664·B), mg "
                            "(0: none)"),
    "bias_instability_tau_s": (1e5, "bias instability: longest flicker time constant, s"),
    "raw_units": ("counts", "'counts' (2048 counts/g) or 'm/s^2' (already scaled, |S| ≈ 1)"),
    "b_d": (0.0, "fixed device offset B_D in raw units (e.g. 32768 for a uint16-like output)"),
    "scale_sign": (-1.0, "sign of S: −1 raw rises with specific force (contract default), +1"),
    "quantize": (None, "round raw to lsb (default: yes for counts, no for m/s^2)"),
    "lsb": (None, "quantization step in raw units (default 1 count, or 1/2048 g in m/s^2)"),
    "full_scale_g": (None, "saturate at B_D ± full_scale_g·g·|S_nominal| (writes full_scale)"),
    "bumped_hold": (None, "index (over all holds, in order) of one outlier hold, or None"),
    "bump_deg": (3.0, "the bumped hold's orientation is off by this angle, degrees"),
    "bump_mg": (5.0, "the bumped hold also carries this constant extra specific force, mg"),
    "g_local": (None, "local gravity, m/s² (default: drawn from a random site)"),
    "temperature_c": (None, "constant temperature of a tumble, °C (default 25 ± 0.5, drawn)"),
    "record_temperature": (True, "False: no temperature at all (simulated at exactly 25 °C)"),
    "temperature_noise_c": (0.01, "white noise of the sensor's temperature reading, °C"),
    "sensor_id": (None, "sensor id (default SYN-<unit_seed>)"),
    "thermal_truth": (True, "False: the unit has no temperature dependence (C1 = C2 = C3 = 0)"),
    "schedule": ("faces26", "pose directions: faces6, faces18, faces26 or random"),
    "poses": (None, "number of poses: 6/18/26 pick faces6/18/26, any other n random"),
    "directions": (None, "pose directions as a list of [x, y, z] (a planned procedure; "
                   "wins over schedule and poses)"),
    "holds_s": (None, "hold of each pose, s, a list as long as the poses (default hold_s each)"),
    "placement_deg": (3.0, "hand placement: RMS tilt error of each pose, degrees"),
    "rig_error_deg": (0.0, "rig: RMS tilt error of each pose against its reference, degrees"),
    "jitter_deg": (0.0, "RMS orientation jitter drawn afresh for every hold (reference kept), °"),
    "hysteresis_mg": (0.0, "thermal hysteresis: the sensor reads +h/2 heating, −h/2 cooling, mg"),
    "hysteresis_width_c": (2.0, "hysteresis: the branch flips once T has turned by this, °C"),
    "temperatures": ((-40.0, -20.0, 0.0, 25.0, 45.0, 65.0, 85.0), "chamber plateaus, °C"),
    "tau_s": (20.0, "first-order lag of the sensor temperature behind the chamber, s"),
    "soak_s": (None, "soak at each plateau before the tumble, s (default 5·tau_s)"),
    "chamber_rate_c_per_min": (5.0, "chamber ramp rate between plateaus, °C/min (None: step)"),
    "record_soak": (False, "plateaus: each recording also holds the ramp and soak (still, −1)"),
    "ramp_c": ((-40.0, 85.0), "thermal-ramp: chamber start and end, °C"),
    "ramp_rate_c_per_min": (None, "thermal-ramp rate, °C/min (default: ramp spans n_tumbles)"),
    "n_tumbles": (6, "thermal-ramp: tumbles repeated during the ramp (when no rate is given)"),
    "soak_window_s": (20.0, "bias-soak: labelled window at the end of each plateau, s"),
    "soak_ramp_window_s": (None, "bias-soak/soak: label windows of this many s (1 s apart) "
                                 "all along the soak, ramps included (a ramp soak)"),
    "duration_s": (60.0, "static-soak / trajectory duration, s"),
    "static_s": (5.0, "trajectory: still period at the start and at the end, s"),
    "tilt_deg": (0.5, "static-soak: RMS level error, degrees"),
    "amplitude_m": (5.0, "trajectory: horizontal excursion scale, m"),
    "attitude_deg": (20.0, "trajectory: pitch/roll swing scale (yaw 4×), degrees"),
}


def resolve_options(
    defaults: Mapping[str, Any], overrides: Mapping[str, Any], scenario: str
) -> dict[str, Any]:
    """Common defaults, then the scenario's, then the user's; unknown names refused.

    Parameters
    ----------
    defaults : mapping
        The scenario's own defaults.
    overrides : mapping
        The user's.
    scenario : str
        For the message.

    Returns
    -------
    dict
    """
    unknown = sorted(set(overrides) - set(OPTIONS))
    if unknown:
        raise ValueError(
            f"scenario {scenario!r}: unknown option(s) {', '.join(unknown)}; "
            f"known: {', '.join(sorted(OPTIONS))}"
        )
    opts = {k: v[0] for k, v in OPTIONS.items()}
    opts.update(defaults)
    opts.update({k: v for k, v in overrides.items()})
    return opts
