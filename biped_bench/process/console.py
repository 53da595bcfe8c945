"""Consoles for the command line: output to a file or a pipe is not cut to 80 columns; a full or
read-only disk said in one line (:func:`disk_error_message`)."""

from __future__ import annotations

import errno
import os
import sys

from rich.console import Console

# A log, CI or `| less` gets whole lines: tables keep their paths and numbers, --help its
# sentences. A terminal keeps its own width.
WIDE = 200


def make_console(stderr: bool = False) -> Console:
    """A console that never breaks a path across lines, full width when not a terminal."""
    stream = sys.stderr if stderr else sys.stdout
    wide = not stream.isatty() and not os.environ.get("COLUMNS")
    return Console(stderr=stderr, soft_wrap=True, width=WIDE if wide else None)


def widen_help() -> None:
    """typer's --help to WIDE columns when stdout is not a terminal (unless TERMINAL_WIDTH says)."""
    import typer.rich_utils

    if not typer.rich_utils.MAX_WIDTH and not sys.stdout.isatty() and not os.environ.get("COLUMNS"):
        typer.rich_utils.MAX_WIDTH = WIDE


# A command's writes that fail for the machine's sake, not the input's: errno -> in words.
DISK_ERRNOS = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
               errno.EROFS: "read-only file system", errno.EFBIG: "file too large",
               errno.EACCES: "permission denied", errno.EPERM: "operation not permitted"}


def disk_error_message(exc: BaseException) -> str | None:
    """One line for an OSError of :data:`DISK_ERRNOS` (a full or read-only disk, a quota, no
    permission): the file, why, and what is left; None for any other exception (a bug keeps its
    traceback). The file is the error's own (the destination of a copy), else the ``path`` that
    biped-bench's innermost write was given (a failed ``write()`` names no file)."""
    if not isinstance(exc, OSError) or exc.errno not in DISK_ERRNOS:
        return None
    path = exc.filename2 or exc.filename or _written_path(exc)
    why = f"{DISK_ERRNOS[exc.errno]} ({errno.errorcode[exc.errno]})"
    what = "cannot read or write" if exc.errno in (errno.EACCES, errno.EPERM) else "cannot write"
    line = f"{what} {path}: {why}" if path else f"cannot write a file: {why}"
    notes = "; ".join(getattr(exc, "__notes__", ()))
    what_is_left = notes or ("a results folder is finished only once its manifest.json is written, last: "
                             "one left without it reads as unfinished, and nothing finished was changed")
    todo = ("make room (or give another --out)" if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
            else "give an --out you can write")
    return f"{line}; {what_is_left}; {todo} and run the command again"


def _written_path(exc: BaseException) -> str | None:
    """The ``path`` argument of the innermost biped-bench frame of ``exc``'s traceback that has
    one (:func:`biped_bench.store.io.atomic_write_bytes`'s destination), else None."""
    found = None
    tb = exc.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        path = frame.f_locals.get("path")
        if frame.f_globals.get("__name__", "").startswith("biped_bench") and isinstance(path, (str, os.PathLike)):
            found = os.fspath(path)
        tb = tb.tb_next
    return found
