"""A recipe's inputs: its globs expanded, and its ``[metadata]`` applied to the recordings."""

from __future__ import annotations

import glob
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path

from calibfit.app.recipe.document import Recipe
from calibfit.app.recipe.schema import RecipeError, Value
from calibfit.app.recipe.steps import as_list
from calibfit.core.errors import CalibfitError, RecordingError
from calibfit.core.recording import Recording, resolve_g_local

__all__ = ["apply_metadata", "expand_inputs"]

#: ``[metadata]`` key → the Recording field it sets (besides the site and g_local).
_FIELDS = (("sensor_id", "sensor_id"), ("raw_units", "raw_units"), ("B_D", "b_d"),
           ("scale_sign", "scale_sign"), ("full_scale", "full_scale"))


def apply_metadata(recordings: Sequence[Recording], metadata: Mapping[str, Value],
                   path: object = None) -> tuple[Recording, ...]:
    """The recordings with the recipe's ``[metadata]`` overrides (in memory only).

    ``g_local`` wins over the site (``latitude_deg``, ``height_m``), and both
    win over the files' own values. The overridden keys are listed in each
    recording's ``attrs["recipe_overrides"]``.

    Parameters
    ----------
    recordings : sequence of Recording
    metadata : mapping
        The ``[metadata]`` section.
    path : path, optional
        The recipe, for messages.

    Returns
    -------
    tuple of Recording

    Raises
    ------
    RecipeError
        A value the Recording refuses (e.g. ``g_local`` outside 9.7 … 9.9).
    """
    if not metadata:
        return tuple(recordings)
    change: dict[str, Value] = {attr: metadata[key] for key, attr in _FIELDS if key in metadata}
    if "g_local" in metadata or "latitude_deg" in metadata:
        try:
            change["g_local"] = resolve_g_local(metadata.get("g_local"),
                                                metadata.get("latitude_deg"),
                                                metadata.get("height_m"))
        except (ValueError, CalibfitError) as exc:
            raise RecipeError(str(exc), file=path, field="metadata.latitude_deg") from None
    out = []
    for rec in recordings:
        attrs = {**rec.attrs, "recipe_overrides": sorted(metadata)}
        for key in ("latitude_deg", "height_m"):
            if key in metadata:
                attrs[key] = metadata[key]
        try:
            out.append(replace(rec, **change, attrs=attrs))
        except RecordingError as exc:
            fld = "B_D" if exc.field == "b_d" else exc.field
            raise RecipeError(f"{exc.reason} (applied to {rec.label})", file=path,
                              field=f"metadata.{fld}") from None
    return tuple(out)


def expand_inputs(r: Recipe, key: str) -> list[str]:
    """The files of ``inputs.<key>``: globs expanded (sorted), duplicates once.

    Raises
    ------
    RecipeError
        A glob that matches nothing or a missing file, naming ``inputs.<key>[i]``.
    """
    out: list[str] = []
    for i, pattern in enumerate(as_list(r.section("inputs").get(key))):
        p = str(r.resolve(pattern))
        hits = sorted(glob.glob(p, recursive=True)) if glob.has_magic(p) else (
            [p] if Path(p).exists() else [])
        if not hits:
            what = "matches no file" if glob.has_magic(p) else "no such file"
            raise RecipeError(f"{pattern!r} {what} (looked in {r.base_dir or '.'})",
                              file=r.path or None, field=f"inputs.{key}[{i}]")
        out += [h for h in hits if h not in out]
    return out
