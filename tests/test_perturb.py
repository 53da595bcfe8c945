"""Perturbations: each changes what it should, in every engine, and repeats from its seed."""

from __future__ import annotations

import importlib.util

import gymnasium as gym
import numpy as np
import pytest

import biped_bench  # noqa: F401  (registers the envs)
from biped_bench.backends import BACKEND_NAMES, PhysicsConfig, make_backend
from biped_bench.model.spec import load_spec
from biped_bench.env.perturb import Perturbations
from tests.committed import committed
from tests.conftest import assert_replays_from_saved_state, run_cli

ACTIONS = (0.5 * np.random.default_rng(1).uniform(-1, 1, (60, 4))).astype(np.float32)


def rollout(env: gym.Env, actions: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(observations, generalised positions) after each step, up to the episode's end."""
    env.reset(seed=seed)
    obs, qs = [], []
    for a in actions:
        o, _, terminated, _, _ = env.step(a)
        obs.append(o)
        qs.append(env.unwrapped.joint_state[0])
        if terminated:
            break
    return np.array(obs), np.array(qs)


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_mass_scale_scales_the_loaded_masses_and_the_mass_matrix(engine):
    spec = load_spec()
    plain, heavy = make_backend(engine, spec), make_backend(engine, spec, PhysicsConfig(mass_scale=2.0))
    q = np.array([0.1, -0.03, 0.3, -0.2, 0.4, 0.1])
    M1, M2 = plain.mass_matrix(q), heavy.mass_matrix(q)
    assert np.allclose(M2, 2 * M1, rtol=1e-12, atol=1e-15)
    for link in spec.moving_links:
        assert heavy.loaded_model().link_mass_kg[link] == pytest.approx(2 * spec.links[link].mass_kg, rel=1e-12)
    plain.close(), heavy.close()


def test_body_part_mass_scales_multiply_mass_scale_the_same_in_every_engine():
    """A heavier waist, lighter shanks and everything 1.5 times: each engine loads the URDF's
    masses times both factors, the x slider's mass-matrix entry grows by the mass added, and
    the engines' mass matrices still agree (to 1e-9, as without scales)."""
    spec = load_spec()
    groups = spec.link_groups()
    assert groups == {"waist": ("waist",), "thigh": ("thighR", "thighL"),
                      "shank": ("shankR", "footR", "shankL", "footL")}
    physics = PhysicsConfig(mass_scale=1.5, waist_mass_scale=2.0, shank_mass_scale=0.5)
    factor = {link: 1.5 * {"waist": 2.0, "shankR": 0.5, "footR": 0.5, "shankL": 0.5, "footL": 0.5}.get(link, 1.0)
              for link in spec.moving_links}
    assert physics.link_mass_scales(spec) == factor
    added = sum(spec.links[link].mass_kg * (f - 1.0) for link, f in factor.items())
    q = np.array([0.1, -0.03, 0.3, -0.2, 0.4, 0.1])
    matrices = {}
    engines = (*BACKEND_NAMES, *(["drake"] if importlib.util.find_spec("pydrake") else []))  # the optional one too
    for engine in engines:
        plain, scaled = make_backend(engine, spec), make_backend(engine, spec, physics)
        loaded = scaled.loaded_model().link_mass_kg
        for link, f in factor.items():
            assert loaded[link] == pytest.approx(f * spec.links[link].mass_kg, rel=1e-12), (engine, link)
        M1, matrices[engine] = plain.mass_matrix(q), scaled.mass_matrix(q)
        assert matrices[engine][0, 0] - M1[0, 0] == pytest.approx(added, rel=1e-9), engine
        plain.close(), scaled.close()
    for engine in engines[1:]:
        assert np.allclose(matrices[engine], matrices[engines[0]], rtol=0, atol=1e-9), engine
    with pytest.raises(ValueError, match=r"thigh_mass_scale=0: out of range, accepted range \(0, 10\]"):
        PhysicsConfig(thigh_mass_scale=0)


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_a_delay_of_k_steps_is_the_same_actions_k_steps_later(engine):
    k = 3
    delayed = gym.make("BipedBench-v0", backend=engine, perturb={"action_delay_steps": k})
    plain = gym.make("BipedBench-v0", backend=engine)
    shifted = np.concatenate([np.zeros((k, 4), np.float32), ACTIONS[:-k]])
    assert np.array_equal(rollout(delayed, ACTIONS)[1], rollout(plain, shifted)[1])
    assert not np.array_equal(rollout(plain, ACTIONS)[1], rollout(plain, shifted)[1])


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_a_push_adds_its_impulse_to_the_forward_momentum_and_moves_the_walker(engine):
    env = gym.make("BipedBench-v0", backend=engine)
    env.reset(seed=0)
    for a in ACTIONS[:5]:
        env.step(a)
    base = env.unwrapped
    q, qd = base.joint_state
    mass = base.backend.mass_matrix(q)  # (PyBullet's sets the state to compute it: put it back)
    base.backend.set_state(q, qd)
    base.push(0.25)
    q2, qd2 = base.joint_state
    assert np.array_equal(q, q2)  # an impulse changes velocities, not positions
    # The generalised momentum M qd grows by the impulse in its forward component only.
    assert np.allclose(mass @ (qd2 - qd), [0.25, 0, 0, 0, 0, 0], atol=1e-9)
    # Through the env: pushed forward at 0.2 s the walker is ahead 0.3 s later, pushed back behind.
    x = {}
    for impulse in (-0.2, 0.0, 0.2):
        pushed = gym.make("BipedBench-v0", backend=engine, perturb={"push_ns": impulse, "push_at_s": 0.2})
        pushed.reset(seed=0)
        for _ in range(25):
            *_, info = pushed.step(np.zeros(4, np.float32))
        x[impulse] = info["x_position"]
    assert x[-0.2] < x[0.0] - 0.02 and x[0.2] > x[0.0] + 0.02, x


def test_noise_repeats_from_the_seed_and_observation_noise_leaves_the_physics_alone():
    noisy = {"torque_noise_nm": 0.1, "obs_noise": 0.05}
    a = rollout(gym.make("BipedBench-v0", backend="mujoco", perturb=noisy), ACTIONS, seed=4)
    b = rollout(gym.make("BipedBench-v0", backend="mujoco", perturb=noisy), ACTIONS, seed=4)
    c = rollout(gym.make("BipedBench-v0", backend="mujoco", perturb=noisy), ACTIONS, seed=5)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])
    plain_obs, plain_q = rollout(gym.make("BipedBench-v0", backend="mujoco"), ACTIONS, seed=4)
    seen_obs, seen_q = rollout(gym.make("BipedBench-v0", backend="mujoco", perturb={"obs_noise": 0.05}), ACTIONS, seed=4)
    assert np.array_equal(plain_q, seen_q)  # the walker moved the same
    diff = seen_obs - plain_obs
    assert np.all(diff[:, 10:] == 0)  # contacts are not noised
    assert 0.04 < diff[:, :10].std() < 0.06


def test_a_saved_state_replays_a_disturbed_episode_exactly():
    env = gym.make("BipedBench-v0", backend="pybullet",
                   perturb={"action_delay_steps": 2, "torque_noise_nm": 0.1, "push_ns": 0.1, "push_at_s": 0.5})
    assert_replays_from_saved_state(env, ACTIONS[:40], seed=0, split=10)


def test_bad_perturbations_are_refused_naming_the_setting(tmp_path):
    for bad, words in (({"action_delay_steps": 1.5}, "action_delay_steps=1.5: expected a whole number"),
                       ({"torque_noise_nm": -0.1}, "torque_noise_nm=-0.1"), ({"push_ns": float("nan")}, "push_ns"),
                       ({"delay": 1}, "unknown perturbation 'delay'")):
        with pytest.raises(ValueError, match=words):
            Perturbations.from_dict(bad)
    with pytest.raises(ValueError, match="mass_scale=0: out of range"):
        PhysicsConfig(mass_scale=0)
    res = run_cli("train", "--steps", "100", "--out", str(tmp_path / "runs"),
                  "--set", 'env={"perturb": {"obs_noise": -1}}')
    assert res.returncode == 2 and "obs_noise=-1" in res.stderr, res.stderr
    assert not (tmp_path / "runs").exists()


def test_eval_perturb_disturbs_the_episodes_and_records_it(tmp_path):
    import json

    from biped_bench.store.io import read_csv

    run = committed("reference/runs", "mujoco-ddpg-paper-s0")
    plain = run_cli("eval", str(run), "--episodes", "1", "--out", str(tmp_path / "plain"))
    pushed = run_cli("eval", str(run), "--episodes", "1", "--perturb", "push_ns=-0.4", "--perturb", "push_at_s=1")
    assert plain.returncode == 0 and pushed.returncode == 0, plain.stderr + pushed.stderr
    (folder,) = (tmp_path / "default-out" / "eval").glob("*/mujoco-seed0-n1-perturb.push_at_s=1-perturb.push_ns=-0.4")
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["perturb"] == {"push_ns": -0.4, "push_at_s": 1} and "physics" not in manifest
    # Identical until the push (it acts in the step that starts at 1 s); then about 0.4 N s over
    # the robot's 0.6 kg slower.
    a = read_csv(tmp_path / "plain" / "trajectory.csv", numeric=("t_s", "vx_mps"))
    b = read_csv(folder / "trajectory.csv", numeric=("t_s", "vx_mps"))
    assert a[:50] == b[:50] and float(b[50]["t_s"]) == pytest.approx(1.02)
    assert float(b[50]["vx_mps"]) < float(a[50]["vx_mps"]) - 0.3
    bad = run_cli("eval", str(run), "--perturb", "push_ns=99", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "push_ns=99" in bad.stderr and not (tmp_path / "bad").exists()
