"""What a rate-table plan must give a gyroscope fit, and what it leaves open when it does not.

A gyroscope on a rate table presents, in each constant-rate window, the
table's angular velocity ``ω_p`` (``rate_reference``, rad/s, platform frame).
The fit is then the accelerometer's known-reference fit with the field
``g_local · reference = 1 · ω_p``: the inverse model ``V = B_D + B − L·ω_p``
(``L = diag(S)·M⁻¹``) is linear in the 9 terms of ``L`` and the 3 of ``B``,
and the windows' mean outputs fix them when the rates ``ω_p`` span three
dimensions around their mean (an affine span: ``B`` takes the fourth).

A plan that turns the unit about one axis only (``ω_p`` all along one line)
fixes one column of ``L`` and the bias: the scale factors and misalignments
of the other two axes are left open. A plan that turns it about two axes
leaves the third column open. :func:`check_sensor_plan` refuses both,
naming the axes the rates cover and what is left open, before any fit.

Earth's rotation (15.04 °/h, 7.29e-5 rad/s) is part of what a gyroscope
measures; calibfit takes ``rate_reference`` as the whole angular velocity
in inertial space, so a lab that wants it in the reference adds it to each
row (its component in the platform frame). Left out, it shifts the fitted
bias by at most 7.3e-5 rad/s (the static windows) and the scale factors by
a part in 10⁴ or less at table rates of a few °/s and up: below the bias
instability of most MEMS gyroscopes (say so in the docs).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calibfit.core.errors import IdentifiabilityError
from calibfit.core.rules import RecordingHeader
from calibfit.windows.static import StaticWindow

__all__ = ["RATE_SPAN_RTOL", "check_rate_plan", "check_sensor_plan"]

#: A direction of the rates' spread smaller than this fraction of the largest is not covered.
RATE_SPAN_RTOL = 1e-3
_AXES = "xyz"


def _axis_words(v: np.ndarray) -> str:
    """A direction as words: ``'z'`` when it is (nearly) a platform axis, else its components."""
    v = v / np.linalg.norm(v)
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) > 0.99:
        return f"platform {_AXES[k]}"
    return "[" + ", ".join(f"{x:.2f}" for x in v) + "]"


def check_rate_plan(windows: Sequence[StaticWindow]) -> None:
    """Refuse rate-table windows whose rates do not span three axes.

    Parameters
    ----------
    windows : sequence of StaticWindow
        Each with its table rate as ``g_local · reference`` (rad/s).

    Raises
    ------
    IdentifiabilityError
        Rates about one axis only, or in one plane; the message names the
        axes covered and the coefficients left open.
    """
    w0 = windows[0]
    rates = np.array([w.g_local * w.reference for w in windows])
    spread = rates - rates.mean(axis=0)
    _, sv, vt = np.linalg.svd(spread, full_matrices=True)
    top = float(sv[0]) if sv.size else 0.0
    rank = int(np.sum(sv > RATE_SPAN_RTOL * top)) if top > 0 else 0
    if rank == 3:
        return
    if rank == 0:
        what = ("every window has the same table rate: the scale factors and misalignments "
                "are all left open (only the bias is seen)")
    elif rank == 1:
        what = (f"rates about one axis only ({_axis_words(vt[0])}): the scale factors and "
                "misalignments of the two other axes are left open; add rates about two more "
                "axes (turn the unit on the table)")
    else:
        what = (f"rates in one plane only (about {_axis_words(vt[0])} and "
                f"{_axis_words(vt[1])}): the scale factor and misalignments of the axis "
                f"along {_axis_words(vt[2])} are left open; add rates about it")
    raise IdentifiabilityError(f"rate-table plan cannot determine the gyroscope: {what}",
                               file=w0.source or None, recording=w0.recording,
                               field="rate_reference")


def check_sensor_plan(windows: Sequence[StaticWindow], header: RecordingHeader) -> None:
    """What the sensor's reference needs of the windows, before the fit.

    A gyroscope needs a rate table (``pose`` with ``rate_reference``) whose
    rates span three axes (:func:`check_rate_plan`); the accelerometer and the
    magnetometer need nothing more here.

    Parameters
    ----------
    windows : sequence of StaticWindow
    header : RecordingHeader
        Any recording of the sensor.

    Raises
    ------
    IdentifiabilityError
        A gyroscope without table rates, or a plan that leaves an axis open.
    """
    if header.sensor != "gyroscope":
        return
    missing = [w for w in windows if w.reference is None]
    if missing:
        w = missing[0]
        raise IdentifiabilityError(
            "a gyroscope fit needs a rate table: constant-rate windows labelled by 'pose' "
            "with their rates in 'rate_reference' (rad/s); this recording has none",
            file=w.source or None, recording=w.recording, field="rate_reference")
    check_rate_plan(windows)
