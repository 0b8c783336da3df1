"""calibfit: accelerometer calibration coefficients people can trust.

The public API is listed in ``__all__``; names are imported lazily so that
``import calibfit`` (and ``calibfit --help``) stays fast.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "Calibration": "calibfit.core.calibration",
    "Recording": "calibfit.core.recording",
    "CalibfitError": "calibfit.core.errors",
    "CalibfitWarning": "calibfit.core.errors",
    "RecordingError": "calibfit.core.errors",
    "CoefficientFileError": "calibfit.core.errors",
    "IdentifiabilityError": "calibfit.core.errors",
    "COEFF_NAMES": "calibfit.core.model",
    "forward": "calibfit.core.model",
    "inverse": "calibfit.core.model",
    "read_recordings": "calibfit.io.readers",
    "write_hdf5": "calibfit.io.hdf5",
    "read_coefficients": "calibfit.io.coefficients",
    "write_coefficients": "calibfit.io.coefficients",
    "normal_gravity": "calibfit.core.gravity",
    "Sensor": "calibfit.core.sensor",
    "ACCELEROMETER": "calibfit.core.sensor",
    "GYROSCOPE": "calibfit.core.sensor",
    "MAGNETOMETER": "calibfit.core.sensor",
    "field_magnitude_ut": "calibfit.core.geomagnetic",
    "FitOptions": "calibfit.core.options",
    "fit_files": "calibfit.app.pipeline",
    "fit_recordings": "calibfit.app.pipeline",
    "apply_file": "calibfit.app.pipeline",
    "collect_windows": "calibfit.app.pipeline",
    "StaticWindow": "calibfit.windows.static",
    "WindowOptions": "calibfit.windows.static",
    "find_windows": "calibfit.windows.collect",
    "TumbleFit": "calibfit.fit.tumble",
    "TumbleOptions": "calibfit.fit.tumble",
    "fit_tumble": "calibfit.fit.tumble",
    "AcceptanceLimits": "calibfit.checks.validate",
    "validate_recordings": "calibfit.checks.validate",
    "validate_windows": "calibfit.checks.validate",
    "export_calibration": "calibfit.outputs.export",
    "fit_report": "calibfit.outputs.report",
    "write_report": "calibfit.outputs.report",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def _register_notebook_display(shell: Any) -> None:
    """Show a :class:`Calibration` as its HTML coefficient table in IPython and Jupyter.

    The core type knows nothing of HTML (the layers import one way); the
    table is :func:`calibfit.outputs.report.html.notebook_html`, registered by
    type name with IPython's display formatter, so nothing is imported until
    a calibration is shown.
    """
    html = shell.display_formatter.formatters["text/html"]
    html.for_type_by_name("calibfit.core.calibration", "Calibration", _notebook_html)


def _notebook_html(cal: Any) -> str:
    return importlib.import_module("calibfit.outputs.report.html").notebook_html(cal)


def _in_ipython() -> Any:
    """The running IPython shell, or None (IPython is never imported here)."""
    ipython = sys.modules.get("IPython")
    return ipython.get_ipython() if ipython is not None else None


if (_shell := _in_ipython()) is not None:
    _register_notebook_display(_shell)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'calibfit' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
