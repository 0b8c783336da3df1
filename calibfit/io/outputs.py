"""One place that plans a command's outputs before any work starts.

Every verb that writes lists what it reads and what it will write (each
with the name the user gave it: ``-o``, ``--samples``, ``INPUT``, a
companion such as ``OUT.truth.json``) and calls :func:`plan_outputs` first.
The plan refuses, with one line naming both files and exit status 2:

- an output that is the same file as an input: the same real path (symbolic
  links resolved) or the same inode (``st_dev``, ``st_ino``: hard links);
- two outputs that are the same file (``--samples out.json -o out.json``), or
  one inside the other (a unit folder named like a fleet file);
- an output that exists and is a folder, a device, a fifo or a socket;
- an output whose folder does not exist (unless the command creates it);

and, with exit status 4 (:class:`~calibfit.core.errors.OutputWriteError`), an
output folder where no file can be created (read-only, no permission, a
pseudo file system such as ``/proc``) or whose disk is full. Then the
command's files are written as a set with :meth:`OutputPlan.commit`
(:func:`calibfit.io.atomic.output_set`): every file complete in its
temporary before any is renamed, and only the planned files.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from calibfit.core.errors import CalibfitError, OutputWriteError
from calibfit.io.atomic import file_identity, make_temporary, output_set, write_fault

__all__ = ["OutputPlan", "PlannedFile", "plan_outputs"]

#: A planned file as the caller names it: (role, path or None to skip).
Named = tuple[str, "str | os.PathLike[str] | None"]


@dataclass(frozen=True)
class PlannedFile:
    """A file a command reads or writes.

    Attributes
    ----------
    role : str
        How the user named it: ``-o``, ``--samples``, ``INPUT``,
        ``companion OUT.truth.json``, ``recipe outputs.report``, …
    path : Path
    """

    role: str
    path: Path

    def describe(self) -> str:
        """``ROLE PATH`` for messages."""
        return f"{self.role} {self.path}"


@dataclass(frozen=True)
class OutputPlan:
    """The inputs and outputs of one command, checked by :func:`plan_outputs`.

    Attributes
    ----------
    inputs, outputs : tuple of PlannedFile
    make_folders : bool
        The command creates missing output folders (``calibfit run``).
    """

    inputs: tuple[PlannedFile, ...]
    outputs: tuple[PlannedFile, ...]
    make_folders: bool = False

    def check(self) -> None:
        """Refuse collisions and unwritable destinations; see the module docstring.

        Raises
        ------
        CalibfitError
            Exit status 2: a collision, a non-regular output, a missing folder.
        OutputWriteError
            Exit status 4: no file can be created in an output's folder.
        """
        for out in self.outputs:
            _check_kind(out, self.make_folders)
        for i, out in enumerate(self.outputs):
            for inp in self.inputs:
                if _same_file(out.path, inp.path):
                    raise CalibfitError(
                        f"would overwrite an input: it is the same file as {inp.describe()}; "
                        "calibfit never writes over an input (name another output)",
                        file=out.path, field=out.role)  # fmt: skip
            for other in self.outputs[:i]:
                if _same_file(out.path, other.path):
                    raise CalibfitError(
                        f"is also {other.describe()}: two outputs of one command cannot be "
                        "the same file", file=out.path, field=out.role)  # fmt: skip
                for a, b in ((out, other), (other, out)):
                    if _inside(a.path, b.path):
                        raise CalibfitError(
                            f"is a file, and also the folder of {a.describe()}: the two "
                            "outputs cannot both be written", file=b.path, field=b.role)
        for folder, out in _folders(self.outputs).items():
            _probe_folder(folder, out)

    @contextlib.contextmanager
    def commit(self) -> Iterator[None]:
        """Write the planned outputs as a set (:func:`calibfit.io.atomic.output_set`).

        Yields
        ------
        None
        """
        with output_set(o.path for o in self.outputs):
            yield


def plan_outputs(*, inputs: Iterable[Named] = (), outputs: Iterable[Named] = (),
                 make_folders: bool = False) -> OutputPlan:
    """Plan and check a command's outputs before it does any work.

    Parameters
    ----------
    inputs : iterable of (role, path)
        Every file the command reads (entries whose path is None are left
        out; inputs that do not exist are the readers' to report).
    outputs : iterable of (role, path)
        Every file it may write, companions included (None: left out).
    make_folders : bool
        Missing output folders will be created: check the nearest existing
        ancestor instead.

    Returns
    -------
    OutputPlan

    Raises
    ------
    CalibfitError, OutputWriteError
        See :meth:`OutputPlan.check`.
    """
    plan = OutputPlan(
        inputs=tuple(PlannedFile(r, Path(p)) for r, p in inputs if p is not None),
        outputs=tuple(PlannedFile(r, Path(p)) for r, p in outputs if p is not None),
        make_folders=make_folders,
    )
    plan.check()
    return plan


# ----------------------------------------------------------------------------- checks
def _same_file(a: Path, b: Path) -> bool:
    """Same real path, or (both existing) the same inode."""
    if file_identity(a) == file_identity(b):
        return True
    try:
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, ValueError):
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def _inside(a: Path, b: Path) -> bool:
    """``a`` lies inside the folder ``b`` (that is, ``b`` would have to be a folder)."""
    ia, ib = file_identity(a), file_identity(b)
    return ia.startswith(ib.rstrip(os.sep) + os.sep)


def _check_kind(out: PlannedFile, make_folders: bool) -> None:
    """The output is a regular file or absent, and its folder exists (or will)."""
    try:
        st = os.stat(out.path)
    except FileNotFoundError:
        st = None
    except OSError as exc:  # a loop of links, a name too long, a file used as a folder
        raise CalibfitError(f"cannot be used as an output ({exc.strerror})", file=out.path,
                            field=out.role) from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise CalibfitError("output is a folder; give a file name", file=out.path,
                            field=out.role)
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise CalibfitError("output exists and is not a regular file (a device, fifo or "
                            "socket); give a file path", file=out.path, field=out.role)
    folder = _folder(out.path)
    if make_folders:
        return
    if not folder.exists():
        raise CalibfitError(f"output folder {folder} does not exist", file=out.path,
                            field=out.role)
    if not folder.is_dir():
        raise CalibfitError(f"{folder} is not a folder", file=out.path, field=out.role)


def _folder(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def _folders(outputs: Iterable[PlannedFile]) -> dict[Path, PlannedFile]:
    """The folder where each output's file will be created (the nearest existing one)."""
    out: dict[Path, PlannedFile] = {}
    for o in outputs:
        folder = _folder(o.path)
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        out.setdefault(Path(file_identity(folder)), o)
    return out


def _probe_folder(folder: Path, out: PlannedFile) -> None:
    """Create and remove a temporary file in ``folder``; refuse a full disk."""
    try:
        tmp = make_temporary(folder, out.path.name)
    except OSError as exc:
        fault = write_fault(exc, out.path, any_file=True)
        if fault is not None:
            raise fault from None
        raise CalibfitError(f"no file can be created in {folder} ({exc.strerror})",
                            file=out.path, field=out.role) from None
    os.unlink(tmp)
    try:
        vfs = os.statvfs(folder)
    except OSError:
        return
    root = hasattr(os, "geteuid") and os.geteuid() == 0  # root may use the reserved blocks
    if (vfs.f_bfree if root else vfs.f_bavail) == 0 and vfs.f_blocks > 0:
        raise OutputWriteError(f"cannot be written: {os.strerror(errno.ENOSPC)} (ENOSPC); "
                               "nothing was written", file=out.path)
