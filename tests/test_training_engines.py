"""``train --backend`` takes a multi-engine set joined by '+' (as sweep names and --backends
write it), and ',' as before: both give the same run, named in '+'."""

from __future__ import annotations

import json

import pytest

from tests.conftest import run_cli

TINY = ["--steps", "60", "--eval-every", "60", "--eval-episodes", "1", "--checkpoint-every", "60",
        "--set", "learning_starts=20", "--no-progress"]


@pytest.mark.parametrize("given", ["mujoco+pybullet", "pybullet,mujoco"])
def test_train_backend_takes_plus_and_comma(tmp_path, given):
    res = run_cli("train", "--backend", given, "--out", str(tmp_path), "--name", "r", *TINY, timeout=600)
    assert res.returncode == 0, res.stderr + res.stdout
    config = json.loads((tmp_path / "r" / "config.json").read_text())
    assert config["train"]["backend"] == "pybullet+mujoco"  # canonical: biped-bench's engine order, '+'
    status = json.loads((tmp_path / "r" / "status.json").read_text())
    assert status["final_eval"]["backend"] == "pybullet+mujoco" and status["final_eval"]["eval_episodes"] == 2
    assert set(status["episodes_by_backend"]) <= {"pybullet", "mujoco"}


def test_train_help_names_plus_as_the_separator():
    res = run_cli("train", "--help", timeout=120)
    assert res.returncode == 0 and "'pybullet+mujoco+dart'" in " ".join(res.stdout.split())


def test_eval_refuses_an_engine_set_either_way(tmp_path):
    for given in ("pybullet+mujoco", "pybullet,mujoco"):
        res = run_cli("eval", str(tmp_path), "--backend", given, timeout=120)
        assert res.returncode == 2 and "eval evaluates on one engine" in res.stderr, res.stderr
        assert "--backends pybullet,mujoco" in " ".join(res.stderr.split())
