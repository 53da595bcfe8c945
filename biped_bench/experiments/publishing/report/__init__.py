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

Its parts: :mod:`.doc` (the document model and its cells), :mod:`.markdown` and :mod:`.html`
(the renderers, one function per block type), :mod:`.folder` (the safe reader of a results
folder), :mod:`.sections` (a section per kind of result) and :mod:`.page` (:func:`run`).
"""

from biped_bench.experiments.publishing.report.doc import Doc, rate
from biped_bench.experiments.publishing.report.folder import MANIFEST, SECTIONS, Folder, SubResult, find_results
from biped_bench.experiments.publishing.report.html import render_html
from biped_bench.experiments.publishing.report.markdown import render_markdown
from biped_bench.experiments.publishing.report.page import report, run
from biped_bench.experiments.publishing.report.sections import run_rows

__all__ = ["Doc", "Folder", "MANIFEST", "SECTIONS", "SubResult", "find_results", "rate", "render_html",
           "render_markdown", "report", "run", "run_rows"]
