"""biped-bench's MuJoCo Hopper and Walker2d against Gymnasium's own Hopper-v5 and Walker2d-v5.

The same seeded random actions go to both envs for 1,000 steps, both reset (noise 0) whenever
either ends an episode; observation, reward, termination and truncation must agree at every
step within 1e-6 (measured: about 1e-12; see docs/robots.md). The models themselves are compared
in tests/test_robots_mujoco.py.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import biped_bench  # noqa: F401  (registers the envs)

STEPS = 1000
TOL = 1e-6


def rollout_difference(robot: str, reference: str, steps: int = STEPS, seed: int = 0,
                       **task_kwargs) -> dict[str, float]:
    """Largest per-step differences between biped-bench's MuJoCo env and Gymnasium's, and counts."""
    ours = gym.make(f"BipedBench-{'Hopper' if robot == 'hopper' else 'Walker2d'}-v0", backend="mujoco",
                    reset_noise_scale=0.0, **task_kwargs)
    theirs = gym.make(reference, reset_noise_scale=0.0, **task_kwargs)
    rng = np.random.default_rng(seed)
    obs_a, _ = ours.reset(seed=seed)
    obs_b, _ = theirs.reset(seed=seed)
    worst = {"obs": float(np.max(np.abs(obs_a - obs_b))), "reward": 0.0, "ended_differently": 0, "episodes": 1}
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, ours.action_space.shape).astype(np.float32)
        obs_a, r_a, term_a, trunc_a, info_a = ours.step(action)
        obs_b, r_b, term_b, trunc_b, info_b = theirs.step(action)
        worst["obs"] = max(worst["obs"], float(np.max(np.abs(obs_a - obs_b))))
        worst["reward"] = max(worst["reward"], abs(r_a - r_b))
        for key in ("reward_forward", "reward_ctrl", "reward_survive", "x_velocity", "x_position"):
            assert abs(info_a[key] - info_b[key]) < TOL, (key, info_a[key], info_b[key])
        worst["ended_differently"] += int((term_a, trunc_a) != (term_b, trunc_b))
        if term_a or trunc_a or term_b or trunc_b:
            obs_a, _ = ours.reset()
            obs_b, _ = theirs.reset()
            worst["episodes"] += 1
    ours.close()
    theirs.close()
    return worst


@pytest.mark.parametrize("robot,reference", [("hopper", "Hopper-v5"), ("walker2d", "Walker2d-v5")])
def test_equal_to_gymnasium_step_for_step(robot: str, reference: str) -> None:
    worst = rollout_difference(robot, reference)
    assert worst["episodes"] > 10  # random actions fall quickly: many resets, each a fresh comparison
    assert worst["ended_differently"] == 0
    assert worst["obs"] < TOL
    assert worst["reward"] < TOL


def test_keyword_arguments_mean_the_same() -> None:
    """Gymnasium's keyword arguments change both envs alike: no termination, other weights."""
    worst = rollout_difference("hopper", "Hopper-v5", steps=300, terminate_when_unhealthy=False,
                               forward_reward_weight=2.0, ctrl_cost_weight=0.1, healthy_reward=0.5,
                               exclude_current_positions_from_observation=False)
    assert worst["ended_differently"] == 0 and worst["episodes"] == 1  # nothing ends in 300 steps
    assert worst["obs"] < TOL and worst["reward"] < TOL


def test_same_seed_same_noisy_start() -> None:
    """With reset noise, the same seed gives the same start as Gymnasium's (the same draws)."""
    ours = gym.make("BipedBench-Walker2d-v0", backend="mujoco")
    theirs = gym.make("Walker2d-v5")
    for seed in (0, 1, 7):
        a, _ = ours.reset(seed=seed)
        b, _ = theirs.reset(seed=seed)
        assert np.max(np.abs(a - b)) < 1e-12
    assert np.max(np.abs(a)) > 1e-4  # the noise was drawn


def test_refuses_a_walker_setting_and_an_unknown_one() -> None:
    with pytest.raises(ValueError, match="unknown task setting 'goal_distance_m'.*valid are forward_reward_weight"):
        gym.make("BipedBench-Hopper-v0", backend="mujoco", goal_distance_m=5.0)
    with pytest.raises(ValueError, match="healthy_z_range must be two numbers"):
        gym.make("BipedBench-Hopper-v0", backend="mujoco", healthy_z_range=(2.0, 1.0))


def test_gymnasium_engine_is_gymnasiums_env() -> None:
    """--backend gymnasium (Gymnasium's own model and do_simulation under biped-bench's task) gives
    what the MuJoCo copy gives, and refuses the walker and changed physics."""
    a = gym.make("BipedBench-Hopper-v0", backend="gymnasium", reset_noise_scale=0.0)
    b = gym.make("BipedBench-Hopper-v0", backend="mujoco", reset_noise_scale=0.0)
    rng = np.random.default_rng(3)
    a.reset(seed=0)
    b.reset(seed=0)
    worst, resets = 0.0, 0
    for _ in range(300):
        action = rng.uniform(-1, 1, 3).astype(np.float32)
        oa, ra, ta, tra, _ = a.step(action)
        ob, rb, tb, trb, _ = b.step(action)
        worst = max(worst, float(np.max(np.abs(oa - ob))), abs(ra - rb))
        assert (ta, tra) == (tb, trb)
        if ta or tra:
            a.reset()
            b.reset()
            resets += 1
    assert resets > 5 and worst < TOL
    assert a.unwrapped.backend.env.spec.id == "Hopper-v5"
    with pytest.raises(ValueError, match="copies no Gymnasium env"):
        gym.make("BipedBench-v0", backend="gymnasium")
    with pytest.raises(ValueError, match="physics settings cannot change.*friction=0.5"):
        gym.make("BipedBench-Hopper-v0", backend="gymnasium", physics={"friction": 0.5})


def test_the_committed_urdfs_are_what_gymnasiums_xml_makes() -> None:
    """hopper.urdf and walker2d.urdf are generated from the installed Gymnasium's XML, not edited."""
    from biped_bench.model import gymnasium_urdf

    for name in gymnasium_urdf.ROBOTS:
        committed = (gymnasium_urdf.HERE / name / f"{name}.urdf").read_text()
        assert committed == gymnasium_urdf.make_urdf(name), f"{name}.urdf is stale: python -m biped_bench.model.gymnasium_urdf"
