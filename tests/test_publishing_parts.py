"""The publishing group's parts on their own: pack's skip rule (and a real pack that follows it),
the report's rates and its renderers' escaping, and video's note for a run trained on another
walker (through the real command line)."""

from __future__ import annotations

import json
import os
import shutil
from collections import Counter
from pathlib import Path

import pytest

from biped_bench.experiments.publishing import pack
from biped_bench.experiments.publishing.pack import dir_skip, file_skip
from biped_bench.experiments.publishing.report import Doc, rate, render_html, render_markdown
from biped_bench.experiments.publishing.report.doc import is_rate_column
from tests.committed import committed
from tests.conftest import run_cli

# -- pack's skip rule -------------------------------------------------------------------------


@pytest.mark.parametrize("name, kind, trajectories, policy_kept, reason", [
    ("progress.csv", "file", False, True, None),
    ("FIG.PNG", "file", False, True, None),  # suffixes in any case
    ("policy.npz", "file", False, True, None),
    ("policy.npz", "file", False, False, "policies (--policies)"),
    ("policy.json", "file", True, False, "policies (--policies)"),
    ("trajectory.csv", "file", False, True, "trajectories (--trajectories)"),
    ("trajectory.csv", "file", True, True, None),
    ("robot.toml", "file", False, True, None),  # a folder robot that its run carries
    ("pogo.urdf", "file", False, True, None),
    ("model.zip", "file", True, True, ".zip files (not data)"),
    ("Makefile", "file", True, True, "Makefile files (not data)"),
    (".lock", "file", True, True, "hidden files (locks)"),
    (".hidden.csv", "link", True, True, "hidden files (locks)"),  # hidden first, whatever it is
    ("linked.csv", "link", True, True, "links and special files"),
    ("fifo.csv", "other", True, True, "links and special files"),
])
def test_file_skip_says_why_a_file_is_left_out(name, kind, trajectories, policy_kept, reason):
    assert file_skip(name, kind, trajectories=trajectories, policy_kept=policy_kept) == reason


@pytest.mark.parametrize("name, is_link, reason", [
    ("checkpoints", False, "checkpoints/ folders"), ("tensorboard", False, "tensorboard/ folders"),
    ("__pycache__", False, "__pycache__/ folders"), (".git", False, ".git/ folders"),
    ("eval", True, "eval/ folders"), ("eval", False, None), ("runs", False, None)])
def test_dir_skip_says_why_a_folder_is_not_entered(name, is_link, reason):
    assert dir_skip(name, is_link) == reason


def test_a_real_pack_copies_what_the_rule_keeps_and_counts_the_rest(tmp_path):
    src = tmp_path / "results"
    (src / "sub" / "checkpoints").mkdir(parents=True)
    files = {"a.csv": b"x,y\n1,2\n", "fig.png": b"png", "notes.txt": b"t", "model.zip": b"z", ".lock": b"",
             "trajectory.csv": b"t\n", "sub/b.json": b"{}", "sub/checkpoints/c.csv": b"c\n"}
    for rel, data in files.items():
        (src / rel).write_bytes(data)
    (src / "linked.csv").symlink_to(src / "a.csv")
    os.mkfifo(src / "pipe.csv")
    result = pack.run(src, tmp_path / "packed", trajectories=False)
    copied = sorted(str(p.relative_to(tmp_path / "packed")) for p in result.files)
    assert copied == ["a.csv", "fig.png", "pack.json", "sub/b.json"]
    assert all((tmp_path / "packed" / c).read_bytes() == files[c] for c in copied if c != "pack.json")
    want = Counter(r for r in (file_skip(n, "file", trajectories=False, policy_kept=True)
                               for n in ("notes.txt", "model.zip", ".lock", "trajectory.csv")) if r)
    want.update({"links and special files": 2, "checkpoints/ folders": 1})
    record = json.loads((tmp_path / "packed" / "pack.json").read_text())
    assert record["files_left_out"] == dict(sorted(want.items())) == result.summary["files_left_out"]
    assert record["files"] == 3 and result.rows == []  # no run in it
    assert pack.summary_lines(result, "all")[0] == f"packed 0 finished runs and 3 files into {tmp_path / 'packed'}"


# -- the report's rates and renderers ---------------------------------------------------------


def test_rates_are_whole_percentages_with_their_interval_at_one_precision():
    assert rate(0.06667, 0, 0.2667) == "7% [0%, 27%]"
    assert rate("0.8", "0.5333", "1") == "80% [53%, 100%]"
    assert rate("0.5") == "50%" and rate("") == "" and rate("", "0", "1") == ""
    assert rate(-0.2, -0.45, 0.001) == "-20% [-45%, 0%]"  # a gap; no "-0%"
    assert rate("n/a") == "n/a"
    rates = ["success_rate", "success_low", "success_high", "gap_success", "gap_success_low",
             "final_success_rate", "final_success_rate_mean"]
    others = ["return", "distance_m", "gap_distance_m", "final_iqm", "probability", "stopped_on_success"]
    assert all(map(is_rate_column, rates)) and not any(map(is_rate_column, others))


HOSTILE = '[click](https://evil.example) <script>alert(1)</script> <https://evil.example> ![x](http://e/x.png)'


def test_untrusted_text_never_becomes_markup_or_a_link_in_the_html(tmp_path):
    doc = Doc()
    doc.h(2, HOSTILE)
    doc.p(HOSTILE)
    doc.code(HOSTILE)
    doc.ul([HOSTILE])
    doc.table([HOSTILE], [[HOSTILE], ["a|b\nc"]], HOSTILE)
    doc.img(tmp_path / "fig.png", HOSTILE)
    doc.video(tmp_path / "film.mp4", HOSTILE)
    doc.blocks.append(("warn", [HOSTILE]))
    page = render_html(doc, HOSTILE, tmp_path)
    for bad in ("<script", "href=", "<a ", 'src="http', "<https"):
        assert bad not in page
    # The title, the heading, paragraph, code, list item, header, cell, note, image alt and caption,
    # film caption and refusal: each escaped, as text.
    assert page.count("&lt;script&gt;") == 12
    assert '<img src="fig.png"' in page and 'src="film.mp4"' in page
    md = render_markdown(doc, tmp_path)
    assert "| a\\|b c |" in md  # a cell's | and newline cannot break the table
    assert "![" + HOSTILE + "](fig.png)" in md


# -- video: a run trained on another walker is said so, once ----------------------------------


def test_video_says_once_per_run_that_it_was_trained_on_another_walker(tmp_path):
    run = tmp_path / "runs" / "mujoco-ddpg-paper-s0"
    shutil.copytree(committed("reference/runs", "mujoco-ddpg-paper-s0"), run,
                    ignore=shutil.ignore_patterns("checkpoints", "eval", "*.zip"))
    config = json.loads((run / "config.json").read_text())
    config.setdefault("versions", {})["walker.urdf sha256"] = "0123456789abcdef"
    (run / "config.json").write_text(json.dumps(config))
    res = run_cli("video", str(run), "--backends", "mujoco", "--max-steps", "2", "--no-gif",
                  "--out", str(tmp_path / "video"))
    assert res.returncode == 0, res.stderr + res.stdout
    note = "mujoco-ddpg-paper-s0 was trained on a walker with URDF hash 0123456789abcdef"
    assert res.stderr.count(note) == 1, res.stderr
    assert "video-seed0.mp4 (53 frames)" in res.stdout  # the start, 2 steps, one second's hold
