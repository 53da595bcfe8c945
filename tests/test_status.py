"""``biped-bench status``: where a sweep's runs stand, read from their folders, writing nothing."""

from __future__ import annotations

import json

import pytest

from biped_bench.store.io import write_csv, write_json
from tests.conftest import run_cli
from tests.test_curves_report import make_run
from tests.test_train import tree_digest


@pytest.fixture
def sweep_folder(tmp_path):
    """A finished run that walked at 2,000 steps, a run whose status says running but that no
    process holds (killed at 1,200, its checkpoint at 1,000), a run with a broken status.json, and a sweep.csv that also
    plans a run with no folder yet. Budgets: 4,000 steps each."""
    runs = tmp_path / "runs"
    make_run(runs, "mujoco", 0, [(1000, 10.0, -50, 2.0, 0.2), (2000, 20.0, 100, 10.0, 1.0)], stopped_on_success=True)
    dead = make_run(runs, "dart", 0, [(500, 10.0, -80, 1.0, 0.0), (1000, 20.0, -60, 3.0, 0.4), (1200, 24.0, -70, 3.0, 0.4)],
                    state="running")
    # Killed at 1,200 steps, after its checkpoint of 1,000: what it holds, and where a resume starts.
    ckpt = dead / "checkpoints" / "step000001000"
    ckpt.mkdir(parents=True)
    (ckpt / "model.zip").write_bytes(b"")
    write_json(ckpt / "state.json", {"timesteps": 1000})
    write_json(dead / "checkpoints" / "latest.json", {"checkpoint": ckpt.name, "timesteps": 1000})
    broken = make_run(runs, "pybullet", 0, [(1000, 5.0, 0, 1.0, 0.0)])
    (broken / "status.json").write_text('{"state": "exploded"}')
    write_csv(runs / "sweep.csv", [{"name": n} for n in ("mujoco-ddpg-paper-s0", "dart-ddpg-paper-s0",
                                                          "pybullet-ddpg-paper-s0", "mujoco-ddpg-paper-s1")], ["name"])
    return tmp_path


def test_status_reads_each_run_and_the_planned_ones_and_writes_nothing(sweep_folder):
    before = tree_digest(sweep_folder)
    res = run_cli("status", str(sweep_folder), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    rows = {r["run"]: r for r in out["runs"]}
    assert {n: r["state"] for n, r in rows.items()} == {
        "mujoco-ddpg-paper-s0": "finished", "dart-ddpg-paper-s0": "dead", "pybullet-ddpg-paper-s0": "unreadable",
        "mujoco-ddpg-paper-s1": "not started"}
    walked, dead = rows["mujoco-ddpg-paper-s0"], rows["dart-ddpg-paper-s0"]
    assert (walked["steps"], walked["first_walk_steps"], walked["best_success"], walked["best_at_steps"]) == (2000, 2000, 1.0, 2000)
    assert walked["steps_left"] == 0 and walked["steps_per_s"] == pytest.approx(2000 / 20.0)
    assert (dead["steps"], dead["first_walk_steps"], dead["best_success"], dead["last_success"]) == (1000, None, 0.4, 0.4)
    assert dead["steps_left"] == 3000 and rows["mujoco-ddpg-paper-s1"]["steps_left"] == 4000
    assert "status.json" in rows["pybullet-ddpg-paper-s0"]["error"] and "exploded" in rows["pybullet-ddpg-paper-s0"]["error"]
    s = out["summary"]
    assert (s["runs"], s["walked"], s["steps_done"], s["steps_left"]) == (4, 1, 3000, 7000)
    # The median of the two rates (100 and 50 steps/s) is the higher one of an even pair; at most
    # 7,000 steps; at the finished run's 2,000 steps a run: 1,000 for the dead one, 2,000 for the new.
    assert s["median_steps_per_s"] == pytest.approx(100.0)
    assert s["core_hours_left"] == pytest.approx(7000 / 100.0 / 3600)
    assert s["expected_steps_left"] == pytest.approx(3000) and s["expected_core_hours_left"] == pytest.approx(3000 / 100 / 3600)
    table = run_cli("status", str(sweep_folder / "runs"))
    assert table.returncode == 0, table.stderr
    assert "dead" in table.stdout and "not started" in table.stdout and "1 of 4 walked" in table.stdout
    assert tree_digest(sweep_folder) == before


def test_status_of_a_folder_without_runs_says_so(tmp_path):
    res = run_cli("status", str(tmp_path / "nowhere"))
    assert res.returncode == 2 and "nowhere" in res.stderr
