"""The ``calibfit`` command line: argument parsing and error printing, nothing else.

Each verb lives in :mod:`calibfit.cli.commands` as a module with ``register``
(adds its sub-parser) and ``run`` (does the work). Heavy libraries are
imported inside ``run`` so that ``calibfit --help`` stays fast.

Exit status: 0 success; 1 an internal error (a bug: please report it) or a
failed ``--strict`` check; 2 bad input or usage (one line on stderr starting
``calibfit: error:``); 4 an output cannot be written (disk full, read-only
folder); 130 interrupted (Ctrl-C), 143 terminated (SIGTERM); in
both no partial output is left.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
import warnings
from collections.abc import Sequence

from calibfit import __version__
from calibfit.core.errors import CalibfitError, Terminated
from calibfit.io.safe_text import TerminalText, escape_controls
from calibfit.io.signals import commits

__all__ = ["main"]

#: Verb modules of :mod:`calibfit.cli.commands`, in the order ``--help`` lists them.
VERBS = ("synth", "fit", "apply", "validate", "export", "report", "noise", "run", "batch",
         "inspect", "plan")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"calibfit: error: {self.prog}: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


#: Signals received during this command (a handler's exception may be swallowed in C).
_RECEIVED: list[int] = []


def _on_sigterm(signum: int, frame: object) -> None:
    _RECEIVED.append(signum)
    raise Terminated()


def _on_sigint(signum: int, frame: object) -> None:
    _RECEIVED.append(signum)
    raise KeyboardInterrupt


def _install_handlers() -> dict[int, object]:
    """calibfit's SIGINT and SIGTERM handlers (main thread only); the previous ones."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    _RECEIVED.clear()
    return {signal.SIGTERM: signal.signal(signal.SIGTERM, _on_sigterm),
            signal.SIGINT: signal.signal(signal.SIGINT, _on_sigint)}


def _stopped(signum: int, wrote: bool) -> int:
    """Report a signal in one line; its exit status (130 SIGINT, 143 SIGTERM)."""
    word = "terminated" if signum == signal.SIGTERM else "interrupted"
    tail = ("after its outputs were written (they are complete)" if wrote
            else "no output was written")
    sys.stderr.write(f"calibfit: error: {word}; {tail}\n")
    return 143 if signum == signal.SIGTERM else 130


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    text = " ".join(str(message).split("\n"))  # one line per warning, whatever its source
    sys.stderr.write(f"calibfit: warning: {escape_controls(text)}\n")


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser with every available verb.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments about to be parsed. Only the verb they name gets its
        full set of options (built from the option table); the others get
        their one-line help, which is all ``calibfit --help`` shows. None:
        every verb in full.

    Returns
    -------
    argparse.ArgumentParser
    """
    chosen = None
    if argv is not None:
        chosen = next((a for a in argv if not a.startswith("-")), "")
    parser = _Parser(
        prog="calibfit",
        description="Accelerometer calibration from static tumbles and thermal-chamber recordings.",
    )
    parser.add_argument("--version", action="version", version=f"calibfit {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    sub.required = True
    for verb in VERBS:
        mod = importlib.import_module(f"calibfit.cli.commands.{verb}")
        if chosen is None or verb == chosen:
            mod.register(sub)
        else:
            sub.add_parser(verb, help=mod.HELP, description=mod.HELP + ".")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status.

    Parameters
    ----------
    argv
        Arguments without the program name; ``sys.argv[1:]`` when None.

    Returns
    -------
    int
    """
    previous = _install_handlers()
    before = commits()
    try:
        status = _run(list(sys.argv[1:] if argv is None else argv))
    except KeyboardInterrupt as exc:  # also while the parser is built; SIGTERM is Terminated
        return _stopped(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT,
                        commits() > before)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)  # type: ignore[arg-type]
    if _RECEIVED:  # a handler's exception was swallowed (raised inside a callback from C)
        return _stopped(_RECEIVED[0], commits() > before)
    return status


def _run(args_list: list[str]) -> int:
    """Parse and run one command; errors as one line and their exit status."""
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    warnings.showwarning = _show_warning
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            # unclosed sockets/files at teardown are a developer's concern, not the user's
            warnings.simplefilter("ignore", ResourceWarning)
            warnings.showwarning = _show_warning
            stdout, sys.stdout = sys.stdout, TerminalText(sys.stdout)  # no escape sequences
            try:
                status = args.func(args)
            finally:
                sys.stdout = stdout
    except CalibfitError as exc:
        line = escape_controls(f"{exc}".replace("\n", " ").rstrip())
        sys.stderr.write(f"calibfit: error: {line}\n")
        return exc.exit_status
    except BrokenPipeError:
        return 1
    except Exception as exc:  # a bug: say so plainly, no traceback
        sys.stderr.write(
            f"calibfit: internal error: {exc.__class__.__name__}: {escape_controls(str(exc))} "
            "(this is a bug in calibfit; please report it with the command you ran)\n"
        )
        return 1
    return int(status or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
