"""The env above the engines: API conformance, meanings of its numbers, determinism, bad input."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import biped_bench
from biped_bench.backends import BACKEND_NAMES
from biped_bench.env.gym_env import OBSERVATION_NAMES, REWARD_TERMS, PhysicsDivergedError
from tests.conftest import assert_replays_from_saved_state

STEPS = 120


def rollout(env, actions, seed=0):
    obs, info = env.reset(seed=seed)
    out = [obs]
    infos = [info]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        infos.append(info)
        if term or trunc:
            break
    return np.array(out), infos


@pytest.fixture(scope="module")
def envs():
    made = {name: gym.make("BipedBench-v0", backend=name) for name in BACKEND_NAMES}
    yield made
    for env in made.values():
        env.close()


def walking_like_actions(n=STEPS, seed=0):
    """Open-loop torques that keep the walker up for a while and move it."""
    t = np.arange(n) * 0.02
    rng = np.random.default_rng(seed)
    hip = 0.35 * np.sin(2 * np.pi * 1.2 * t)
    a = np.stack([hip, -hip, 0.3 + 0.2 * np.sin(2 * np.pi * 2.4 * t), 0.3 - 0.2 * np.sin(2 * np.pi * 2.4 * t)], 1)
    return (a + 0.05 * rng.standard_normal(a.shape)).astype(np.float32)


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_gymnasium_and_sb3_check_env(engine):
    env = gym.make("BipedBench-v0", backend=engine, disable_env_checker=True)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    env.close()


def test_one_id_per_engine_and_time_limit():
    for engine, env_id in biped_bench.ENGINE_ENV_IDS.items():
        env = gym.make(env_id)
        assert env.unwrapped.backend_name == engine
        assert env.spec.max_episode_steps == 1600
        env.close()


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_observation_layout_and_reward_terms(envs, engine):
    env = envs[engine]
    obs, infos = rollout(env, walking_like_actions())
    assert obs.dtype == np.float32 and obs.shape[1] == len(OBSERVATION_NAMES) == 12
    assert np.isfinite(obs).all()
    dt = env.unwrapped.dt
    assert dt == pytest.approx(0.02)
    for k in range(1, len(infos)):
        info, prev = infos[k], infos[k - 1]
        # Reward equals the sum of its terms; x velocity equals dx/dt from x_position.
        terms = sum(info[f"reward_{t}"] for t in REWARD_TERMS)
        assert info["x_velocity"] == pytest.approx((info["x_position"] - prev["x_position"]) / dt, abs=1e-9)
        assert obs[k, 0] == pytest.approx(info["x_velocity"], rel=1e-6, abs=1e-6)
        assert obs[k, 1] == pytest.approx((info["z_position"] - prev["z_position"]) / dt, rel=1e-6, abs=1e-6)
        assert obs[k, 10] == float(info["contact_footR"]) and obs[k, 11] == float(info["contact_footL"])
        dx = info["x_position"] - prev["x_position"]
        assert info["reward_progress"] == pytest.approx(10.0 * dx if dx > 0 else 0.0)
        assert info["reward_time"] == -0.1
        info["_total"] = terms
    q, qd = env.unwrapped.joint_state
    np.testing.assert_allclose(obs[-1, 2:10:2], q[2:], rtol=1e-6)  # hipR, hipL, kneeR, kneeL angles
    np.testing.assert_allclose(obs[-1, 3:10:2], qd[2:], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_reward_is_sum_of_terms(engine):
    env = gym.make("BipedBench-v0", backend=engine, reward="shaped")
    env.reset(seed=3)
    for a in walking_like_actions(60):
        _, reward, term, trunc, info = env.step(a)
        assert reward == pytest.approx(sum(info[f"reward_{t}"] for t in REWARD_TERMS), abs=1e-12)
        assert info["reward_velocity"] == pytest.approx(info["x_velocity"])
        assert info["reward_ctrl"] == pytest.approx(-0.01 * float(np.sum(np.clip(a, -1, 1) ** 2)))
        if term:
            break
    env.close()


def collapse(env, steps: int = 300) -> tuple[bool, dict]:
    """Zero torque from a reset at seed 0 until the walker falls: (terminated, the last info)."""
    env.reset(seed=0)
    for _ in range(steps):
        _, _, term, _, info = env.step(np.zeros(4, np.float32))
        if term:
            break
    return term, info


def test_fall_terminates_with_penalty():
    env = gym.make("BipedBench-v0", backend="mujoco")
    term, info = collapse(env, 200)
    assert term and info["fell"] and info["reward_fall"] == -100.0
    assert info["z_position"] < 0.385 - 0.10
    env.close()


def test_goal_terminates_with_bonus():
    env = gym.make("BipedBench-v0", backend="mujoco", goal_distance_m=0.005)
    env.reset(seed=0)
    for a in walking_like_actions(200):
        _, reward, term, trunc, info = env.step(a)
        if term:
            break
    assert term and info["reached_goal"] and not info["fell"]
    assert info["reward_goal"] == 100.0 and info["distance_m"] >= 0.005
    env.close()


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_same_seed_same_actions_identical_and_exact_replay(engine):
    actions = walking_like_actions()
    env1 = gym.make("BipedBench-v0", backend=engine)
    env2 = gym.make("BipedBench-v0", backend=engine)
    a, _ = rollout(env1, actions, seed=7)
    b, _ = rollout(env2, actions, seed=7)
    np.testing.assert_array_equal(a, b)
    c, _ = rollout(env1, actions, seed=8)
    assert not np.array_equal(a[0], c[0]), "different seeds must give different starts"
    assert_replays_from_saved_state(env1, actions[:60], seed=7, split=30)
    env1.close()
    env2.close()


def test_consecutive_observations_share_no_memory(envs):
    env = envs["mujoco"]
    o1, _ = env.reset(seed=0)
    o2, *_ = env.step(np.zeros(4, np.float32))
    assert not np.shares_memory(o1, o2)


def test_unknown_backend_lists_the_valid_ones():
    with pytest.raises(ValueError, match="unknown backend 'bullet'.*pybullet, mujoco, dart"):
        gym.make("BipedBench-v0", backend="bullet")


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 4)), np.zeros(5)])
def test_wrong_action_shape(envs, bad):
    env = envs["mujoco"]
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(bad)


@pytest.mark.parametrize("engine", BACKEND_NAMES)
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_refused_and_env_still_works(envs, engine, value):
    env = envs[engine]
    env.reset(seed=0)
    env.step(np.full(4, 0.1, np.float32))
    before = env.unwrapped.joint_state[0].copy()
    bad = np.array([0.1, value, 0.1, 0.1], np.float32)
    with pytest.raises(ValueError, match="finite"):
        env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.joint_state[0], before)  # nothing happened
    obs, reward, *_ = env.step(np.full(4, 0.1, np.float32))
    assert np.isfinite(obs).all() and np.isfinite(reward)


def test_out_of_range_action_is_clipped(envs):
    env = envs["mujoco"]
    env.reset(seed=0)
    big = env.step(np.array([5.0, -5.0, 5.0, -5.0]))[0]
    env.reset(seed=0)
    clipped = env.step(np.array([1.0, -1.0, 1.0, -1.0]))[0]
    np.testing.assert_array_equal(big, clipped)


def test_diverged_simulation_raises_a_clear_error():
    env = gym.make("BipedBench-v0", backend="mujoco")
    env.reset(seed=0)
    q, qd = env.unwrapped.joint_state
    qd = qd.copy()
    qd[2] = np.nan
    env.unwrapped.backend.set_state(q, qd)
    with pytest.raises(PhysicsDivergedError, match="mujoco: non-finite state"):
        env.step(np.zeros(4, np.float32))
    env.close()


def test_mujoco_warnings_are_python_warnings_not_a_log_file(tmp_path):
    # Left alone, MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory.
    code = ("import numpy as np, gymnasium as gym, biped_bench\n"
            "env = gym.make('BipedBench-v0', backend='mujoco'); env.reset(seed=0)\n"
            "q, qd = env.unwrapped.joint_state; qd = qd.copy(); qd[2] = np.nan\n"
            "env.unwrapped.backend.set_state(q, qd)\n"
            "try:\n    env.step(np.zeros(4, np.float32))\nexcept Exception as e:\n    print(type(e).__name__)\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.stdout.strip() == "PhysicsDivergedError", res.stderr
    assert "RuntimeWarning: MuJoCo: Nan, Inf or huge value in QVEL" in res.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_missing_urdf_names_the_file(tmp_path):
    with pytest.raises(ValueError, match="gone.urdf"):
        gym.make("BipedBench-v0", backend="mujoco", urdf_path=tmp_path / "gone.urdf")


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="torque_scale_nm"):
        gym.make("BipedBench-v0", torque_scale_nm=-1.0)
    with pytest.raises(ValueError, match="unknown reward 'fast'"):
        gym.make("BipedBench-v0", reward="fast")
    with pytest.raises(ValueError, match="unknown reward weights"):
        gym.make("BipedBench-v0", speed_weight=1.0)
    from biped_bench.backends.base import PhysicsConfig
    with pytest.raises(ValueError, match="whole number"):
        PhysicsConfig.for_control_rate(control_hz=30.0, dt_s=0.001)


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_a_list_or_tuple_of_four_numbers_is_the_same_action_as_the_array(envs, engine):
    action = [0.3, -0.2, 0.5, 0.1]
    steps = []
    for given in (np.array(action, np.float64), action, tuple(action)):
        # A fresh env each time: PyBullet's first step after a reset depends on the steps
        # before it (joint velocities 1e-3 rad/s apart), which is not what this test is about.
        fresh = gym.make("BipedBench-v0", backend=engine)
        fresh.reset(seed=3)
        steps.append(fresh.step(given))
        fresh.close()
    env = envs[engine]
    for other in steps[1:]:
        np.testing.assert_array_equal(other[0], steps[0][0])
        assert other[1] == steps[0][1]
    env.reset(seed=3)
    for bad, needle in (([0.1, 0.2, 0.3], r"shape \(4,\).*got shape \(3,\)"), (["a", 0, 0, 0], "4 numbers"),
                        ([[0.1, 0.2], [0.3, 0.4]], r"got shape \(2, 2\)")):
        with pytest.raises(ValueError, match=needle):
            env.step(bad)


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_step_after_a_fall_is_refused_until_reset(engine):
    import gymnasium.error

    env = gym.make("BipedBench-v0", backend=engine).unwrapped  # the env itself, not OrderEnforcing
    with pytest.raises(gymnasium.error.ResetNeeded, match="no reset"):
        env.step(np.zeros(4, np.float32))
    term, info = collapse(env)
    assert term and info["fell"] and info["reward_fall"] == -100.0
    before = env.joint_state[0].copy()
    with pytest.raises(gymnasium.error.ResetNeeded, match=r"episode ended \(fell\).*reset\(\)"):
        env.step(np.zeros(4, np.float32))  # no second -100
    np.testing.assert_array_equal(env.joint_state[0], before)
    obs, _ = env.reset(seed=0)
    assert np.isfinite(env.step(np.zeros(4, np.float32))[1])
    env.close()


def test_a_snapshot_taken_before_the_fall_steps_again_after_it():
    env = gym.make("BipedBench-v0", backend="mujoco").unwrapped
    env.reset(seed=0)
    saved = env.get_state()
    while not env.step(np.zeros(4, np.float32))[2]:
        pass
    env.set_state(saved)  # back before the fall: the episode runs again
    assert env.step(np.zeros(4, np.float32))[1] > -100
    env.close()


@pytest.mark.parametrize("setting, value, needle", [
    ("goal_distance_m", -5.0, r"goal_distance_m must be a number in \(0, 1000\] m, got -5.0"),
    ("goal_distance_m", 0.0, "goal_distance_m"), ("goal_distance_m", float("nan"), "goal_distance_m"),
    ("goal_distance_m", 1e6, "goal_distance_m"), ("goal_distance_m", "10", "goal_distance_m"),
    ("fall_drop_m", 0.0, "fall_drop_m"), ("fall_drop_m", 5.0, "fall_drop_m"),
    ("reset_noise_scale", -0.1, "reset_noise_scale"), ("reset_noise_scale", float("inf"), "reset_noise_scale"),
    ("torque_scale_nm", float("nan"), "torque_scale_nm"), ("torque_scale_nm", True, "torque_scale_nm"),
])
def test_settings_out_of_range_are_refused_before_an_engine_is_built(setting, value, needle):
    with pytest.raises(ValueError, match=needle):
        gym.make("BipedBench-v0", backend="mujoco", **{setting: value})
