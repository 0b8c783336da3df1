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
from calibfit.core.errors import CalibfitError
from calibfit.io.safe_text import TerminalText, escape_controls

__all__ = ["main"]

#: Verb modules of :mod:`calibfit.cli.commands`, in the order ``--help`` lists them.
VERBS = ("synth", "fit", "apply", "validate", "export", "report", "run", "batch")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"calibfit: error: {self.prog}: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, turned into an exception so that partial outputs are removed."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise _Terminated()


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
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    warnings.showwarning = _show_warning
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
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
    except _Terminated:
        sys.stderr.write("calibfit: error: terminated; no output was written\n")
        return 143
    except KeyboardInterrupt:
        sys.stderr.write("calibfit: error: interrupted; no output was written\n")
        return 130
    except BrokenPipeError:
        return 1
    except Exception as exc:  # a bug: say so plainly, no traceback
        sys.stderr.write(
            f"calibfit: internal error: {exc.__class__.__name__}: {escape_controls(str(exc))} "
            "(this is a bug in calibfit; please report it with the command you ran)\n"
        )
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return int(status or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
