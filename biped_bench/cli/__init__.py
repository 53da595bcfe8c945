"""The ``biped-bench`` command line: one command per experiment, in four groups (engines, training,
comparison, publishing), each a module here. A command parses its options and calls the
experiment's Python API under :mod:`biped_bench.experiments`.

Commands import their engines and libraries only when they run, so ``--help`` is quick.
"""

from __future__ import annotations

import sys

from biped_bench.cli import engines, training, comparison, publishing  # noqa: F401, I001  (they register their commands, in help order)
from biped_bench.cli.app import app, err
from biped_bench.process.console import disk_error_message

__all__ = ["app", "main"]


def main() -> None:
    """``biped-bench``: the app, where a command's write that fails for the machine's sake (a full or
    read-only disk, a quota, no permission) is one line naming the file and why, exit status 1, in
    place of a traceback; in one place, not a try/except in every command."""
    from biped_bench.process.interrupt import command_line_process

    command_line_process()  # after a stop signal, the rest are ignored until the process ends
    try:
        app()
    except OSError as exc:
        message = disk_error_message(exc)
        if message is None:
            raise
        from rich.markup import escape

        err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
        sys.exit(1)
