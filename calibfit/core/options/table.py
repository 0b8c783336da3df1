"""The option table: each option field says, in one place, how it is spelled and read.

An option class declares each field as a dataclass field whose metadata is
:func:`opt` (a value with its spelling) or whose default is another option
class. A value's :class:`Opt` holds its command-line flag, its recipe key
(``section.key``), its converter (:class:`Conv`: how text or a TOML value
becomes the field's value) and its ``--help`` text; its default is the
field's own. From these the command line (:mod:`calibfit.cli.options`)
builds each verb's arguments and recipes (:mod:`calibfit.app.recipe`) their
schema and option objects, so adding an option is one edit: its field.

A field without a flag and a recipe key is a library option (set from
Python only). Nothing here imports numpy: ``calibfit VERB --help`` is built
from this table.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Mapping
from dataclasses import MISSING, Field, dataclass, fields, is_dataclass
from typing import TypeVar

from calibfit.core.options.values import OptionValueError, labels, numbers

__all__ = [
    "Choice",
    "Conv",
    "Labels",
    "Leaf",
    "Number",
    "Numbers",
    "Opt",
    "Pair",
    "Switch",
    "Table",
    "Text",
    "Whole",
    "argv_of",
    "as_record",
    "build",
    "group_of",
    "leaves",
    "nested",
    "opt",
]

T = TypeVar("T")
#: Key of an :class:`Opt` in a field's metadata.
OPT = "calibfit.option"
#: Key of a nested option class in a field's metadata.
GROUP = "calibfit.options"


# ----------------------------------------------------------------------------- converters
# Plain classes, not dataclasses: ``calibfit VERB --help`` creates them all (start-up time).
class Conv:
    """How one option's value is read, from the command line and from a recipe.

    Attributes
    ----------
    kinds : tuple of str
        The TOML value kinds a recipe may give, as recipe messages name them.
    parse : callable or None
        Command-line text → value; None when the command line checks the
        value itself (a switch, a choice) or takes the text as it is.
    choices : tuple of str or None
        The accepted spellings, when there are a few.
    nargs : int or None
        Command-line words the value takes (None: one).
    """

    __slots__ = ("choices", "kinds", "nargs", "parse")
    #: What a subclass takes when ``kinds`` and ``parse`` are not given.
    kinds_default: tuple[str, ...] = ()
    parse_default: Callable[[str], object] | None = None

    def __init__(self, *, parse: Callable[[str], object] | None = None,
                 choices: tuple[str, ...] | None = None, nargs: int | None = None,
                 kinds: tuple[str, ...] | None = None) -> None:
        self.parse = parse if parse is not None else self.parse_default
        self.choices = choices
        self.nargs = nargs
        self.kinds = kinds if kinds is not None else self.kinds_default

    def __repr__(self) -> str:
        return f"{type(self).__name__}(kinds={self.kinds!r})"

    def from_cli(self, value: object) -> object:
        """The field value for what the command-line parser produced."""
        return value

    def from_toml(self, value: object) -> object:
        """The field value for a recipe value of one of :attr:`kinds`.

        Raises
        ------
        OptionValueError
        """
        return value if self.parse is None else self.parse(value)

    def to_cli(self, value: object) -> tuple[str, ...]:
        """The command-line words after the flag that give ``value``."""
        return (str(value),)


class Number(Conv):
    """A real number; ``parse`` (default :class:`float`) may bound it (:func:`non_negative`)."""

    __slots__ = ()
    kinds_default = ("number",)
    parse_default = float


class Whole(Conv):
    """A whole number; ``parse`` (default :class:`int`) may bound it (:func:`whole_at_least`)."""

    __slots__ = ()
    kinds_default = ("integer",)
    parse_default = int


class Text(Conv):
    """Text; a file path when ``path`` (recipes resolve it against their folder)."""

    __slots__ = ("path",)
    kinds_default = ("string",)

    def __init__(self, *, path: bool = False) -> None:
        super().__init__()
        self.path = path

    def from_toml(self, value: object) -> object:
        return str(value)


class Choice(Conv):
    """One of a few spellings; ``cast`` turns the spelling into the field value.

    With ``const`` the flag alone (no value) means that spelling, and a
    recipe's boolean means ``const`` (true) or ``off`` (false): a switch
    turned into a choice keeps its old spellings.
    """

    __slots__ = ("cast", "const", "off")
    kinds_default = ("string",)

    def __init__(self, choices: tuple[str, ...], *, cast: Callable[[str], object] = str,
                 kinds: tuple[str, ...] | None = None, const: str | None = None,
                 off: str | None = None) -> None:
        super().__init__(choices=choices, kinds=kinds)
        self.cast = cast
        self.const = const
        self.off = off

    def from_cli(self, value: object) -> object:
        return self.cast(str(value))

    def from_toml(self, value: object) -> object:
        if isinstance(value, bool) and self.const is not None and self.off is not None:
            value = self.const if value else self.off
        text = str(value)
        if text not in (self.choices or ()):
            shown = ", ".join(repr(c) for c in self.choices or ())
            raise OptionValueError(f"invalid choice: {text!r} (choose from {shown})")
        return self.cast(text)


class Switch(Conv):
    """A flag without a value that sets the field to ``on``.

    A recipe gives a boolean: the flag is given when it equals ``bool(on)``
    (``thermal = false`` is ``--no-thermal``), else the field keeps its default.
    """

    __slots__ = ("on",)
    kinds_default = ("boolean",)

    def __init__(self, *, on: object = True) -> None:
        super().__init__()
        self.on = on


class Numbers(Conv):
    """Finite numbers: comma-separated on the command line, an array in a recipe."""

    __slots__ = ()
    kinds_default = ("array of numbers",)
    parse_default = staticmethod(numbers())

    def to_cli(self, value: object) -> tuple[str, ...]:
        return (",".join(str(v) for v in value),)


class Labels(Numbers):
    """Pose labels ≥ 0: comma-separated on the command line, an array in a recipe."""

    __slots__ = ()
    kinds_default = ("array of integers",)
    parse_default = staticmethod(labels)


class Pair(Conv):
    """Two real numbers (two command-line words)."""

    __slots__ = ()
    kinds_default = ("array of 2 numbers",)
    parse_default = float

    def __init__(self) -> None:
        super().__init__(nargs=2)

    def from_cli(self, value: object) -> object:
        return tuple(value)

    def from_toml(self, value: object) -> object:
        return tuple(float(v) for v in value)

    def to_cli(self, value: object) -> tuple[str, ...]:
        return tuple(str(v) for v in value)


class Table(Conv):
    """A table of named values (recipes only: the command line has no tables)."""

    __slots__ = ()
    kinds_default = ("table",)

    def from_toml(self, value: object) -> object:
        return dict(value)


# ----------------------------------------------------------------------------- the table
@dataclass(frozen=True)
class Opt:
    """How one option field is spelled and read.

    Attributes
    ----------
    conv : Conv or None
        How a value is read; None for a library option (no flag, no key).
    flag : str or None
        The command-line flag (``--trim``).
    key : str or None
        The recipe key, ``section.key`` (``windows.trim_s``).
    help : str
        ``--help`` text; ``{default}`` is replaced by the field's default.
    metavar : str or tuple of str, optional
        The value's name in ``--help``.
    off_flag : str or None
        A second flag that sets the field to None (``--no-samples``); a
        recipe gives ``false`` for it.
    off_help : str
    record : bool
        Recorded in a coefficient file's ``provenance.options``.
    """

    conv: Conv | None = None
    flag: str | None = None
    key: str | None = None
    help: str = ""
    metavar: str | tuple[str, ...] | None = None
    off_flag: str | None = None
    off_help: str = ""
    record: bool = True

    @property
    def kinds(self) -> tuple[str, ...]:
        """The recipe value kinds accepted (``false`` too when there is an ``off_flag``)."""
        if self.conv is None:
            return ()
        return (*self.conv.kinds, "false") if self.off_flag else self.conv.kinds


def opt(
    *,
    conv: Conv | None = None,
    flag: str | None = None,
    key: str | None = None,
    help: str = "",
    metavar: str | tuple[str, ...] | None = None,
    off_flag: str | None = None,
    off_help: str = "",
    record: bool = True,
) -> dict[str, Opt]:
    """The ``metadata`` of an option field: ``field(default=..., metadata=opt(flag=..., ...))``.

    Parameters
    ----------
    conv, flag, key, help, metavar, off_flag, off_help, record
        See :class:`Opt`. A field without ``opt`` metadata is a library
        option (no flag, no recipe key, recorded).

    Returns
    -------
    dict
    """
    return {OPT: Opt(conv=conv, flag=flag, key=key, help=help, metavar=metavar,
                     off_flag=off_flag, off_help=off_help, record=record)}


def nested(cls: type) -> dict[str, type]:
    """The ``metadata`` of a field holding an option class that may be None.

    A field whose ``default_factory`` is an option class holds it without this.
    """
    return {GROUP: cls}


def group_of(f: Field[object]) -> type | None:
    """The option class a field holds, or None for a value field."""
    if GROUP in f.metadata:
        return f.metadata[GROUP]
    factory = f.default_factory
    return factory if isinstance(factory, type) and is_dataclass(factory) else None


_LIBRARY = Opt()


@dataclass(frozen=True)
class Leaf:
    """One value field of an option class, found by :func:`leaves`.

    Attributes
    ----------
    path : str
        Dotted field path from the outer class (``windows.trim_s``).
    field : dataclasses.Field
    opt : Opt
    """

    path: str
    field: Field[object]
    opt: Opt

    @property
    def default(self) -> object:
        """The field's default."""
        f = self.field
        return f.default_factory() if f.default is MISSING else f.default


def leaves(cls: type, prefix: str = "") -> Iterator[Leaf]:
    """Every value field of ``cls`` and of the option classes it holds, in field order."""
    for f in fields(cls):
        path = prefix + f.name
        sub = group_of(f)
        if sub is not None:
            yield from leaves(sub, path + ".")
        else:
            yield Leaf(path, f, f.metadata.get(OPT, _LIBRARY))


def build(cls: type[T], values: Mapping[str, object]) -> T:
    """An object of option class ``cls`` from the values given, by field path.

    A field not in ``values`` keeps its default; an optional nested class
    with no value given stays None.

    Parameters
    ----------
    cls : type
    values : mapping of str to object
        Field path (as :attr:`Leaf.path`) → value.

    Returns
    -------
    cls
        Checked by the class itself (its ``__post_init__``).
    """
    known = {leaf.path for leaf in leaves(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise TypeError(f"{cls.__name__} has no option {', '.join(unknown)}")
    return _build(cls, values, "")


def _build(cls: type[T], values: Mapping[str, object], prefix: str) -> T:
    kwargs: dict[str, object] = {}
    for f in fields(cls):
        path = prefix + f.name
        sub = group_of(f)
        if sub is None:
            if path in values:
                kwargs[f.name] = values[path]
        elif f.default is MISSING or any(k.startswith(path + ".") for k in values):
            kwargs[f.name] = _build(sub, values, path + ".")
    return cls(**kwargs)


def as_record(obj: object) -> dict[str, object]:
    """The options as a coefficient file's ``provenance.options`` records them.

    :func:`dataclasses.asdict`, without the fields whose :attr:`Opt.record` is false.
    """
    out: dict[str, object] = {}
    for f in fields(obj):
        spelling = f.metadata.get(OPT)
        if spelling is not None and not spelling.record:
            continue
        value = getattr(obj, f.name)
        out[f.name] = as_record(value) if is_dataclass(value) else copy.deepcopy(value)
    return out


def argv_of(cls: type, values: Mapping[str, object]) -> list[str]:
    """The command-line arguments that give ``values`` (field path → value), in field order.

    The inverse of parsing: ``calibfit VERB`` given these arguments builds
    the same option object from them (``--trim=0.5``, ``--detect``,
    ``--no-samples``, ``--temperature-range 1.0 2.0``). A value of a field
    without a flag (a recipe's ``[windows.detector]`` table) has no words.
    """
    argv: list[str] = []
    for leaf in leaves(cls):
        o = leaf.opt
        if leaf.path not in values or o.flag is None or o.conv is None:
            continue
        value = values[leaf.path]
        if isinstance(o.conv, Switch):
            argv.append(o.flag)
        elif value is None and o.off_flag is not None:
            argv.append(o.off_flag)
        else:
            words = o.conv.to_cli(value)
            argv += [f"{o.flag}={words[0]}"] if len(words) == 1 else [o.flag, *words]
    return argv
