"""Errors and warnings of calibfit.

Every problem with a user's input is a :class:`CalibfitError` (or one of its
subclasses). Its message names the file, the recording and the field, so the
command line can print it as one line, ``calibfit: error: ...``, and exit with
status 2 (:attr:`CalibfitError.exit_status`; 4 for an :class:`OutputWriteError`,
a fault of the machine). Problems that do not stop a fit are :class:`CalibfitWarning`.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterable, Iterator
from typing import ClassVar

__all__ = [
    "CalibfitError",
    "CalibfitWarning",
    "CoefficientFileError",
    "ExtrapolationWarning",
    "FitQualityWarning",
    "IdentifiabilityError",
    "OutputWriteError",
    "RecordingError",
    "Terminated",
    "recorded_warnings",
    "reissue",
    "where",
]


def where(file: object = None, recording: object = None, field: object = None) -> str:
    """Format a location ``file: recording 'name': field 'x'`` for messages.

    Parameters
    ----------
    file, recording, field
        Any of them may be None and is then left out.

    Returns
    -------
    str
        The location, or an empty string when all three are None.
    """
    parts = []
    if file is not None:
        parts.append(str(file))
    if recording is not None:
        parts.append(f"recording '{recording}'")
    if field is not None:
        parts.append(f"field '{field}'")
    return ": ".join(parts)


class CalibfitError(Exception):
    """Base class of every error calibfit reports about its input.

    Parameters
    ----------
    message
        What is wrong, in one line.
    file, recording, field
        Where it is wrong; prepended to the message when given.
    """

    #: The command line's exit status for this error.
    exit_status: ClassVar[int] = 2

    def __init__(
        self,
        message: str,
        *,
        file: object = None,
        recording: object = None,
        field: object = None,
    ) -> None:
        self.file = None if file is None else str(file)
        self.recording = recording
        self.field = field
        self.reason = message
        loc = where(file, recording, field)
        super().__init__(f"{loc}: {message}" if loc else message)


class RecordingError(CalibfitError):
    """A recording file (HDF5 or CSV) is malformed or inconsistent."""


class CoefficientFileError(CalibfitError):
    """A coefficient file is malformed, of another format or of a newer version."""


class IdentifiabilityError(CalibfitError):
    """The design (poses, temperatures) cannot determine the asked coefficients."""


class OutputWriteError(CalibfitError):
    """An output cannot be written: disk full, read-only file system, no write permission.

    Neither bad input nor a bug: exit status 4. Nothing was written and no
    temporary file is left.
    """

    exit_status: ClassVar[int] = 4


class CalibfitWarning(UserWarning):
    """A problem that does not stop the work; also recorded in diagnostics."""


class ExtrapolationWarning(CalibfitWarning):
    """Coefficients evaluated outside the temperature range the fit saw."""


class FitQualityWarning(CalibfitWarning):
    """Residuals above the noise, outliers dropped, chains poorly converged."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt so that partial outputs are removed.

    The command line reports it with exit status 143 (128 + SIGTERM).
    """


@contextlib.contextmanager
def recorded_warnings(*, passed_on: bool = True) -> Iterator[list[warnings.WarningMessage]]:
    """Record every warning raised in the block (each one, even repeats).

    The fits keep what they met in the coefficient file's ``fit.warnings``
    and still let the user see it: with ``passed_on`` the recorded warnings
    are issued again, as they were raised, when the block ends without an
    exception. Without it they stay recorded only (a batch unit, a report's
    notes, a cross-validation fold).

    Yields
    ------
    list of warnings.WarningMessage
        Filled while the block runs.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield caught
    if passed_on:
        reissue(caught)


def reissue(caught: Iterable[warnings.WarningMessage]) -> None:
    """Issue recorded warnings again, each with its own category and origin."""
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
