"""SIGINT and SIGTERM held where Python cannot raise, and acted on where it can.

Python runs a signal's handler between two bytecodes of the main thread,
wherever that is. Inside a callback from C (libhdf5 writing through a Python
file object, a ``__del__``) the KeyboardInterrupt it raises cannot propagate:
it is printed as "Exception ignored …" and the command carries on (or
libhdf5, its write half done, crashes). So:

- :func:`deferred_signals` swaps the handlers for one that only notes the
  signal, for a block during which C may call back into Python (the streamed
  HDF5 writer); :func:`check_signals`, called between chunks, delivers a noted
  signal where an exception can propagate, and the block's end delivers any
  still pending (before the output is renamed into place);
- :func:`hold_signals` is the primitive (also used while a set of outputs is
  renamed);
- :func:`note_commit` / :func:`commits` count the outputs renamed into place,
  so that a signal arriving after them is not reported as "nothing written".
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType

__all__ = ["check_signals", "commits", "deferred_signals", "deliver", "hold_signals",
           "note_commit"]

_Handler = Callable[[int, FrameType | None], object] | int | signal.Handlers | None
#: The pending signals and the handlers they await, of each active deferral (innermost last).
_DEFERRALS: list[tuple[list[int], dict[int, _Handler]]] = []
_COMMITS = [0]


def hold_signals(pending: list[int]) -> dict[int, _Handler]:
    """Install a handler that appends SIGINT/SIGTERM to ``pending``; return the old ones.

    Parameters
    ----------
    pending : list of int
        Receives the signal numbers, in order.

    Returns
    -------
    dict
        The previous handler of each signal replaced (none outside the main thread).
    """
    if threading.current_thread() is not threading.main_thread():
        return {}  # only the main thread receives Python's signal handlers
    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        old = signal.getsignal(signum)
        if old is None:  # installed outside Python: leave it
            continue
        previous[signum] = signal.signal(signum, lambda n, _f: pending.append(n))
    return previous


def deliver(signum: int, handler: _Handler) -> None:
    """Run ``handler`` for ``signum`` now, as the signal would have (it may raise).

    Parameters
    ----------
    signum : int
    handler
        A Python handler (called), ``SIG_DFL`` (KeyboardInterrupt for SIGINT,
        the signal raised again otherwise) or ``SIG_IGN`` (nothing).
    """
    if callable(handler):
        handler(signum, None)
    elif handler == signal.SIG_DFL:
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        signal.signal(signum, signal.SIG_DFL)
        signal.raise_signal(signum)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Note SIGINT and SIGTERM during the block; deliver them at :func:`check_signals` or its end.

    Yields
    ------
    None
    """
    pending: list[int] = []
    previous = hold_signals(pending)
    _DEFERRALS.append((pending, previous))
    try:
        yield
    finally:
        _DEFERRALS.remove((pending, previous))
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if pending:
        deliver(pending[0], previous.get(pending[0]))


def check_signals() -> None:
    """Deliver a signal noted by the innermost :func:`deferred_signals` block, if any.

    Call it where an exception can propagate (between the chunks a streamed
    writer hands to libhdf5). Outside such a block it does nothing.
    """
    if _DEFERRALS and _DEFERRALS[-1][0]:
        pending, previous = _DEFERRALS[-1]
        signum = pending.pop(0)
        pending.clear()
        deliver(signum, previous.get(signum))


def note_commit() -> None:
    """Count one output renamed into place (see :func:`commits`)."""
    _COMMITS[0] += 1


def commits() -> int:
    """Outputs renamed into place so far in this process.

    Returns
    -------
    int
    """
    return _COMMITS[0]
