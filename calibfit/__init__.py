"""calibfit: accelerometer calibration coefficients people can trust.

The public API is listed in ``__all__``; names are imported lazily so that
``import calibfit`` (and ``calibfit --help``) stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "Calibration": "calibfit.calibration",
    "Recording": "calibfit.recording",
    "CalibfitError": "calibfit.errors",
    "CalibfitWarning": "calibfit.errors",
    "RecordingError": "calibfit.errors",
    "CoefficientFileError": "calibfit.errors",
    "IdentifiabilityError": "calibfit.errors",
    "COEFF_NAMES": "calibfit.model",
    "forward": "calibfit.model",
    "inverse": "calibfit.model",
    "read_recordings": "calibfit.io.readers",
    "write_hdf5": "calibfit.io.hdf5",
    "read_coefficients": "calibfit.io.coefficients",
    "write_coefficients": "calibfit.io.coefficients",
    "normal_gravity": "calibfit.gravity",
    "FitOptions": "calibfit.pipeline",
    "fit_files": "calibfit.pipeline",
    "fit_recordings": "calibfit.pipeline",
    "apply_file": "calibfit.pipeline",
    "collect_windows": "calibfit.pipeline",
    "StaticWindow": "calibfit.windows",
    "WindowOptions": "calibfit.windows",
    "find_windows": "calibfit.windows",
    "TumbleFit": "calibfit.tumble",
    "TumbleOptions": "calibfit.tumble",
    "fit_tumble": "calibfit.tumble",
    "AcceptanceLimits": "calibfit.validate",
    "validate_recordings": "calibfit.validate",
    "validate_windows": "calibfit.validate",
    "export_calibration": "calibfit.export",
    "fit_report": "calibfit.report",
    "write_report": "calibfit.report",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'calibfit' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
