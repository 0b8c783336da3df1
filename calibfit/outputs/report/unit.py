"""One report for a whole unit: a section per sensor (``calibfit report A.json --also G.json``).

Each sensor's part is what its own report shows (coefficients in its units,
fit statistics, data and residuals, validation, posterior, provenance), built
by :func:`calibfit.outputs.report.build.collect` with the recordings read for
that sensor (``sensor=cal.sensor_type``, as ``apply --also`` does), under one
header and one table of contents.
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Iterable, Sequence

from calibfit import __version__
from calibfit.io.atomic import atomic_path, atomic_write_text
from calibfit.outputs._html import Html
from calibfit.outputs.report.build import ReportData
from calibfit.outputs.report.html import _PAGE_CSS, CSS, _sections, _summary_cards
from calibfit.outputs.report.pdf import pdf_pages
from calibfit.outputs.report.text import fit_report

__all__ = ["SENSOR_TITLES", "render_unit_html", "unit_text", "write_unit_pdf", "write_unit_report"]

#: The heading of each sensor's part.
SENSOR_TITLES = {"accelerometer": "Accelerometer", "gyroscope": "Gyroscope",
                 "magnetometer": "Magnetometer"}


def _unit_name(ds: Sequence[ReportData]) -> str:
    ids = list(dict.fromkeys(d.cal.sensor_id for d in ds))
    return " / ".join(ids)


def _part_head(d: ReportData) -> Html:
    cal = d.cal
    return Html('<p class="sub">{} {}, {}, frame {}, raw units {} → {}, B_D = {}.</p>').format(
        cal.sensor_id, cal.sensor_type, cal.model_name, cal.frame, cal.raw_units, cal.units_out,
        ", ".join(f"{x:g}" for x in cal.b_d))


def render_unit_html(ds: Sequence[ReportData], *, min_correl: float = 0.5,
                     corner: Iterable[str] = (), generated: str | None = None) -> str:
    """The report page of a unit: one part per sensor, in the order given.

    Parameters
    ----------
    ds : sequence of ReportData
        One per sensor (:func:`~calibfit.outputs.report.build.collect`), at most
        one per sensor type.
    min_correl : float
        Correlations above this ``|ρ|`` are listed.
    corner : iterable of str
        Coefficients to draw corner plots of, in every part with posterior
        samples; empty: each part's two most correlated.
    generated : str, optional
        Timestamp printed in the header; now (UTC) when None.

    Returns
    -------
    str
        A complete HTML document, without any external resource. Every id
        of a part is prefixed with its sensor type (``gyroscope-coefficients``).
    """
    when = generated or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    corner = tuple(corner)
    nav = Html("")
    body = Html("")
    for d in ds:
        kind = d.cal.sensor_type
        title = SENSOR_TITLES.get(kind, kind)
        sec = _sections(d, min_correl, corner)
        nav += Html('<a href="#{}"><b>{}</b></a>').format(kind, title)
        nav += Html("").join(Html('<a href="#{}-{}">{}</a>').format(kind, i, t)
                             for i, t, _ in sec)
        parts = Html("").join(Html('<section id="{}-{}"><h3>{}: {}</h3>{}</section>').format(
            kind, i, title, t, b) for i, t, b in sec)
        body += Html('<section id="{}"><h2>{}: {}</h2>{}{}{}</section>').format(
            kind, title, d.cal.sensor_id, _part_head(d), _summary_cards(d), parts)
    name = _unit_name(ds)
    sensors = ", ".join(SENSOR_TITLES.get(d.cal.sensor_type, d.cal.sensor_type).lower()
                        for d in ds)
    head = Html('<h1>Calibration report: {}</h1><p class="sub">One unit, {} sensor(s): {}. '
                "Generated {} by calibfit {}.</p>").format(name, len(ds), sensors, when,
                                                          __version__)
    page = Html("<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
                '<meta name="viewport" content="width=device-width, initial-scale=1">'
                "<title>Calibration report: {}</title>"
                "<style>{}{}</style></head><body><main class=cf>{}"
                "<nav>{}</nav>{}</main></body></html>\n").format(
        name, _PAGE_CSS, CSS, head, nav, body)
    return str(page)


def unit_text(ds: Sequence[ReportData], *, min_correl: float = 0.5) -> str:
    """The text report of a unit: each sensor's text report under a ``==== Sensor`` line.

    Parameters
    ----------
    ds : sequence of ReportData
    min_correl : float

    Returns
    -------
    str
    """
    out = []
    for d in ds:
        title = SENSOR_TITLES.get(d.cal.sensor_type, d.cal.sensor_type)
        out.append(f"==== {title} ({d.cal.units_out}) ====\n")
        out.append(fit_report(d.cal, min_correl=min_correl))
        out += [f"note: {n}\n" for n in d.notes]
    return "".join(out)


def write_unit_pdf(ds: Sequence[ReportData], path: str | os.PathLike[str], *,
                   min_correl: float = 0.5, corner: Iterable[str] = ()) -> None:
    """Write the unit's report as one PDF, atomically: each sensor's pages in turn.

    Parameters
    ----------
    ds : sequence of ReportData
    path : path
    min_correl : float
    corner : iterable of str
    """
    # matplotlib (~0.3 s) loads only when a figure is drawn
    from matplotlib.backends.backend_pdf import PdfPages

    corner = tuple(corner)
    with atomic_path(path) as tmp, PdfPages(tmp) as pdf:
        for d in ds:
            title = SENSOR_TITLES.get(d.cal.sensor_type, d.cal.sensor_type)
            for fig in pdf_pages(d, min_correl=min_correl, corner=corner,
                                 title=f"==== {title} ({d.cal.units_out}) ===="):
                pdf.savefig(fig)
        info = pdf.infodict()
        info["Title"] = f"Calibration report: {_unit_name(ds)}"
        info["Creator"] = "calibfit"


def write_unit_report(ds: Sequence[ReportData], path: str | os.PathLike[str], *,
                      min_correl: float = 0.5, corner: Iterable[str] = ()) -> None:
    """Write the unit's report, atomically: a PDF when ``path`` ends in ``.pdf``, else HTML.

    Parameters
    ----------
    ds : sequence of ReportData
        One per sensor.
    path : path
    min_correl : float
    corner : iterable of str
    """
    if str(path).lower().endswith(".pdf"):
        write_unit_pdf(ds, path, min_correl=min_correl, corner=corner)
    else:
        atomic_write_text(path, render_unit_html(ds, min_correl=min_correl, corner=corner))
