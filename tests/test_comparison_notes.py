"""Walker notes of the comparison commands: a policy trained on another walker than this
checkout's is said once per run (gait) or once per distinct note (transfer: "15 runs were
trained on walker v1 ..."), on stderr, from the runs' own config.json."""

from __future__ import annotations

import json
import shutil

from biped_bench.experiments.comparison.common import replay_notes
from biped_bench.model.versions import WALKER_KEY, current_sha16, replay_note
from tests.committed import committed
from tests.conftest import run_cli

RUNS = "time-to-walk/sprint-small/runs"  # 15 runs of 2026-12-13: trained on walker v1


def _copy_run(name: str, dest, walker: str | None = None):
    """A copy of a committed run (its evaluations with it); ``walker``: the URDF hash its config
    then records (None: as committed, no record, so placed by its creation date)."""
    run = shutil.copytree(committed(RUNS) / name, dest / name)
    if walker is not None:
        config = json.loads((run / "config.json").read_text())
        config.setdefault("versions", {})[WALKER_KEY] = walker
        (run / "config.json").write_text(json.dumps(config, indent=2))
    return run


def test_committed_runs_give_one_grouped_note():
    runs = sorted(p for p in committed(RUNS).iterdir() if (p / "config.json").is_file())
    assert len(runs) == 15
    notes = replay_notes(runs)
    assert len(notes) == 1, notes
    assert notes[0].startswith("15 runs were trained on walker v1 (2026-12-13")
    assert "they are replayed on" in notes[0] and "it is replayed" not in notes[0]
    # Each run alone says the same, by its name.
    one = replay_note(json.loads((runs[0] / "config.json").read_text()), runs[0].name)
    assert one.startswith(f"{runs[0].name} was trained on walker v1") and "; it is replayed on" in one


def test_runs_of_this_walker_give_no_note_and_a_lone_run_is_named(tmp_path):
    here = _copy_run("pybullet-td3-sprint-small-s0", tmp_path, walker=current_sha16())
    assert replay_notes([here]) == []
    other = _copy_run("mujoco-td3-sprint-small-s0", tmp_path, walker="0123456789abcdef")
    old = _copy_run("dart-td3-sprint-small-s0", tmp_path)
    notes = replay_notes([here, other, old])
    assert len(notes) == 2, notes
    assert notes[0].startswith("mujoco-td3-sprint-small-s0 was trained on a walker with URDF hash 0123456789abcdef")
    assert notes[1].startswith("dart-td3-sprint-small-s0 was trained on walker v1")


def test_transfer_says_each_distinct_note_once(tmp_path):
    runs = tmp_path / "runs"
    for seed in range(3):
        _copy_run(f"pybullet-td3-sprint-small-s{seed}", runs)
    res = run_cli("transfer", str(runs), "--backends", "pybullet", "--episodes", "10", "--no-progress",
                  "--out", str(tmp_path / "t"), env={"BIPED_BENCH_OUT": str(tmp_path / "out")})
    assert res.returncode == 0, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if "trained on" in ln]
    assert len(lines) == 1 and lines[0].startswith("3 runs were trained on walker v1"), res.stderr
    assert (tmp_path / "t" / "manifest.json").is_file()


def test_gait_says_the_note_of_each_run(tmp_path):
    runs = tmp_path / "runs"
    _copy_run("pybullet-td3-sprint-small-s0", runs)
    _copy_run("mujoco-td3-sprint-small-s0", runs, walker=current_sha16())
    res = run_cli("gait", str(runs), "--out", str(tmp_path / "g"), env={"BIPED_BENCH_OUT": str(tmp_path / "out")})
    assert res.returncode == 0, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if "trained on" in ln]
    assert len(lines) == 1 and lines[0].startswith("pybullet-td3-sprint-small-s0 was trained on walker v1"), res.stderr
    rows = (tmp_path / "g" / "gait.csv").read_text().splitlines()
    assert sorted(r.split(",")[0] for r in rows[1:]) == ["mujoco", "pybullet"]  # both analysed, one note
