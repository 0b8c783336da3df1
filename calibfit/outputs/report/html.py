"""The HTML report: one self-contained page (inline CSS, images as base64 PNG, no script).

:func:`notebook_html` is what a :class:`Calibration` shows in IPython and
Jupyter (registered with IPython's display formatter by ``import calibfit``).
Every number cell of the coefficient table carries its exact value in
``data-exact`` (``repr`` of the float), so a program can read the page back
without losing digits.

Every fragment is an :class:`~calibfit.outputs._html.Html` built from a
literal template: each value put into it (a sensor id, a warning, a field of
the coefficient file's ``fit`` such as ``mcmc.S_X.acceptance``) is escaped on
the way in, whatever its source (:mod:`calibfit.outputs._html`).
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from calibfit import __version__
from calibfit.core.calibration import Calibration
from calibfit.outputs._html import Html
from calibfit.outputs.report import plots
from calibfit.outputs.report._format import fmt_num, fmt_pair, fmt_pct, stat_lines
from calibfit.outputs.report.build import ReportData
from calibfit.outputs.report.html_tables import (
    cross_validation_html,
    kv_table,
    mcmc_html,
    overall_pass,
    provenance_html,
    residual_table,
    validation_html,
)
from calibfit.outputs.report.plots import figure_png_base64
from calibfit.outputs.report.tables import (
    FREE,
    GAUGE,
    NO_STD,
    NOT_FITTED,
    coefficient_rows,
    correlations,
)

__all__ = ["CSS", "coefficient_table_html", "notebook_html", "render_html"]

_GROUPS = {"M": "Misalignment M (dimensionless)", "S": "Scale factor S", "B": "Bias B"}
_NOTES = {
    FREE: "",
    GAUGE: "fixed by the sensor-x-xy gauge",
    NOT_FITTED: "not fitted (above the order)",
    NO_STD: "uncertainty could not be estimated",
}

CSS = Html("""
.cf{font-family:-apple-system,"Segoe UI",Roboto,"Helvetica Neue",Arial,"Noto Sans",
 "DejaVu Sans",sans-serif;color:#222831;line-height:1.5;font-size:15px}
.cf h1{font-size:1.75em;margin:0 0 .15em;font-weight:650;letter-spacing:-.01em}
.cf h2{font-size:1.25em;margin:2.2em 0 .6em;padding-bottom:.25em;border-bottom:2px solid #e3e6eb;
 font-weight:620}
.cf h3{font-size:1.02em;margin:1.4em 0 .4em;font-weight:620;color:#3a4150}
.cf .sub{color:#6b7280;margin:0 0 1.2em}
.cf p.lead{color:#4b5260;max-width:52em}
.cf table{border-collapse:collapse;margin:.4em 0 1em;font-size:.92em}
.cf th,.cf td{padding:.28em .7em;text-align:left;border-bottom:1px solid #eceef1;
 vertical-align:top}
.cf thead th{background:#f6f7f9;font-weight:600;border-bottom:1px solid #d9dce2;
 white-space:nowrap}
.cf td.num,.cf th.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap;
 font-family:ui-monospace,"SFMono-Regular","DejaVu Sans Mono",Menlo,Consolas,monospace;
 font-size:.95em}
.cf tr.group th{background:#fff;color:#1f4e79;font-size:.95em;padding-top:.9em;
 border-bottom:1px solid #c9d6e6}
.cf tr.muted td{color:#a0a5ae;font-size:.88em}
.cf tr.warn td{background:#fff8e6}
.cf .cards{display:flex;flex-wrap:wrap;gap:.7em;margin:1em 0 1.4em}
.cf .card{border:1px solid #e3e6eb;border-radius:8px;padding:.55em .9em;min-width:9.5em;
 background:#fbfbfc}
.cf .card b{display:block;font-size:1.12em;font-weight:620}
.cf .card span{color:#6b7280;font-size:.82em;text-transform:uppercase;letter-spacing:.04em}
.cf .box{border-left:4px solid #e0a100;background:#fff8e6;padding:.6em 1em;margin:1em 0;
 border-radius:0 6px 6px 0}
.cf .box.note{border-color:#8aa4c8;background:#f3f6fb}
.cf .box ul{margin:.2em 0;padding-left:1.2em}
.cf .pass{color:#1d7a3e;font-weight:650}.cf .fail{color:#b3261e;font-weight:650}
.cf figure{margin:.6em 0 1.6em}.cf figure img{max-width:100%;height:auto;display:block}
.cf figcaption{color:#6b7280;font-size:.88em;margin-top:.3em;max-width:56em}
.cf nav{font-size:.9em;margin:.4em 0 1em;color:#6b7280}.cf nav a{color:#1f4e79;
 text-decoration:none;margin-right:1em}
.cf code,.cf pre{font-family:ui-monospace,"DejaVu Sans Mono",Menlo,Consolas,monospace;
 font-size:.88em}
.cf pre{background:#f6f7f9;padding:.7em 1em;border-radius:6px;overflow-x:auto;
 white-space:pre-wrap;word-break:break-all}
.cf details summary{cursor:pointer;color:#1f4e79}
.cf section{overflow-x:auto}
.cf .cols{display:flex;flex-wrap:wrap;gap:0 2.2em;align-items:flex-start}
""")
_PAGE_CSS = Html(
    "body{margin:0;background:#fff}main.cf{max-width:1060px;margin:0 auto;padding:2.2em 2em 4em}"
)


def _num_cell(text: str, exact: float, term: str, fld: str) -> Html:
    return Html('<td class="num" data-term="{}" data-field="{}" data-exact="{!r}">{}</td>'
                ).format(term, fld, exact, text)


def coefficient_table_html(cal: Calibration) -> str:
    """The coefficient table as an HTML ``<table>``: value ± std, 95 % interval, relative %.

    Parameters
    ----------
    cal : Calibration

    Returns
    -------
    str
    """
    return str(_coefficient_table(cal))


def _coefficient_table(cal: Calibration) -> Html:
    out = [Html(
        '<table class="coef"><thead><tr><th>term</th><th class="num">value</th>'
        '<th class="num">± std</th><th class="num">95 % interval</th><th class="num">rel.</th>'
        "<th>unit</th><th></th></tr></thead><tbody>"
    )]
    group = ""
    for r in coefficient_rows(cal):
        if r.name[0] != group:
            group = r.name[0]
            out.append(Html('<tr class="group"><th colspan="7">{}</th></tr>').format(
                _GROUPS[group]))
        v, s = fmt_pair(r.value, r.std)
        lo, _ = fmt_pair(r.low, r.std)
        hi, _ = fmt_pair(r.high, r.std)
        muted = r.status in (GAUGE, NOT_FITTED)
        cls = Html(' class="muted"') if muted else (
            Html(' class="warn"') if r.status == NO_STD else Html(""))
        interval = "—" if r.status != FREE else f"[{lo}, {hi}]"
        out.append(
            Html('<tr{} data-status="{}"><td><code>{}</code></td>').format(
                cls, r.status, r.term_name)
            + _num_cell(v, r.value, r.term_name, "value")
            + _num_cell(s, r.std, r.term_name, "std")
            + Html('<td class="num">{}</td><td class="num">{}</td><td>{}</td><td>{}</td></tr>'
                   ).format(interval, "—" if r.status != FREE else fmt_pct(r.relative_pct) + " %",
                            r.unit, _NOTES[r.status])
        )
    out.append(Html("</tbody></table>"))
    return Html("").join(out)


def _correlation_html(cal: Calibration, threshold: float) -> Html:
    if cal.covariance is None:
        return Html("<p>The coefficient file has no covariance: correlations unknown.</p>")
    corr = correlations(cal, threshold)
    if not corr:
        return Html("<p>No pair of terms is correlated beyond |ρ| = {:g}.</p>").format(threshold)
    n_col = 1 if len(corr) <= 8 else (2 if len(corr) <= 20 else 3)
    per = -(-len(corr) // n_col)
    tables = []
    for j in range(n_col):
        rows = Html("").join(
            Html('<tr><td><code>{}</code></td><td><code>{}</code></td>'
                 '<td class="num" data-exact="{!r}">{:+.3f}</td></tr>').format(c.a, c.b, c.rho,
                                                                               c.rho)
            for c in corr[j * per : (j + 1) * per]
        )
        tables.append(Html('<table class="corr"><thead><tr><th>term</th><th>term</th>'
                           '<th class="num">ρ</th></tr></thead><tbody>{}</tbody></table>'
                           ).format(rows))
    return Html('<div class="cols">{}</div>').format(Html("").join(tables))


def _summary_cards(d: ReportData) -> Html:
    cal = d.cal
    fit = cal.fit
    lo_hi = (
        "—" if cal.valid_temperature_c is None
        else f"{cal.valid_temperature_c[0]:.1f} … {cal.valid_temperature_c[1]:.1f} °C"
    )  # fmt: skip
    cards = [
        ("frame", cal.frame),
        ("uncertainty", cal.uncertainty_method),
        ("fitted range", lo_hi),
        ("thermal", "cubic in ΔT" if cal.is_thermal else "constant"),
    ]
    if fit.get("windows_used") is not None:
        cards.append(("static windows", fmt_num(fit["windows_used"])))
    rms = fit.get("norm_residual_mg_rms")
    unit = {"dps": "°/s", "uT": "µT"}.get(str(fit.get("residual_unit")), "mg")
    if cal.sensor_type == "gyroscope" and isinstance(fit.get("rate_residual_dps_rms"), float):
        cards.append(("RMS rate residual", f"{fit['rate_residual_dps_rms']:.3g} °/s"))
    elif isinstance(rms, int | float):
        cards.append(("RMS norm residual", f"{rms:.3g} {unit}"))
    n_warn = len(list(fit.get("warnings", []) or []))
    cards.append(("warnings", str(n_warn)))
    if d.validation is not None:
        ok = overall_pass(d.validation)
        if ok is not None:
            cards.append(("validation", "pass" if ok else "FAIL"))
    return Html('<div class="cards">{}</div>').format(Html("").join(
        Html("<div class=card><span>{}</span><b>{}</b></div>").format(k, v) for k, v in cards))


def _figure(fig: Any, caption: Html | str, alt: str) -> Html:

    data = figure_png_base64(fig)
    return Html('<figure><img alt="{}" src="data:image/png;base64,{}">'
                "<figcaption>{}</figcaption></figure>").format(alt, data, caption)


def _warnings_html(d: ReportData) -> Html:
    """The boxes of the fit's warnings and of the notes on this report (may be empty)."""
    warns = [str(w) for w in (d.cal.fit.get("warnings", []) or [])]
    body = Html("")
    if warns:
        body += Html('<div class="box"><b>Warnings of the fit</b><ul>{}</ul></div>').format(
            Html("").join(Html("<li>{}</li>").format(w) for w in warns))
    if d.notes:
        body += Html('<div class="box note"><b>Notes on this report</b><ul>{}</ul></div>').format(
            Html("").join(Html("<li>{}</li>").format(n) for n in d.notes))
    return body


def _data_html(d: ReportData) -> Html:

    body = _figure(plots.timeline_figure(d.recordings, d.windows),
                   Html("Raw output of each recording against time; shaded: the static "
                        "windows the fit uses (found as the fit found them). Dashed grey: "
                        "temperature."),
                   "timeline of the raw data")  # fmt: skip
    if d.residuals:
        body += residual_table(d, heldout=False)
        body += _figure(plots.residual_figure(d.residuals),
                        Html("Top: |A| − g of each window mean, in {}, with ±1σ of the "
                             "window's own noise; residuals well beyond the bars are not noise. "
                             "Bottom (rig only): the distance between A and g·reference."
                             ).format(d.residuals[0].unit),
                        "residuals per static window")  # fmt: skip
    return body


def _thermal_html(d: ReportData) -> Html:

    cal = d.cal
    flat = d.posterior.flat if d.posterior is not None else None
    body = _figure(
        plots.thermal_figure(cal, d.stage1, flat),
        Html("Each coefficient against temperature: the per-temperature (stage-1) fits with "
             "±1.96σ bars, the fitted cubic, and its 95 % band {}. Misalignment in mrad, scale "
             "factor as the change from S(25 °C) in ppm, bias in raw units. Grey background: "
             "outside the fitted range (extrapolation).").format(
            "from the posterior samples" if flat else "from the covariance"),
        "coefficients against temperature")
    if d.stage1:
        body += _figure(plots.thermal_residual_figure(cal, d.stage1, flat),
                        Html("The same, minus the fitted cubic: each stage-1 value's distance "
                             "from the cubic (±1.96σ bars) and the band's half-width around 0. "
                             "Points well outside the band, or a pattern, mean the cubic does "
                             "not follow the data (a hysteresis, a sensor that had not settled, "
                             "or too low an order)."), "stage-1 residuals from the cubic")
    return body


def _posterior_html(d: ReportData, corner: Iterable[str]) -> Html:

    cal = d.cal
    body = mcmc_html(d)
    if d.posterior is None:
        return body
    names = list(corner) or default_corner(cal, d.posterior.flat)
    for n in names:
        if n in d.posterior.flat:
            units = [r.unit for r in coefficient_rows(cal) if r.name == n]
            body += _figure(plots.corner_figure(d.posterior.flat[n], n, units),
                            Html("Posterior draws of {}'s terms: histograms on the diagonal, "
                                 "pair densities below.").format(n), f"corner plot of {n}")
            tr = d.posterior.flat[n][:, None, :]  # the samples file keeps no chains
            body += _figure(plots.trace_figure(tr, n),
                            "Traces should look like stationary noise: no drift, no "
                            "stuck stretches.",
                            f"traces of {n}")  # fmt: skip
    return body


def _heldout_html(d: ReportData) -> Html:

    body = Html("")
    if d.validation is not None:
        body += validation_html(d.validation)
    if d.heldout_residuals:
        if d.validation is None:
            body += Html("<h3>Held-out windows</h3>") + residual_table(d, heldout=True)
        body += _figure(plots.residual_figure(d.heldout_residuals,
                                              "Held-out data: norm residual per window"),
                        "The calibration applied to recordings the fit did not see.",
                        "held-out residuals")  # fmt: skip
    return body


def _sections(d: ReportData, min_correl: float, corner: Iterable[str]
              ) -> list[tuple[str, str, Html]]:  # fmt: skip
    """The report's sections, in order: (id, title, body)."""
    cal = d.cal
    sec: list[tuple[str, str, Html]] = []
    warn = _warnings_html(d)
    if warn:
        sec.append(("warnings", "Warnings", warn))
    sec.append(("coefficients", "Coefficients", Html(
        '<p class="lead">Each coefficient is a cubic C0 + C1·ΔT + C2·ΔT² + C3·ΔT³ in '
        "ΔT = T − 25 °C. The std is rounded to two significant digits and the value to "
        "the same place; the interval is value ± 1.96·std unless the MCMC stored a "
        "credible interval. Grey rows are exactly 0 by construction.</p>{}"
    ).format(_coefficient_table(cal))))
    sec.append(("correlations", "Correlations", Html(
        '<p class="lead">Pairs of terms with |ρ| &gt; {:g}, from the '
        "covariance in the coefficient file. Strong correlations mean the design "
        "cannot tell the terms apart well: their individual stds overstate how poorly "
        "the combination is known.</p>{}").format(min_correl, _correlation_html(cal, min_correl))))
    stats = stat_lines(cal.fit)
    if stats:
        sec.append(("statistics", "Fit statistics", kv_table(stats)))
    if d.recordings:
        sec.append(("data", "Data and residuals", _data_html(d)))
    if cal.is_thermal or d.stage1:
        sec.append(("thermal", "Temperature dependence", _thermal_html(d)))
    mc = mcmc_html(d)
    if d.posterior is not None or mc:
        sec.append(("posterior", "Posterior and MCMC diagnostics", _posterior_html(d, corner)))
    if d.heldout:
        sec.append(("validation", "Validation on held-out data", _heldout_html(d)))
    if d.cross_validation is not None:
        sec.append(("cross-validation", "Cross-validation by temperature",
                    cross_validation_html(d.cross_validation)))
    sec.append(("provenance", "Provenance", provenance_html(d)))
    return sec


def render_html(d: ReportData, *, min_correl: float = 0.5, corner: Iterable[str] = (),
                generated: str | None = None) -> str:  # fmt: skip
    """The whole report page.

    Parameters
    ----------
    d : ReportData
        From :func:`calibfit.outputs.report.build.collect`.
    min_correl : float
        Correlations above this ``|ρ|`` are listed.
    corner : iterable of str
        Coefficients to draw corner plots of (when posterior samples exist);
        empty means the two with the most correlated terms.
    generated : str, optional
        Timestamp printed in the header; now (UTC) when None.

    Returns
    -------
    str
        A complete HTML document, without any external resource.
    """
    cal = d.cal
    when = generated or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    sec = _sections(d, min_correl, tuple(corner))
    nav = Html("").join(Html('<a href="#{}">{}</a>').format(i, t) for i, t, _ in sec)
    head = Html("<h1>Calibration report: {}</h1>"
                '<p class="sub">{}, {}, raw units {} → {}, B_D = {}. Generated {} by calibfit '
                "{}.</p>").format(cal.sensor_id, cal.sensor_type, cal.model_name, cal.raw_units,
                                  cal.units_out, ", ".join(f"{x:g}" for x in cal.b_d), when,
                                  __version__)
    body = Html("").join(Html('<section id="{}"><h2>{}</h2>{}</section>').format(i, t, b)
                         for i, t, b in sec)
    page = Html("<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
                '<meta name="viewport" content="width=device-width, initial-scale=1">'
                "<title>Calibration report: {}</title>"
                "<style>{}{}</style></head><body><main class=cf>{}"
                "{}<nav>{}</nav>{}</main></body></html>\n").format(
        cal.sensor_id, _PAGE_CSS, CSS, head, _summary_cards(d), nav, body)
    return str(page)


def default_corner(cal: Calibration, flat: Mapping[str, Any]) -> list[str]:
    """The (at most two) coefficients whose terms are most strongly correlated."""
    scores = []
    for n, draws in flat.items():
        x = np.asarray(draws)
        x = x[:, np.ptp(x, axis=0) > 0]
        if x.shape[1] < 2:
            continue
        c = np.corrcoef(x, rowvar=False)
        scores.append((float(np.max(np.abs(c - np.eye(c.shape[0])))), n))
    scores.sort(reverse=True)
    return [n for s, n in scores[:2] if math.isfinite(s)]


def notebook_html(cal: Calibration, min_correl: float = 0.5) -> str:
    """What a notebook shows for a :class:`Calibration`: header, coefficients, correlations.

    Tables only (no plots), with its own scoped style.

    Parameters
    ----------
    cal : Calibration
    min_correl : float

    Returns
    -------
    str
    """
    lo_hi = (
        "no temperature" if cal.valid_temperature_c is None
        else f"{cal.valid_temperature_c[0]:.1f} … {cal.valid_temperature_c[1]:.1f} °C"
    )  # fmt: skip
    return str(Html('<div class="cf"><style>{}</style>'
                    "<b>Calibration {}</b> — frame {}, uncertainty {}, fitted range {}, raw "
                    "units {}{}<details><summary>correlations</summary>{}</details></div>"
                    ).format(CSS, cal.sensor_id, cal.frame, cal.uncertainty_method, lo_hi,
                             cal.raw_units, _coefficient_table(cal),
                             _correlation_html(cal, min_correl)))
