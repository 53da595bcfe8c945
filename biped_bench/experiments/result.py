"""What every experiment returns to its caller (a command or a notebook), the error a command turns
into exit status 2, and where an experiment's notes for the user go."""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class Result:
    """One finished experiment: its rows (what its main CSV or table holds, as dicts), the files it
    wrote (the manifest, written last, is not listed) and a summary of named values (what the
    command reports)."""

    rows: list[dict]
    files: list[Path] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)


class InputError(ValueError):
    """Bad input to an experiment (an option, a file, the out folder), found before any work is
    done: a command says it and exits with status 2; errors during the work are not this."""


def prepare(out: Path, overwrite: bool = False) -> Path:
    """``out`` made ready for a new result (:func:`biped_bench.store.io.prepare_out_dir`); its
    refusal (a finished result there, or no place for one) as an :class:`InputError`."""
    from biped_bench.store.io import ResultExistsError, prepare_out_dir

    try:
        return prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        raise InputError(str(exc)) from exc


Note = Callable[[str], None]  # where a note for the user goes (the CLI: its stderr)


def to_stderr(text: str) -> None:
    """The default :data:`Note`: a line on stderr (a notebook shows it as a warning-like line)."""
    print(text, file=sys.stderr)
