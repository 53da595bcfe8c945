"""``biped-bench report``: one Markdown and one HTML page for a results folder.

The page gathers the finished results found under the folder (each recognised by its
``manifest.json`` and the files it lists: check, curves, speed, transfer, gait), with their
figures, their main tables and the command that made them, and a table of the run folders'
configurations and versions. A section with no result is listed as "not in this folder";
a result folder without a manifest is unfinished and is only named, never shown as a result.

The report reads only regular files strictly inside the folder, reached without a symlink:
a manifest entry that is absolute, has a ``..`` component or is (or lies under) a symlink is
refused, named in a warning on the page and on stderr, and never read (see :class:`Folder`).
The figures are linked by relative paths (the PNGs stay where they are; ``--out`` writes the
pages elsewhere and links from there); ``--embed`` puts them inside report.html instead.

The report is a derived view: running it again overwrites report.md and report.html.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import stat
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any
from urllib.parse import quote

import typer

from biped_bench.process.console import make_console
from biped_bench.store.paths import check_out_dir, default_out, portable_arg, relative_to

MANIFEST = "manifest.json"
# Section kind -> (title, files of which any one marks a result of that kind), in page order.
SECTIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "check": ("Model check and cross-engine replay", ("model.csv", "divergence.csv")),
    "curves": ("Learning curves and final performance", ("final.csv", "curves.csv")),
    "speed": ("Simulation speed", ("speed.csv",)),
    "transfer": ("Transfer between engines", ("transfer_matrix.csv", "transfer.csv")),
    "robustness": ("What the gap is made of: one setting at a time", ("robustness.csv",)),
    "gait": ("Gait", ("gait.csv",)),
    "video": ("Films: each policy in every engine, side by side", ("events.csv",)),
}
MAIN_TABLE = {"speed": "speed.csv", "transfer": "transfer_matrix.csv", "gait": "gait.csv", "video": "events.csv"}
MAX_ROWS = 60  # rows of a CSV shown on the page; the CSV has them all
VERSION_KEYS = (("python", "Python"), ("stable-baselines3", "SB3"), ("torch", "torch"),
                ("gymnasium", "gymnasium"), ("pybullet", "pybullet"), ("mujoco", "mujoco"),
                ("dartpy", "dartpy"))

out_console = make_console()
err_console = make_console(stderr=True)


# -- a tiny document model, rendered to Markdown and to HTML --------------------------------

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
        self.blocks.append(("table", list(columns), [[_cell(v) for v in r] for r in rows], note))

    def video(self, path: Path, caption: str) -> None:
        self.blocks.append(("video", path, caption))

    def img(self, path: Path, caption: str) -> None:
        self.blocks.append(("img", Path(path), caption))


def _cell(value: Any) -> str:
    """A table cell: text as it is (already formatted), floats to 4 significant digits."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _csv_cell(text: str) -> str:
    """A CSV field for the page: numbers to 4 significant digits, integers and text as they are."""
    try:
        f = float(text)
    except ValueError:
        return text
    if not math.isfinite(f) or text.strip().lstrip("-").isdigit():
        return text
    return f"{f:.4g}"


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_markdown(doc: Doc, out_dir: Path) -> str:
    lines: list[str] = []
    for b in doc.blocks:
        kind = b[0]
        if kind == "h":
            lines += ["#" * b[1] + " " + b[2], ""]
        elif kind == "p":
            lines += [b[1], ""]
        elif kind == "code":
            lines += ["```", b[1], "```", ""]
        elif kind == "ul":
            lines += [f"- {item}" for item in b[1]] + [""]
        elif kind == "table":
            _, cols, rows, note = b
            lines.append("| " + " | ".join(_md_escape(c) for c in cols) + " |")
            lines.append("|" + "|".join("---" for _ in cols) + "|")
            lines += ["| " + " | ".join(_md_escape(c) for c in r) + " |" for r in rows]
            lines.append("")
            if note:
                lines += [f"_{note}_", ""]
        elif kind == "img":
            lines += [f"![{b[2]}]({_link(b[1], out_dir)})", "", f"_{b[2]}_", ""]
        elif kind == "video":
            lines += [f"Film (MP4): [{b[2]}]({_link(b[1], out_dir)})", ""]
        elif kind == "warn":
            lines += [f"- **refused, not read:** {_md_escape(item)}" for item in b[1]] + [""]
    return "\n".join(lines).rstrip() + "\n"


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


def _link(path: Path, out_dir: Path) -> str:
    """``path`` relative to the folder of the page that links it (a URL path: / and %-quoted)."""
    return quote(Path(os.path.relpath(Path(path).resolve(), Path(out_dir).resolve())).as_posix())


def render_html(doc: Doc, title: str, out_dir: Path | None = None) -> str:
    """The page; an image block with its bytes is embedded (base64), one without is linked
    relative to ``out_dir``, the folder the page is written to."""
    esc = html.escape
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             f"<title>{esc(title)}</title>", f"<style>{CSS}</style>", "</head>", "<body>"]
    for b in doc.blocks:
        kind = b[0]
        if kind == "h":
            parts.append(f"<h{b[1]}>{esc(b[2])}</h{b[1]}>")
        elif kind == "p":
            cls = ' class="absent"' if b[1].startswith("_not in this folder") else ""
            parts.append(f"<p{cls}>{esc(b[1].strip('_') if cls else b[1])}</p>")
        elif kind == "code":
            parts.append(f"<pre><code>{esc(b[1])}</code></pre>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{esc(i)}</li>" for i in b[1]) + "</ul>")
        elif kind == "table":
            _, cols, rows, note = b
            head = "".join(f"<th>{esc(c)}</th>" for c in cols)
            body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
            # Wide tables (the runs' versions) scroll on their own instead of widening the page.
            parts.append(f'<div class="wide"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>')
            if note:
                parts.append(f'<p class="note">{esc(note)}</p>')
        elif kind == "img":
            if len(b) > 3:
                mime = "image/gif" if b[3].startswith(GIF_SIGNATURES) else "image/png"
                src = f"data:{mime};base64," + base64.b64encode(b[3]).decode("ascii")
            else:
                src = _link(b[1], out_dir if out_dir is not None else Path.cwd())
            parts.append(f'<figure><img src="{esc(src)}" alt="{esc(b[2])}">'
                         f"<figcaption>{esc(b[2])}</figcaption></figure>")
        elif kind == "video":
            src = _link(b[1], out_dir if out_dir is not None else Path.cwd())
            parts.append(f'<figure><video controls preload="metadata" src="{esc(src)}"></video>'
                         f"<figcaption>{esc(b[2])} (MP4)</figcaption></figure>")
        elif kind == "warn":
            parts.append('<ul class="warn">' + "".join(f"<li><b>refused, not read:</b> {esc(i)}</li>" for i in b[1])
                         + "</ul>")
    parts += ["</body>", "</html>"]
    return "\n".join(parts) + "\n"


# -- what the report may read ------------------------------------------------------------

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
GIF_SIGNATURES = (b"GIF87a", b"GIF89a")


def _warn(text: str) -> None:
    sys.stderr.write(f"warning: {text}\n")
    sys.stderr.flush()


class Folder:
    """The results folder under report: it reads only regular files strictly inside it,
    reached without a symlink (neither the file nor a folder on the way may be one), and
    never a path that is absolute or has a ``..`` component. Each entry it refuses is kept
    in :attr:`refused` (and said on stderr), never read."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.root = self.path.resolve()  # FOLDER itself may be a symlink: the user named it
        self.refused: list[str] = []

    def refuse(self, text: str) -> None:
        if text not in self.refused:
            self.refused.append(text)
            _warn(text)

    def show(self, path: Path) -> str:
        return _show(path, self.root)

    def parts(self, path: Path) -> tuple[str, ...] | None:
        """``path`` (absolute, or relative to the current folder) as parts below the root,
        lexically; None if it is not strictly below it."""
        p = Path(os.path.abspath(path))
        for base in (self.root, Path(os.path.abspath(self.path))):
            try:
                return p.relative_to(base).parts
            except ValueError:
                continue
        return None

    def check(self, parts: Sequence[str], folder: bool = False) -> tuple[Path | None, str | None]:
        """(path, None) for a regular file (or, with ``folder``, a folder) at ``parts`` below
        the root with no symlink on the way; (None, why) for one refused; (None, None) for
        nothing there."""
        if not parts:
            return (self.root, None) if folder else (None, "is the results folder itself, not a file")
        cur = self.root
        for i, part in enumerate(parts):
            cur = cur / part
            try:
                st = os.lstat(cur)
            except (FileNotFoundError, NotADirectoryError):
                return None, None
            except OSError as exc:
                return None, f"cannot be examined ({exc.strerror})"
            last = i == len(parts) - 1
            if stat.S_ISLNK(st.st_mode):
                return None, ("is a symlink" if last else
                              f"is inside a symlinked folder ({'/'.join(parts[:i + 1])})")
            if last:
                if folder and not stat.S_ISDIR(st.st_mode):
                    return None, "is not a folder"
                if not folder and not stat.S_ISREG(st.st_mode):
                    return None, "is not a regular file"
            elif not stat.S_ISDIR(st.st_mode):
                return None, None
        return cur, None

    def file(self, path: Path) -> Path | None:
        """``path`` if the report may read it; None if it is not there or refused (said so)."""
        parts = self.parts(path)
        if parts is None:
            self.refuse(f"{path}: outside {self.path}; not read")
            return None
        found, why = self.check(parts)
        if why:
            self.refuse(f"{'/'.join(parts)} {why}; not read")
        return found

    def entry(self, base: Path, entry: Any, manifest: Path) -> tuple[Path | None, bool]:
        """Entry ``entry`` of ``manifest``, a path relative to ``base`` (the result's folder):
        (its path, False) if the report may read it, (None, False) if nothing is there, and
        (None, True) if it is refused (said so, naming the manifest and the entry)."""
        why = _entry_problem(entry)
        found = None
        if why is None:
            base_parts = self.parts(base)
            if base_parts is None:
                why = f"is outside {self.path}"
            else:
                found, why = self.check((*base_parts, *PurePosixPath(entry).parts))
        if why:
            self.refuse(f"{self.show(manifest)} lists {entry!r}, which {why}; not read")
            return None, True
        return found, False

    def read_bytes(self, path: Path) -> bytes:
        """The bytes of a file that :meth:`check` accepted, opened without following a symlink."""
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise OSError(f"{path}: not a regular file")
            return fh.read()

    def walk(self):
        """(folder, its file names) for every folder below the root, symlinked folders not entered."""
        for dirpath, dirnames, filenames in os.walk(self.root, followlinks=False):
            dirnames.sort()
            yield Path(dirpath), sorted(filenames)


def _entry_problem(entry: Any) -> str | None:
    """Why a manifest entry is no path inside its result folder, or None."""
    if not isinstance(entry, str) or entry.strip() in ("", ".") or "\x00" in entry:
        return "is not a file name"
    if os.path.isabs(entry) or PureWindowsPath(entry).is_absolute() or PureWindowsPath(entry).drive:
        return "is an absolute path"
    if ".." in PurePosixPath(entry).parts or ".." in PureWindowsPath(entry).parts:
        return "has a '..' component"
    return None


# -- finding results ----------------------------------------------------------------------

@dataclass
class SubResult:
    kind: str  # a key of SECTIONS, or "other"
    path: Path
    manifest: dict[str, Any]
    listed: list[str] = field(default_factory=list)  # the manifest's files that the report may read
    folder: Folder | None = None

    def files(self) -> list[str]:
        return list(self.listed)

    def file(self, name: str) -> Path | None:
        """The result's file ``name`` if there and readable (a regular file, no symlink)."""
        if self.folder is None:
            return self.path / name if (self.path / name).is_file() else None
        return self.folder.file(self.path / name)


def _kind(files: Sequence[str]) -> str:
    names = {Path(f).name for f in files}
    for kind, (_, marks) in SECTIONS.items():
        if names & set(marks):
            return kind
    return "other"


def _is_run(folder: Folder, run: Path, say: bool = False) -> bool:
    """A run folder (config.json and status.json) that the report may read; with ``say``, a
    refused config.json or status.json is said so."""
    if say:
        return all([folder.file(run / name) is not None for name in ("config.json", "status.json")])
    parts = folder.parts(run)
    return parts is not None and all(folder.check((*parts, name))[0] is not None
                                     for name in ("config.json", "status.json"))


def find_results(folder: Folder) -> tuple[list[SubResult], list[Path], list[Path]]:
    """(finished sub-results, unfinished result folders, run folders) under ``folder``;
    manifests, files and runs that the report may not read are refused, each said so."""
    results: list[SubResult] = []
    marks = {m for _, ms in SECTIONS.values() for m in ms}
    with_marks: set[Path] = set()
    runs: list[Path] = []
    for here, names in folder.walk():
        if MANIFEST in names:
            mf = here / MANIFEST
            if folder.file(mf) is not None:
                try:
                    manifest = json.loads(folder.read_bytes(mf))
                    if not isinstance(manifest, dict):
                        raise ValueError("not a JSON object")
                except (OSError, ValueError) as exc:
                    manifest = {"command": f"(unreadable manifest.json: {exc})", "files": []}
                listed = manifest.get("files", [])
                if not isinstance(listed, list):
                    folder.refuse(f"{folder.show(mf)}: its files entry is not a list; not read")
                    listed = []
                # Entries refused are left out; a missing one is kept (named, never read), as before.
                ok = [e for e in listed if not folder.entry(here, e, mf)[1]]
                results.append(SubResult(_kind(ok), here, manifest, [str(e) for e in ok], folder))
        if names and marks & set(names):
            with_marks.add(here)
        if "config.json" in names and "status.json" in names and _is_run(folder, here, say=True):
            runs.append(here)
    finished = {r.path for r in results}
    unfinished = sorted(p for p in with_marks if p not in finished)
    return results, unfinished, sorted(runs)


# -- sections -----------------------------------------------------------------------------

def _read(path: Path) -> list[dict[str, str]]:
    from biped_bench.store.io import read_csv

    return read_csv(path)


def _show(p: Path, folder: Path) -> str:
    try:
        return p.resolve().relative_to(folder.resolve()).as_posix() or "."
    except ValueError:
        return str(p)


def _csv_table(doc: Doc, path: Path, folder: Path, columns: Sequence[str] | None = None) -> None:
    """All (or the given) columns of a CSV as a table, at most MAX_ROWS rows."""
    try:
        rows = _read(path)
    except ValueError as exc:
        doc.p(f"(could not read the table: {exc})")
        return
    if not rows:
        doc.p(f"{_show(path, folder)} has no rows.")
        return
    cols = [c for c in (columns or list(rows[0])) if c in rows[0]]
    note = f"{_show(path, folder)}"
    if len(rows) > MAX_ROWS:
        note += f": first {MAX_ROWS} of {len(rows)} rows shown; the CSV has all"
    doc.table(cols, [[_csv_cell(r[c]) for c in cols] for r in rows[:MAX_ROWS]], note)


def _robustness_section(doc: Doc, res: "SubResult", folder: Path) -> None:
    """robustness.csv's grid points (not its per-seed rows): the success rate and its interval
    per training group, engine, setting and value."""
    path = res.file("robustness.csv")
    if path is None:
        return
    try:
        points = [r for r in _read(path) if r.get("kind") == "point"]
    except ValueError as exc:
        doc.p(f"(could not read the table: {exc})")
        return
    rows = [[r["train_backend"], r["eval_backend"], r["param"], _csv_cell(r["value"]), r["n_seeds"], r["episodes"],
             f"{_f(r['success_rate']):.0%} [{_f(r['success_low']):.0%}, {_f(r['success_high']):.0%}]",
             f"{_f(r['distance_m']):.2f}"] for r in points]
    note = f"{_show(path, folder)}: the grid points" + (f", first {MAX_ROWS} of {len(rows)}" if len(rows) > MAX_ROWS else "")
    doc.table(["trained on", "evaluated on", "setting", "value", "seeds", "episodes", "success [95 % CI]",
               "distance (m)"], rows[:MAX_ROWS], note)


def _f(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def _group_by(rows: list[dict], key: str) -> dict[str, list[dict]]:
    """Rows grouped by the value of column ``key``, in order of first appearance."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r[key], []).append(r)
    return groups


def _check_section(doc: Doc, res: SubResult, folder: Path) -> None:
    model_path, div_path = res.file("model.csv"), res.file("divergence.csv")
    if model_path is not None:
        try:
            rows = _read(model_path)
            per = _group_by(rows, "engine")
            table = []
            for engine, rs in per.items():
                bad = [r for r in rs if r["ok"] not in ("1", "True", "true")]
                finite = [d for d in (_f(r["rel_diff"]) for r in rs) if math.isfinite(d)]
                table.append([engine, len(rs), len(bad), f"{max(finite, default=0.0):.1e}",
                              "match" if not bad else f"{len(bad)} DIFFER"])
            doc.p("Loaded model against the URDF (model.csv has every value):")
            doc.table(["engine", "values compared", "differ", "max rel. diff", "status"], table,
                      _show(model_path, folder))
            bad = [r for r in rows if r["ok"] not in ("1", "True", "true")]
            if bad:
                doc.table(["engine", "quantity", "item", "URDF", "loaded"],
                          [[r["engine"], r["quantity"], r["item"], r["urdf"], r["loaded"]] for r in bad],
                          "values that differ from the URDF")
        except (ValueError, KeyError) as exc:
            doc.p(f"(could not summarise model.csv: {exc})")
    if div_path is not None:
        try:
            rows = _read(div_path)
            pairs = _group_by(rows, "pair")
            table = []
            for pair, rs in pairs.items():
                early = [r for r in rs if _f(r["t_s"]) <= 0.5 + 1e-9] or rs
                table.append([pair, f"{max(_f(r['t_s']) for r in rs):g}",
                              f"{max(_f(r['dz_m']) for r in early):.2e}", f"{max(_f(r['dz_m']) for r in rs):.2e}",
                              f"{max(_f(r['dx_m']) for r in rs):.2e}",
                              f"{max(_f(r['max_joint_rad']) for r in early):.2e}",
                              f"{max(_f(r['max_joint_rad']) for r in rs):.2e}"])
            doc.p("Cross-engine replay, same torques from the same start: largest divergence per pair of engines:")
            doc.table(["pair", "replay (s)", "max |dz| first 0.5 s (m)", "max |dz| (m)", "max |dx| (m)",
                       "max |dq| first 0.5 s (rad)", "max |dq| (rad)"], table, _show(div_path, folder))
        except (ValueError, KeyError) as exc:
            doc.p(f"(could not summarise divergence.csv: {exc})")


def _curves_section(doc: Doc, res: SubResult, folder: Path) -> None:
    path = res.file("final.csv")
    if path is None:
        return
    try:
        rows = _read(path)
        metric = rows[0].get("metric", "") if rows else ""
        conf = _f(rows[0].get("confidence", "0.95")) if rows else 0.95
        table = [[r["group"], r["n_seeds"], f"{_f(r['final_iqm']):.4g} [{_f(r['final_iqm_low']):.4g}, "
                  f"{_f(r['final_iqm_high']):.4g}]", _csv_cell(r["final_distance_m_mean"]),
                  _csv_cell(r["final_success_rate_mean"]), r["walked"],
                  _csv_cell(r["median_first_walk_steps"]) or "-", _csv_cell(r["median_first_walk_wall_s"]) or "-"]
                 for r in rows]
        doc.p(f"Final evaluation per group: {metric} as the interquartile mean over seeds with a "
              f"{conf:.0%} bootstrap interval; seeds that walked the goal distance, and the median steps "
              "and seconds to the first evaluation that did:")
        doc.table(["group", "seeds", f"final {metric} IQM [{conf:.0%} CI]", "mean final distance (m)",
                   "mean final success rate", "walked", "median steps to walk", "median time to walk (s)"],
                  table, _show(path, folder))
    except (ValueError, KeyError) as exc:
        doc.p(f"(could not read final.csv: {exc})")
        return
    _improvement_table(doc, res, folder, ("group_x", "group_y", "score"),
                       "Probability that a seed of the first group beats one of the second (ties half), "
                       "rliable's probability of improvement, with its 95 % bootstrap interval; an interval "
                       "that holds 0.5 does not tell the two apart:")
    seeds = res.file("final_seeds.csv")
    if seeds is not None:
        doc.p("Per seed:")
        _csv_table(doc, seeds, folder, ["group", "seed", "final_return", "final_distance_m", "final_success_rate",
                                        "first_walk_steps", "first_walk_wall_s", "final_steps", "run_state"])


def _improvement_table(doc: Doc, res: SubResult, folder: Path, keys: tuple[str, ...], intro: str) -> None:
    """improvement.csv (curves or transfer) as a table: the compared things, P [interval], seeds."""
    path = res.file("improvement.csv")
    if path is None:
        return
    try:
        rows = _read(path)
        table = [[*(r[k] for k in keys), f"{_f(r['probability']):.2f} [{_f(r['low']):.2f}, {_f(r['high']):.2f}]",
                  f"{r['n_x']} / {r['n_y']}", "no" if _f(r["low"]) <= 0.5 <= _f(r["high"]) else "yes"]
                 for r in rows[:MAX_ROWS]]
    except (ValueError, KeyError) as exc:
        doc.p(f"(could not read improvement.csv: {exc})")
        return
    doc.p(intro)
    doc.table([*keys, "P(first beats second) [95 % CI]", "seeds", "settled"], table, _show(path, folder))


def _transfer_section(doc: Doc, res: SubResult, folder: Path) -> bool:
    """transfer_matrix.csv with each value and its interval in one cell; False if its columns differ."""
    path = res.file("transfer_matrix.csv")
    if path is None:
        return False
    try:
        rows = _read(path)
    except ValueError:
        return False
    pairs = (("success_rate", "success_low", "success_high"), ("distance_m", "distance_low", "distance_high"),
             ("return", "return_low", "return_high"), ("gap_success", "gap_success_low", "gap_success_high"),
             ("gap_distance_m", "gap_distance_low", "gap_distance_high"))
    need = {"train_backend", "eval_backend", "n_seeds", "episodes", *(c for t in pairs for c in t)}
    if not rows or not need <= set(rows[0]):
        return False

    def ci(r: dict, v: str, lo: str, hi: str) -> str:
        if r[v] == "":
            return "-"
        return f"{_csv_cell(r[v])} [{_csv_cell(r[lo])}, {_csv_cell(r[hi])}]" if r[lo] != "" else _csv_cell(r[v])

    doc.p("Policies trained in one engine (rows) evaluated in each engine; values with their bootstrap "
          "intervals; gaps are relative to evaluating in the training engine:")
    doc.table(["trained on", "evaluated on", "seeds", "episodes", "success rate", "distance (m)", "return",
               "success gap", "distance gap (m)"],
              [[r["train_backend"], r["eval_backend"], r["n_seeds"], r["episodes"], *(ci(r, *t) for t in pairs)]
               for r in rows[:MAX_ROWS]], _show(path, folder))
    _improvement_table(doc, res, folder, ("comparison", "x", "y", "tasks"),
                       "Probabilities of improvement on seed success rates (rliable's, ties half, 95 % bootstrap "
                       "intervals, each cell's seeds resampled on their own): home against away cells of a row, "
                       "averaged over its away engines; row against row in the same engines:")
    return True


def _result_section(doc: Doc, res: SubResult, folder: Path, many: bool) -> None:
    if many:
        doc.h(3, _show(res.path, folder))
    else:
        doc.p(f"Folder: {_show(res.path, folder)}")
    doc.p("Made by:")
    doc.code(str(res.manifest.get("command", "(no command recorded)")))
    if res.manifest.get("finished_utc"):
        doc.p(f"Finished {res.manifest['finished_utc']}.")
    for f in res.files():
        picture = res.file(f) if f.endswith((".png", ".gif")) else None
        if picture is not None:
            doc.img(picture, _show(picture, folder))
        film = res.file(f) if f.endswith(".mp4") else None
        if film is not None:
            doc.video(film, _show(film, folder))
    if res.kind == "check":
        _check_section(doc, res, folder)
    elif res.kind == "curves":
        _curves_section(doc, res, folder)
    elif res.kind == "transfer" and _transfer_section(doc, res, folder):
        pass
    elif res.kind == "robustness":
        _robustness_section(doc, res, folder)
    else:
        name = MAIN_TABLE.get(res.kind)
        if res.kind == "transfer" and res.file("transfer_matrix.csv") is None:
            name = "transfer.csv"
        path = res.file(name) if name else None
        if path is not None:
            _csv_table(doc, path, folder)


RUN_COLUMNS = ("run", "engine", "algo", "preset", "seed", "steps (done / budget)", "status", "first walk (steps)",
               "overrides", "task (env)")


def _bench_section(doc: Doc, reader: Folder) -> None:
    """The wall-clock of the bench that made the folder, session by session, from its bench.json
    (nothing where there is none)."""
    from biped_bench.experiments.training.bench import BENCH_JSON, sessions_of, total_s

    path = reader.file(reader.path / BENCH_JSON)
    if path is None:
        return
    try:
        bench = json.loads(reader.read_bytes(path))
        sessions = sessions_of(bench)
        total = total_s(sessions)
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        doc.h(2, "Wall-clock (bench)")
        doc.p(f"bench.json cannot be read ({type(exc).__name__}); not shown.")
        return
    doc.h(2, "Wall-clock (bench)")
    unfinished = "" if sessions and sessions[-1].get("ended") == "finished" else ", up to this report"
    doc.p(f"{total / 3600:.2f} h of wall-clock in all{unfinished}, over {len(sessions)} session"
          f"{'s' if len(sessions) != 1 else ''} of `biped-bench bench` on this folder "
          f"({bench.get('plan', '?')} plan, {bench.get('algo', '?')}/{bench.get('preset', '?')}, seeds "
          f"{bench.get('seeds', '?')}, {bench.get('steps', '?')} steps per run).")
    rows = []
    for k, sess in enumerate(sessions, 1):
        timings = sess.get("timings_s") if isinstance(sess.get("timings_s"), dict) else {}
        steps = ", ".join(f"{name} {_f(str(v)) / 60:.1f}" for name, v in timings.items())
        rows.append([k, sess.get("started_utc", "?"), f"{_f(str(sess.get('wall_s', 'nan'))) / 60:.1f}",
                     steps or "-", sess.get("ended", "?")])
    doc.table(["session", "started (UTC)", "wall-clock (min)", "steps (min)", "ended"], rows,
              "from bench.json; a session that stopped part-way counts for the time it ran")


def run_rows(runs: Sequence[Path], folder: Path, reader: "Folder | None" = None) -> list[list[Any]]:
    """One row per run: :data:`RUN_COLUMNS`, then the versions (from config.json and status.json),
    read through ``reader`` (default: a :class:`Folder` of ``folder``) so that only regular
    files inside the folder are read."""
    from biped_bench.store import runs as runs_mod

    reader = reader or Folder(folder)
    rows = []
    for run in runs:
        try:
            paths = [reader.file(run / name) for name in (runs_mod.CONFIG, runs_mod.STATUS)]
            if None in paths:
                raise ValueError("config.json or status.json is missing or refused")
            cfg, status = runs_mod.read_config_json(run), runs_mod.read_status(run)
            _check_config_shape(cfg, run / runs_mod.CONFIG)
        except (OSError, ValueError) as exc:
            _warn(f"run {_show(run, folder)} is unreadable, listed as such: {exc}")
            rows.append([_show(run, folder), f"(unreadable: {exc})"] + [""] * (len(RUN_COLUMNS) + len(VERSION_KEYS) - 2))
            continue
        tr, ver = cfg.get("train", {}), cfg.get("versions", {})
        overrides = dict(tr.get("overrides") or {})
        if tr.get("randomize"):
            overrides["randomize"] = tr["randomize"]
        env = cfg.get("env", {})
        walked = status.get("first_walk_timesteps")
        rows.append([_show(run, folder), tr.get("backend", ""), tr.get("algo", ""), tr.get("preset", ""),
                     tr.get("seed", ""), f"{status.get('timesteps', '?')} / {tr.get('total_steps', '?')}",
                     status.get("state", "?"), "-" if walked in (None, "") else walked,
                     ", ".join(f"{k}={json.dumps(v)}" for k, v in overrides.items()) or "-",
                     ", ".join(f"{k}={v}" for k, v in env.items()) or "-",
                     *[ver.get(k, "") for k, _ in VERSION_KEYS]])
    return rows


def _check_config_shape(cfg: dict[str, Any], path: Path) -> None:
    """ValueError naming ``path`` unless the parts of config.json the table reads have the shapes
    train writes (``train``, ``versions``, ``env`` and ``train.overrides`` objects, ``train.randomize``
    a list): a config.json whose ``train`` was a list raised AttributeError."""
    shapes = {"train": dict, "versions": dict, "env": dict}
    for key, want in shapes.items():
        if key in cfg and not isinstance(cfg[key], want):
            raise ValueError(f"{path}: {key!r} is {_json_kind(cfg[key])}, not a JSON object")
    train = cfg.get("train", {})
    for key, want, words in (("overrides", (dict, type(None)), "a JSON object or null"),
                             ("randomize", (list, type(None)), "a list or null")):
        if key in train and not isinstance(train[key], want):
            raise ValueError(f"{path}: 'train.{key}' is {_json_kind(train[key])}, not {words}")


def _json_kind(value: Any) -> str:
    """A JSON value's kind in words: "a list", "a string", ..."""
    kinds = {dict: "a JSON object", list: "a list", str: "a string", bool: "true or false", type(None): "null"}
    return kinds.get(type(value), "a number")


def _runs_from_manifests(results: Sequence[SubResult], folder: Folder) -> list[Path]:
    """The run folders that results list (curves does, with absolute paths), where inside
    ``folder``: a run listed outside it is not read, and is named in one warning per manifest."""
    found = []
    for res in results:
        listed = res.manifest.get("runs", [])
        outside = []
        for entry in listed if isinstance(listed, list) else []:
            if not isinstance(entry, str) or not entry:
                continue
            # An absolute path counts only as the folder it names inside FOLDER; a relative one
            # (curves writes them relative to its manifest, "../runs/X") from the result's folder.
            # Its ".." is resolved lexically: the result's folder was reached without a symlink,
            # and check() below refuses one anywhere on the way to the run.
            path = Path(entry) if os.path.isabs(entry) else res.path / entry
            parts = folder.parts(path) if _entry_problem(entry) in (
                None, "is an absolute path", "has a '..' component") else None
            run, why = folder.check(parts, folder=True) if parts is not None else (None, "outside")
            if run is not None and _is_run(folder, run):
                found.append(run)
            elif why:
                outside.append(entry)
        if outside:
            folder.refuse(f"{folder.show(res.path / MANIFEST)} lists {len(outside)} run folder"
                          f"{'s' if len(outside) > 1 else ''} outside {folder.path} (or through a symlink), "
                          f"not read: {', '.join(outside)} (report a folder that holds them to show them)")
    return found


# -- the page -----------------------------------------------------------------------------

def report(folder: Path, out: Path | None = None, embed: bool = False) -> dict[str, Any]:
    """Write report.md and report.html for the results under ``folder`` into ``out``
    (default: ``folder``); returns {"md", "html", "sections": kind -> number found,
    "refused": the entries not read, in words}.

    Only regular files strictly inside ``folder`` are read, reached without a symlink; an
    entry of a manifest that is absolute, has a ``..`` component, or is (or lies under) a
    symlink is refused: named in a warning on the page and on stderr, never read. Both pages
    link the figures by paths relative to ``out``; with ``embed``, report.html carries them
    inside (base64), one self-contained file. Both files are written atomically and
    overwrite an earlier report (it is a derived view, not a result). Raises ValueError for a
    missing folder or one with nothing recognisable.
    """
    from biped_bench.store.io import atomic_write_text

    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such folder")
    out = Path(out) if out is not None else folder
    reader = Folder(folder)
    results, unfinished, runs = find_results(reader)
    seen = set(runs)
    for r in _runs_from_manifests(results, reader):  # runs a curves result lists, inside the folder
        if r not in seen:
            seen.add(r)
            runs.append(r)
    if not results and not runs:
        hint = f" (unfinished, without manifest.json: {', '.join(map(str, unfinished))})" if unfinished else ""
        raise ValueError(f"{folder}: nothing to report: no finished biped-bench result (a folder with "
                         f"manifest.json from check, curves, speed, transfer, gait or video) and no run folder{hint}")

    by_kind: dict[str, list[SubResult]] = {k: [r for r in results if r.kind == k] for k in (*SECTIONS, "other")}
    doc = Doc()
    title = f"biped-bench report: {portable_arg(str(folder))}"
    doc.h(1, title)
    doc.p(f"Generated {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())} from "
          f"{relative_to(folder, out) if out != folder else 'this folder'}.")
    contents = []
    for kind, (name, _) in SECTIONS.items():
        n = len(by_kind[kind])
        contents.append(f"{name} ({kind}): " + (f"{n} result{'s' if n > 1 else ''}" if n else "not in this folder"))
    contents.append(f"Runs: {len(runs)} run folder{'s' if len(runs) != 1 else ''}" if runs else "Runs: not in this folder")
    doc.ul(contents)
    warn_at = len(doc.blocks)  # the refused entries go here, once all are known
    if unfinished:
        doc.p("Unfinished results (no manifest.json), not shown: " + ", ".join(_show(p, folder) for p in unfinished))

    _bench_section(doc, reader)
    for kind, (name, _) in SECTIONS.items():
        doc.h(2, f"{name} ({kind})")
        if not by_kind[kind]:
            doc.p(f"_not in this folder: no finished {kind} result (biped-bench {kind})_")
        for res in by_kind[kind]:
            _result_section(doc, res, folder, many=len(by_kind[kind]) > 1)
    if by_kind["other"]:
        # Evaluations mostly (one per run and engine): a table, not a section each.
        doc.h(2, "Other results")
        doc.table(["folder", "made by", "files"],
                  [[_show(res.path, folder), str(res.manifest.get("command", "(no command recorded)")),
                    ", ".join(res.files()) or "(none listed)"] for res in by_kind["other"]])

    doc.h(2, "Runs: configurations and versions")
    if runs:
        # Versions are one line when every run agrees on them (the usual case), columns otherwise.
        rows, n = run_rows(runs, folder, reader), len(RUN_COLUMNS)
        columns = [*RUN_COLUMNS, *[label for _, label in VERSION_KEYS]]
        if len({tuple(r[n:]) for r in rows}) == 1 and any(rows[0][n:]):
            doc.p(f"All {len(runs)} runs: " + ", ".join(f"{label} {v or '?'}" for (_, label), v in
                                                         zip(VERSION_KEYS, rows[0][n:])) + ".")
            rows, columns = [r[:n] for r in rows], columns[:n]
        doc.table(columns, rows, "from each run's config.json and status.json")
    else:
        doc.p("_not in this folder: no run folder (biped-bench train)_")

    if embed:
        doc.blocks = [b for b in (_embedded(b, reader) if b[0] == "img" else b for b in doc.blocks) if b is not None]
        # An MP4 stays a file beside the page (the page embeds the film's GIF): say where it is.
        doc.blocks = [("p", f"Film (MP4, not embedded): {_show(b[1], folder)}") if b[0] == "video" else b
                      for b in doc.blocks]
    if reader.refused:
        n = len(reader.refused)
        doc.blocks[warn_at:warn_at] = [
            ("p", f"{n} entr{'ies' if n > 1 else 'y'} refused: the report reads only regular files inside "
                  f"{folder}, reached without a symlink, and no absolute or '..' path:"),
            ("warn", list(reader.refused))]
    md = atomic_write_text(out / "report.md", render_markdown(doc, out))
    page = atomic_write_text(out / "report.html", render_html(doc, title, out))
    from biped_bench.store import runs as runs_mod

    recorded = []
    for run in runs:
        try:
            recorded.append(runs_mod.read_versions(run))
        except (TypeError, ValueError):  # versions not an object (dict() of a list): TypeError
            pass  # an unreadable run is in the table as such
    return {"drift": runs_mod.drift_warning(recorded),
            "md": md, "html": page, "sections": {k: len(v) for k, v in by_kind.items()} | {"runs": len(runs)},
            "refused": list(reader.refused)}


def _embedded(block: tuple, reader: Folder) -> tuple | None:
    """An image block with its PNG or GIF bytes, read without following a symlink; None if refused."""
    path = block[1]
    try:
        data = reader.read_bytes(path)
    except OSError as exc:
        reader.refuse(f"{reader.show(path)} cannot be embedded ({exc}); not read")
        return None
    gif = Path(path).suffix.lower() == ".gif"
    if not data.startswith(GIF_SIGNATURES if gif else (PNG_SIGNATURE,)):  # the bytes must be what the name says
        reader.refuse(f"{reader.show(path)} is not a {'GIF' if gif else 'PNG'} image; not embedded")
        return None
    return (*block[:3], data)


def report_command(
    folder: Path = typer.Argument(..., metavar="FOLDER", help="A results folder: searched recursively for finished results and run folders."),
    out: Path = typer.Option(default_out("report"), help="Folder for report.md and report.html; the figures are linked relative to it. Pass FOLDER itself to keep the report beside the results (as bench does)."),
    embed: bool = typer.Option(False, "--embed/--link", help="--link (default): report.html links the figures by relative paths, so keep it where it was written. --embed: the figures inside report.html (base64), one self-contained file to send on its own."),
) -> None:
    """One Markdown page and one HTML page for a results folder.

    Gathers every finished result under FOLDER (check, curves, speed, transfer, gait: each
    recognised by its manifest.json) with its figures, main tables and the command that made
    it, and a table of the runs' configurations and versions. Absent sections are listed as
    not in this folder. Only regular files inside FOLDER are read: a manifest entry that is
    absolute, has a '..' or is a symlink is refused, with a warning. The report is a derived
    view: an earlier report.md and report.html are overwritten.
    """
    try:
        check_out_dir(out)
        result = report(folder, out, embed=embed)
    except ValueError as exc:
        err_console.print(f"[bold red]error:[/] {exc}")
        raise typer.Exit(2)
    if result.get("drift"):
        err_console.print(f"[yellow]note:[/] {result['drift']}", highlight=False)
    found = ", ".join(f"{k} {n}" for k, n in result["sections"].items() if n)
    out_console.print(f"found: {found}")
    out_console.print(f"wrote {result['md']} and {result['html']}")
