"""The one place calibfit produces HTML: markup that escapes everything it is not told is markup.

:class:`Html` is a ``str`` that is already safe to put in a page. It is made
only from literal templates in calibfit's own code; every value that goes
into one, through :meth:`Html.format`, :meth:`Html.join` or ``+``, is escaped
(``html.escape(..., quote=True)``: ``& < > " '``; control characters other
than line breaks and tabs shown as ``\\x1b``) unless it is itself an
:class:`Html`. So a string from a recording, a coefficient file or a message
(``sensor_id``, ``fit.mcmc.S_X.acceptance``, a warning) cannot become markup
on any code path: forgetting to escape it is impossible, and the worst a
mistake can do is show a tag as text. The reports (:mod:`calibfit.outputs.report.html`)
and the fleet page (:mod:`calibfit.outputs.fleet`) build every fragment this
way; ``tests/test_adversarial.py`` checks that neither builds HTML from
f-strings.

This is the pattern of MarkupSafe's ``Markup`` (Jinja's autoescaping), kept
to the few operations calibfit needs and to the standard library's escaping.
"""

from __future__ import annotations

import html
import string
from collections.abc import Iterable
from typing import Any, SupportsIndex

from calibfit.io.safe_text import terminal_text

__all__ = ["Html", "escape"]


class Html(str):
    """A fragment of HTML that is safe as it is.

    Build one from a literal template only: ``Html("<td>{}</td>").format(x)``.
    ``Html(variable)`` would trust the variable; calibfit never does that.
    """

    __slots__ = ()

    def __html__(self) -> Html:
        return self

    def format(self, *args: Any, **kwargs: Any) -> Html:  # type: ignore[override]
        """The template with every argument escaped (unless it is :class:`Html`)."""
        return Html(_FORMATTER.vformat(self, args, kwargs))

    def join(self, items: Iterable[Any]) -> Html:  # type: ignore[override]
        """``self`` between the items, each escaped unless it is :class:`Html`."""
        return Html(str.join(self, (escape(x) for x in items)))

    def __add__(self, other: Any) -> Html:  # type: ignore[override]
        return Html(str.__add__(self, escape(other)))

    def __radd__(self, other: Any) -> Html:
        return Html(str.__add__(escape(other), self))

    def __mul__(self, n: SupportsIndex) -> Html:  # type: ignore[override]
        return Html(str.__mul__(self, n))

    def __mod__(self, other: Any) -> Html:
        raise TypeError("Html does not support % formatting; use Html.format")


def escape(value: Any) -> Html:
    """``value`` as HTML text: escaped, unless it already is :class:`Html`.

    Parameters
    ----------
    value : object
        Converted with ``str`` first; None becomes an empty string.

    Returns
    -------
    Html
    """
    if isinstance(value, Html):
        return value
    return Html(_text("" if value is None else str(value)))


class _EscapingFormatter(string.Formatter):
    """``str.format`` whose fields are escaped after formatting, unless they are Html."""

    def format_field(self, value: Any, format_spec: str) -> str:
        if isinstance(value, Html):
            return str.__format__(value, format_spec)
        return _text(format(value, format_spec))


def _text(text: str) -> str:
    """Escaped HTML text: ``& < > " '`` as entities, control characters as visible escapes."""
    return html.escape(terminal_text(text), quote=True)


_FORMATTER = _EscapingFormatter()
