"""A recipe file: read, overridden (``--set``), checked against the schema."""

from __future__ import annotations

import hashlib
import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from calibfit.app.recipe.schema import RecipeError, Value, validate_schema
from calibfit.io.input_files import MAX_DOCUMENT_BYTES, check_input_file

__all__ = ["Recipe", "load_recipe", "parse_recipe"]


@dataclass(frozen=True)
class Recipe:
    """A parsed, schema-checked recipe.

    Attributes
    ----------
    path : Path
        The recipe file ('' for a recipe given as text).
    base_dir : Path
        Relative paths (inputs, synth outputs, outputs) resolve against this
        folder: the recipe's own unless told otherwise.
    text : str
        The file's text, as recorded in the coefficient file.
    sha256 : str
        SHA-256 of ``text`` (UTF-8).
    data : dict
        The recipe's tables after the overrides.
    overrides : tuple of str
        ``KEY=VALUE`` overrides applied on top of the file (``--set``).
    """

    path: Path
    base_dir: Path
    text: str
    sha256: str
    data: dict[str, Value]
    overrides: tuple[str, ...] = ()

    @property
    def where(self) -> Path | None:
        """The recipe file as messages name it (None for text without a path)."""
        return self.path if str(self.path) not in ("", ".") else None

    def section(self, name: str) -> dict[str, Value]:
        """One section (an empty dict when absent)."""
        return dict(self.data.get(name, {}))

    def resolve(self, p: str) -> Path:
        """A recipe path: absolute as given, else relative to :attr:`base_dir`."""
        q = Path(os.path.expanduser(p))
        return q if q.is_absolute() else self.base_dir / q

    def provenance(self) -> dict[str, object]:
        """What the coefficient file records as ``provenance["recipe"]``."""
        return {"path": str(self.path), "sha256": self.sha256, "text": self.text,
                "overrides": list(self.overrides)}


def _parse_value(text: str) -> Value:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (ValueError, RecursionError):  # not TOML (TOMLDecodeError), too deep or too long
        return text


def _apply_override(doc: dict[str, Value], item: str, path: object) -> None:
    if "=" not in item:
        raise RecipeError(f"override must be SECTION.KEY=VALUE, got {item!r}", file=path,
                          field="--set")
    key, value = item.split("=", 1)
    parts = [p.strip() for p in key.strip().split(".")]
    if not all(parts):
        raise RecipeError(f"bad key {key!r}", file=path, field="--set")
    node = doc
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise RecipeError(f"{p} is not a table", file=path, field=f"--set {key}")
    node[parts[-1]] = _parse_value(value.strip())


def parse_recipe(text: str, *, path: str | os.PathLike[str] = "",
                 base_dir: str | os.PathLike[str] | None = None,
                 overrides: Sequence[str] = ()) -> Recipe:
    """Parse and check a recipe given as TOML text.

    Parameters
    ----------
    text : str
    path : path, optional
        Where it came from (messages, provenance).
    base_dir : path, optional
        Folder relative paths resolve against (default: the recipe's folder,
        or the current folder for text without a path).
    overrides : sequence of str
        ``SECTION.KEY=VALUE`` (VALUE a TOML value; bare text is a string),
        applied before the check.

    Returns
    -------
    Recipe

    Raises
    ------
    RecipeError
    """
    where = path or None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RecipeError(f"not valid TOML: {exc}", file=where) from None
    except RecursionError:
        raise RecipeError("not valid TOML: nested too deeply", file=where) from None
    except ValueError:  # Python refuses integers of more than 4300 digits
        raise RecipeError("not valid TOML: a number of more than 4300 digits", file=where) from None
    for item in overrides:
        _apply_override(doc, item, where)
    validate_schema(doc, where)
    base = Path(base_dir) if base_dir is not None else (Path(path).parent if path else Path())
    return Recipe(path=Path(path), base_dir=base, text=text,
                  sha256=hashlib.sha256(text.encode()).hexdigest(), data=doc,
                  overrides=tuple(overrides))


def load_recipe(path: str | os.PathLike[str], *, base_dir: str | os.PathLike[str] | None = None,
                overrides: Sequence[str] = ()) -> Recipe:
    """Read, parse and check a recipe file (see :func:`parse_recipe`).

    Raises
    ------
    RecipeError
        The file is missing, not UTF-8, not TOML, or breaks the schema.
    """
    p = Path(path)
    if p.exists():
        check_input_file(p, what="recipe", max_bytes=MAX_DOCUMENT_BYTES, error=RecipeError)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RecipeError("no such recipe file", file=p) from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise RecipeError(f"cannot read the recipe: {exc.__class__.__name__}", file=p) from None
    return parse_recipe(text, path=p, base_dir=base_dir, overrides=overrides)
