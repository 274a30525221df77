"""Atomic file output: a temp file beside the target, then a rename.

Every output of the project goes through here, so a crash or a Ctrl-C never leaves a
half-written file, and every file gets the ordinary permissions (``0666 & ~umask``) instead of
``mkstemp``'s private 0600. Where the output cannot be written at all (a parent that is a file,
a folder without write permission, a full disk) the error is an `OutputError` that names the
target the user asked for, not the temp file: the CLI prints it as one line.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

# errors of the file system while writing an output (not of a caller's `write`): disk full,
# quota, read-only file system, no permission, a target that is a folder
_OUTPUT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EISDIR}

__all__ = [
    "OutputError",
    "atomic_write",
    "atomic_write_text",
    "make_parent",
    "output_error",
    "temp_folder_beside",
    "public_mode",
]


class OutputError(OSError):
    """An output cannot be written where it was asked for: a user's or machine's problem, not
    a bug, so the CLI reports it in one line."""


def output_error(target: str | os.PathLike, exc: OSError) -> OutputError:
    """`exc` (raised while preparing or writing `target`) as an `OutputError` naming `target`
    and, when an ancestor of it is a file, that file."""
    if isinstance(exc, OutputError):
        return exc
    target = Path(target)
    for folder in target.parents:
        if folder.exists():
            if not folder.is_dir():
                return OutputError(f"cannot write {target}: {folder} is a file, not a folder")
            break
    return OutputError(f"cannot write {target}: {exc.strerror or exc}")


def make_parent(target: str | os.PathLike) -> Path:
    """Create the folder `target` goes into (and its parents); an `OutputError` if it cannot be."""
    parent = Path(target).parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(target, exc) from exc
    return parent


def temp_folder_beside(target: str | os.PathLike) -> Path:
    """An empty folder beside ``target`` with ordinary permissions, to be renamed into place
    once complete (``mkdtemp`` alone makes it private, 0700); an `OutputError` if it cannot be."""
    target = Path(target)
    make_parent(target)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    except OSError as exc:
        raise output_error(target, exc) from exc
    os.chmod(tmp, public_mode(directory=True))
    return tmp


def public_mode(directory: bool = False) -> int:
    """The mode a plain ``open()`` (or ``mkdir``) would give under the current umask."""
    umask = os.umask(0)
    os.umask(umask)
    return (0o777 if directory else 0o666) & ~umask


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(f)`` on a temp file beside ``path``, then rename it to ``path``."""
    path = Path(path)
    make_parent(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise output_error(path, exc) from exc
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, public_mode())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno in _OUTPUT_ERRNOS:
            raise output_error(path, exc) from exc
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, newlines as given) atomically."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))
