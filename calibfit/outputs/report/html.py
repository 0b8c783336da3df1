"""The HTML report: one self-contained page (inline CSS, images as base64 PNG, no script).

:func:`coefficient_table_html` is also what a :class:`Calibration` shows in a
notebook (``_repr_html_``). Every number cell of the coefficient table carries
its exact value in ``data-exact`` (``repr`` of the float), so a program can
read the page back without losing digits.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.outputs.report._format import fmt_num, fmt_pair, fmt_pct, stat_lines
from calibfit.outputs.report.build import ReportData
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

CSS = """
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
"""
_PAGE_CSS = (
    "body{margin:0;background:#fff}main.cf{max-width:1060px;margin:0 auto;padding:2.2em 2em 4em}"
)


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _num_cell(text: str, exact: float, term: str, fld: str) -> str:
    return (f'<td class="num" data-term="{term}" data-field="{fld}" '
            f'data-exact="{exact!r}">{_e(text)}</td>')  # fmt: skip


def coefficient_table_html(cal: Calibration) -> str:
    """The coefficient table as an HTML ``<table>``: value ± std, 95 % interval, relative %.

    Parameters
    ----------
    cal : Calibration

    Returns
    -------
    str
    """
    out = [
        '<table class="coef"><thead><tr><th>term</th><th class="num">value</th>'
        '<th class="num">± std</th><th class="num">95 % interval</th><th class="num">rel.</th>'
        "<th>unit</th><th></th></tr></thead><tbody>"
    ]
    group = ""
    for r in coefficient_rows(cal):
        if r.name[0] != group:
            group = r.name[0]
            out.append(f'<tr class="group"><th colspan="7">{_e(_GROUPS[group])}</th></tr>')
        v, s = fmt_pair(r.value, r.std)
        lo, _ = fmt_pair(r.low, r.std)
        hi, _ = fmt_pair(r.high, r.std)
        muted = r.status in (GAUGE, NOT_FITTED)
        cls = ' class="muted"' if muted else (' class="warn"' if r.status == NO_STD else "")
        interval = "—" if r.status != FREE else f"[{lo}, {hi}]"
        out.append(
            f'<tr{cls} data-status="{r.status}"><td><code>{r.term_name}</code></td>'
            + _num_cell(v, r.value, r.term_name, "value")
            + _num_cell(s, r.std, r.term_name, "std")
            + f'<td class="num">{_e(interval)}</td>'
            + f'<td class="num">{"—" if r.status != FREE else _e(fmt_pct(r.relative_pct) + " %")}'
            + f"</td><td>{_e(r.unit)}</td><td>{_e(_NOTES[r.status])}</td></tr>"
        )
    out.append("</tbody></table>")
    return "".join(out)


def _correlation_html(cal: Calibration, threshold: float) -> str:
    if cal.covariance is None:
        return "<p>The coefficient file has no covariance: correlations unknown.</p>"
    corr = correlations(cal, threshold)
    if not corr:
        return f"<p>No pair of terms is correlated beyond |ρ| = {threshold:g}.</p>"
    n_col = 1 if len(corr) <= 8 else (2 if len(corr) <= 20 else 3)
    per = -(-len(corr) // n_col)
    tables = []
    for j in range(n_col):
        rows = "".join(
            f'<tr><td><code>{c.a}</code></td><td><code>{c.b}</code></td>'
            f'<td class="num" data-exact="{c.rho!r}">{c.rho:+.3f}</td></tr>'
            for c in corr[j * per : (j + 1) * per]
        )
        tables.append(f'<table class="corr"><thead><tr><th>term</th><th>term</th>'
                      f'<th class="num">ρ</th></tr></thead><tbody>{rows}</tbody></table>')
    return '<div class="cols">' + "".join(tables) + "</div>"


def _summary_cards(d: ReportData) -> str:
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
    if isinstance(rms, int | float):
        cards.append(("RMS norm residual", f"{rms:.3g} mg"))
    n_warn = len(list(fit.get("warnings", []) or []))
    cards.append(("warnings", str(n_warn)))
    if d.validation is not None:
        ok = _overall_pass(d.validation)
        if ok is not None:
            cards.append(("validation", "pass" if ok else "FAIL"))
    return '<div class="cards">' + "".join(
        f"<div class=card><span>{_e(k)}</span><b>{_e(v)}</b></div>" for k, v in cards
    ) + "</div>"


def _overall_pass(v: Mapping[str, Any]) -> bool | None:
    ov = v.get("overall")
    if isinstance(ov, Mapping) and isinstance(ov.get("pass"), bool):
        return ov["pass"]
    return v.get("pass") if isinstance(v.get("pass"), bool) else None


def _figure(fig: Any, caption: str, alt: str) -> str:
    from calibfit.outputs.report.plots import figure_png_base64

    data = figure_png_base64(fig)
    return (f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{caption}</figcaption></figure>")  # fmt: skip


def _kv_table(pairs: Iterable[tuple[str, str]]) -> str:
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in pairs)
    return f'<table class="kv"><tbody>{rows}</tbody></table>'


def _residual_table(d: ReportData, heldout: bool) -> str:
    res = d.heldout_residuals if heldout else d.residuals
    by: dict[str, list] = {}
    for r in res:
        by.setdefault(r.recording, []).append(r)
    rows = []
    for name, rs in by.items():
        norm = np.array([r.norm_mg for r in rs])
        ref = np.array([r.reference_mg for r in rs])
        t = np.array([r.temperature_c for r in rs])
        trange = "—" if not np.all(np.isfinite(t)) else f"{t.min():.1f} … {t.max():.1f}"
        ref_rms = "—" if not np.all(np.isfinite(ref)) else f"{np.sqrt(np.mean(ref**2)):.3g}"
        rows.append(
            f"<tr><td>{_e(name)}</td><td class=num>{len(rs)}</td><td class=num>{trange}</td>"
            f"<td class=num>{np.sqrt(np.mean(norm**2)):.3g}</td>"
            f"<td class=num>{np.max(np.abs(norm)):.3g}</td><td class=num>{ref_rms}</td></tr>"
        )
    return ("<table><thead><tr><th>recording</th><th class=num>windows</th>"
            "<th class=num>T (°C)</th><th class=num>RMS |A|−g (mg)</th>"
            "<th class=num>max ||A|−g| (mg)</th><th class=num>RMS |A−g·r| (mg)</th></tr>"
            f"</thead><tbody>{''.join(rows)}</tbody></table>")  # fmt: skip


_VAL_COLS = (
    ("poses", "windows"),
    ("temperature_c", "T (°C)"),
    ("extrapolated", "extrapolated"),
    ("norm_residual_mg_rms", "RMS |A|−g (mg)"),
    ("norm_limit_mg", "expected / limit"),
    ("reference_residual_mg_rms", "RMS |A−g·r| (mg)"),
    ("reference_limit_mg", "expected / limit"),
    ("pass", "verdict"),
)
_EXPECTED = {"norm_limit_mg": "expected_norm_residual_mg_rms",
             "reference_limit_mg": "expected_reference_residual_mg_rms"}  # fmt: skip


def _cell(key: str, x: Any, expected: Any = None) -> str:
    if key in _EXPECTED:
        return f"<td class=num>{_e(fmt_num(expected, 3))} / {_e(fmt_num(x, 3))}</td>"
    if key == "pass" and isinstance(x, bool):
        word = "pass" if x else "FAIL"
        return f'<td class="{word.lower()}">{word}</td>'
    if isinstance(x, list) and len(x) == 2 and all(isinstance(v, int | float) for v in x):
        return f"<td class=num>{x[0]:.1f} … {x[1]:.1f}</td>"
    if key == "extrapolated" and x is True:
        return '<td class="fail">yes</td>'
    return f"<td class=num>{_e(fmt_num(x, 3))}</td>"


def _cross_validation_html(cv: Mapping[str, Any]) -> str:
    """Leave-one-temperature-out: each plateau predicted by a fit on the others."""
    rows = []
    for f in cv.get("folds", []):
        if f.get("error"):
            rows.append(f"<tr>{_cell('temperature_c', f.get('temperature_c'))}"
                        f"{_cell('n', f.get('n_held'))}{_cell('n', f.get('n_fit'))}"
                        f"<td colspan=5>fit failed: {_e(f['error'])}</td></tr>")
            continue
        rows.append("<tr>" + "".join(_cell(k, f.get(k)) for k in (
            "temperature_c", "n_held", "n_fit", "norm_residual_mg_rms",
            "expected_norm_residual_mg_rms", "reference_residual_mg_rms", "extrapolated", "pass"))
            + f"<td>{_e(f.get('estimate') or '')}</td></tr>")
    return ("<p>Each temperature plateau left out in turn, the coefficients refitted on the "
            "others (Laplace uncertainty, no MCMC) and the left-out plateau predicted: the "
            "residual a new temperature inside the range would get. End plateaus are predicted "
            "by extrapolation, so they are expected to do worse.</p>"
            "<table><thead><tr><th class=num>plateau (°C)</th><th class=num>windows held</th>"
            "<th class=num>windows fitted</th><th class=num>RMS |A|−g (mg)</th>"
            "<th class=num>expected (mg)</th><th class=num>RMS |A−g·r| (mg)</th>"
            "<th class=num>extrapolated</th><th>verdict</th><th>fit</th></tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>"
            f"<p>All plateaus: RMS |A|−g {_e(fmt_num(cv.get('norm_residual_mg_rms'), 3))} mg, "
            f"RMS |A−g·r| {_e(fmt_num(cv.get('reference_residual_mg_rms'), 3))} mg.</p>")


def _validation_html(v: Mapping[str, Any]) -> str:
    recs = v.get("recordings")
    parts = []
    ok = _overall_pass(v)
    if ok is not None:
        parts.append(f'<p>Overall verdict: <span class="{"pass" if ok else "fail"}">'
                     f'{"PASS" if ok else "FAIL"}</span>. A recording passes when its RMS '
                     "residuals are within the limits (see docs/report.md).</p>")  # fmt: skip
    rows_src = list(recs.items()) if isinstance(recs, Mapping) else []
    ov = v.get("overall")
    if isinstance(ov, Mapping):
        rows_src.append(("overall", ov))
    if rows_src:
        cols = [(k, t) for k, t in _VAL_COLS if any(isinstance(r, Mapping) and k in r
                                                     for _, r in rows_src)]  # fmt: skip
        head = "".join(f"<th class=num>{_e(t)}</th>" for _, t in cols)
        body = "".join(
            f"<tr><td>{'<b>overall</b>' if (name == 'overall' and row is ov) else _e(name)}</td>"
            + "".join(_cell(k, row.get(k), row.get(_EXPECTED.get(k, ""))) for k, _ in cols)
            + "</tr>"
            for name, row in rows_src if isinstance(row, Mapping)
        )
        parts.append(f"<table><thead><tr><th>recording</th>{head}</tr></thead>"
                     f"<tbody>{body}</tbody></table>")  # fmt: skip
    temps = v.get("temperatures")
    if isinstance(temps, list) and len(temps) > 1:
        body = "".join(
            "<tr>" + "".join(_cell(k, t.get(k)) for k in (
                "temperature_c", "windows", "norm_residual_mg_rms",
                "expected_norm_residual_mg_rms", "reference_residual_mg_rms", "extrapolated"))
            + "</tr>" for t in temps if isinstance(t, Mapping)
        )  # fmt: skip
        parts.append("<h3>By temperature</h3><table><thead><tr><th class=num>T (°C)</th>"
                     "<th class=num>windows</th><th class=num>RMS |A|−g (mg)</th>"
                     "<th class=num>expected (mg)</th><th class=num>RMS |A−g·r| (mg)</th>"
                     f"<th class=num>extrapolated</th></tr></thead><tbody>{body}</tbody></table>")
    lim = v.get("limits")
    if isinstance(lim, Mapping):
        parts.append("<p>Limits: " + ", ".join(f"{_e(k.replace('_', ' '))} = {_e(fmt_num(x))}"
                                               for k, x in lim.items()) + ".</p>")  # fmt: skip
    if not parts:
        parts.append(f"<pre>{_e(json.dumps(v, indent=2, default=str))}</pre>")
    return "".join(parts)


def _mcmc_html(d: ReportData) -> str:
    from calibfit.io.samples import mcmc_diagnostics

    diag = mcmc_diagnostics(d.cal.fit)
    per = {n: diag[n] for n in model.COEFF_NAMES if isinstance(diag.get(n), Mapping)}
    parts = []
    if per:
        rows = []
        for n, m in per.items():
            tau = np.asarray(m.get("tau", [np.nan]), dtype=float)
            steps = m.get("n_steps")
            ratio = steps / np.nanmax(tau) if isinstance(steps, int | float) and np.any(
                np.isfinite(tau)) else float("nan")  # fmt: skip
            conv = m.get("converged")
            cls = "" if conv is not False else ' class="warn"'
            rows.append(
                f"<tr{cls}><td><code>{n}</code></td><td class=num>{fmt_num(float(np.nanmax(tau)))}"
                f"</td><td class=num>{fmt_num(m.get('acceptance'))}</td>"
                f"<td class=num>{fmt_num(steps)}</td><td class=num>{fmt_num(ratio, 3)}</td>"
                f"<td class=num>{fmt_num(m.get('n_effective'), 3)}</td>"
                f"<td>{fmt_num(conv)}</td></tr>"
            )
        parts.append("<table><thead><tr><th>coefficient</th><th class=num>max τ (steps)</th>"
                     "<th class=num>acceptance</th><th class=num>steps</th>"
                     "<th class=num>steps / τ</th><th class=num>effective samples</th>"
                     f"<th>converged</th></tr></thead><tbody>{''.join(rows)}</tbody></table>")
    flat = {k: v for k, v in diag.items() if k not in per and not isinstance(v, Mapping)}
    if flat:
        parts.append(_kv_table((k.replace("_", " "), fmt_num(v) if not isinstance(v, list)
                                else ", ".join(fmt_num(x) for x in v)) for k, v in flat.items()))
    return "".join(parts)


def _provenance_html(d: ReportData) -> str:
    prov = d.cal.provenance
    pairs = [("calibfit version (fit)", fmt_num(prov.get("calibfit_version"))),
             ("seed", fmt_num(prov.get("seed")))]  # fmt: skip
    if d.coeffs_path:
        pairs.append(("coefficient file", f"{d.coeffs_path}  (sha256 {d.coeffs_sha256})"))
    if prov.get("recordings"):
        pairs.append(("recordings fitted", ", ".join(map(str, prov["recordings"]))))
    parts = [_kv_table(pairs)]
    inputs = prov.get("inputs")
    if isinstance(inputs, list) and inputs:
        rows = "".join(
            f"<tr><td>{_e(i.get('path', '?'))}</td><td><code>{_e(i.get('sha256', ''))}</code>"
            "</td></tr>" if isinstance(i, Mapping) else f"<tr><td>{_e(i)}</td><td></td></tr>"
            for i in inputs
        )
        parts.append("<h3>Input files of the fit</h3><table><thead><tr><th>file</th>"
                     f"<th>sha256</th></tr></thead><tbody>{rows}</tbody></table>")
    if d.inputs:
        rows = "".join(f"<tr><td>{_e(p)}</td><td><code>{h}</code></td></tr>" for p, h in d.inputs)
        parts.append("<h3>Files read for this report</h3><table><thead><tr><th>file</th>"
                     f"<th>sha256</th></tr></thead><tbody>{rows}</tbody></table>")
    other = {k: v for k, v in prov.items() if k not in ("calibfit_version", "seed", "recordings",
                                                        "inputs")}  # fmt: skip
    if other:
        parts.append("<details><summary>options and other provenance</summary><pre>"
                     f"{_e(json.dumps(other, indent=2, default=str))}</pre></details>")
    return "".join(parts)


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
    from calibfit import __version__
    from calibfit.outputs.report import plots

    cal = d.cal
    when = generated or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    sec: list[tuple[str, str, str]] = []  # id, title, body
    warns = [str(w) for w in (cal.fit.get("warnings", []) or [])]
    if warns or d.notes:
        body = ""
        if warns:
            body += ('<div class="box"><b>Warnings of the fit</b><ul>'
                     + "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul></div>")  # fmt: skip
        if d.notes:
            body += ('<div class="box note"><b>Notes on this report</b><ul>'
                     + "".join(f"<li>{_e(n)}</li>" for n in d.notes) + "</ul></div>")  # fmt: skip
        sec.append(("warnings", "Warnings", body))
    sec.append(("coefficients", "Coefficients",
                '<p class="lead">Each coefficient is a cubic C0 + C1·ΔT + C2·ΔT² + C3·ΔT³ in '
                "ΔT = T − 25 °C. The std is rounded to two significant digits and the value to "
                "the same place; the interval is value ± 1.96·std unless the MCMC stored a "
                "credible interval. Grey rows are exactly 0 by construction.</p>"
                + coefficient_table_html(cal)))  # fmt: skip
    sec.append(("correlations", "Correlations",
                f'<p class="lead">Pairs of terms with |ρ| &gt; {min_correl:g}, from the '
                "covariance in the coefficient file. Strong correlations mean the design "
                "cannot tell the terms apart well: their individual stds overstate how poorly "
                "the combination is known.</p>" + _correlation_html(cal, min_correl)))
    stats = stat_lines(cal.fit)
    if stats:
        sec.append(("statistics", "Fit statistics", _kv_table(stats)))
    if d.recordings:
        body = _figure(plots.timeline_figure(d.recordings, d.windows),
                       "Raw output of each recording against time; shaded: the static windows "
                       "the fit uses (found as the fit found them). Dashed grey: temperature.",
                       "timeline of the raw data")  # fmt: skip
        if d.residuals:
            body += _residual_table(d, heldout=False)
            body += _figure(plots.residual_figure(d.residuals),
                            "Top: |A| − g of each window mean, in mg, with ±1σ of the window's "
                            "own noise; residuals well beyond the bars are not noise. Bottom "
                            "(rig only): the distance between A and g·reference.",
                            "residuals per static window")  # fmt: skip
        sec.append(("data", "Data and residuals", body))
    if cal.is_thermal or d.stage1:
        flat = d.posterior.flat if d.posterior is not None else None
        sec.append(("thermal", "Temperature dependence", _figure(
            plots.thermal_figure(cal, d.stage1, flat),
            "Each coefficient against temperature: the per-temperature (stage-1) fits with "
            "±1.96σ bars, the fitted cubic, and its 95 % band "
            + ("from the posterior samples" if flat else "from the covariance")
            + ". Misalignment in mrad, scale factor as the change from S(25 °C) in ppm, bias "
            "in raw units. Grey background: outside the fitted range (extrapolation).",
            "coefficients against temperature")
            + (_figure(plots.thermal_residual_figure(cal, d.stage1, flat),
                       "The same, minus the fitted cubic: each stage-1 value's distance from "
                       "the cubic (±1.96σ bars) and the band's half-width around 0. Points "
                       "well outside the band, or a pattern, mean the cubic does not follow "
                       "the data (a hysteresis, a sensor that had not settled, or too low an "
                       "order).", "stage-1 residuals from the cubic") if d.stage1 else "")))
    mc = _mcmc_html(d)
    if d.posterior is not None or mc:
        body = mc
        if d.posterior is not None:
            names = list(corner) or _default_corner(cal, d.posterior.flat)
            for n in names:
                if n in d.posterior.flat:
                    units = [r.unit for r in coefficient_rows(cal) if r.name == n]
                    body += _figure(plots.corner_figure(d.posterior.flat[n], n, units),
                                    f"Posterior draws of {n}'s terms: histograms on the "
                                    "diagonal, pair densities below.", f"corner plot of {n}")
                    tr = d.posterior.flat[n][:, None, :]  # the samples file keeps no chains
                    body += _figure(plots.trace_figure(tr, n),
                                    "Traces should look like stationary noise: no drift, no "
                                    "stuck stretches.",
                                    f"traces of {n}")  # fmt: skip
        sec.append(("posterior", "Posterior and MCMC diagnostics", body))
    if d.heldout:
        body = ""
        if d.validation is not None:
            body += _validation_html(d.validation)
        if d.heldout_residuals:
            if d.validation is None:
                body += "<h3>Held-out windows</h3>" + _residual_table(d, heldout=True)
            body += _figure(plots.residual_figure(d.heldout_residuals,
                                                  "Held-out data: norm residual per window"),
                            "The calibration applied to recordings the fit did not see.",
                            "held-out residuals")  # fmt: skip
        sec.append(("validation", "Validation on held-out data", body))
    if d.cross_validation is not None:
        sec.append(("cross-validation", "Cross-validation by temperature",
                    _cross_validation_html(d.cross_validation)))
    sec.append(("provenance", "Provenance", _provenance_html(d)))
    nav = "".join(f'<a href="#{i}">{_e(t)}</a>' for i, t, _ in sec)
    head = (f"<h1>Calibration report: {_e(cal.sensor_id)}</h1>"
            f'<p class="sub">{_e(cal.sensor_type)}, {_e(cal.model_name)}, raw units '
            f"{_e(cal.raw_units)} → {_e(cal.units_out)}, B_D = "
            f"{_e(', '.join(f'{x:g}' for x in cal.b_d))}. Generated {_e(when)} by calibfit "
            f"{_e(__version__)}.</p>")  # fmt: skip
    body = "".join(f'<section id="{i}"><h2>{_e(t)}</h2>{b}</section>' for i, t, b in sec)
    return ("<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>Calibration report: {_e(cal.sensor_id)}</title>"
            f"<style>{_PAGE_CSS}{CSS}</style></head><body><main class=cf>{head}"
            f"{_summary_cards(d)}<nav>{nav}</nav>{body}</main></body></html>\n")  # fmt: skip


def _default_corner(cal: Calibration, flat: Mapping[str, Any]) -> list[str]:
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
    return (f'<div class="cf"><style>{CSS}</style>'
            f"<b>Calibration {_e(cal.sensor_id)}</b> — frame {_e(cal.frame)}, uncertainty "
            f"{_e(cal.uncertainty_method)}, fitted range {_e(lo_hi)}, raw units "
            f"{_e(cal.raw_units)}" + coefficient_table_html(cal)
            + "<details><summary>correlations</summary>"
            + _correlation_html(cal, min_correl) + "</details></div>")  # fmt: skip
