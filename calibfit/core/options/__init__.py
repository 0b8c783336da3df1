"""Every option of calibfit: frozen dataclasses, each field declared once with its spelling.

=====================  ==============================================  ===========
class                  what it configures                              recipe
=====================  ==============================================  ===========
:class:`FitOptions`    ``calibfit fit``: the groups below, MCMC, seed   many
:class:`WindowOptions` static windows (found, trimmed, summarised)      [windows]
:class:`TumbleOptions` the tumble fit                                   [model]
:class:`ThermalOptions` the thermal fit and its MCMC settings           [model] [mcmc]
:class:`MCMCOptions`   the sampler (library only)                       —
:class:`HoldoutSpec`   static windows held out of a fit                 [holdout]
:class:`AcceptanceLimits` the limits of a held-out check                [acceptance]
:class:`ValidateOptions` ``calibfit validate``                          [acceptance]
:class:`ExportOptions` ``calibfit export``                              [[outputs.exports]]
=====================  ==============================================  ===========

Each field's command-line flag, recipe key, converter and help text are in its
declaration (:mod:`calibfit.core.options.table`); the command line and recipes
are generated from them. No numpy: ``calibfit --help`` imports this package.
"""

from calibfit.core.options.checking import AcceptanceLimits, ValidateOptions
from calibfit.core.options.exporting import REFERENCE_TEMPERATURE_C, ExportOptions
from calibfit.core.options.fitting import (
    ESTIMATES,
    GROUPINGS,
    ORDERS,
    ORIENTATIONS,
    FitOptions,
    HoldoutSpec,
    MCMCOptions,
    ThermalOptions,
    TumbleOptions,
    WindowOptions,
)
from calibfit.core.options.table import Leaf, Opt, OptionValueError, as_record, build, leaves

__all__ = [
    "ESTIMATES",
    "GROUPINGS",
    "ORDERS",
    "ORIENTATIONS",
    "REFERENCE_TEMPERATURE_C",
    "AcceptanceLimits",
    "ExportOptions",
    "FitOptions",
    "HoldoutSpec",
    "Leaf",
    "MCMCOptions",
    "Opt",
    "OptionValueError",
    "ThermalOptions",
    "TumbleOptions",
    "ValidateOptions",
    "WindowOptions",
    "as_record",
    "build",
    "leaves",
]
