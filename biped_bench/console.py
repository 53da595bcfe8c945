"""Consoles for the command line: output to a file or a pipe is not cut to 80 columns."""

from __future__ import annotations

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
