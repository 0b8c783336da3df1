"""Recipes: one calibration procedure declared in a TOML file, run by ``calibfit run``.

A recipe names its inputs, the metadata the lab knows better than the files,
the fit's options, what to hold out, the acceptance limits and the outputs::

    [inputs]
    fit = ["data/plateau*.h5"]          # paths and globs, relative to the recipe
    heldout = ["data/check.h5"]
    [metadata]
    latitude_deg = 48.14                # applied in memory, never to the files
    [mcmc]
    seed = 1
    [outputs]
    coefficients = "out/unit.json"

The schema (:data:`SCHEMA`) is checked in full before anything runs: an
unknown section or key, or a value of the wrong type, is a
:class:`RecipeError` naming ``section.key`` with the expected and the actual
type. The option keys are those of the option table
(:mod:`calibfit.core.options`): each section builds the option objects
directly, with the converters the command-line flags use, so an option is
validated in one place whether it comes from a command line or a recipe.
Each step then calls the library function its verb calls
(:mod:`calibfit.app.recipe.runner`), on recordings whose metadata the recipe
overrode in memory (:func:`apply_metadata`).

The coefficient file's ``provenance["recipe"]`` holds the recipe's path, text,
SHA-256 and any ``--set`` overrides. See ``docs/recipes.md``.

Modules: :mod:`~calibfit.app.recipe.schema` (sections, keys, kinds),
:mod:`~calibfit.app.recipe.document` (the file, ``--set``),
:mod:`~calibfit.app.recipe.options` (sections → option objects),
:mod:`~calibfit.app.recipe.steps` (:func:`plan`),
:mod:`~calibfit.app.recipe.inputs` (globs, metadata),
:mod:`~calibfit.app.recipe.runner` (:func:`check_recipe`, :func:`run_recipe`).
"""

from calibfit.app.recipe.document import Recipe, load_recipe, parse_recipe
from calibfit.app.recipe.inputs import apply_metadata
from calibfit.app.recipe.runner import RunResult, check_recipe, run_recipe
from calibfit.app.recipe.schema import (
    EXPORT_KEYS,
    KINDS,
    RECIPE_VERSION,
    SCHEMA,
    SYNTH_KEYS,
    RecipeError,
    validate_schema,
)
from calibfit.app.recipe.steps import ExportSpec, Step, SynthSpec, plan

__all__ = [
    "EXPORT_KEYS",
    "KINDS",
    "RECIPE_VERSION",
    "SCHEMA",
    "SYNTH_KEYS",
    "ExportSpec",
    "Recipe",
    "RecipeError",
    "RunResult",
    "Step",
    "SynthSpec",
    "apply_metadata",
    "check_recipe",
    "load_recipe",
    "parse_recipe",
    "plan",
    "run_recipe",
    "validate_schema",
]
