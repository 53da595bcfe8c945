"""report.md from a :class:`~.doc.Doc`: one function per block type."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from urllib.parse import quote

from biped_bench.experiments.publishing.report.doc import Doc


def link(path: Path, out_dir: Path) -> str:
    """``path`` relative to the folder of the page that links it (a URL path: / and %-quoted)."""
    return quote(Path(os.path.relpath(Path(path).resolve(), Path(out_dir).resolve())).as_posix())


def escape(text: str) -> str:
    """Text for a table cell or a list item: a ``|`` would end the cell, a newline the row."""
    return text.replace("|", "\\|").replace("\n", " ")


def _table(block: tuple, out_dir: Path) -> list[str]:
    _, cols, rows, note = block
    lines = ["| " + " | ".join(escape(c) for c in cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(escape(c) for c in r) + " |" for r in rows]
    return lines + [""] + ([f"_{note}_", ""] if note else [])


# Block kind -> its lines (each block ends with an empty line).
BLOCKS: dict[str, Callable[[tuple, Path], list[str]]] = {
    "h": lambda b, _: ["#" * b[1] + " " + b[2], ""],
    "p": lambda b, _: [b[1], ""],
    "code": lambda b, _: ["```", b[1], "```", ""],
    "ul": lambda b, _: [f"- {item}" for item in b[1]] + [""],
    "table": _table,
    "img": lambda b, out: [f"![{b[2]}]({link(b[1], out)})", "", f"_{b[2]}_", ""],
    "video": lambda b, out: [f"Film (MP4): [{b[2]}]({link(b[1], out)})", ""],
    "warn": lambda b, _: [f"- **refused, not read:** {escape(item)}" for item in b[1]] + [""],
}


def render_markdown(doc: Doc, out_dir: Path) -> str:
    """The page as Markdown; figures and films linked relative to ``out_dir``, the page's folder."""
    lines: list[str] = []
    for block in doc.blocks:
        lines += BLOCKS[block[0]](block, out_dir)
    return "\n".join(lines).rstrip() + "\n"
