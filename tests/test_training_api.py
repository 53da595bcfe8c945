"""The training group's Python API, as a notebook calls it: train.run -> TrainResult,
sweep.plan / sweep.run -> SweepResult (real training, tiny budgets)."""

from __future__ import annotations

import csv
import json

import pytest

from biped_bench.experiments.training import sweep, train
from biped_bench.store.runs import TrainConfig

TINY = dict(total_steps=60, eval_every_steps=60, eval_episodes=1, checkpoint_every_steps=60,
            overrides={"learning_starts": 20})


def test_train_run_returns_the_run_and_records_the_command_that_makes_it(tmp_path):
    result = train.run(TrainConfig(backend="mujoco", preset="fast", seed=2, **TINY), tmp_path, "r")
    assert result.run == tmp_path / "r" and result.state == "finished" and result.steps == 60
    assert {p.name for p in result.files} >= {"config.json", "progress.csv", "status.json", "policy.json", "policy.npz"}
    assert result.summary["final_eval"]["timesteps"] == 60 and result.first_walk is None  # 60 steps never walk
    rows = list(csv.DictReader(open(result.run / "progress.csv")))
    assert rows[-1]["kind"] == "eval" and int(rows[-1]["timesteps"]) == 60
    config = json.loads((result.run / "config.json").read_text())
    # A command a user can type again: every field as its option, --set as JSON.
    assert config["command"].startswith("biped-bench train --backend mujoco --algo ddpg --preset fast --seed 2 --steps 60")
    assert "--set learning_starts=20" in config["command"] and "--name r" in config["command"]


def test_sweep_plan_refuses_bad_input_with_the_commands_message(tmp_path):
    with pytest.raises(ValueError, match="cannot parse seeds"):
        sweep.plan(sweep.SweepSpec(out=tmp_path / "s", backends="mujoco", seeds="x"))
    with pytest.raises(ValueError, match="--address is for --executor ray"):
        sweep.plan(sweep.SweepSpec(out=tmp_path / "s", backends="mujoco", seeds="0", address="auto"))
    assert not (tmp_path / "s").exists()  # nothing made


def test_sweep_run_trains_the_grid_and_a_second_run_skips_it(tmp_path):
    spec = sweep.SweepSpec(out=tmp_path / "s", backends="mujoco", presets="fast", seeds="0", steps=60,
                           workers=1, eval_every=60, eval_episodes=1, checkpoint_every=60,
                           overrides=("learning_starts=20",))
    result = sweep.run(spec, live=False)
    assert result.counts == {"finished": 1} and result.failed == 0
    assert result.files == [tmp_path / "s" / "sweep.csv"] and result.rows[0]["name"] == "mujoco-ddpg-fast-s0"
    config = json.loads((tmp_path / "s" / "mujoco-ddpg-fast-s0" / "config.json").read_text())
    assert config["command"] == ("biped-bench train --backend mujoco --algo ddpg --preset fast --seed 0 --steps 60 "
                                 "--out . --name mujoco-ddpg-fast-s0 --set learning_starts=20 --eval-every 60 "
                                 "--eval-episodes 1 --checkpoint-every 60 --no-progress")
    again = sweep.run(spec, live=False)
    assert again.counts == {"skipped": 1}
