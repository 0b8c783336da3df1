"""The ``calibfit`` command line: argument parsing and error printing, nothing else.

Each verb lives in :mod:`calibfit.commands` as a module with ``register``
(adds its sub-parser) and ``run`` (does the work). Heavy libraries are
imported inside ``run`` so that ``calibfit --help`` stays fast.

Exit status: 0 success; 1 an internal error (a bug: please report it) or a
failed ``--strict`` check; 2 bad input or usage (one line on stderr starting
``calibfit: error:``); 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from collections.abc import Sequence

__all__ = ["main"]

#: Verb modules of :mod:`calibfit.commands`, in the order ``--help`` lists them.
VERBS = ("synth", "fit", "apply", "validate", "export", "report", "run", "batch")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"calibfit: error: {self.prog}: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(f"calibfit: warning: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser with every available verb."""
    from calibfit import __version__

    parser = _Parser(
        prog="calibfit",
        description="Accelerometer calibration from static tumbles and thermal-chamber recordings.",
    )
    parser.add_argument("--version", action="version", version=f"calibfit {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    sub.required = True
    for verb in VERBS:
        try:
            mod = importlib.import_module(f"calibfit.commands.{verb}")
        except ModuleNotFoundError as exc:
            if exc.name == f"calibfit.commands.{verb}":
                continue  # verb not part of this build
            raise
        mod.register(sub)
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
    from calibfit.errors import CalibfitError

    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.showwarning = _show_warning
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = _show_warning
            status = args.func(args)
    except CalibfitError as exc:
        sys.stderr.write(f"calibfit: error: {exc}\n".replace("\n", " ").rstrip() + "\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("calibfit: error: interrupted; no output was written\n")
        return 130
    except BrokenPipeError:
        return 1
    except Exception as exc:  # a bug: say so plainly, no traceback
        sys.stderr.write(
            f"calibfit: internal error: {exc.__class__.__name__}: {exc} "
            "(this is a bug in calibfit; please report it with the command you ran)\n"
        )
        if "--debug" in (argv if argv is not None else sys.argv):
            raise
        return 1
    return int(status or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
