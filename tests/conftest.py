"""Shared fixtures: real engines, built once per test session."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

from biped_bench.backends import BACKEND_NAMES, make_backend

ROOT = Path(__file__).resolve().parents[1]
ENGINE_PAIRS = list(itertools.combinations(BACKEND_NAMES, 2))


@pytest.fixture(scope="session", autouse=True)
def _private_state(tmp_path_factory):
    """This test session's own record of the pickles it wrote (trust), its own CPU locks: a
    second clone testing at once, or a user's runs, neither see nor disturb them."""
    state = tmp_path_factory.mktemp("state")
    saved = {k: os.environ.get(k) for k in ("BIPED_BENCH_STATE_DIR", "BIPED_BENCH_LOCK_DIR", "BIPED_BENCH_JAX_CACHE")}
    os.environ["BIPED_BENCH_STATE_DIR"] = str(state / "trust")
    os.environ["BIPED_BENCH_LOCK_DIR"] = str(state / "locks")
    # One compilation cache for the session's processes (both xdist workers' too), not the
    # user's: the SBX runs of the suite compile the same few programs again and again.
    base = tmp_path_factory.getbasetemp()
    os.environ["BIPED_BENCH_JAX_CACHE"] = str((base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base)
                                              / "jax-cache")
    yield state
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(autouse=True)
def _default_out(tmp_path, monkeypatch):
    """Default outputs of the commands a test runs go to its own folder, not the checkout's out/."""
    monkeypatch.setenv("BIPED_BENCH_OUT", str(tmp_path / "default-out"))


@pytest.fixture(scope="session")
def backends():
    """One backend per engine, default walker and physics."""
    made = {name: make_backend(name) for name in BACKEND_NAMES}
    yield made
    for b in made.values():
        b.close()


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 600,
            env: dict | None = None) -> subprocess.CompletedProcess:
    """Run the real ``biped-bench`` command line in a subprocess, as a pipe sees it: without the
    caller's terminal width (pytest-xdist's workers, for one, set COLUMNS)."""
    full_env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    full_env.update({"PYTHONHASHSEED": "0", **(env or {})})
    return subprocess.run([sys.executable, "-m", "biped_bench.cli", *args], cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=timeout, env=full_env)


def train_and_kill(args: list[str], out: Path, after_steps: int = 300, timeout: float = 600) -> None:
    """Run ``biped-bench train ARGS`` (its runs under ``out``) until it is SIGKILLed at the
    first step after writing a checkpoint of at least ``after_steps`` steps: the kill a crash or
    a lost machine gives, at a point that does not depend on how busy the machine is (the
    failpoint ``BIPED_BENCH_FAILPOINT_KILL_AFTER_CHECKPOINT``; a poller that killed from outside
    once lost the race on a loaded machine, where the short run finished first)."""
    import signal

    from biped_bench.experiments.training.train import KILL_AFTER_CHECKPOINT_ENV

    env = {**os.environ, KILL_AFTER_CHECKPOINT_ENV: str(after_steps)}
    proc = subprocess.run([sys.executable, "-m", "biped_bench.cli", "train", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == -signal.SIGKILL, (
        f"the run was to be killed after its checkpoint of {after_steps} steps; it exited {proc.returncode}: "
        + proc.stderr)
    assert list(out.glob("*/checkpoints/latest.json")), "killed with a checkpoint on disk"


def assert_gap_free(rows: list[dict[str, str]], total: int) -> None:
    """progress.csv continues without a gap or a duplicate: episodes 1..n, each starting
    where the last ended."""
    train = [r for r in rows if r["kind"] == "train"]
    assert [int(r["episode"]) for r in train] == list(range(1, len(train) + 1)), "episodes numbered without gaps"
    previous = 0
    for r in train:
        assert int(r["timesteps"]) == previous + int(r["length"]), r  # each episode continues the last
        previous = int(r["timesteps"])
    assert previous <= total
    steps = [int(r["timesteps"]) for r in rows]
    assert steps == sorted(steps)


def assert_replays_from_saved_state(env, actions, seed: int, split: int) -> None:
    """Save mid-episode (after ``split`` steps, or half the episode if it ends sooner), go on to
    the episode's end, come back, replay: the observations are bit-identical."""
    import numpy as np

    def play(acts) -> list:  # observations up to the episode's end (a step after it is refused)
        out = []
        for act in acts:
            obs, _, terminated, _, _ = env.step(act)
            out.append(obs)
            if terminated:
                break
        return out

    env.reset(seed=seed)
    length = len(play(actions))
    split = min(split, length // 2)  # the snapshot is taken inside the episode
    assert split > 0, f"the episode ended after {length} steps"
    env.reset(seed=seed)
    play(actions[:split])
    saved = env.unwrapped.get_state()
    first = play(actions[split:])
    env.unwrapped.set_state(saved)
    second = play(actions[split:])
    np.testing.assert_array_equal(np.array(first), np.array(second))
