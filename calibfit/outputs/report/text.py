"""``fit_report``: a calibration as plain text for the terminal (after lmfit's)."""

from __future__ import annotations

from calibfit.core.calibration import Calibration
from calibfit.outputs.report._format import fmt_pair, fmt_pct, stat_lines
from calibfit.outputs.report.tables import (
    GAUGE,
    NO_STD,
    NOMINAL,
    NOT_FITTED,
    coefficient_rows,
    correlations,
)

__all__ = ["fit_report"]


def fit_report(cal: Calibration, *, min_correl: float = 0.5, show_not_fitted: bool = False) -> str:
    """Describe a calibration in text: statistics, coefficients, correlations, warnings.

    Each free term prints as ``value +/- std (relative %)``, the std rounded
    to two significant digits and the value to the same place. A term the
    ``sensor-x-xy`` gauge fixes says so; a free term whose std is 0 says
    that its uncertainty could not be estimated.

    Parameters
    ----------
    cal : Calibration
    min_correl : float
        Correlations with ``|ρ|`` above this are listed.
    show_not_fitted : bool
        Also list thermal terms above the fitted order (exactly 0).

    Returns
    -------
    str
        Lines joined by newlines, ending with one.

    Examples
    --------
    >>> from calibfit.outputs.report import fit_report
    >>> print(fit_report(cal))  # doctest: +SKIP
    """
    lines = [f"[[Calibration]] {cal.sensor_id}"]
    lo_hi = (
        "none (no temperature)" if cal.valid_temperature_c is None
        else f"{cal.valid_temperature_c[0]:.1f} … {cal.valid_temperature_c[1]:.1f} °C"
    )  # fmt: skip
    lines += [
        f"    model              = {cal.model_name}",
        f"    raw units          = {cal.raw_units} → {cal.units_out}",
        f"    frame              = {cal.frame}",
        f"    B_D                = {', '.join(f'{x:g}' for x in cal.b_d)}",
        f"    valid temperature  = {lo_hi}",
        f"    uncertainty method = {cal.uncertainty_method}",
    ]
    version = cal.provenance.get("calibfit_version")
    if version is not None:
        lines.append(f"    calibfit version   = {version}")
    stats = stat_lines(cal.fit)
    if stats:
        lines.append("[[Fit Statistics]]")
        width = max(len(k) for k, _ in stats)
        lines += [f"    {k:<{width}} = {v}" for k, v in stats]
    lines.append("[[Coefficients]]  (term k multiplies ΔT^k, ΔT = T − 25 °C)")
    rows = coefficient_rows(cal)
    not_fitted = [r for r in rows if r.status == NOT_FITTED]
    for r in rows:
        label = f"{r.term_name:<7}"
        if r.status == NOT_FITTED and not show_not_fitted:
            continue
        if r.status == GAUGE:
            lines.append(f"    {label} = 0 (fixed by the sensor-x-xy gauge)")
            continue
        v, s = fmt_pair(r.value, r.std)
        unit = f" {r.unit}" if r.unit else ""
        if r.status == NOT_FITTED:
            lines.append(f"    {label} = 0 (not fitted: above the polynomial order)")
        elif r.status == NOMINAL:
            lines.append(f"    {label} = {v}{unit} (nominal, not calibrated: soak-only fit)")
        elif r.status == NO_STD:
            lines.append(f"    {label} = {v}{unit} +/- 0 (uncertainty could not be estimated)")
        else:
            lines.append(f"    {label} = {v} +/- {s}{unit} ({fmt_pct(r.relative_pct)}%)")
    if not_fitted and not show_not_fitted:
        names = sorted({r.k for r in not_fitted})
        lines.append(
            f"    ({len(not_fitted)} term(s) of power {', '.join(map(str, names))} not fitted: "
            "exactly 0)"
        )
    lines.append(f"[[Correlations]] (|ρ| > {min_correl:g})")
    if cal.covariance is None:
        lines.append("    no covariance in the coefficient file")
    else:
        corr = correlations(cal, min_correl)
        if not corr:
            lines.append("    none")
        lines += [f"    C({c.a}, {c.b}) = {c.rho:+.3f}" for c in corr]
    warns = list(cal.fit.get("warnings", []) or [])
    if warns:
        lines.append("[[Warnings]]")
        lines += [f"    {w}" for w in warns]
    return "\n".join(lines) + "\n"
