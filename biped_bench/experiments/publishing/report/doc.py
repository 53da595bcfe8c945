"""The report's document model: blocks of a page, and how its cells are written."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class Doc:
    """Blocks of the page: ("h", level, text), ("p", text), ("code", text), ("ul", items),
    ("table", columns, rows, note), ("img", path, caption[, PNG or GIF bytes to embed]),
    ("video", path, caption) (an MP4, always linked), ("warn", items)."""

    blocks: list[tuple] = field(default_factory=list)

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def ul(self, items: Sequence[str]) -> None:
        self.blocks.append(("ul", list(items)))

    def table(self, columns: Sequence[str], rows: Sequence[Sequence[Any]], note: str = "") -> None:
        self.blocks.append(("table", list(columns), [[cell(v) for v in r] for r in rows], note))

    def video(self, path: Path, caption: str) -> None:
        self.blocks.append(("video", path, caption))

    def img(self, path: Path, caption: str) -> None:
        self.blocks.append(("img", Path(path), caption))


def cell(value: Any) -> str:
    """A table cell: text as it is (already formatted), floats to 4 significant digits."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def csv_cell(text: str) -> str:
    """A CSV field for the page: numbers to 4 significant digits, integers and text as they are."""
    try:
        f = float(text)
    except ValueError:
        return text
    if not math.isfinite(f) or text.strip().lstrip("-").isdigit():
        return text
    return f"{f:.4g}"


def number(text: Any) -> float:
    """A CSV field as a float; NaN for an empty or non-numeric one."""
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def is_rate_column(name: str) -> bool:
    """Whether CSV column ``name`` holds a rate in [0, 1] (a success rate, its interval's ends, or
    a gap between two): shown as a percentage. Returns, distances and probabilities are not."""
    base = name.removeprefix("gap_").removeprefix("final_").removesuffix("_mean")
    return base in ("success", "success_rate", "success_low", "success_high")


def rate(value: Any, low: Any = None, high: Any = None) -> str:
    """A rate (a fraction) as a whole percentage, with its interval where given: ``7% [0%, 27%]``,
    one precision for the value and its ends. "" for an empty value (a cell not evaluated), the
    text itself for one that is no number."""
    def pct(v: Any) -> str:
        f = number(v)
        if isinstance(v, str) and v.strip() == "":
            return ""
        if not math.isfinite(f):
            return str(v)
        text = f"{f:.0%}"
        return "0%" if text == "-0%" else text  # a gap that rounds to nothing has no sign

    text = pct(value)
    if low is None or high is None or pct(low) == "" or text == "":
        return text
    return f"{text} [{pct(low)}, {pct(high)}]"
