"""Every preset in presets.json resolves and builds the model it describes."""

from __future__ import annotations

import gymnasium as gym
import pytest
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from biped_bench import agents

ALL = [(algo, preset) for algo in agents.ALGORITHMS for preset in agents.presets(algo)]


def test_the_paper_preset_is_the_papers_ddpg():
    p = agents.resolve("ddpg", "paper")
    assert (p["net_arch"], p["learning_rate"], p["tau"], p["gamma"], p["buffer_size"], p["learning_starts"],
            p["batch_size"]) == ([400, 300], 1e-3, 0.001, 0.99, 1_000_000, 10_000, 64)
    assert p["noise"] == {"type": "ou", "sigma": 0.1, "theta": 0.15, "dt": 0.01}
    assert p["policy"] == "paper" and p["reward"] == "original"


@pytest.mark.parametrize("algo,preset", ALL)
def test_preset_builds_what_it_says(algo, preset):
    config = agents.resolve(algo, preset)
    if config.get("impl") == "sbx":
        pytest.importorskip("sbx")
    env = gym.make("BipedBench-v0", backend="mujoco", reward=config.get("reward", "original"))
    model = agents.build_model(algo, config, env, seed=0, total_steps=5000)
    assert model.batch_size == config["batch_size"] and model.gamma == config["gamma"] and model.tau == config["tau"]
    assert model.buffer_size == 5000  # capped at the run's length
    noise = config.get("noise")
    if algo == "sac" or not noise:
        assert model.action_noise is None
    else:
        assert isinstance(model.action_noise, OrnsteinUhlenbeckActionNoise if noise["type"] == "ou" else NormalActionNoise)
    # an SBX model (paper-jax: biped-bench's subclass of SBX's DDPG)
    lib = "sbx" if config.get("impl") == "sbx" else "stable_baselines3"
    assert any(cls.__module__.split(".")[0] == lib for cls in type(model).__mro__[:2])
    if config.get("impl", "sb3") == "sb3":
        linear = [m.out_features for m in model.actor.modules() if m.__class__.__name__ == "Linear"]
        assert linear[:len(config["net_arch"])] == config["net_arch"] and linear[len(config["net_arch"])] == 4
    env.close()


def test_one_thread_xla_keeps_other_flags_and_is_idempotent():
    from biped_bench.agents import ONE_THREAD_XLA_FLAGS, one_thread_xla

    env = one_thread_xla({"XLA_FLAGS": "--xla_dump_to=/tmp/x"})
    assert env["XLA_FLAGS"] == f"--xla_dump_to=/tmp/x {ONE_THREAD_XLA_FLAGS}"
    assert one_thread_xla(dict(env)) == env
    assert one_thread_xla({})["XLA_FLAGS"] == ONE_THREAD_XLA_FLAGS


def test_one_thread_xla_flags_are_all_xla_flags():
    # XLA stops reading XLA_FLAGS at the first word that is not a --flag, silently.
    from biped_bench.agents import ONE_THREAD_XLA_FLAGS

    assert all(word.startswith("--xla_") for word in ONE_THREAD_XLA_FLAGS.split())


def test_sprint_small_is_sprint_with_small_layers_and_batch():
    # Its docs and the README say so; the time-to-walk results rest on it.
    from biped_bench.agents import resolve

    sprint, small = resolve("td3", "sprint"), resolve("td3", "sprint-small")
    assert {k for k in sprint if sprint[k] != small[k]} == {"net_arch", "batch_size"}
    assert small["net_arch"] == [128, 128] and small["batch_size"] == 128


def test_jax_cache_folder_default_override_off_and_the_users_own(tmp_path):
    from biped_bench.agents import JAX_CACHE_MAX_BYTES, jax_cache

    env = jax_cache({"XDG_CACHE_HOME": str(tmp_path / "xdg")})
    assert env["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "xdg" / "biped-bench" / "jax")
    assert (tmp_path / "xdg" / "biped-bench" / "jax").is_dir()
    # A size limit is what makes JAX lock the folder for every read and write.
    assert int(env["JAX_COMPILATION_CACHE_MAX_SIZE"]) == JAX_CACHE_MAX_BYTES > 0
    assert env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] == "0"
    assert jax_cache({"BIPED_BENCH_JAX_CACHE": str(tmp_path / "c")})["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "c")
    assert jax_cache({"BIPED_BENCH_JAX_CACHE": "off"}) == {"BIPED_BENCH_JAX_CACHE": "off"}
    mine = {"JAX_COMPILATION_CACHE_DIR": "/somewhere/of/mine"}
    assert jax_cache(dict(mine)) == mine
    (tmp_path / "file").write_text("")  # a folder that cannot be made: no cache, no error
    assert "JAX_COMPILATION_CACHE_DIR" not in jax_cache({"BIPED_BENCH_JAX_CACHE": str(tmp_path / "file" / "c")})
