"""Stage 1 of the thermal fit: one tumble fit per temperature group."""

from __future__ import annotations

from collections.abc import Sequence

from calibfit.core.errors import IdentifiabilityError
from calibfit.core.options import TumbleOptions
from calibfit.core.sensor import ACCELEROMETER, Sensor
from calibfit.fit.grouping import TemperatureGroup
from calibfit.fit.orientation import one_g_raw, single_orientation
from calibfit.fit.polynomial import location
from calibfit.fit.tumble import TumbleFit, fit_tumble
from calibfit.windows.static import StaticWindow

__all__ = ["field_raw", "fit_stage1", "single_orientation"]


#: The raw size of 1 g (kept under its old name for the callers of stage 1).
field_raw = one_g_raw


def _single_orientation_error(g: TemperatureGroup) -> IdentifiabilityError:
    return IdentifiabilityError(
        f"the static windows at {g.temperature_c:.1f} °C hold a single orientation: "
        "a full thermal model (M, S and B at every temperature) needs a tumble at "
        "each temperature; a single-orientation soak only shows the drift of the raw "
        "output along that orientation (the bias tempcos, with the scale tempco "
        "projected on the soak direction). Use --bias-only with a base tumble",
        field="temperature", **location(g.windows),
    )


def fit_stage1(groups: Sequence[TemperatureGroup], tumble: TumbleOptions,
               all_windows: Sequence[StaticWindow], *,
               sensor: Sensor = ACCELEROMETER) -> tuple[TumbleFit, ...]:
    """A tumble fit per group; a single-orientation group is refused with what is observable.

    Parameters
    ----------
    groups : sequence of TemperatureGroup
    tumble : TumbleOptions
    all_windows : sequence of StaticWindow
        Every window (their raw magnitude sets the raw size of 1 g, :func:`one_g_raw`).
    sensor : Sensor

    Returns
    -------
    tuple of TumbleFit
        One per group, in order.

    Raises
    ------
    IdentifiabilityError
        A group that cannot be fitted, named by its temperature range.
    """
    out = []
    scale = field_raw(all_windows)
    for g in groups:
        try:
            out.append(fit_tumble(g.windows, tumble, sensor=sensor))
        except IdentifiabilityError as exc:
            if single_orientation(g.windows, scale):
                raise _single_orientation_error(g) from None
            raise IdentifiabilityError(
                f"temperature group {g.low_c:.1f}…{g.high_c:.1f} °C: {exc.reason}",
                file=exc.file, recording=exc.recording, field=exc.field,
            ) from None
    return tuple(out)
