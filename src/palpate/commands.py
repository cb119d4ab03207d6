"""What palpate's commands share: exit codes, the command line as typed, output paths.

The commands (``palpate run``, ``sweep``, ``tune``, ``identify``, ``compare``, ``bench``)
live beside what they run (:mod:`palpate.compare`, :mod:`palpate.sweep`, ...); the parser
in :mod:`palpate.cli` only dispatches to them, so none of them imports the CLI. Every
command that writes files checks with :func:`check_dir` or :func:`check_file` that it can
write there *before* it starts its work: a folder it cannot create is an
:class:`~palpate.errors.InputError` naming the option after a second, not after the whole
benchmark or sweep.
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path

from palpate.errors import InputError

__all__ = ["EXIT_BROKEN_PIPE", "EXIT_SAFE_STOP", "EXIT_STOPPED", "EXIT_USAGE", "check_dir",
           "check_file", "command_line", "free_dir", "make_dir"]

EXIT_USAGE = 2
EXIT_STOPPED = 3
EXIT_SAFE_STOP = 4
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as the shell reports a reader that left


def command_line(args) -> str:
    """The command as typed (for a report's header), ``palpate`` and its arguments."""
    return shlex.join(["palpate", *getattr(args, "argv", [])])


def _unwritable(folder: Path) -> str | None:
    """Why a folder cannot be created (or written) at ``folder``; None when it can."""
    ancestor = folder.absolute()
    while not ancestor.exists():  # the root exists, so this ends
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"{str(ancestor)!r} is not a directory"
    if not os.access(ancestor, os.W_OK | os.X_OK):
        return f"{str(ancestor)!r} is not writable"
    return None


def check_dir(folder: str | os.PathLike, option: str = "--out") -> Path:
    """Check, creating nothing, that a folder can be created and written at ``folder``.

    Parameters
    ----------
    folder : str or path
        The output folder (it may not exist yet, nor its parents).
    option : str
        The option that named it, for the message (e.g. ``"--out"``).

    Returns
    -------
    Path
        ``folder``.

    Raises
    ------
    InputError
        ``folder`` is a file, lies under a file, or under a folder this process cannot
        write.
    """
    folder = Path(folder)
    reason = _unwritable(folder)
    if reason is not None:
        raise InputError(f"{option} {str(folder)!r}: cannot write there ({reason})")
    return folder


def check_file(path: str | os.PathLike, option: str) -> Path:
    """Check, creating nothing, that the file ``path`` can be written (its folder is
    created when missing, as :func:`palpate.atomic.atomic_output` does).

    Parameters
    ----------
    path : str or path
        The output file.
    option : str
        The option that named it (e.g. ``"--json"``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        ``path`` is a directory or a file this process cannot write, or its folder cannot
        be created or written.
    """
    path = Path(path)
    if path.is_dir():
        reason = "is a directory"
    elif path.exists() and not os.access(path, os.W_OK):
        reason = "the file is not writable"
    else:
        reason = _unwritable(path.absolute().parent)
    if reason is not None:
        raise InputError(f"{option} {str(path)!r}: cannot write there ({reason})")
    return path


def free_dir(base: Path, option: str = "--out") -> Path:
    """``base`` if it is free (missing or empty), else the first free ``base-2``,
    ``base-3``, ...; checked to be writable (:func:`check_dir`)."""
    if base.exists() and not base.is_dir():
        raise InputError(f"{option} {str(base)!r}: exists and is not a directory")
    if not base.exists() or not any(base.iterdir()):
        return check_dir(base, option)
    k = 2
    while True:
        candidate = base.with_name(f"{base.name}-{k}")
        if not candidate.exists():
            return check_dir(candidate, option)
        k += 1


def make_dir(folder: Path, option: str = "--out") -> Path:
    """Create ``folder`` (and its parents); an :class:`InputError` naming ``option`` when
    that fails."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"{option} {str(folder)!r}: cannot create the directory "
                         f"({err.strerror or err})") from None
    return folder
