"""No ``SB3-<date>`` temp folders: real engines, real SB3."""

from __future__ import annotations

import tempfile

from biped_bench import runs
from biped_bench.experiments import train as tr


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
