"""Coefficients in other formats: one module per target, a registry, one loss check.

>>> from calibfit.outputs.export import export_calibration, FORMATS
>>> result = export_calibration(cal, "px4", "unit.params")     # doctest: +SKIP
>>> result.loss.worst_mg                                       # doctest: +SKIP

A format module defines ``NAME``, ``SUFFIX``, ``SUMMARY``, ``OPTIONS`` (the
:class:`ExportOptions` fields it uses), ``LOSSY`` and ``DRIVER_UNITS``, and
either ``write(cal, path, opts) -> notes`` (binary files) or
``render(cal, opts) -> (text, notes, dropped)`` with ``parse(text)``. A lossy
module also has ``loss(cal, opts, params) -> Loss``: its target firmware's
code path (:mod:`calibfit.core.firmware`) on the numbers parsed back from the
text (or, simpler, ``correct(params, x, temperature_c)``, the target's
equation, which the generic loss applies). :func:`export_calibration`
renders, parses the text back, measures the loss against calibfit's model
(:mod:`calibfit.outputs.export._loss`), writes the loss into the file's header, and
writes the file atomically.

Modules are imported only when used, so the registry is cheap for the CLI.
"""

from __future__ import annotations

import importlib
import os
import warnings
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Final

from calibfit.core.errors import CalibfitError
from calibfit.core.options import ExportOptions, leaves
from calibfit.io.atomic import atomic_write_text

if TYPE_CHECKING:  # pragma: no cover
    from calibfit.outputs.export._common import ExportResult

__all__ = [
    "FORMATS",
    "ExportOptions",
    "ExportResult",
    "ExportWarning",
    "export_calibration",
    "export_reads",
    "format_module",
    "render_checked",
]

#: Format name → module of :mod:`calibfit.outputs.export`, in the order ``--help`` lists them.
FORMATS: Final = {
    "json": "json_file",
    "hdf5": "hdf5_file",
    "csv": "csv_table",
    "c-header": "c_header",
    "px4": "px4",
    "ardupilot": "ardupilot",
    "vectornav": "vectornav",
}

#: ExportOptions field → its command-line flag (from the option table).
_OPTION_FLAGS: Final = {leaf.path: leaf.opt.flag for leaf in leaves(ExportOptions)}


def __getattr__(name: str) -> object:
    """``ExportResult`` and ``ExportWarning``, from :mod:`._common` (numpy) on first use."""
    if name in ("ExportResult", "ExportWarning"):
        # numpy: imported on first use, as `calibfit export --help` needs FORMATS only
        return getattr(importlib.import_module("calibfit.outputs.export._common"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def format_module(name: str) -> ModuleType:
    """The module of format ``name``.

    Raises
    ------
    CalibfitError
        Unknown format; the message lists the known ones.
    """
    if name not in FORMATS:
        raise CalibfitError(
            f"unknown export format {name!r}; known formats: {', '.join(FORMATS)}", field="--format"
        )
    return importlib.import_module(f"calibfit.outputs.export.{FORMATS[name]}")


def _check_options(mod: ModuleType, opts: ExportOptions) -> None:
    defaults = ExportOptions()
    for fld, flag in _OPTION_FLAGS.items():
        if getattr(opts, fld) != getattr(defaults, fld) and fld not in mod.OPTIONS:
            users = [n for n in FORMATS if fld in format_module(n).OPTIONS]
            raise CalibfitError(
                f"{flag} does not apply to --format {mod.NAME} (only to {', '.join(users)})"
            )


def render_checked(cal, fmt: str, opts: ExportOptions | None = None):
    """Render a text format, parse it back and measure its loss; write nothing.

    Returns
    -------
    text : str
        The file content, loss included in its header for lossy formats.
    notes : list of str
    loss : Loss or None
    """
    from calibfit.outputs.export import _common, _loss  # numpy: keeps calibfit --help fast

    mod = format_module(fmt)
    opts = opts or ExportOptions()
    _check_options(mod, opts)
    text, notes, dropped = mod.render(cal, opts)
    loss = None
    if mod.LOSSY:
        params = mod.parse(text)
        if hasattr(mod, "loss"):  # the firmware's own code path (calibfit.core.firmware)
            loss = mod.loss(cal, opts, params)
        else:
            k = _common.nominal_scale(cal, opts, fmt) if mod.DRIVER_UNITS else 1.0

            def correct(raw, t):
                x = _common.driver_input(raw, cal, k) if mod.DRIVER_UNITS else raw
                return mod.correct(params, x, t)

            loss = _loss.compute_loss(cal, correct, dropped)
        first, _, rest = text.partition("\n")
        text = first + "\n" + f"# loss: {loss.summary()}\n" + rest
    return text, list(notes), loss


def export_reads(
    cal, fmt: str, opts: ExportOptions | None = None,
    coeffs_path: str | os.PathLike[str] | None = None,
) -> tuple[tuple[str, Path], ...]:
    """The files an export reads besides the coefficient file, as (role, path).

    Parameters
    ----------
    cal : Calibration
    fmt : str
        One of :data:`FORMATS`.
    opts : ExportOptions, optional
    coeffs_path : path, optional
        The coefficient file ``cal`` came from.

    Returns
    -------
    tuple of (str, Path)
        ``--samples`` when given; for ``hdf5`` without it, the posterior
        samples file the coefficient file names (copied in).
    """
    opts = opts or ExportOptions()
    if opts.samples:
        return (("--samples", Path(opts.samples)),)
    if fmt != "hdf5":
        return ()
    from calibfit.outputs.export.hdf5_file import samples_source  # keeps calibfit --help fast

    src = samples_source(cal, opts, Path(coeffs_path).parent if coeffs_path else None)
    return () if src is None else (("the samples file COEFFS.json names", src),)


#: Formats that carry any sensor's calibration as it is (contract section 5). Another
#: format module declares the sensors it writes in ``SENSORS`` (default: the
#: accelerometer only), so a gyroscope's file never becomes accelerometer parameters.
_ANY_SENSOR = frozenset({"json", "hdf5", "csv", "c-header"})


def _check_sensor(mod: object, fmt: str, cal: object) -> None:
    """Refuse a calibration of a sensor the format does not write."""
    kind = getattr(cal, "sensor_type", "accelerometer")
    sensors = ("accelerometer", "gyroscope", "magnetometer") if fmt in _ANY_SENSOR else \
        tuple(getattr(mod, "SENSORS", ("accelerometer",)))
    if kind not in sensors:
        raise CalibfitError(f"format {fmt} writes {', '.join(sensors)} calibrations, and this "
                            f"file is a {kind}'s (its parameters would be read as another "
                            "sensor's)", field="--format")


def export_calibration(
    cal,
    fmt: str,
    path: str | os.PathLike[str],
    opts: ExportOptions | None = None,
    *,
    coeffs_path: str | os.PathLike[str] | None = None,
) -> ExportResult:
    """Write ``cal`` in format ``fmt`` to ``path``, atomically.

    Parameters
    ----------
    cal : Calibration
    fmt : str
        One of :data:`FORMATS`.
    path
        Destination; an existing file is replaced only once the new one is whole.
    opts : ExportOptions, optional
    coeffs_path
        The coefficient file ``cal`` came from (relative sample-file names
        resolve against its folder).

    Returns
    -------
    ExportResult
        With the loss for lossy formats. Each note is also issued as an
        :class:`ExportWarning`.

    Raises
    ------
    CalibfitError
        Unknown format, an option the format does not use, or a calibration the
        format cannot express (for example missing ``--nominal-scale``).
    """
    from calibfit.outputs.export._common import (  # reason: as in __getattr__
        ExportResult,
        ExportWarning,
        hysteresis_note,
    )

    mod = format_module(fmt)
    opts = opts or ExportOptions()
    _check_options(mod, opts)
    _check_sensor(mod, fmt, cal)
    dest = Path(path)
    if dest.exists() and not dest.is_file():
        # an atomic rename would replace a device or fifo with a regular file
        raise CalibfitError("output exists and is not a regular file", file=dest)
    loss = None
    if hasattr(mod, "write"):
        kw = {"coeffs_path": coeffs_path} if fmt == "hdf5" else {}
        notes = mod.write(cal, path, opts, **kw)
    else:
        text, notes, loss = render_checked(cal, fmt, opts)
        atomic_write_text(path, text)
    lost = hysteresis_note(cal) if fmt not in ("json", "hdf5") else None
    notes = [*notes, *([lost] if lost else [])]  # json and hdf5 keep fit.hysteresis
    for note in notes:
        warnings.warn(f"export {fmt}: {note}", ExportWarning, stacklevel=2)
    return ExportResult(format=fmt, path=str(path), loss=loss, notes=tuple(notes))
