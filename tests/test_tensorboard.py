"""``--tensorboard`` (train and sweep) and no ``SB3-<date>`` temp folders: real engines, real
SB3 (and SBX), the real CLI in a subprocess where it matters."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import tempfile
from pathlib import Path

import pytest

from biped_bench.store import runs
from biped_bench.experiments.training import train as tr
from biped_bench.experiments.training.sweep import RunSpec, _train_command
from tests.conftest import run_cli

TINY = ["--preset", "fast", "--set", "learning_starts=50", "--set", "net_arch=[16,16]", "--set", "batch_size=32",
        "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100", "--no-progress"]
INSTALL = "pip install 'biped-bench[tensorboard]'"


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of the events files in ``folder``, tag -> [(step, value)], as TensorBoard
    reads them (events an earlier process logged after a session restart's step are purged)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})  # 0: keep every point
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def assert_same_as_progress(tags: dict[str, list[tuple[int, float]]], rows: list[dict[str, str]]) -> None:
    """The eval and training-episode scalars are progress.csv's rows: same steps, same values
    (TensorBoard keeps float32)."""
    for kind, tag_columns in (("eval", tr.EVAL_TAGS), ("train", tr.EPISODE_TAGS)):
        want = [r for r in rows if r["kind"] == kind]
        assert want
        for tag, column in tag_columns.items():
            assert [s for s, _ in tags[tag]] == [int(r["timesteps"]) for r in want], tag
            assert [v for _, v in tags[tag]] == pytest.approx([float(r[column]) for r in want], rel=1e-6, abs=1e-7), tag


def test_train_tensorboard_is_progress_csv_and_a_resume_logs_on_into_the_same_folder(tmp_path, monkeypatch):
    temp, out, board = tmp_path / "temp", tmp_path / "runs", tmp_path / "tb"
    temp.mkdir()
    res = run_cli("train", "--backend", "mujoco", "--steps", "300", "--seed", "1", "--out", str(out),
                  "--tensorboard", str(board), *TINY, env={"TMPDIR": str(temp)})
    assert res.returncode == 0, res.stderr + res.stdout
    [run] = list(out.iterdir())
    assert [p.name for p in board.iterdir()] == [run.name]  # one sub-folder, named as the run folder
    tags = scalars(board / run.name)
    sb3_own = {"rollout/ep_rew_mean", "rollout/ep_len_mean", "time/fps", "train/actor_loss", "train/critic_loss"}
    assert {*tr.EVAL_TAGS, *tr.EPISODE_TAGS, tr.STEPS_PER_S_TAG, *sb3_own} <= set(tags)
    rows = read(run / "progress.csv")
    assert len([r for r in rows if r["kind"] == "eval"]) >= 2
    assert_same_as_progress(tags, rows)
    rates = tags[tr.STEPS_PER_S_TAG]
    assert [s for s, _ in rates] == [int(r["timesteps"]) for r in rows if r["kind"] == "train"]
    assert all(math.isfinite(v) and v > 0 for _, v in rates)
    assert not list(temp.glob("SB3-*"))
    # The folder is not part of the run: config.json (its identity) does not name it.
    config = (run / "config.json").read_bytes()
    assert "tensorboard" not in json.loads(config)["train"]

    # Resume from the last checkpoint (before step 300) as if the run had been interrupted there:
    # what the first process logged after the checkpoint is hidden, the resumed process's counts.
    status = json.loads((run / "status.json").read_text())
    (run / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))
    (run / "model.zip").unlink()
    checkpoint = json.loads((run / "checkpoints" / "latest.json").read_text())["timesteps"]
    assert 0 < checkpoint < 300
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    final = tr.train(run, resume=True, tensorboard=board)  # in this process: no second start-up
    assert final["timesteps"] == 300
    assert (run / "config.json").read_bytes() == config
    assert [p.name for p in board.iterdir()] == [run.name]
    assert len(list((board / run.name).glob("events.out.tfevents.*"))) == 2  # one per process
    rows = read(run / "progress.csv")
    assert rows[-1]["kind"] == "eval" and int(rows[-1]["timesteps"]) == 300
    assert_same_as_progress(scalars(board / run.name), rows)
    assert not list(temp.glob("SB3-*"))
    absolute = re.compile(r'(^|[\s"\'=])' + re.escape(str(tmp_path)))  # not after "../"
    for path in run.rglob("*"):  # no written file of the run holds an absolute path
        if path.suffix in (".json", ".csv", ".log"):
            assert not absolute.search(path.read_text()), path


def test_training_leaves_no_sb3_folder_in_the_temp_directory(tmp_path, monkeypatch):
    """SB3's learn() makes an SB3-<date> temp folder unless the model has a logger of its own.
    (SBX goes through the same lines; checked by hand with td3/sprint-small, left out here: its
    JAX start-up and compilation would cost some 20 s on a 2-core machine.)"""
    import gymnasium as gym

    from biped_bench import agents

    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))  # where SB3 would make SB3-<date>
    # No update (learning_starts beyond the run): SB3 makes its folder when learn() starts.
    config = runs.TrainConfig(backend="mujoco", algo="ddpg", preset="fast", seed=0, total_steps=120,
                              overrides={"learning_starts": 1000, "net_arch": [16, 16], "batch_size": 32},
                              eval_every_steps=100, eval_episodes=1, checkpoint_every_steps=100)
    run = runs.create_run(config, tmp_path / "runs")
    assert tr.train(run)["timesteps"] == 120
    # A model built outside a run (speed, the benchmarks) has its quiet logger too.
    env = gym.make("BipedBench-v0", backend="mujoco")
    agents.build_model("ddpg", config.resolved(), env, 0, 100).learn(60)
    env.close()
    assert not [p.name for p in temp.iterdir() if p.name.startswith("SB3-")]


def test_tensorboard_missing_is_refused_before_anything_is_made(tmp_path):
    stub = tmp_path / "stub"
    stub.mkdir()
    (stub / "tensorboard.py").write_text('raise ImportError("no tensorboard here (a test stub)")\n')
    env = {"PYTHONPATH": os.pathsep.join(filter(None, [str(stub), os.environ.get("PYTHONPATH")]))}
    out, board = tmp_path / "out", tmp_path / "tb"
    for args in (["train", "--backend", "mujoco", "--out", str(out), *TINY],
                 ["sweep", "--backends", "mujoco", "--seeds", "0", "--out", str(out)]):
        res = run_cli(*args, "--tensorboard", str(board), env=env)
        assert res.returncode == 2 and INSTALL in res.stderr, res.stderr
        assert not out.exists() and not board.exists()


def test_sweep_tensorboard_gives_each_run_its_sub_folder(tmp_path):
    out, board = tmp_path / "sweep", tmp_path / "tb"
    res = run_cli("sweep", "--backends", "mujoco", "--seeds", "0-1", "--steps", "150", "--workers", "2",
                  "--presets", "fast", "--set", "learning_starts=50", "--set", "net_arch=[16,16]",
                  "--set", "batch_size=32", "--eval-every", "100", "--eval-episodes", "1",
                  "--out", str(out), "--tensorboard", str(board))
    assert res.returncode == 0, res.stderr + res.stdout
    names = ["mujoco-ddpg-fast-s0", "mujoco-ddpg-fast-s1"]
    assert sorted(p.name for p in board.iterdir()) == names
    for name in names:
        tags = scalars(board / name)
        assert_same_as_progress(tags, read(out / name / "progress.csv"))
        log = (out / name / "sweep.log").read_text()
        assert "--tensorboard ../tb " in log and str(tmp_path) not in log  # relative to the results folder


def test_sweep_gives_a_resumed_run_the_tensorboard_folder_too(tmp_path):
    run = tmp_path / "sweep" / "mujoco-ddpg-fast-s0"
    spec = RunSpec("mujoco", "ddpg", "fast", 0)
    for resume in (False, True):
        cmd = _train_command(spec, run, 100, [], [], resume=resume, tensorboard=tmp_path / "tb")
        assert cmd[cmd.index("--tensorboard") + 1] == "../tb"
