"""Number formatting shared by the text and HTML reports."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

__all__ = ["fmt_num", "fmt_pair", "fmt_pct", "stat_lines"]

_MAX_DIGITS = 10


def _exp10(x: float) -> int:
    return math.floor(math.log10(abs(x)))


def fmt_pair(value: float, std: float, sig: int = 2) -> tuple[str, str]:
    """Value and standard deviation rounded alike: the std to ``sig`` significant digits.

    Fixed-point between 10⁻³ and 10⁶, scientific otherwise. Without a
    usable std the value gets 7 significant digits and the std prints as
    ``'0'``.

    Parameters
    ----------
    value, std : float
    sig : int
        Significant digits of the std.

    Returns
    -------
    (str, str)
    """
    if not math.isfinite(value):
        return str(value), fmt_num(std)
    has_std = math.isfinite(std) and std > 0
    if value == 0 and not has_std:
        return "0", "0"
    lead = _exp10(max(abs(value), std if has_std else 0.0))
    place = _exp10(std) - (sig - 1) if has_std else lead - 6
    place = max(place, lead - _MAX_DIGITS)
    if -3 <= lead < 6:
        dec = max(0, -place)
        return f"{value:.{dec}f}", (f"{std:.{dec}f}" if has_std else "0")
    digits = max(0, lead - place)
    v = f"{value:.{digits}e}"
    s = f"{std:.{sig - 1}e}" if has_std else "0"
    return v, s


def fmt_num(x: Any, sig: int = 4) -> str:
    """A number to ``sig`` significant digits (integers and strings pass through)."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return "—" if math.isnan(x) else str(x)
        if x == 0:
            return "0"
        if -3 <= _exp10(x) < 6:
            return f"{x:.{sig}g}" if abs(x) < 10**sig else f"{x:.0f}"
        return f"{x:.{sig - 1}e}"
    return str(x)


def fmt_pct(x: float) -> str:
    """A relative uncertainty in %, or '—' when undefined."""
    if not math.isfinite(x):
        return "—"
    if x >= 1000:
        return "> 1000"
    return f"{x:.2g}" if x < 1 else f"{x:.3g}"


#: Scalar diagnostics shown as statistics, with their labels, in this order.
_STATS = (
    ("estimate", "estimate"),
    ("n_recordings", "recordings"),
    ("n_temperatures", "temperature groups"),
    ("order", "polynomial order"),
    ("windows_used", "static windows used"),
    ("n_windows", "static windows"),
    ("temperature_c", "temperature (°C)"),
    ("norm_residual_mg_rms", "RMS norm residual (mg)"),
    ("reference_residual_mg_rms", "RMS reference residual (mg)"),
    ("chi2", "χ²"),
    ("dof", "degrees of freedom"),
    ("chi2_per_dof", "χ²/dof"),
    ("covariance_scale", "covariance scaled by"),
    ("condition_number", "condition number"),
    ("converged", "converged"),
)


def stat_lines(fit: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The fit's scalar statistics as (label, text), known keys first, then the rest.

    Parameters
    ----------
    fit : mapping
        The ``fit`` diagnostics.

    Returns
    -------
    list of (str, str)
    """
    out = []
    seen = set()
    order = fit.get("order")
    if isinstance(order, Mapping) and order:
        vals = set(order.values())
        text = (f"{next(iter(vals))} (every coefficient)" if len(vals) == 1
                else ", ".join(f"{k} {v}" for k, v in order.items()))  # fmt: skip
        fit = {**fit, "order": text}
    unit = {"dps": "°/s", "uT": "µT"}.get(str(fit.get("residual_unit")), "mg")
    for key, label in _STATS:
        if key == "norm_residual_mg_rms" and unit == "°/s":  # |Ω| against 1: no meaning
            seen.add(key)
            continue
        if key in fit and _is_scalar(fit[key]):
            out.append((label.replace("(mg)", f"({unit})"), fmt_num(fit[key])))
            seen.add(key)
    scatter = scatter_text(fit.get("extra_scatter"))
    if scatter is not None:
        out.append(("extra scatter (model error)", scatter))
    hysteresis = hysteresis_text(fit.get("hysteresis"))
    if hysteresis is not None:
        out.append(("thermal hysteresis (modelled)", hysteresis))
    for key, val in fit.items():
        if key not in seen and key != "warnings" and _is_scalar(val):
            out.append((key.replace("_", " "), fmt_num(val)))
    return out


def hysteresis_text(info: Any) -> str | None:
    """One line for ``fit.hysteresis``: the branch offset, and what the file's mid-line leaves.

    Parameters
    ----------
    info : mapping or None
        The ``fit.hysteresis`` diagnostics of a thermal fit that modelled it.

    Returns
    -------
    str or None
        None when the fit did not model hysteresis.
    """
    if not isinstance(info, Mapping) or not info.get("modelled"):
        return None
    xyz = info.get("h_mg_xyz") or [float("nan")] * 3
    sd = float(sum(float(x) ** 2 for x in info.get("h_mg_xyz_std") or [0.0]) ** 0.5)
    h = float(info.get("h_mg", float("nan")))
    axes = ", ".join(f"{a} {fmt_num(float(v))}" for a, v in zip("xyz", xyz, strict=True))
    text = (f"heating − cooling {fmt_num(h)} ± {fmt_num(sd, 2)} mg ({axes}); the coefficients "
            f"are the mid-line, {fmt_num(h / 2)} mg from either branch")
    mid = info.get("midline_norm_residual_mg_rms")
    if isinstance(mid, float):
        text += f"; the mid-line alone leaves {fmt_num(mid)} mg RMS"
    return text


def scatter_text(info: Any) -> str | None:
    """One line for ``fit.extra_scatter``: τ per stage, whether it was used and why.

    Parameters
    ----------
    info : mapping or None
        The ``fit.extra_scatter`` diagnostics of a tumble or a thermal fit.

    Returns
    -------
    str or None
        None when the coefficient file has none.
    """
    if not isinstance(info, Mapping):
        return None

    def one(stage: Mapping[str, Any]) -> str:
        if not stage.get("on"):
            return f"off ({stage.get('reason', '')})"
        parts = []
        for key, name in (("tau", "τ"), ("tilt", "τ_t")):
            val, sd = stage.get(f"{key}_mg"), stage.get(f"{key}_mg_std")
            if key == "tau" or (isinstance(val, float) and val > 0):
                parts.append(f"{name} = {fmt_num(val)}"
                             + (f" ± {fmt_num(sd, 2)}" if isinstance(sd, float) else "") + " mg")
        return f"{', '.join(parts)} ({stage.get('reason', '')})"

    if "stage1" not in info:
        return one(info)
    parts = []
    stage1 = [s for s in info.get("stage1") or () if isinstance(s, Mapping)]
    on = [s for s in stage1 if s.get("on")]
    if stage1:
        parts.append(f"stage 1: {len(on)} of {len(stage1)} groups"
                     + (f", τ up to {fmt_num(max(_largest(s) for s in on))} mg" if on
                        else ""))
    coef = info.get("coefficient_scatter") or {}
    if coef:
        parts.append("stage 2: " + ", ".join(f"{k} s = {fmt_num(v)}" for k, v in coef.items()))
    elif info.get("stage2"):
        parts.append("stage 2: none")
    joint = info.get("joint")
    if isinstance(joint, Mapping):
        parts.append("joint: " + one(joint))
    mode = info.get("mode")  # None for a fit without stage-1 tumbles (a soak alone)
    return "; ".join(([str(mode)] if mode is not None else []) + parts)


def _largest(stage: Mapping[str, Any]) -> float:
    """The larger of a stage's τ and τ_t, mg."""
    return max(float(stage.get("tau_mg") or 0.0), float(stage.get("tilt_mg") or 0.0))


def _is_scalar(v: Any) -> bool:
    return v is None or isinstance(v, bool | int | float | str)
