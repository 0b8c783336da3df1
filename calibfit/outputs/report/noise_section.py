"""The report's noise section (``calibfit report --noise NOISE.json``): a table and the figure.

A function of the noise file's object (schema ``calibfit-noise/1``,
``docs/noise.md``): per recording and axis the white noise N, the bias
instability B and its τ, the random walk K, the optimal averaging time and
the window check, then the Allan-deviation figure.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from calibfit.outputs._html import Html

__all__ = ["noise_html", "noise_rows", "noise_text"]

_COLUMNS = ("recording", "axis", "N [raw·√s]", "B [raw]", "τ_B [s]", "K [raw/√s]",
            "τ_opt [s]", "N_window/N")


def _pm(term: Mapping[str, Any]) -> str:
    if not term["resolved"]:
        return "—"
    std = term.get("std")
    return f"{term['value']:.4g}" + (f" ± {std:.2g}" if std is not None else "")


def _g(v: float | None) -> str:
    return "—" if v is None else f"{v:.3g}"


def noise_rows(doc: Mapping[str, Any]) -> list[tuple[str, ...]]:
    """One row per recording and axis, as the table shows it."""
    rows = []
    for name, rec in doc["recordings"].items():
        for axis, a in rec["axes"].items():
            t, c = a["terms"], a.get("window_check", {})
            ratio = c.get("ratio")
            rows.append((name, axis, _pm(t["white"]), _pm(t["bias_instability"]),
                         _g(a.get("bias_instability_tau_s")), _pm(t["random_walk"]),
                         _g(a.get("optimal_tau_s")),
                         "—" if ratio is None else f"{ratio:.3f} ± {c.get('ratio_sd', 0):.3f}"))
    return rows


def noise_text(doc: Mapping[str, Any]) -> str:
    """The table as text (the text and PDF reports)."""
    rows = [_COLUMNS, *noise_rows(doc)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(_COLUMNS))]
    lines = ["[[Noise (Allan deviation, docs/noise.md)]]"]
    lines += ["    " + "  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True))
              for r in rows]
    return "\n".join(lines) + "\n"


def noise_html(doc: Mapping[str, Any], figure_html: Html) -> Html:
    """The section's body: the lead, the table and the figure (already rendered)."""
    head = Html("").join(Html("<th>{}</th>").format(c) for c in _COLUMNS)
    body = Html("").join(
        Html("<tr>{}</tr>").format(Html("").join(Html("<td>{}</td>").format(v) for v in r))
        for r in noise_rows(doc))
    return Html(
        '<p class="lead">From the noise file: the IEEE 952 Allan-variance terms of each axis '
        "in raw units (± bootstrap standard deviation; — not resolved), the averaging time "
        "beyond which holding longer buys under 1 %, and the white noise the fit's window "
        "covariance implies over N.</p><table><thead><tr>{}</tr></thead><tbody>{}</tbody>"
        "</table>{}").format(head, body, figure_html)
