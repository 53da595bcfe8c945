"""results/ is committed evidence that anyone downloads and replays: it stays light, holds no
pickle and no absolute path, and every file a manifest lists is there."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from tests.committed import COMMITTED, RESULTS
from tests.conftest import ROOT

LIMIT_BYTES = 25_000_000  # 25 MB of files
TEXT = {".json", ".csv", ".md", ".html", ".txt", ".svg"}
# A path from the root of a machine: what a results folder must never hold (it names the
# machine that made it, and a replay would read outside the folder).
ABSOLUTE = re.compile(r"(?<![\w.:/-])/(?:work|home|tmp|root|Users|var|mnt|opt)/[\w.-]")


def committed_files() -> list[Path]:
    """The files under results/ that git tracks (every file there outside a git checkout)."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "results"], cwd=ROOT, capture_output=True, check=True)
        files = [ROOT / p for p in listed.stdout.decode().split("\0") if p]
    except (OSError, subprocess.CalledProcessError):
        files = []
    files = [p for p in files if p.is_file()] or [p for p in RESULTS.rglob("*") if p.is_file()]
    if not files:
        pytest.skip("no results/ in this checkout")
    return files


def test_results_stay_under_25_mb():
    sizes = {p: p.stat().st_size for p in committed_files()}
    total = sum(sizes.values())
    largest = sorted(sizes, key=sizes.get, reverse=True)[:5]
    assert total < LIMIT_BYTES, f"results/ holds {total / 1e6:.1f} MB; largest: " + ", ".join(
        f"{p.relative_to(ROOT)} ({sizes[p] / 1e6:.2f} MB)" for p in largest)


def test_results_hold_no_pickle_checkpoint_or_replay_buffer():
    bad = [p.relative_to(ROOT) for p in committed_files()
           if p.suffix in (".zip", ".pkl", ".pickle", ".pt", ".pth") or "checkpoints" in p.parts
           or "replay_buffer" in p.name]
    assert not bad, f"code or training state in results/: {bad[:10]}"


def test_results_hold_no_absolute_path():
    found = []
    for p in committed_files():
        if p.suffix in TEXT:
            for m in ABSOLUTE.finditer(p.read_text(errors="replace")):
                found.append(f"{p.relative_to(ROOT)}: {m.group(0)!r}")
    assert not found, found[:10]


def test_every_file_a_manifest_lists_is_committed_or_left_out_on_purpose():
    """A listed file is in results/, or .gitignore leaves it out by a rule of its own (the
    evaluations' per-step trajectory.csv, which `eval` remakes): never lost by accident."""
    files = set(committed_files())
    missing = [manifest.parent / entry for manifest in (p for p in files if p.name == "manifest.json")
               for entry in json.loads(manifest.read_text()).get("files", []) if manifest.parent / entry not in files]
    if missing:
        try:
            ignored = subprocess.run(["git", "check-ignore", "--no-index", "--stdin", "-z"], cwd=ROOT, capture_output=True,
                                     input=b"\0".join(str(p.relative_to(ROOT)).encode() for p in missing) + b"\0")
        except OSError:
            pytest.skip("git is needed to read .gitignore's rules")
        left_out = {ROOT / p for p in ignored.stdout.decode().split("\0") if p}
        missing = [p for p in missing if p not in left_out]
    assert not missing, [str(p.relative_to(ROOT)) for p in missing[:10]]


def test_every_name_in_the_map_is_a_committed_folder():
    """tests/committed.py names folders that are there, and every top folder of results/ (one
    per question) is in it: a folder that moves without the map fails here, not in a far test."""
    files = committed_files()
    folders = {q for p in files for q in p.relative_to(RESULTS).parents}
    absent = [name for name, path in COMMITTED.items() if path.relative_to(RESULTS) not in folders]
    assert not absent, f"tests/committed.py names folders not in results/: {absent}"
    top = sorted({p.relative_to(RESULTS).parts[0] for p in files if len(p.relative_to(RESULTS).parts) > 1})
    assert [t for t in top if t not in COMMITTED] == [], top


def test_every_top_folder_says_its_question_in_a_readme():
    """One folder per question, each with a README (question, answer, commands, walker), and the
    index's links to them lead somewhere."""
    files = set(committed_files())
    top = sorted({p.relative_to(RESULTS).parts[0] for p in files if len(p.relative_to(RESULTS).parts) > 1})
    assert [t for t in top if RESULTS / t / "README.md" not in files] == []
    index = (RESULTS / "README.md").read_text()
    links = re.findall(r"\]\(([^)#]+)\)", index)
    assert links and [link for link in links if RESULTS / link not in files] == []
