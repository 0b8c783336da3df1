"""Whether static windows hold one orientation, judged against the recording's own 1 g.

A single-orientation soak drifts by a few mg through the temperatures, a
tumble's window means differ by about one field magnitude. The test needs the
raw size of that magnitude, *one g in raw units*, which must not come from the
spread of the windows themselves (a soak's spread is its thermal drift, so a
soak would then "hold several orientations"). :func:`one_g_raw` takes it from
what the recording says:

- ``raw_units`` in m/s² (any spelling the exporters accept): ``g_local``;
  ``g``: 1; ``mg``: 1000;
- otherwise (counts, volts, …): the median over the windows of the raw
  magnitude ``|V̄ − B_D|``. At rest the output is ``|S|·g`` plus the bias,
  and a MEMS bias is a few per cent of 1 g at most, so this is the nominal
  scale times ``g`` to that accuracy, whatever the orientation.

Windows are one orientation (:func:`single_orientation`) when they share one
``reference`` row or, without references, when every window mean lies within
:data:`SAME_ORIENTATION_G` (a quarter of 1 g, about 14° of tilt) of their mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np

from calibfit.windows.static import StaticWindow

__all__ = ["SAME_ORIENTATION_G", "by_recording", "one_g_raw", "single_orientation"]

#: Window means within this fraction of 1 g of their mean are one orientation (≈ 14°).
SAME_ORIENTATION_G: Final = 0.25

_MS2: Final = ("m/s^2", "m/s2", "m s^-2", "m s-2", "m/s/s")
_PER_G: Final = {"g": 1.0, "mg": 1000.0}


def one_g_raw(windows: Sequence[StaticWindow], raw_units: str | None = None) -> float:
    """The raw size of one field magnitude (1 g) of the recordings of ``windows``.

    Parameters
    ----------
    windows : sequence of StaticWindow
        At least one.
    raw_units : str, optional
        The recordings' ``raw_units``; None or a unit without a nominal scale
        (counts, V): the windows' median raw magnitude ``|V̄ − B_D|``.

    Returns
    -------
    float
        Raw units per 1 g (positive; 1.0 when every window reads exactly ``B_D``).
    """
    units = (raw_units or "").strip().lower()
    if units in _MS2:
        return float(np.median([w.g_local for w in windows]))
    if units in _PER_G:
        return _PER_G[units]
    mag = np.median([np.linalg.norm(np.asarray(w.mean) - w.b_d) for w in windows])
    return float(mag) if mag > 0 else 1.0


def single_orientation(ws: Sequence[StaticWindow], one_g: float) -> bool:
    """Whether the windows hold one orientation.

    Parameters
    ----------
    ws : sequence of StaticWindow
    one_g : float
        Raw units per 1 g (:func:`one_g_raw`).

    Returns
    -------
    bool
        One distinct ``reference`` row when every window has one; otherwise
        every window mean within ``SAME_ORIENTATION_G · one_g`` of their mean.
    """
    refs = [w.reference for w in ws]
    if refs and all(r is not None for r in refs):
        return len({tuple(np.round(r, 3)) for r in refs}) == 1  # type: ignore[arg-type]
    m = np.array([w.mean for w in ws])
    return bool(np.max(np.linalg.norm(m - m.mean(axis=0), axis=1)) < SAME_ORIENTATION_G * one_g)


def by_recording(windows: Sequence[StaticWindow]) -> dict[tuple[str, str], list[StaticWindow]]:
    """The windows of each recording (keyed by source and name), in order."""
    out: dict[tuple[str, str], list[StaticWindow]] = {}
    for w in windows:
        out.setdefault((w.source, w.recording), []).append(w)
    return out
