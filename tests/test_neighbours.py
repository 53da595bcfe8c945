"""Envs in one process are independent of their neighbours, in every engine.

Two envs of one engine, the same seed and actions, must give the same trajectory bit for bit
whatever else the process does: run in lockstep, one after the other, with an env closed
before the second is made, and beside a neighbour that steps other actions, resets and
diverges. (A training env and its evaluation env share a process in every run.)

DART with FCL, its default detector, fails this: FCL's contacts depend on the process's memory
layout (see biped_bench/backends/dart_backend.py), and a neighbour stepping random actions was
seen to make a DART env part at step 146. Whether it parts depends on every allocation the
process made before, so no test can make it part on demand; DART is tested here with its own
detector (``solver="dantzig-dart-detector"``), and ``benchmarks/neighbours.py`` measures FCL.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import biped_bench  # noqa: F401  (registers the env)
from biped_bench.backends import BACKEND_NAMES, registry

STEPS = 400  # 8 s of seeded random torques: several falls and resets
# Every engine installed, DART with the detector whose contacts depend on the state alone.
ENGINES = [e for e in (*BACKEND_NAMES, "drake") if e in registry()]
PHYSICS = {"dart": {"solver": "dantzig-dart-detector"}}


def _make(engine: str) -> gym.Env:
    return gym.make("BipedBench-v0", backend=engine, physics=PHYSICS.get(engine))


def _actions(seed: int = 0, n: int = STEPS) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n, 4)).astype(np.float32)


class _Episodes:
    """An env playing seeded random actions, reset (seeded by the step) after each fall; one
    ``advance()`` a step. ``trace``: per step the observation, reward and the 6 joint positions."""

    def __init__(self, env: gym.Env, actions: np.ndarray, seed: int = 1) -> None:
        self.env, self.actions, self.i = env, actions, 0
        self.trace: list[np.ndarray] = []
        env.reset(seed=seed)

    def advance(self) -> None:
        obs, reward, term, trunc, _ = self.env.step(self.actions[self.i])
        self.trace.append(np.r_[obs, reward, self.env.unwrapped.joint_state[0]])
        if term or trunc:
            self.env.reset(seed=1000 + self.i)
        self.i += 1

    def play(self) -> np.ndarray:
        while self.i < len(self.actions):
            self.advance()
        return np.array(self.trace)


def _assert_same(a: np.ndarray, b: np.ndarray, what: str) -> None:
    parted = np.flatnonzero(np.abs(a - b).max(axis=1) > 0)
    assert parted.size == 0, f"{what}: parted at step {parted[0]} by {np.abs(a - b)[parted[0]].max():.3g}"


def _neighbour_turn(env: gym.Env, i: int, rng: np.random.Generator) -> None:
    """What a busy neighbour does in one turn: other torques, out of range too; a reset at
    another state; now and then a refused NaN action."""
    kind = i % 5
    if kind == 3:
        env.reset(seed=i)
        return
    if kind == 4:
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([np.nan, 0, 0, 0], np.float32))
        return
    scale = 5.0 if kind == 2 else 1.0  # clipped to [-1, 1]
    _, _, term, trunc, _ = env.step(rng.uniform(-scale, scale, 4).astype(np.float32))
    if term or trunc:
        env.reset(seed=10_000 + i)


@pytest.mark.parametrize("engine", ENGINES)
def test_an_env_runs_the_same_alone_in_lockstep_after_a_closed_one_and_beside_a_busy_neighbour(engine):
    actions = _actions()
    first = _make(engine)
    alone = _Episodes(first, actions).play()
    first.close()  # the next envs are made after one was closed

    a, b = _Episodes(_make(engine), actions), _Episodes(_make(engine), actions)
    for _ in range(STEPS):  # lockstep: a step of each in turn
        a.advance()
        b.advance()
    _assert_same(alone, np.array(a.trace), "in lockstep (first of two)")
    _assert_same(alone, np.array(b.trace), "in lockstep (second of two)")

    # DART's neighbour runs FCL, the default: it must not disturb the env with DART's detector.
    busy, rng = gym.make("BipedBench-v0", backend=engine), np.random.default_rng(7)
    busy.reset(seed=5)
    c = _Episodes(_make(engine), actions)
    for i in range(STEPS):  # a neighbour that does other things between every two steps
        _neighbour_turn(busy, i, rng)
        c.advance()
    _assert_same(alone, np.array(c.trace), "beside a busy neighbour")
    assert len({round(float(r), 6) for r in np.array(c.trace)[:, 12]}) > 10, "the episodes were not trivial"
    for env in (a.env, b.env, busy, c.env):
        env.close()


def test_dart_detector_option_really_swaps_fcl_for_dart_and_keeps_the_lcp_solvers():
    import dartpy as dart

    from biped_bench.backends import make_backend
    from biped_bench.backends.base import PhysicsConfig

    own = make_backend("dart", physics=PhysicsConfig(solver="dantzig-dart-detector"))
    fcl = make_backend("dart")
    assert isinstance(own.world.getConstraintSolver().getCollisionDetector(), dart.collision.DARTCollisionDetector)
    assert isinstance(fcl.world.getConstraintSolver().getCollisionDetector(), dart.collision.FCLCollisionDetector)
    cs = own.world.getConstraintSolver()
    assert cs.getBoxedLcpSolver().getType() == "DantzigBoxedLcpSolver"
    own.close(), fcl.close()
    # From the standing start (feet on the ground), the same torques: the two detectors place
    # a sphere's contact alike, so the motions are close, without being the same physics.
    own_env, fcl_env = _make("dart"), gym.make("BipedBench-v0", backend="dart")
    for env in (own_env, fcl_env):
        env.reset(seed=0)
        for _ in range(10):
            env.step(np.array([0.2, -0.2, 0.1, 0.1], np.float32))
    (q_own, _), (q_fcl, _) = own_env.unwrapped.joint_state, fcl_env.unwrapped.joint_state
    assert 0 < np.abs(q_own - q_fcl).max() < 1e-3, np.abs(q_own - q_fcl)
    own_env.close(), fcl_env.close()
