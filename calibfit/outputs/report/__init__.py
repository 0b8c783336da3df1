"""Reports of a calibration: text for the terminal, a self-contained HTML page, a PDF.

- :func:`fit_report` — the calibration as text (statistics, value ± std with
  a percentage, correlations, warnings), after lmfit's ``fit_report``.
- :func:`write_report` — the HTML or PDF report of a calibration, with
  optional recordings (timeline, residuals) and held-out data (validation).
- :func:`coefficient_table_html` — the coefficient table; with the
  header and correlations it is what IPython and Jupyter show for a
  :class:`Calibration` (``notebook_html``, registered by ``import calibfit``).

Numbers come from :mod:`calibfit.outputs.report.tables`, figures from
:mod:`calibfit.outputs.report.plots` (matplotlib, imported only when drawing).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from calibfit.core.calibration import Calibration
from calibfit.core.recording import Recording
from calibfit.io.atomic import atomic_write_text
from calibfit.outputs.report.build import ReportData, collect
from calibfit.outputs.report.html import coefficient_table_html, render_html
from calibfit.outputs.report.pdf import write_pdf
from calibfit.outputs.report.text import fit_report

__all__ = [
    "ReportData",
    "coefficient_table_html",
    "collect",
    "fit_report",
    "render_html",
    "write_report",
]


def write_report(
    cal: Calibration,
    path: str | os.PathLike[str],
    *,
    coeffs_path: str | os.PathLike[str] | None = None,
    data: Sequence[str | os.PathLike[str]] = (),
    heldout: Sequence[str | os.PathLike[str]] = (),
    recordings: Sequence[Recording] = (),
    heldout_recordings: Sequence[Recording] = (),
    pdf: bool | None = None,
    min_correl: float = 0.5,
    corner: Iterable[str] = (),
) -> ReportData:
    """Write the report of ``cal`` to ``path`` (HTML, or PDF by suffix), atomically.

    Parameters
    ----------
    cal : Calibration
    path : path
        Destination; a ``.pdf`` suffix writes a PDF unless ``pdf`` says otherwise.
    coeffs_path : path, optional
        The coefficient file ``cal`` was read from (hash, samples file).
    data, heldout : sequence of path
        Recording files: the fitted data (timeline, residuals) and held-out
        data (validation).
    recordings, heldout_recordings : sequence of Recording
        The same, already in memory.
    pdf : bool, optional
        Force PDF (True) or HTML (False); None decides by suffix.
    min_correl : float
        Correlations above this ``|ρ|`` are listed.
    corner : iterable of str
        Coefficients to draw corner plots of (with posterior samples).

    Returns
    -------
    ReportData
        What the report shows.
    """
    d = collect(cal, coeffs_path=coeffs_path, data=data, heldout=heldout,
                recordings=recordings, heldout_recordings=heldout_recordings)  # fmt: skip
    as_pdf = Path(path).suffix.lower() == ".pdf" if pdf is None else pdf
    corner = tuple(corner)
    if as_pdf:

        write_pdf(d, path, min_correl=min_correl, corner=corner)
    else:
        atomic_write_text(path, render_html(d, min_correl=min_correl, corner=corner))
    return d
