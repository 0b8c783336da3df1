"""Fleet statistics and files of ``calibfit batch``: outliers, ``fleet.csv/json/html``.

The results of a batch are plain frozen records (:class:`UnitResult`, one
per unit, and :class:`FleetResult`); this module turns them into the fleet
table, flags outlier units by a robust z-score (median and MAD, within each
population of the same raw units and frame) and renders the self-contained
HTML page (matplotlib, imported only when drawing). It reads no recording
and runs no fit: :mod:`calibfit.app.batch` does. Every ``fleet.csv`` cell
goes through :func:`calibfit.io.safe_text.csv_cell` (no formula from a
hostile ``sensor_id``), every value of the page through
:mod:`calibfit.outputs._html`.
"""

from __future__ import annotations

import base64
import csv
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np

from calibfit import __version__
from calibfit.core import model
from calibfit.io.atomic import atomic_write_text
from calibfit.io.coefficients import jsonable
from calibfit.io.safe_text import csv_cell
from calibfit.outputs._html import Html, escape

__all__ = [
    "COEFFS_NAME",
    "DEFAULT_OUTLIER_Z",
    "FLEET_NAMES",
    "MIN_UNITS_FOR_OUTLIERS",
    "FleetResult",
    "UnitResult",
    "flag_outliers",
    "fleet_rows",
    "fleet_terms",
    "render_fleet_html",
    "robust_z",
    "write_fleet",
]

#: The coefficient file inside a unit's folder.
COEFFS_NAME: Final = "coefficients.json"
#: Fleet outputs in OUTDIR.
FLEET_NAMES: Final = ("fleet.csv", "fleet.json", "fleet.html")
#: Modified z-score threshold of Iglewicz and Hoaglin.
DEFAULT_OUTLIER_Z: Final = 3.5
#: Fewer fitted units than this in a population: no outlier flags.
MIN_UNITS_FOR_OUTLIERS: Final = 8

Status = Literal["ok", "skipped", "failed"]


@dataclass(frozen=True)
class UnitResult:
    """What happened to one unit.

    Attributes
    ----------
    sensor_id, folder : str
    status : {'ok', 'skipped', 'failed'}
        ``skipped``: its coefficient file was already up to date.
    inputs : tuple of (path, sha256)
    seed : int or None
        The unit's seed (:func:`unit_seed`).
    summary : dict
        Plain values for the fleet table (:func:`_summary`); empty when failed.
    error : str or None
        One line: the CalibfitError message, or ``internal error: Type: message``.
    report : str
        ``written``, ``kept`` (skipped unit), ``off``, ``unavailable: …`` or ``failed: …``.
    seconds : float
        Wall time of the unit on its worker.
    """

    sensor_id: str
    folder: str
    status: Status
    inputs: tuple[tuple[str, str], ...] = ()
    seed: int | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    report: str = "off"
    seconds: float = 0.0


@dataclass(frozen=True)
class FleetResult:
    """The outcome of :func:`fit_fleet`.

    Attributes
    ----------
    outdir : Path
    units : tuple of UnitResult
        Sorted by sensor_id (unreadable inputs last).
    outliers : dict
        ``sensor_id -> [(term, value, median, z), …]`` (:func:`flag_outliers`).
    outlier_z : float
    notes : tuple of str
        Populations too small for outlier flags, columns without spread.
    """

    outdir: Path
    units: tuple[UnitResult, ...]
    outliers: dict[str, list[tuple[str, float, float, float]]]
    outlier_z: float
    notes: tuple[str, ...] = ()

    @property
    def n_failed(self) -> int:
        """Units that failed."""
        return sum(u.status == "failed" for u in self.units)

    def count(self, status: Status) -> int:
        """Units with ``status``."""
        return sum(u.status == status for u in self.units)


# ----------------------------------------------------------------------------- outliers
def robust_z(values: Sequence[float]) -> tuple[Any, float, float]:
    """Modified z-scores ``0.6745·(x − median)/MAD`` (Iglewicz and Hoaglin).

    Parameters
    ----------
    values : sequence of float

    Returns
    -------
    z : ndarray
        NaN everywhere when MAD is 0 (no spread to judge by).
    median, mad : float
    """
    x = np.asarray(values, dtype=float)
    med = float(np.median(x))
    mad = float(np.median(np.abs(x - med)))
    if not mad > 0:
        return np.full(x.shape, np.nan), med, mad
    return 0.6744897501960817 * (x - med) / mad, med, mad


def _populations(results: Sequence[UnitResult]) -> dict[tuple[str, str], list[UnitResult]]:
    pops: dict[tuple[str, str], list[UnitResult]] = {}
    for u in results:
        if u.status != "failed" and u.summary:
            pops.setdefault((u.summary["raw_units"], u.summary["frame"]), []).append(u)
    return pops


def fleet_terms(units: Sequence[UnitResult]) -> list[tuple[str, int]]:
    """The (coefficient, k) terms of the fleet table: every C0, and Ck of thermal fleets."""
    thermal = any(u.summary.get("thermal") for u in units)
    return [(n, k) for n in model.COEFF_NAMES for k in range(model.N_TERMS if thermal else 1)]


def flag_outliers(
    results: Sequence[UnitResult], threshold: float = DEFAULT_OUTLIER_Z
) -> tuple[dict[str, list[tuple[str, float, float, float]]], list[str]]:
    """Units whose coefficient terms lie far from the fleet's, by robust z-score.

    Units are compared within their population (same ``raw_units`` and
    ``frame``); each term (every C0, and C1–C3 when any unit is thermal) is
    scored by :func:`robust_z`; a unit is an outlier when any
    ``|z| > threshold``. Populations of fewer than
    :data:`MIN_UNITS_FOR_OUTLIERS` units and terms without spread (MAD 0,
    e.g. the gauge terms of ``sensor-x-xy``) are not judged (noted).

    Parameters
    ----------
    results : sequence of UnitResult
    threshold : float

    Returns
    -------
    outliers : dict
        ``sensor_id -> [(term 'NAME.k', value, median, z), …]``.
    notes : list of str
    """
    out: dict[str, list[tuple[str, float, float, float]]] = {}
    notes: list[str] = []
    for (units_, frame), pop in sorted(_populations(results).items()):
        label = f"{len(pop)} unit(s) in {units_!r}, frame {frame}"
        if len(pop) < MIN_UNITS_FOR_OUTLIERS:
            notes.append(f"{label}: fewer than {MIN_UNITS_FOR_OUTLIERS}, no outlier flags")
            continue
        flat = []
        for name, k in fleet_terms(pop):
            z, med, _ = robust_z([u.summary["terms"][name][k] for u in pop])
            if z[0] != z[0]:  # NaN: no spread
                if k == 0:
                    flat.append(name)
                continue
            for u, zi in zip(pop, z, strict=True):
                if abs(zi) > threshold:
                    out.setdefault(u.sensor_id, []).append(
                        (f"{name}.{k}", u.summary["terms"][name][k], med, float(zi)))
        if flat:
            notes.append(f"{label}: no spread in {', '.join(flat)} (not judged)")
    return out, notes


# ----------------------------------------------------------------------------- fleet files
_STAT_COLS: Final = ("norm_residual_mg_rms", "reference_residual_mg_rms", "chi2_per_dof",
                     "windows", "n_temperatures", "warnings")  # fmt: skip


def fleet_rows(fleet: FleetResult) -> list[dict[str, Any]]:
    """One flat row per unit, as in ``fleet.csv`` (the columns of ``docs/batch.md``)."""
    terms = fleet_terms([u for u in fleet.units if u.summary])
    rows = []
    for u in fleet.units:
        s = u.summary
        row: dict[str, Any] = {"sensor_id": u.sensor_id, "folder": u.folder, "status": u.status,
                               "error": u.error or "", "frame": s.get("frame", ""),
                               "raw_units": s.get("raw_units", ""),
                               "uncertainty_method": s.get("uncertainty_method", "")}  # fmt: skip
        for name, k in terms:
            row[f"{name}.{k}"] = s["terms"][name][k] if s else None
        for col in _STAT_COLS:
            row[col] = s.get(col)
        flags = fleet.outliers.get(u.sensor_id, [])
        row["outlier"] = bool(flags)
        row["outlier_terms"] = ";".join(t for t, *_ in flags)
        row["report"] = u.report
        row["seed"] = u.seed
        row["seconds"] = round(u.seconds, 3)
        row["inputs"] = ";".join(p for p, _ in u.inputs)
        row["input_sha256"] = ";".join(h for _, h in u.inputs)
        rows.append(row)
    return rows


def _csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: csv_cell(v) for k, v in r.items()})
    return buf.getvalue()


def _json_doc(fleet: FleetResult, meta: Mapping[str, Any]) -> dict[str, Any]:

    units = []
    for u in fleet.units:
        units.append({
            "sensor_id": u.sensor_id, "folder": u.folder, "status": u.status, "error": u.error,
            "coefficients_file": f"{u.folder}/{COEFFS_NAME}" if u.summary else None,
            **{k: v for k, v in u.summary.items()},
            "outlier": [{"term": t, "value": v, "median": m, "z": z}
                        for t, v, m, z in fleet.outliers.get(u.sensor_id, [])],
            "report": u.report, "seed": u.seed, "seconds": u.seconds,
            "inputs": [{"path": p, "sha256": h} for p, h in u.inputs],
        })  # fmt: skip
    return {
        "format": "calibfit.fleet", "format_version": 1, "calibfit_version": __version__,
        "outlier_z": fleet.outlier_z, **dict(meta),
        "counts": {s: fleet.count(s) for s in ("ok", "skipped", "failed")},
        "notes": list(fleet.notes), "units": units,
    }  # fmt: skip


def write_fleet(fleet: FleetResult, meta: Mapping[str, Any] | None = None) -> tuple[Path, ...]:
    """Write ``fleet.csv``, ``fleet.json`` and ``fleet.html`` into ``fleet.outdir``, atomically.

    Parameters
    ----------
    fleet : FleetResult
    meta : mapping, optional
        Extra top-level keys of ``fleet.json`` (seed, options, inputs).

    Returns
    -------
    tuple of Path
    """
    rows = fleet_rows(fleet)
    paths = tuple(fleet.outdir / n for n in FLEET_NAMES)
    atomic_write_text(paths[0], _csv_text(rows))
    doc = jsonable(_json_doc(fleet, meta or {}))
    atomic_write_text(paths[1], json.dumps(doc, indent=1, allow_nan=False) + "\n")
    atomic_write_text(paths[2], render_fleet_html(fleet, rows))
    return paths


# ----------------------------------------------------------------------------- fleet.html
_CSS: Final = Html("""body{font:14px/1.45 system-ui,sans-serif;margin:2em auto;max-width:1100px;
color:#222831;padding:0 1em}h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:12px;margin:.5em 0}td,th{border:1px solid #ccd;
padding:2px 6px;text-align:left}th{background:#eef1f5}td.n{text-align:right;
font-variant-numeric:tabular-nums}.bad{color:#b3261e}.flag{background:#fde7e4}
.note{color:#555}img{max-width:100%}""")


def _num(x: Any, sig: int = 6) -> Html:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return escape(x)
    return Html("{:.{}g}").format(x, sig)


def _term_unit(name: str, k: int, raw_units: str) -> str:
    base = {"M": "", "S": f"{raw_units} per m/s²", "B": raw_units}[name[0]]
    per = "" if k == 0 else "/°C" if k == 1 else f"/°C{'²³'[k - 2]}"
    return f"{base}{per}" if base else (f"1{per}" if per else "1")


def _distribution_png(pop: Sequence[UnitResult], terms: Sequence[tuple[str, int]],
                      flagged: Mapping[str, list], title: str) -> str:  # fmt: skip
    """A grid of histograms with a strip of every unit below; outliers in red. Base64 PNG."""
    from matplotlib.figure import Figure  # matplotlib (~0.3 s) loads only when a figure is drawn

    # matplotlib (~0.3 s) loads only when a figure is drawn
    from matplotlib.ticker import MaxNLocator

    ncol = 4
    nrow = -(-len(terms) // ncol)
    fig = Figure(figsize=(11, 2.1 * nrow), layout="constrained")
    fig.suptitle(title, fontsize=10)
    raw_units = pop[0].summary["raw_units"]
    for i, (name, k) in enumerate(terms):
        ax = fig.add_subplot(nrow, ncol, i + 1)
        x = np.array([u.summary["terms"][name][k] for u in pop])
        bad = np.array([any(t == f"{name}.{k}" for t, *_ in flagged.get(u.sensor_id, []))
                        for u in pop])  # fmt: skip
        ax.hist(x, bins=min(30, max(5, len(x) // 3)), color="#9ec5e8", edgecolor="#1f4e79",
                linewidth=0.5)  # fmt: skip
        hi = ax.get_ylim()[1]
        # deterministic jitter (golden-ratio sequence): a strip plot without random draws
        jit = -(hi * 0.08) * (1 + ((np.arange(len(x)) * 0.6180339887) % 1.0))
        ax.scatter(x[~bad], jit[~bad], s=6, color="#222831", alpha=0.6, linewidths=0)
        ax.scatter(x[bad], jit[bad], s=18, color="#b3261e", marker="^", linewidths=0)
        ax.set_ylim(-hi * 0.2, hi)
        ax.set_yticks([])
        ax.set_title(f"{name}.{k}  [{_term_unit(name, k, raw_units)}]", fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.tick_params(labelsize=7)
        ax.xaxis.get_offset_text().set_fontsize(7)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _table(head: Sequence[str], rows: Sequence[Sequence[Html]],
           classes: Sequence[str] = ()) -> Html:  # fmt: skip
    th = Html("").join(Html("<th>{}</th>").format(h) for h in head)
    body = []
    for i, r in enumerate(rows):
        cls = Html(' class="{}"').format(classes[i]) if i < len(classes) and classes[i] else ""
        body.append(Html("<tr{}>{}</tr>").format(cls, Html("").join(r)))
    return Html("<table><tr>{}</tr>{}</table>").format(th, Html("").join(body))


def _failed_html(failed: Sequence[UnitResult]) -> Html:
    return Html("<h2>Failed units</h2>") + _table(("sensor_id", "inputs", "error"), [
        (Html("<td>{}</td>").format(u.sensor_id or "(unreadable)"),
         Html("<td>{}</td>").format(Html("<br>").join(p for p, _ in u.inputs)),
         Html("<td class='bad'>{}</td>").format(u.error)) for u in failed])  # fmt: skip


def _outliers_html(fleet: FleetResult) -> Html:
    trs = [(Html("<td>{}</td>").format(sid), Html("<td>{}</td>").format(t),
            Html("<td class='n'>{}</td>").format(_num(v)),
            Html("<td class='n'>{}</td>").format(_num(m)),
            Html("<td class='n'>{:+.1f}</td>").format(z))
           for sid, flags in sorted(fleet.outliers.items())
           for t, v, m, z in flags]  # fmt: skip
    return Html("<h2>Outlier units</h2>") + _table(
        ("sensor_id", "term", "value", "fleet median", "z"), trs)


def _distributions_html(fleet: FleetResult) -> Html:
    parts = []
    for (units_, frame), pop in sorted(_populations(fleet.units).items()):
        terms = fleet_terms(pop)
        by_k: dict[int, list[tuple[str, int]]] = {}
        for t in terms:
            by_k.setdefault(t[1], []).append(t)
        parts.append(Html("<h2>Coefficient distributions: {} unit(s), raw units {}, frame {}"
                          "</h2>").format(len(pop), units_, frame))
        for k, ts in sorted(by_k.items()):
            png = _distribution_png(pop, ts, fleet.outliers, f"C{k} of every coefficient")
            parts.append(Html("<img alt='distribution of C{} of every coefficient' "
                              "src='data:image/png;base64,{}'>").format(k, png))
    return Html("").join(parts)


def _units_html(rows: Sequence[Mapping[str, Any]]) -> Html:
    cols = ("sensor_id", "status", "frame", "norm_residual_mg_rms", "reference_residual_mg_rms",
            "chi2_per_dof", "windows", "warnings", "outlier_terms", "report")  # fmt: skip
    trs, classes = [], []
    for r in rows:
        link = (Html("<a href='{}/{}'>{}</a>").format(r["folder"], COEFFS_NAME, r["sensor_id"])
                if r["status"] != "failed" else escape(r["sensor_id"] or "(unreadable)"))
        cells = [Html("<td>{}</td>").format(link)] + [
            Html("<td class='n'>{}</td>").format(_num(r[col], 4))
            if isinstance(r[col], int | float) and not isinstance(r[col], bool)
            else Html("<td>{}</td>").format(escape(r[col])) for col in cols[1:]
        ]  # fmt: skip
        trs.append(cells)
        classes.append("flag" if r["outlier"] else "bad" if r["status"] == "failed" else "")
    return Html("<h2>All units</h2>") + _table(cols, trs, classes)


def render_fleet_html(fleet: FleetResult, rows: Sequence[Mapping[str, Any]]) -> str:
    """The self-contained fleet page (no external resource; figures as base64 PNG).

    Every value is escaped on its way into the page (:mod:`calibfit.outputs._html`).

    Parameters
    ----------
    fleet : FleetResult
    rows : sequence of mapping
        :func:`fleet_rows` of ``fleet``.

    Returns
    -------
    str
    """
    c = {s: fleet.count(s) for s in ("ok", "skipped", "failed")}
    parts = [Html("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
                  "<title>calibfit fleet: {n} units</title><style>{css}</style>"
                  "</head><body><h1>Fleet calibration: {n} unit(s)</h1>"
                  "<p>{ok} fitted, {skipped} up to date (skipped), "
                  "<span class='{bad}'>{failed} failed</span>; "
                  "{outliers} outlier unit(s) at |z| &gt; {z:g} "
                  "(modified z-score 0.6745·(x − median)/MAD). calibfit {version}, "
                  "output {outdir}.</p>").format(
        n=len(fleet.units), css=_CSS, ok=c["ok"], skipped=c["skipped"],
        bad="bad" if c["failed"] else "", failed=c["failed"], outliers=len(fleet.outliers),
        z=fleet.outlier_z, version=__version__, outdir=fleet.outdir)]  # fmt: skip
    parts += [Html("<p class='note'>{}</p>").format(n) for n in fleet.notes]
    failed = [u for u in fleet.units if u.status == "failed"]
    if failed:
        parts.append(_failed_html(failed))
    if fleet.outliers:
        parts.append(_outliers_html(fleet))
    parts.append(_distributions_html(fleet))
    parts.append(_units_html(rows))
    parts.append(Html("</body></html>\n"))
    return str(Html("").join(parts))
