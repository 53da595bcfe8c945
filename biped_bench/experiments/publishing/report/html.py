"""report.html from a :class:`~.doc.Doc`: one function per block type, every text escaped.

Written by hand rather than through markdown-it-py from report.md: the page needs what
Markdown has no syntax for (figures with captions, a video element, classes, scrolling
tables, images embedded as data: URLs), and the Markdown carries untrusted names (folders,
CSV cells, manifest strings) as text, where ``[x](https://...)`` or ``<https://...>`` would
become links. Here each text goes through :func:`html.escape` and no text is ever parsed.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Callable
from pathlib import Path

from biped_bench.experiments.publishing.report.doc import Doc
from biped_bench.experiments.publishing.report.folder import GIF_SIGNATURES
from biped_bench.experiments.publishing.report.markdown import link

esc = html.escape

CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; color: #222; max-width: 1180px;
       margin: 2em auto; padding: 0 1.2em; line-height: 1.45; }
h1 { border-bottom: 2px solid #0072B2; padding-bottom: .2em; }
h2 { margin-top: 2.2em; border-bottom: 1px solid #ddd; padding-bottom: .15em; }
h3 { margin-top: 1.6em; }
table { border-collapse: collapse; margin: .6em 0 1em; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: right; }
th { background: #f2f4f7; }
td:first-child, th:first-child { text-align: left; }
tr:nth-child(even) td { background: #fafafa; }
pre { background: #f5f5f5; padding: .6em .8em; overflow-x: auto; font-size: 12.5px; border-radius: 4px; }
figure { margin: 1em 0; }
figure img, figure video { max-width: 100%; border: 1px solid #eee; }
figcaption, .note { color: #666; font-size: 12.5px; font-style: italic; }
.absent { color: #999; }
.warn { color: #a33; }
.wide { overflow-x: auto; }
"""


def _p(b: tuple, _: Path) -> str:
    absent = b[1].startswith("_not in this folder")  # the Markdown's italics become a grey paragraph
    return f'<p class="absent">{esc(b[1].strip("_"))}</p>' if absent else f"<p>{esc(b[1])}</p>"


def _table(b: tuple, _: Path) -> str:
    _, cols, rows, note = b
    head = "".join(f"<th>{esc(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    # Wide tables (the runs' versions) scroll on their own instead of widening the page.
    table = f'<div class="wide"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'
    return table + (f'\n<p class="note">{esc(note)}</p>' if note else "")


def _img(b: tuple, out_dir: Path) -> str:
    if len(b) > 3:  # its bytes, to embed
        mime = "image/gif" if b[3].startswith(GIF_SIGNATURES) else "image/png"
        src = f"data:{mime};base64," + base64.b64encode(b[3]).decode("ascii")
    else:
        src = link(b[1], out_dir)
    return f'<figure><img src="{esc(src)}" alt="{esc(b[2])}"><figcaption>{esc(b[2])}</figcaption></figure>'


def _video(b: tuple, out_dir: Path) -> str:
    return (f'<figure><video controls preload="metadata" src="{esc(link(b[1], out_dir))}"></video>'
            f"<figcaption>{esc(b[2])} (MP4)</figcaption></figure>")


# Block kind -> its HTML (given the block and the page's folder).
BLOCKS: dict[str, Callable[[tuple, Path], str]] = {
    "h": lambda b, _: f"<h{b[1]}>{esc(b[2])}</h{b[1]}>",
    "p": _p,
    "code": lambda b, _: f"<pre><code>{esc(b[1])}</code></pre>",
    "ul": lambda b, _: "<ul>" + "".join(f"<li>{esc(i)}</li>" for i in b[1]) + "</ul>",
    "table": _table,
    "img": _img,
    "video": _video,
    "warn": lambda b, _: ('<ul class="warn">' + "".join(f"<li><b>refused, not read:</b> {esc(i)}</li>" for i in b[1])
                          + "</ul>"),
}


def render_html(doc: Doc, title: str, out_dir: Path | None = None) -> str:
    """The page; an image block with its bytes is embedded (base64), one without is linked
    relative to ``out_dir``, the folder the page is written to (default: the current one)."""
    out = out_dir if out_dir is not None else Path.cwd()
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             f"<title>{esc(title)}</title>", f"<style>{CSS}</style>", "</head>", "<body>"]
    parts += [BLOCKS[b[0]](b, out) for b in doc.blocks]
    parts += ["</body>", "</html>"]
    return "\n".join(parts) + "\n"
