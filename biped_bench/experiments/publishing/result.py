"""What an experiment of the publishing group returns to its caller (a command or a notebook)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class Result:
    """One finished experiment: its rows (what its main table holds, as dicts), the files it
    wrote and a summary of named values (what the command reports)."""

    rows: list[dict]
    files: list[Path] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
