"""``biped-bench report``: one Markdown and one self-contained HTML page for a results folder.

The page gathers the finished results found under the folder (each recognised by its
``manifest.json`` and the files it lists: check, curves, speed, transfer, gait), with their
figures, their main tables and the command that made them, and a table of the run folders'
configurations and versions. A section with no result is listed as "not in this folder";
a result folder without a manifest is unfinished and is only named, never shown as a result.

The report is a derived view: running it again overwrites report.md and report.html.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import typer
from biped_bench.console import make_console

MANIFEST = "manifest.json"
# Section kind -> (title, files of which any one marks a result of that kind), in page order.
SECTIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "check": ("Model check and cross-engine replay", ("model.csv", "divergence.csv")),
    "curves": ("Learning curves and final performance", ("final.csv", "curves.csv")),
    "speed": ("Simulation speed", ("speed.csv",)),
    "transfer": ("Transfer between engines", ("transfer_matrix.csv", "transfer.csv")),
    "gait": ("Gait", ("gait.csv",)),
}
MAIN_TABLE = {"speed": "speed.csv", "transfer": "transfer_matrix.csv", "gait": "gait.csv"}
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
    ("table", columns, rows, note), ("img", path, caption)."""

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
            rel = Path(os.path.relpath(b[1], out_dir)).as_posix()
            lines += [f"![{b[2]}]({rel})", "", f"_{b[2]}_", ""]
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
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption, .note { color: #666; font-size: 12.5px; font-style: italic; }
.absent { color: #999; }
.wide { overflow-x: auto; }
"""


def render_html(doc: Doc, title: str) -> str:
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
            data = base64.b64encode(b[1].read_bytes()).decode("ascii")
            parts.append(f'<figure><img src="data:image/png;base64,{data}" alt="{esc(b[2])}">'
                         f"<figcaption>{esc(b[2])}</figcaption></figure>")
    parts += ["</body>", "</html>"]
    return "\n".join(parts) + "\n"


# -- finding results ----------------------------------------------------------------------

@dataclass
class SubResult:
    kind: str  # a key of SECTIONS, or "other"
    path: Path
    manifest: dict[str, Any]

    def files(self) -> list[str]:
        return [str(f) for f in self.manifest.get("files", [])]


def _kind(files: Sequence[str]) -> str:
    names = {Path(f).name for f in files}
    for kind, (_, marks) in SECTIONS.items():
        if names & set(marks):
            return kind
    return "other"


def find_results(folder: Path) -> tuple[list[SubResult], list[Path], list[Path]]:
    """(finished sub-results, unfinished result folders, run folders) under ``folder``."""
    from biped_bench.experiments.train import is_run

    results: list[SubResult] = []
    for mf in sorted(folder.rglob(MANIFEST)):
        if not mf.is_file():
            continue
        try:
            manifest = json.loads(mf.read_text())
            if not isinstance(manifest, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as exc:
            manifest = {"command": f"(unreadable manifest.json: {exc})", "files": []}
        results.append(SubResult(_kind(manifest.get("files", [])), mf.parent, manifest))
    finished = {r.path for r in results}
    marks = {m for _, ms in SECTIONS.values() for m in ms}
    unfinished = sorted({p.parent for p in folder.rglob("*.csv")
                         if p.name in marks and p.parent not in finished})
    runs = sorted({c.parent for c in folder.rglob("config.json") if is_run(c.parent)})
    if is_run(folder):
        runs = sorted({folder, *runs})
    return results, unfinished, runs


# -- sections -----------------------------------------------------------------------------

def _read(path: Path) -> list[dict[str, str]]:
    from biped_bench.io import read_csv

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
    model_path, div_path = res.path / "model.csv", res.path / "divergence.csv"
    if model_path.is_file():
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
    if div_path.is_file():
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
    path = res.path / "final.csv"
    if not path.is_file():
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
    seeds = res.path / "final_seeds.csv"
    if seeds.is_file():
        doc.p("Per seed:")
        _csv_table(doc, seeds, folder, ["group", "seed", "final_return", "final_distance_m", "final_success_rate",
                                        "first_walk_steps", "first_walk_wall_s", "final_steps", "run_state"])


def _transfer_section(doc: Doc, res: SubResult, folder: Path) -> bool:
    """transfer_matrix.csv with each value and its interval in one cell; False if its columns differ."""
    path = res.path / "transfer_matrix.csv"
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
        if f.endswith(".png") and (res.path / f).is_file():
            doc.img(res.path / f, f"{_show(res.path / f, folder)}")
    if res.kind == "check":
        _check_section(doc, res, folder)
    elif res.kind == "curves":
        _curves_section(doc, res, folder)
    elif res.kind == "transfer" and _transfer_section(doc, res, folder):
        pass
    else:
        name = MAIN_TABLE.get(res.kind)
        if res.kind == "transfer" and not (res.path / "transfer_matrix.csv").is_file():
            name = "transfer.csv"
        if name and (res.path / name).is_file():
            _csv_table(doc, res.path / name, folder)


RUN_COLUMNS = ("run", "engine", "algo", "preset", "seed", "steps (done / budget)", "status", "first walk (steps)",
               "overrides", "task (env)")


def run_rows(runs: Sequence[Path], folder: Path) -> list[list[Any]]:
    """One row per run: :data:`RUN_COLUMNS`, then the versions (from config.json and status.json)."""
    rows = []
    for run in runs:
        try:
            cfg = json.loads((run / "config.json").read_text())
            status = json.loads((run / "status.json").read_text())
        except (OSError, ValueError) as exc:
            rows.append([_show(run, folder), f"(unreadable: {exc})"] + [""] * (len(RUN_COLUMNS) + len(VERSION_KEYS) - 2))
            continue
        tr, ver = cfg.get("train", {}), cfg.get("versions", {})
        overrides = tr.get("overrides") or {}
        env = cfg.get("env", {})
        walked = status.get("first_walk_timesteps")
        rows.append([_show(run, folder), tr.get("backend", ""), tr.get("algo", ""), tr.get("preset", ""),
                     tr.get("seed", ""), f"{status.get('timesteps', '?')} / {tr.get('total_steps', '?')}",
                     status.get("state", "?"), "-" if walked in (None, "") else walked,
                     ", ".join(f"{k}={json.dumps(v)}" for k, v in overrides.items()) or "-",
                     ", ".join(f"{k}={v}" for k, v in env.items()) or "-",
                     *[ver.get(k, "") for k, _ in VERSION_KEYS]])
    return rows


def _runs_from_manifests(results: Sequence[SubResult]) -> list[Path]:
    from biped_bench.experiments.train import is_run

    return [Path(p) for r in results for p in r.manifest.get("runs", []) if is_run(Path(p))]


# -- the page -----------------------------------------------------------------------------

def report(folder: Path, out: Path | None = None) -> dict[str, Any]:
    """Write report.md and report.html for the results under ``folder`` into ``out``
    (default: ``folder``); returns {"md", "html", "sections": kind -> number found}.

    Both files are written atomically and overwrite an earlier report (it is a derived view,
    not a result). Raises ValueError for a missing folder or one with nothing recognisable.
    """
    from biped_bench.io import atomic_write_text

    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such folder")
    out = Path(out) if out is not None else folder
    results, unfinished, runs = find_results(folder)
    seen = {r.resolve() for r in runs}
    for r in _runs_from_manifests(results):  # runs a curves result read from elsewhere
        if r.resolve() not in seen:
            seen.add(r.resolve())
            runs.append(r)
    if not results and not runs:
        hint = f" (unfinished, without manifest.json: {', '.join(map(str, unfinished))})" if unfinished else ""
        raise ValueError(f"{folder}: nothing to report: no finished biped-bench result (a folder with "
                         f"manifest.json from check, curves, speed, transfer or gait) and no run folder{hint}")

    by_kind: dict[str, list[SubResult]] = {k: [r for r in results if r.kind == k] for k in (*SECTIONS, "other")}
    doc = Doc()
    title = f"biped-bench report: {folder}"
    doc.h(1, title)
    doc.p(f"Generated {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())} from {folder.resolve()}.")
    contents = []
    for kind, (name, _) in SECTIONS.items():
        n = len(by_kind[kind])
        contents.append(f"{name} ({kind}): " + (f"{n} result{'s' if n > 1 else ''}" if n else "not in this folder"))
    contents.append(f"Runs: {len(runs)} run folder{'s' if len(runs) != 1 else ''}" if runs else "Runs: not in this folder")
    doc.ul(contents)
    if unfinished:
        doc.p("Unfinished results (no manifest.json), not shown: " + ", ".join(_show(p, folder) for p in unfinished))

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
        rows, n = run_rows(runs, folder), len(RUN_COLUMNS)
        columns = [*RUN_COLUMNS, *[label for _, label in VERSION_KEYS]]
        if len({tuple(r[n:]) for r in rows}) == 1 and any(rows[0][n:]):
            doc.p(f"All {len(runs)} runs: " + ", ".join(f"{label} {v or '?'}" for (_, label), v in
                                                         zip(VERSION_KEYS, rows[0][n:])) + ".")
            rows, columns = [r[:n] for r in rows], columns[:n]
        doc.table(columns, rows, "from each run's config.json and status.json")
    else:
        doc.p("_not in this folder: no run folder (biped-bench train)_")

    md = atomic_write_text(out / "report.md", render_markdown(doc, out))
    page = atomic_write_text(out / "report.html", render_html(doc, title))
    return {"md": md, "html": page, "sections": {k: len(v) for k, v in by_kind.items()} | {"runs": len(runs)}}


def report_command(
    folder: Path = typer.Argument(..., metavar="FOLDER", help="A results folder: searched recursively for finished results and run folders."),
    out: Optional[Path] = typer.Option(None, help="Folder for report.md and report.html (default: FOLDER)."),
) -> None:
    """One Markdown page and one self-contained HTML page for a results folder.

    Gathers every finished result under FOLDER (check, curves, speed, transfer, gait: each
    recognised by its manifest.json) with its figures, main tables and the command that made
    it, and a table of the runs' configurations and versions. Absent sections are listed as
    not in this folder. The report is a derived view: an earlier report.md and report.html
    are overwritten.
    """
    try:
        result = report(folder, out)
    except ValueError as exc:
        err_console.print(f"[bold red]error:[/] {exc}")
        raise typer.Exit(2)
    found = ", ".join(f"{k} {n}" for k, n in result["sections"].items() if n)
    out_console.print(f"found: {found}")
    out_console.print(f"wrote {result['md']} and {result['html']}")
