"""The tables of the HTML report: residuals, validation, cross-validation, MCMC, provenance.

Every function returns an :class:`~calibfit.outputs._html.Html` fragment built
from literal templates, with every value escaped on the way in
(:mod:`calibfit.outputs._html`); :mod:`calibfit.outputs.report.html` assembles
the page.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.io.samples import mcmc_diagnostics
from calibfit.outputs._html import Html
from calibfit.outputs.report._format import fmt_num
from calibfit.outputs.report.build import ReportData

__all__ = [
    "cross_validation_html",
    "kv_table",
    "mcmc_html",
    "overall_pass",
    "provenance_html",
    "residual_table",
    "validation_html",
]


def overall_pass(v: Mapping[str, Any]) -> bool | None:
    """The overall verdict of a validation summary, or None when it has none."""
    ov = v.get("overall")
    if isinstance(ov, Mapping) and isinstance(ov.get("pass"), bool):
        return ov["pass"]
    return v.get("pass") if isinstance(v.get("pass"), bool) else None


def kv_table(pairs: Iterable[tuple[str, str]]) -> Html:
    """A two-column table of (label, text) pairs."""
    rows = Html("").join(Html("<tr><th>{}</th><td>{}</td></tr>").format(k, v) for k, v in pairs)
    return Html('<table class="kv"><tbody>{}</tbody></table>').format(rows)


def residual_table(d: ReportData, heldout: bool) -> Html:
    """Per recording: windows, temperature range, RMS and worst norm and reference residuals."""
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
        rows.append(Html(
            "<tr><td>{}</td><td class=num>{}</td><td class=num>{}</td>"
            "<td class=num>{:.3g}</td><td class=num>{:.3g}</td><td class=num>{}</td></tr>"
        ).format(name, len(rs), trange, np.sqrt(np.mean(norm**2)), np.max(np.abs(norm)),
                 ref_rms))
    unit = res[0].unit if res else "mg"
    norm_s, ref_s = _RESIDUAL_SYMBOLS.get(unit, _RESIDUAL_SYMBOLS["mg"])
    return Html("<table><thead><tr><th>recording</th><th class=num>windows</th>"
                "<th class=num>T (°C)</th><th class=num>RMS {} ({})</th>"
                "<th class=num>max |{}| ({})</th><th class=num>RMS {} ({})</th></tr>"
                "</thead><tbody>{}</tbody></table>").format(norm_s, unit, norm_s, unit, ref_s,
                                                            unit, Html("").join(rows))


#: The norm and reference residuals' symbols by the residual unit (accelerometer: gravity,
#: magnetometer: the local field F, gyroscope: the table rate ω).
_RESIDUAL_SYMBOLS = {"mg": ("|A|−g", "|A−g·r|"), "µT": ("|m|−F", "|m−F·r|"),
                     "°/s": ("|Ω|−|ω|", "|Ω−ω|")}


_VAL_COLS = (
    ("poses", "windows"),
    ("temperature_c", "T (°C)"),
    ("extrapolated", "extrapolated"),
    ("norm_residual_mg_rms", "RMS |A|−g (mg)"),
    ("norm_limit_mg", "expected / limit"),
    ("reference_residual_mg_rms", "RMS |A−g·r| (mg)"),
    ("reference_limit_mg", "expected / limit"),
    ("rate_residual_dps_rms", "RMS |Ω−ω| (°/s)"),
    ("expected_rate_residual_dps_rms", "expected (°/s)"),
    ("norm_residual_ut_rms", "RMS |m|−F (µT)"),
    ("expected_norm_residual_ut_rms", "expected (µT)"),
    ("dip_residual_deg_rms", "RMS dip residual (°)"),
    ("pass", "verdict"),
)
_EXPECTED = {"norm_limit_mg": "expected_norm_residual_mg_rms",
             "reference_limit_mg": "expected_reference_residual_mg_rms"}  # fmt: skip


def _cell(key: str, x: Any, expected: Any = None) -> Html:
    if key in _EXPECTED:
        return Html("<td class=num>{} / {}</td>").format(fmt_num(expected, 3), fmt_num(x, 3))
    if key == "pass" and isinstance(x, bool):
        word = "pass" if x else "FAIL"
        return Html('<td class="{}">{}</td>').format(word.lower(), word)
    if isinstance(x, list) and len(x) == 2 and all(isinstance(v, int | float) for v in x):
        return Html("<td class=num>{:.1f} … {:.1f}</td>").format(x[0], x[1])
    if key == "extrapolated" and x is True:
        return Html('<td class="fail">yes</td>')
    return Html("<td class=num>{}</td>").format(fmt_num(x, 3))


def cross_validation_html(cv: Mapping[str, Any]) -> Html:
    """Leave-one-temperature-out: each plateau predicted by a fit on the others."""
    rows = []
    for f in cv.get("folds", []):
        if f.get("error"):
            rows.append(Html("<tr>{}{}{}<td colspan=5>fit failed: {}</td></tr>").format(
                _cell("temperature_c", f.get("temperature_c")), _cell("n", f.get("n_held")),
                _cell("n", f.get("n_fit")), f["error"]))
            continue
        cells = Html("").join(_cell(k, f.get(k)) for k in (
            "temperature_c", "n_held", "n_fit", "norm_residual_mg_rms",
            "expected_norm_residual_mg_rms", "reference_residual_mg_rms", "extrapolated", "pass"))
        rows.append(Html("<tr>{}<td>{}</td></tr>").format(cells, f.get("estimate") or ""))
    return Html(
        "<p>Each temperature plateau left out in turn, the coefficients refitted on the "
        "others (Laplace uncertainty, no MCMC) and the left-out plateau predicted: the "
        "residual a new temperature inside the range would get. End plateaus are predicted "
        "by extrapolation, so they are expected to do worse.</p>"
        "<table><thead><tr><th class=num>plateau (°C)</th><th class=num>windows held</th>"
        "<th class=num>windows fitted</th><th class=num>RMS |A|−g (mg)</th>"
        "<th class=num>expected (mg)</th><th class=num>RMS |A−g·r| (mg)</th>"
        "<th class=num>extrapolated</th><th>verdict</th><th>fit</th></tr></thead>"
        "<tbody>{}</tbody></table>"
        "<p>All plateaus: RMS |A|−g {} mg, RMS |A−g·r| {} mg.</p>"
    ).format(Html("").join(rows), fmt_num(cv.get("norm_residual_mg_rms"), 3),
             fmt_num(cv.get("reference_residual_mg_rms"), 3))


def _validation_rows(v: Mapping[str, Any]) -> Html:
    """The per-recording table (and the overall row) of a validation summary."""
    recs = v.get("recordings")
    rows_src = list(recs.items()) if isinstance(recs, Mapping) else []
    ov = v.get("overall")
    if isinstance(ov, Mapping):
        rows_src.append(("overall", ov))
    if not rows_src:
        return Html("")
    cols = [(k, t) for k, t in _VAL_COLS if any(isinstance(r, Mapping) and k in r and (
        r[k] is not None or k in ("pass", "extrapolated")) for _, r in rows_src)]  # fmt: skip
    head = Html("").join(Html("<th class=num>{}</th>").format(t) for _, t in cols)
    body = Html("").join(
        Html("<tr><td>{}</td>{}</tr>").format(
            Html("<b>overall</b>") if (name == "overall" and row is ov) else name,
            Html("").join(_cell(k, row.get(k), row.get(_EXPECTED.get(k, ""))) for k, _ in cols))
        for name, row in rows_src if isinstance(row, Mapping)
    )
    return Html("<table><thead><tr><th>recording</th>{}</tr></thead>"
                "<tbody>{}</tbody></table>").format(head, body)


def validation_html(v: Mapping[str, Any]) -> Html:
    """The held-out check: verdict, per-recording and per-temperature rows, limits."""
    parts = []
    ok = overall_pass(v)
    if ok is not None:
        parts.append(Html('<p>Overall verdict: <span class="{}">{}</span>. A recording passes '
                          "when its RMS residuals are within the limits (see docs/report.md).</p>"
                          ).format("pass" if ok else "fail", "PASS" if ok else "FAIL"))
    table = _validation_rows(v)
    if table:
        parts.append(table)
    temps = v.get("temperatures")
    if isinstance(temps, list) and len(temps) > 1:
        body = Html("").join(
            Html("<tr>{}</tr>").format(Html("").join(_cell(k, t.get(k)) for k in (
                "temperature_c", "windows", "norm_residual_mg_rms",
                "expected_norm_residual_mg_rms", "reference_residual_mg_rms", "extrapolated")))
            for t in temps if isinstance(t, Mapping)
        )  # fmt: skip
        parts.append(Html("<h3>By temperature</h3><table><thead><tr><th class=num>T (°C)</th>"
                          "<th class=num>windows</th><th class=num>RMS |A|−g (mg)</th>"
                          "<th class=num>expected (mg)</th><th class=num>RMS |A−g·r| (mg)</th>"
                          "<th class=num>extrapolated</th></tr></thead><tbody>{}</tbody></table>"
                          ).format(body))
    lim = v.get("limits")
    if isinstance(lim, Mapping):
        parts.append(Html("<p>Limits: {}.</p>").format(Html(", ").join(
            Html("{} = {}").format(str(k).replace("_", " "), fmt_num(x))
            for k, x in lim.items())))
    if not parts:
        parts.append(Html("<pre>{}</pre>").format(json.dumps(v, indent=2, default=str)))
    return Html("").join(parts)


def _mcmc_rows(per: Mapping[str, Mapping[str, Any]]) -> Html:
    """One row per sampled coefficient: τ, acceptance, steps, steps/τ, n_eff, converged."""
    rows = []
    for n, m in per.items():
        tau = np.asarray(_floats(m.get("tau", [np.nan])), dtype=float)
        tau_max = float(np.max(tau[np.isfinite(tau)])) if np.any(np.isfinite(tau)) else math.nan
        steps = m.get("n_steps")
        ratio = steps / tau_max if isinstance(steps, int | float) and not isinstance(
            steps, bool) and math.isfinite(tau_max) else math.nan  # fmt: skip
        conv = m.get("converged")
        cls = Html("") if conv is not False else Html(' class="warn"')
        rows.append(Html(
            "<tr{}><td><code>{}</code></td><td class=num>{}</td><td class=num>{}</td>"
            "<td class=num>{}</td><td class=num>{}</td><td class=num>{}</td><td>{}</td></tr>"
        ).format(cls, n, fmt_num(tau_max), fmt_num(m.get("acceptance")),
                 fmt_num(steps), fmt_num(ratio, 3), fmt_num(m.get("n_effective"), 3),
                 fmt_num(conv)))
    return Html("<table><thead><tr><th>coefficient</th><th class=num>max τ (steps)</th>"
                "<th class=num>acceptance</th><th class=num>steps</th>"
                "<th class=num>steps / τ</th><th class=num>effective samples</th>"
                "<th>converged</th></tr></thead><tbody>{}</tbody></table>"
                ).format(Html("").join(rows))


def _floats(x: Any) -> list[float]:
    """``x`` as a list of floats; anything that is not a number becomes NaN."""
    items = x if isinstance(x, list | tuple) else [x]
    return [float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan
            for v in items] or [math.nan]


def mcmc_html(d: ReportData) -> Html:
    """The MCMC diagnostics of the coefficient file's ``fit`` (any field may be hostile)."""
    diag = mcmc_diagnostics(d.cal.fit)
    per = {n: diag[n] for n in model.COEFF_NAMES if isinstance(diag.get(n), Mapping)}
    parts = []
    if per:
        parts.append(_mcmc_rows(per))
    flat = {k: v for k, v in diag.items() if k not in per and not isinstance(v, Mapping)}
    if flat:
        parts.append(kv_table((k.replace("_", " "), fmt_num(v) if not isinstance(v, list)
                                else ", ".join(fmt_num(x) for x in v)) for k, v in flat.items()))
    return Html("").join(parts)


def provenance_html(d: ReportData) -> Html:
    """Versions, seed, the fit's inputs with their hashes, the files this report read."""
    prov = d.cal.provenance
    pairs = [("calibfit version (fit)", fmt_num(prov.get("calibfit_version"))),
             ("seed", fmt_num(prov.get("seed")))]  # fmt: skip
    if d.coeffs_path:
        pairs.append(("coefficient file", f"{d.coeffs_path}  (sha256 {d.coeffs_sha256})"))
    if prov.get("recordings"):
        pairs.append(("recordings fitted", ", ".join(map(str, prov["recordings"]))))
    parts = [kv_table(pairs)]
    inputs = prov.get("inputs")
    if isinstance(inputs, list) and inputs:
        rows = Html("").join(
            Html("<tr><td>{}</td><td><code>{}</code></td></tr>").format(
                i.get("path", "?"), i.get("sha256", "")) if isinstance(i, Mapping)
            else Html("<tr><td>{}</td><td></td></tr>").format(i)
            for i in inputs
        )
        parts.append(Html("<h3>Input files of the fit</h3><table><thead><tr><th>file</th>"
                          "<th>sha256</th></tr></thead><tbody>{}</tbody></table>").format(rows))
    if d.inputs:
        rows = Html("").join(Html("<tr><td>{}</td><td><code>{}</code></td></tr>").format(p, h)
                             for p, h in d.inputs)
        parts.append(Html("<h3>Files read for this report</h3><table><thead><tr><th>file</th>"
                          "<th>sha256</th></tr></thead><tbody>{}</tbody></table>").format(rows))
    other = {k: v for k, v in prov.items() if k not in ("calibfit_version", "seed", "recordings",
                                                        "inputs")}  # fmt: skip
    if other:
        parts.append(Html("<details><summary>options and other provenance</summary><pre>"
                          "{}</pre></details>").format(json.dumps(other, indent=2, default=str)))
    return Html("").join(parts)
