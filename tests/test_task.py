"""The Task split out of the env changed no number: seeded episodes of random actions give the
observations, rewards, endings and info the env gave before the split, bit for bit."""

from __future__ import annotations

import hashlib
import json

import gymnasium as gym
import numpy as np
import pytest

import biped_bench  # noqa: F401  (registers the env ids)
from biped_bench.env.task import LEG_LABELS, OBSERVATION_NAMES, REWARD_TERMS, Task, WalkerTask

PERTURBED = {"reward": "shaped", "perturb": {"action_delay_steps": 2, "torque_noise_nm": 0.05, "obs_noise": 0.01,
                                             "push_ns": 0.2, "push_at_s": 0.1}}
# Short episodes that reach the goal as well as fall, with every reward term paid.
GOAL = {"goal_distance_m": 0.05, "fall_drop_m": 0.05, "reset_noise_scale": 0.1, "velocity_weight": 0.5,
        "ctrl_cost_weight": 0.1, "torque_scale_nm": 0.8}
# sha256 (first 16 hex digits) of 150 steps of seeded random actions (resetting after each end),
# recorded from the env before the Task was split out of it (commit bc231b0).
RECORDED = [
    ("pybullet", {}, "4492fc63f58ac4d7"),
    ("mujoco", {}, "5038f393d666f726"),
    ("dart", {}, "33914a0f5f38e091"),
    ("drake", {}, "955aa88552476426"),
    ("mujoco", PERTURBED, "74947c1fcb09d3e1"),
    ("pybullet", GOAL, "28f1e027a0257487"),
]


def fingerprint(backend: str, kwargs: dict, steps: int = 150, seed: int = 7) -> tuple[str, list[str]]:
    """The hash of every obs, reward, termination flag and info of the episodes, and how each ended."""
    env = gym.make("BipedBench-v0", backend=backend, **kwargs)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    h.update(obs.tobytes())
    h.update(json.dumps(info, sort_keys=True).encode())
    ends = []
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(rng.uniform(-1.2, 1.2, 4).astype(np.float32))
        h.update(obs.tobytes())
        h.update(np.float64(reward).tobytes())
        h.update(bytes([term, trunc]))
        h.update(json.dumps(info, sort_keys=True).encode())
        if term or trunc:
            ends.append("fell" if info["fell"] else "goal")
            obs, info = env.reset()
            h.update(obs.tobytes())
            h.update(json.dumps(info, sort_keys=True).encode())
    env.close()
    return h.hexdigest()[:16], ends


@pytest.mark.parametrize("backend,kwargs,digest", RECORDED, ids=[f"{b}-{i}" for i, (b, _, _) in enumerate(RECORDED)])
def test_seeded_random_episodes_are_bit_for_bit_those_before_the_split(backend, kwargs, digest):
    if backend == "drake":
        pytest.importorskip("pydrake")
    got, ends = fingerprint(backend, kwargs)
    assert "fell" in ends  # the fall penalty and the reset after a termination are in the hash
    if kwargs is GOAL:
        assert "goal" in ends  # and the goal bonus
    assert got == digest


def test_the_env_is_an_adapter_around_a_walker_task():
    env = gym.make("BipedBench-v0", backend="mujoco", torque_scale_nm=0.5, goal_distance_m=3.0).unwrapped
    task = env.task
    assert isinstance(task, WalkerTask) and isinstance(task, Task)
    with pytest.raises(TypeError, match="abstract"):  # a robot's task implements the steps
        Task()
    assert task.action_labels == LEG_LABELS and task.observation_names == OBSERVATION_NAMES
    assert task.reward_terms == REWARD_TERMS
    assert env.action_space.shape == (task.action_size,) == (4,)
    assert env.observation_space.shape == (task.observation_size,) == (12,)
    assert (env.torque_scale_nm, env.goal_distance_m, task.dt) == (0.5, 3.0, env.dt) == (0.5, 3.0, 0.02)
    # The task's torques are the clipped action times the torque scale (N m).
    assert task.torques([1.0, -1.0, 0.5, 0.0]) == (0.5, -0.5, 0.25, 0.0)
    env.close()


def test_the_task_draws_the_reset_state_from_the_seeded_generator_the_env_gives_it():
    env = gym.make("BipedBench-v0", backend="mujoco", reset_noise_scale=0.2).unwrapped
    env.reset(seed=3)
    q_env, qd_env = env.joint_state
    q, qd = env.task.initial_state(np.random.default_rng(3))  # gymnasium seeds np_random so
    np.testing.assert_array_equal(q[2:], q_env[2:])
    np.testing.assert_array_equal(qd[2:], qd_env[2:])
    assert np.all(np.abs(q[2:]) <= 0.2) and np.any(q[2:] != 0.0) and q[0] == 0.0
    env.close()
