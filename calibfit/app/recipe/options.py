"""A recipe's option sections as option objects, straight from the option table.

Each option field's recipe key and converter (:mod:`calibfit.core.options`)
turn a recipe value into the field's value, as its flag and the same
converter do on the command line; the option class then checks the whole
object. A refused value is a :class:`RecipeError` naming the recipe key.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TypeVar

from calibfit.app.jobs import samples_beside
from calibfit.app.recipe.document import Recipe
from calibfit.app.recipe.schema import EXPORT_SECTION, RecipeError, Value
from calibfit.core.errors import CalibfitError
from calibfit.core.options import ExportOptions, Leaf, OptionValueError, build, leaves
from calibfit.core.options.table import Switch, Text

__all__ = [
    "export_key",
    "export_values",
    "fit_defaults",
    "given_values",
    "options_of",
    "recipe_values",
]

T = TypeVar("T")
#: Field path → value, as :func:`calibfit.core.options.build` takes them.
Values = dict[str, object]


def _key(section: str, key: str) -> str:
    return f"{section}.{key}"


def _value(leaf: Leaf, value: Value, recipe: Recipe, name: str) -> tuple[bool, object]:
    """(given, field value) of one recipe value; a switch not asked for is not given."""
    opt, conv = leaf.opt, leaf.opt.conv
    assert conv is not None  # a recipe key has a converter (tested)
    if isinstance(conv, Switch):
        return value is bool(conv.on), conv.on
    if value is False and opt.off_flag is not None:
        return True, None
    try:
        out = conv.from_toml(value)
    except OptionValueError as exc:
        raise RecipeError(str(exc), file=recipe.where, field=name) from None
    if isinstance(conv, Text) and conv.path:
        out = str(recipe.resolve(str(out)))
    return True, out


def recipe_values(cls: type, recipe: Recipe, table: Callable[[str], Mapping[str, Value]],
                  name: Callable[[str, str], str]) -> Values:
    """The values the recipe gives for the option fields of ``cls``, by field path.

    Parameters
    ----------
    cls : type
        An option class.
    recipe : Recipe
    table : callable
        Section name → its table in the recipe.
    name : callable
        (section, key) → the name messages give the key.
    """
    out: Values = {}
    for leaf in leaves(cls):
        if leaf.opt.key is None:
            continue
        section, _, key = leaf.opt.key.rpartition(".")
        tab = table(section)
        if key in tab:
            given, value = _value(leaf, tab[key], recipe, name(section, key))
            if given:
                out[leaf.path] = value
    return out


def options_of(cls: type[T], values: Values, recipe: Recipe,
               name: Callable[[str, str], str] = _key) -> T:
    """Build ``cls`` from recipe values; a value the class refuses names its recipe key.

    Raises
    ------
    RecipeError
    """
    try:
        return build(cls, values)
    except CalibfitError as exc:
        leaf = next((lf for lf in leaves(cls) if lf.opt.key is not None
                     and exc.field in (lf.opt.flag, lf.opt.off_flag, lf.field.name)), None)
        key = name(*leaf.opt.key.rpartition(".")[::2]) if leaf else None
        raise RecipeError(exc.reason, file=recipe.where, field=key) from None


def given_values(cls: type, recipe: Recipe) -> Values:
    """The values the recipe's sections give for the option fields of ``cls``."""
    return recipe_values(cls, recipe, recipe.section, _key)


def fit_defaults(recipe: Recipe) -> Values:
    """The fit step's own defaults, as ``calibfit fit -o COEFFS --quiet`` has them.

    The samples file beside the coefficient file (``mcmc.samples`` may name
    another or ``false``), no progress bars.
    """
    coeffs = recipe.resolve(str(recipe.section("outputs")["coefficients"]))
    return {"thermal.samples": samples_beside(coeffs), "progress": False}


def export_key(i: int) -> Callable[[str, str], str]:
    """How messages name a key of the ``i``-th ``[[outputs.exports]]`` entry."""
    return lambda section, key: f"{EXPORT_SECTION}[{i}].{key}"


def export_values(recipe: Recipe, i: int, entry: Mapping[str, Value]) -> Values:
    """The values the ``i``-th ``[[outputs.exports]]`` entry gives for :class:`ExportOptions`."""
    return recipe_values(ExportOptions, recipe, lambda section: entry, export_key(i))
