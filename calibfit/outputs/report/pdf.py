"""The PDF report: the text report on the first pages, then every figure (PdfPages)."""

from __future__ import annotations

import os
from collections.abc import Iterable

from calibfit.io.atomic import atomic_path
from calibfit.outputs.noise_plot import noise_figure
from calibfit.outputs.report import plots
from calibfit.outputs.report.build import ReportData
from calibfit.outputs.report.html import default_corner
from calibfit.outputs.report.noise_section import noise_text
from calibfit.outputs.report.tables import coefficient_rows
from calibfit.outputs.report.text import fit_report

__all__ = ["pdf_pages", "write_pdf"]

_LINES_PER_PAGE = 62


def pdf_pages(
    d: ReportData, *, min_correl: float = 0.5, corner: Iterable[str] = (),
    title: str | None = None,
) -> list:  # fmt: skip
    """The pages of one calibration's PDF report: text pages, then every figure.

    Parameters
    ----------
    d : ReportData
    min_correl : float
        Correlation threshold of the text part.
    corner : iterable of str
        Coefficients to draw corner plots of (when samples exist).
    title : str, optional
        A first line of the text (a unit's report names the sensor).

    Returns
    -------
    list of matplotlib.figure.Figure
    """
    text = (f"{title}\n" if title else "") + fit_report(d.cal, min_correl=min_correl)
    if d.noise is not None:
        text += noise_text(d.noise)
    if d.notes:
        text += "[[Notes on this report]]\n" + "".join(f"    {n}\n" for n in d.notes)
    lines = text.splitlines()
    pages = [plots.text_page("\n".join(lines[start : start + _LINES_PER_PAGE]))
             for start in range(0, len(lines), _LINES_PER_PAGE)]
    figs = []
    if d.recordings:
        figs.append(plots.timeline_figure(d.recordings, d.windows))
        if d.residuals:
            figs.append(plots.residual_figure(d.residuals))
    flat = d.posterior.flat if d.posterior is not None else None
    if d.cal.is_thermal or d.stage1:
        figs.append(plots.thermal_figure(d.cal, d.stage1, flat))
    if flat:
        for n in list(corner) or default_corner(d.cal, flat):
            if n in flat:
                units = [r.unit for r in coefficient_rows(d.cal) if r.name == n]
                figs.append(plots.corner_figure(flat[n], n, units))
    if d.heldout_residuals:
        figs.append(plots.residual_figure(d.heldout_residuals,
                                          "Held-out data: norm residual per window"))
    if d.noise is not None:
        figs.append(noise_figure(d.noise))
    return pages + figs


def write_pdf(
    d: ReportData, path: str | os.PathLike[str], *, min_correl: float = 0.5,
    corner: Iterable[str] = (),
) -> None:  # fmt: skip
    """Write the report as a PDF, atomically.

    Parameters
    ----------
    d : ReportData
    path : path
        Destination.
    min_correl : float
        Correlation threshold of the text part.
    corner : iterable of str
        Coefficients to draw corner plots of (when samples exist).
    """
    # matplotlib (~0.3 s) loads only when a figure is drawn
    from matplotlib.backends.backend_pdf import PdfPages

    with atomic_path(path) as tmp, PdfPages(tmp) as pdf:
        for fig in pdf_pages(d, min_correl=min_correl, corner=corner):
            pdf.savefig(fig)
        info = pdf.infodict()
        info["Title"] = f"Calibration report: {d.cal.sensor_id}"
        info["Creator"] = "calibfit"
