"""The whole page: what :func:`run` finds under a folder, put in order and written as report.md
and report.html."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from biped_bench.experiments.publishing.report.doc import Doc
from biped_bench.experiments.publishing.report.folder import (SECTIONS, Folder, SubResult, embedded, find_results,
                                                              runs_from_manifests, show)
from biped_bench.experiments.publishing.report.html import render_html
from biped_bench.experiments.publishing.report.markdown import render_markdown
from biped_bench.experiments.publishing.report.sections import (RUN_COLUMNS, VERSION_KEYS, bench_section,
                                                                bench_skips, read_bench, result_section, robots_of,
                                                                run_rows)
from biped_bench.experiments.result import Result
from biped_bench.store.paths import portable_arg, relative_to


def _gather(folder: Path, reader: Folder) -> tuple[list[SubResult], list[Path], list[Path]]:
    """(results, unfinished result folders, runs) under ``folder``, the runs a curves result lists
    inside it added; ValueError when there is nothing to report."""
    results, unfinished, runs = find_results(reader)
    seen = set(runs)
    for r in runs_from_manifests(results, reader):  # runs a curves result lists, inside the folder
        if r not in seen:
            seen.add(r)
            runs.append(r)
    if not results and not runs:
        hint = f" (unfinished, without manifest.json: {', '.join(map(str, unfinished))})" if unfinished else ""
        raise ValueError(f"{folder}: nothing to report: no finished biped-bench result (a folder with "
                         f"manifest.json from check, curves, speed, transfer, gait or video) and no run folder{hint}")
    return results, unfinished, runs


def _head(doc: Doc, folder: Path, out: Path, by_kind: dict[str, list[SubResult]], runs: list[Path]) -> str:
    """The title, when and from where, and the contents (a line per section); returns the title."""
    title = f"biped-bench report: {portable_arg(str(folder))}"
    doc.h(1, title)
    doc.p(f"Generated {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())} from "
          f"{relative_to(folder, out) if out != folder else 'this folder'}.")
    robots = robots_of(runs)
    if robots and robots != ["walker"]:  # the walker's reports stay as they were
        doc.p(f"Robot{'s' if len(robots) > 1 else ''}: {', '.join(robots)}. For a robot other than the walker "
              "(Gymnasium's v5 task) success is staying healthy to the time limit and distance is the root's "
              "forward travel: the return is the score to read; 'walked' counts the evaluations that succeeded.")
    contents = []
    for kind, (name, _) in SECTIONS.items():
        n = len(by_kind[kind])
        contents.append(f"{name} ({kind}): " + (f"{n} result{'s' if n > 1 else ''}" if n else "not in this folder"))
    contents.append(f"Runs: {len(runs)} run folder{'s' if len(runs) != 1 else ''}" if runs else "Runs: not in this folder")
    doc.ul(contents)
    return title


def _results(doc: Doc, folder: Path, by_kind: dict[str, list[SubResult]], skipped: dict[str, str]) -> None:
    """A section per kind of result, in page order (a step the bench ``skipped`` said so), and a
    table of the other results."""
    for kind, (name, _) in SECTIONS.items():
        doc.h(2, f"{name} ({kind})")
        if not by_kind[kind] and kind in skipped:
            doc.p(f"_skipped by the bench: {skipped[kind]}_")
        elif not by_kind[kind]:
            doc.p(f"_not in this folder: no finished {kind} result (biped-bench {kind})_")
        for res in by_kind[kind]:
            result_section(doc, res, folder, many=len(by_kind[kind]) > 1)
    if by_kind["other"]:
        # Evaluations mostly (one per run and engine): a table, not a section each.
        doc.h(2, "Other results")
        doc.table(["folder", "made by", "files"],
                  [[show(res.path, folder), str(res.manifest.get("command", "(no command recorded)")),
                    ", ".join(res.files()) or "(none listed)"] for res in by_kind["other"]])


def _runs(doc: Doc, folder: Path, runs: list[Path], reader: Folder) -> None:
    """The runs' configurations and versions; the versions one line when every run agrees on them
    (the usual case), columns otherwise."""
    doc.h(2, "Runs: configurations and versions")
    if not runs:
        doc.p("_not in this folder: no run folder (biped-bench train)_")
        return
    rows, n = run_rows(runs, folder, reader), len(RUN_COLUMNS)
    columns = [*RUN_COLUMNS, *[label for _, label in VERSION_KEYS]]
    if len({tuple(r[n:]) for r in rows}) == 1 and any(rows[0][n:]):
        doc.p(f"All {len(runs)} runs: " + ", ".join(f"{label} {v or '?'}" for (_, label), v in
                                                     zip(VERSION_KEYS, rows[0][n:])) + ".")
        rows, columns = [r[:n] for r in rows], columns[:n]
    doc.table(columns, rows, "from each run's config.json and status.json")


def _embed(doc: Doc, folder: Path, reader: Folder) -> None:
    """The figures' bytes into their blocks (refused ones dropped); an MP4 stays a file beside the
    page (the page embeds the film's GIF): a line says where it is."""
    doc.blocks = [b for b in (embedded(b, reader) if b[0] == "img" else b for b in doc.blocks) if b is not None]
    doc.blocks = [("p", f"Film (MP4, not embedded): {show(b[1], folder)}") if b[0] == "video" else b
                  for b in doc.blocks]


def _refusals(doc: Doc, folder: Path, reader: Folder, at: int) -> None:
    """The entries refused, in a list at block ``at`` (under the contents), once all are known."""
    if reader.refused:
        n = len(reader.refused)
        doc.blocks[at:at] = [
            ("p", f"{n} entr{'ies' if n > 1 else 'y'} refused: the report reads only regular files inside "
                  f"{folder}, reached without a symlink, and no absolute or '..' path:"),
            ("warn", list(reader.refused))]


def _drift(runs: list[Path]) -> str | None:
    """The warning when the runs were made with other versions than one another or this machine's."""
    from biped_bench.store import runs as runs_mod

    recorded = []
    for run in runs:
        try:
            recorded.append(runs_mod.read_versions(run))
        except (TypeError, ValueError):  # versions not an object (dict() of a list): TypeError
            pass  # an unreadable run is in the table as such
    return runs_mod.drift_warning(recorded)


def run(folder: Path, out: Path | None = None, embed: bool = False) -> Result:
    """Write report.md and report.html for the results under ``folder`` into ``out`` (default:
    ``folder``). Result: rows (one per section: {"section", "results"}, then "runs"), files
    (report.md, report.html) and summary {"md", "html", "sections": kind -> number found,
    "refused": the entries not read, in words, "drift": the version warning or None}.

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
    results, unfinished, runs = _gather(folder, reader)
    by_kind = {k: [r for r in results if r.kind == k] for k in (*SECTIONS, "other")}
    doc = Doc()
    title = _head(doc, folder, out, by_kind, runs)
    warn_at = len(doc.blocks)  # the refused entries go here, once all are known
    if unfinished:
        doc.p("Unfinished results (no manifest.json), not shown: " + ", ".join(show(p, folder) for p in unfinished))
    bench_section(doc, reader)
    _results(doc, folder, by_kind, bench_skips(read_bench(reader)))
    _runs(doc, folder, runs, reader)
    if embed:
        _embed(doc, folder, reader)
    _refusals(doc, folder, reader, warn_at)
    md = atomic_write_text(out / "report.md", render_markdown(doc, out))
    page = atomic_write_text(out / "report.html", render_html(doc, title, out))
    sections = {k: len(v) for k, v in by_kind.items()} | {"runs": len(runs)}
    return Result(rows=[{"section": k, "results": n} for k, n in sections.items()], files=[md, page],
                  summary={"drift": _drift(runs), "md": md, "html": page, "sections": sections,
                           "refused": list(reader.refused)})


def report(folder: Path, out: Path | None = None, embed: bool = False) -> dict[str, Any]:
    """:func:`run`'s summary: {"md", "html", "sections", "refused", "drift"} (as before ``run``)."""
    return run(folder, out, embed).summary
