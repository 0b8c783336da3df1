"""Every option of calibfit: frozen dataclasses, each field declared once with its spelling.

- :class:`FitOptions` (``calibfit fit``) holds :class:`WindowOptions` (recipe
  ``[windows]``), :class:`TumbleOptions` (``[model]``), :class:`ThermalOptions`
  (``[model]``, ``[mcmc]``) and :class:`HoldoutSpec` (``[holdout]``), plus
  ``mcmc`` and ``seed`` (``[mcmc]``);
- :class:`ValidateOptions` (``calibfit validate``) holds :class:`WindowOptions`
  and :class:`AcceptanceLimits` (``[acceptance]``);
- :class:`InspectOptions` (``calibfit inspect``): :class:`WindowOptions` and
  :class:`LogOptions`;
- :class:`LogOptions` (flight logs: instance, topic, the vehicle's calibration;
  held by ``FitOptions`` and ``ValidateOptions``, recipe ``[log]``);
- :class:`ExportOptions` (``calibfit export``, ``[[outputs.exports]]``);
- :class:`NoiseOptions` (``calibfit noise``) holds :class:`WindowOptions`;
- :class:`MCMCOptions`: the sampler (library only).

Each field's command-line flag, recipe key, converter and help text are in its
declaration (:mod:`calibfit.core.options.table`); the command line and recipes
are generated from them. No numpy: ``calibfit VERB --help`` imports the table.
"""

from __future__ import annotations

import importlib

#: Public name → its module. Loaded on first use (PEP 562): the command line
#: imports :mod:`calibfit.core.options.values` alone for ``calibfit --help``.
_EXPORTS = {
    **dict.fromkeys(("AcceptanceLimits", "InspectOptions", "ValidateOptions"), "checking"),
    **dict.fromkeys(("REFERENCE_TEMPERATURE_C", "ExportOptions"), "exporting"),
    **dict.fromkeys(("ESTIMATES", "GROUPINGS", "HYSTERESIS_MODES", "ORDERS", "ORIENTATIONS",
                     "FitOptions", "HoldoutSpec", "MCMCOptions", "ThermalOptions", "TumbleOptions",
                     "WindowOptions"), "fitting"),
    **dict.fromkeys(("NOISE_SENSORS", "NOISE_STRETCHES", "NoiseOptions"), "noise"),
    **dict.fromkeys(("Leaf", "Opt", "argv_of", "as_record", "build", "leaves"), "table"),
    **dict.fromkeys(("LOG_CALIBRATIONS", "LOG_TOPICS", "LogOptions"), "reading"),
    "OptionValueError": "values",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"calibfit.core.options.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'calibfit.core.options' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
