"""The training loop's SB3 callbacks, one job each, sharing one :class:`TrainState`.

- :class:`FailpointCallback`: the kill and signal failpoints of the tests, at a step's start;
- :class:`ProgressCallback`: a progress.csv row per training episode, its TensorBoard scalars,
  and the ``on_update`` calls (a progress bar);
- :class:`EvaluationCallback`: the periodic evaluation, the robust test after one that walks,
  and the stop on success;
- :class:`CheckpointCallback`: checkpoints every ``checkpoint_every_steps``, between rollouts.

:func:`make_callbacks` joins them, in this order, with SB3's ``CallbackList``: a step's
failpoints fire before its rows are recorded, and between rollouts the evaluation comes before
the checkpoint (which then holds it). Every progress row is made by :func:`progress_row`.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from biped_bench.experiments.training.evaluate import EVAL_SEED_OFFSET, run_episodes, sb3_actor, summarize
from biped_bench.process.interrupt import deferred
from biped_bench.store import runs
from biped_bench.store.runs import TrainConfig

# A training episode's own scalars (one point per episode, beside SB3's rollout/ep_rew_mean, the
# mean of the last 100) and an evaluation's, tag -> the progress.csv column they come from.
EPISODE_TAGS = {"rollout/ep_return": "return", "rollout/ep_distance_m": "distance_m",
                "rollout/ep_speed_mps": "speed_mps", "rollout/ep_success": "success_rate",
                "rollout/ep_fell": "fell"}
EVAL_TAGS = {"eval/return": "return", "eval/distance_m": "distance_m", "eval/speed_mps": "speed_mps",
             "eval/success_rate": "success_rate", "eval/fall_rate": "fell"}
STEPS_PER_S_TAG = "time/steps_per_s"
ROBUST_TAG = "eval/robust_success_rate"  # the worst engine's, over fresh episodes
# The robust test's fresh episodes: seeds of their own, apart from training's and evaluation's.
ROBUST_SEED_OFFSET = 500_000_000
# A failpoint for the kill-and-resume tests (as etcd's gofail or SQLite's fault injection):
# with this set to N, a run never resumed SIGKILLs itself at the first step after writing a
# checkpoint of at least N steps, however busy the machine (its resume then goes on unharmed).
# A test that polls from outside and kills can lose the race on a loaded machine.
KILL_AFTER_CHECKPOINT_ENV = "BIPED_BENCH_FAILPOINT_KILL_AFTER_CHECKPOINT"
# Failpoints for the signal tests: with N set, a run never resumed sends itself SIGTERM at its
# first step of at least N steps (TERM_AT_STEP), or inside its first checkpoint write of at
# least N steps, between the model and the replay buffer (TERM_IN_CHECKPOINT).
TERM_AT_STEP_ENV = "BIPED_BENCH_FAILPOINT_TERM_AT_STEP"
TERM_IN_CHECKPOINT_ENV = "BIPED_BENCH_FAILPOINT_TERM_IN_CHECKPOINT"
# The columns of an evaluation's means that the progress bar shows and a checkpoint keeps.
LAST_EVAL_KEYS = ("return", "distance_m", "speed_mps", "fell", "success_rate")
UPDATE_EVERY_STEPS = 25  # on_update's period

# on_update(steps, wall_s, last_eval): steps done, training seconds so far, the last
# evaluation's means (LAST_EVAL_KEYS) or None.
OnUpdate = Callable[[int, float, "dict[str, Any] | None"], None]


class Stop(Exception):
    """Raised inside SB3's loop to end a run early (stop_on_success)."""


def failpoint(name: str) -> int:
    """A failpoint's step count (0: off)."""
    return int(os.environ.get(name, "0") or 0)


def sigterm_self() -> None:
    """Send this process SIGTERM, as ``kill PID`` would (the signal failpoints)."""
    os.kill(os.getpid(), signal.SIGTERM)


def _walked(info: dict[str, Any]) -> bool:
    """Whether a training episode succeeded: the walker reached its goal; another robot stayed
    healthy to its time limit (SB3's ``TimeLimit.truncated``)."""
    if "reached_goal" in info:
        return bool(info["reached_goal"])
    return bool(info.get("TimeLimit.truncated", False)) and not info.get("fell", False)


def _empty_episode() -> dict[str, Any]:
    return {"length": 0, "return": 0.0, "distance_m": 0.0}


@dataclass
class TrainState:
    """What the callbacks share, and what a checkpoint keeps of it (:meth:`checkpoint_state`).

    Steps are environment steps; ``wall_s_before``: the training seconds of the processes
    before this one (a resumed run's); ``checkpoint_steps``: the steps the latest checkpoint
    holds (where a resume starts)."""

    run: Path
    config: TrainConfig
    next_eval: int
    next_ckpt: int
    running: dict[str, Any]  # status.json's pid, host (and an SBX run's cpu) while it trains
    rows: list[dict[str, Any]] = field(default_factory=list)  # progress.csv's rows so far
    episodes: int = 0
    episodes_at_eval: int = 0
    evals: int = 0
    resumes: int = 0
    last_eval: dict[str, Any] | None = None
    wall_s_before: float = 0.0
    checkpoint_steps: int = 0
    # The episode under way (a checkpoint may cut it): steps, return, last distance (m).
    open_episode: dict[str, Any] = field(default_factory=_empty_episode)
    t0: float = field(default_factory=time.perf_counter)  # this process's start (perf_counter s)

    def wall_s(self) -> float:
        """Training seconds so far, over every process of the run."""
        return self.wall_s_before + time.perf_counter() - self.t0

    def restore(self, saved: dict[str, Any]) -> None:
        """Take a checkpoint's counters (its state.json), to go on from it."""
        for key in ("episodes", "episodes_at_eval", "evals", "next_eval", "next_ckpt"):
            setattr(self, key, saved[key])
        self.last_eval = saved.get("last_eval")
        self.wall_s_before = float(saved["wall_s"])
        self.resumes = int(saved.get("resumes", 0)) + 1
        self.checkpoint_steps = int(saved["timesteps"])

    def checkpoint_state(self, timesteps: int) -> dict[str, Any]:
        """A checkpoint's state.json: the counters at ``timesteps`` (keys in the order runs have
        always written them; ``last_eval`` once known: after an evaluation, or on a resume)."""
        state: dict[str, Any] = {"episodes": self.episodes, "episodes_at_eval": self.episodes_at_eval,
                                 "evals": self.evals, "next_eval": self.next_eval, "next_ckpt": self.next_ckpt,
                                 "resumes": self.resumes}
        if self.evals or self.resumes:
            state["last_eval"] = self.last_eval
        state.update(timesteps=int(timesteps), wall_s=self.wall_s(), open_episode=dict(self.open_episode))
        return state


def progress_row(kind: str, timesteps: int, episode: int, wall_s: float, ret: float, length: float,
                 distance_m: float, speed_mps: float, fell: float, success_rate: float,
                 eval_episodes: int | None, backend: str) -> dict[str, Any]:
    """One progress.csv row (see :data:`biped_bench.store.runs.PROGRESS_COLUMNS`): ``kind`` train,
    eval or robust; distance in m, speed in m/s, wall_s in s; fell and success_rate rates."""
    return {"kind": kind, "timesteps": int(timesteps), "episode": episode, "wall_s": wall_s, "return": ret,
            "length": length, "distance_m": distance_m, "speed_mps": speed_mps, "fell": fell,
            "success_rate": success_rate, "eval_episodes": eval_episodes, "backend": backend}


def train_row(timesteps: int, episode: int, wall_s: float, ret: float, length: int, distance_m: float,
              dt: float, fell: bool, walked: bool, engine: str) -> dict[str, Any]:
    """A training episode's row: ``length`` steps of ``dt`` s; success = walked without a fall."""
    return progress_row("train", timesteps, episode, wall_s, float(ret), float(length), float(distance_m),
                        float(distance_m) / (length * dt), float(fell), float(walked and not fell), None, engine)


def log_row(logger, row: dict[str, Any], tags: dict[str, str]) -> None:
    """Record a progress.csv row's numbers under ``tags`` (tag -> column); the caller dumps."""
    for tag, column in tags.items():
        logger.record(tag, float(row[column]))


class FailpointCallback(BaseCallback):
    """The test failpoints that fire at a step's start: SIGKILL after a checkpoint
    (:data:`KILL_AFTER_CHECKPOINT_ENV`, armed by :class:`CheckpointCallback`), SIGTERM at a step
    (:data:`TERM_AT_STEP_ENV`). Only in a run never resumed: its resume goes on."""

    def __init__(self, state: TrainState) -> None:
        super().__init__()
        self.state = state
        self.kill_now = False
        self.term_at = failpoint(TERM_AT_STEP_ENV) if state.resumes == 0 else 0

    def _on_step(self) -> bool:
        if self.kill_now:
            os.kill(os.getpid(), signal.SIGKILL)
        if 0 < self.term_at <= self.num_timesteps:
            self.term_at = 0
            sigterm_self()
        return True


class ProgressCallback(BaseCallback):
    """A progress row per training episode (and its TensorBoard scalars at its last step); the
    episode under way, for a checkpoint that cuts it; ``on_update`` every few steps."""

    def __init__(self, state: TrainState, dt: float, on_update: OnUpdate) -> None:
        super().__init__()
        self.state, self.dt, self.on_update = state, dt, on_update
        # (num_timesteps, perf_counter s) at the last training episode's end: its steps/s.
        self.rate_mark = (0, state.t0)

    def _on_training_start(self) -> None:
        self.rate_mark = (int(self.model.num_timesteps), time.perf_counter())

    def _on_step(self) -> bool:
        state = self.state
        for done, info, reward in zip(self.locals["dones"], self.locals["infos"], self.locals["rewards"]):
            if not done:
                state.open_episode["length"] += 1
                state.open_episode["return"] += float(reward)
                state.open_episode["distance_m"] = float(info["distance_m"])
                continue
            state.open_episode = _empty_episode()
            state.episodes += 1
            ep = info["episode"]
            row = train_row(self.num_timesteps, state.episodes, state.wall_s(), ep["r"], int(ep["l"]),
                            info["distance_m"], self.dt, bool(info.get("fell", False)),
                            _walked(info), info.get("backend", state.config.backend))
            state.rows.append(row)
            self.log_episode(row)
        if self.num_timesteps % UPDATE_EVERY_STEPS == 0:
            self.on_update(self.num_timesteps, state.wall_s(), state.last_eval)
        return True

    def log_episode(self, row: dict[str, Any]) -> None:
        """The training episode's scalars and the steps per wall second since the last one
        (evaluations and checkpoints in between included), at its last step."""
        now = time.perf_counter()
        steps, since = row["timesteps"] - self.rate_mark[0], now - self.rate_mark[1]
        self.rate_mark = (row["timesteps"], now)
        log_row(self.logger, row, EPISODE_TAGS)
        self.logger.record(STEPS_PER_S_TAG, steps / max(since, 1e-9))
        self.logger.dump(row["timesteps"])


class EvaluationCallback(BaseCallback):
    """The periodic evaluation at the first rollout boundary after an episode that ends with
    ``eval_every_steps`` steps or ``eval_every_episodes`` episodes since the last one; the robust
    test after one that walks; :class:`Stop` once the run walks, with ``stop_on_success``."""

    def __init__(self, state: TrainState, eval_envs: Sequence) -> None:
        super().__init__()
        self.state, self.eval_envs = state, list(eval_envs)
        self.pending = False
        self.seen_episodes = state.episodes

    def _on_step(self) -> bool:
        state, config = self.state, self.state.config
        if state.episodes > self.seen_episodes:  # an episode ended: is an evaluation due?
            self.seen_episodes = state.episodes
            if (self.num_timesteps >= state.next_eval
                    or state.episodes - state.episodes_at_eval >= config.eval_every_episodes):
                self.pending = True
        return True

    def _on_rollout_start(self) -> None:
        # Here the last step's transition is stored and its gradient steps done: the
        # consistent point for an evaluation (and, after it, a checkpoint).
        if self.pending:
            self.pending = False
            self.evaluate()

    def eval_row(self, kind: str, per_engine: list[list]) -> dict[str, Any]:
        """A progress row for evaluation episodes (one list per training engine): means over
        all of them; a robust test's success rate is its worst engine's."""
        eps = [e for engine in per_engine for e in engine]
        s = summarize(eps)
        rate = min(summarize(e)["success_rate"] for e in per_engine) if kind == "robust" else s["success_rate"]
        return progress_row(kind, self.num_timesteps, self.state.episodes, self.state.wall_s(), s["return"],
                            float(np.mean([e.steps for e in eps])), s["distance_m"], s["speed_mps"], s["fell"],
                            rate, len(eps), self.state.config.backend)

    def evaluate(self) -> None:
        """The periodic evaluation (the same ``eval_episodes`` seeds every time, in every
        training engine, on the nominal settings); when all of its episodes walk, the robust
        test: ROBUST_EPISODES fresh episodes per engine, seeds never used before."""
        state, config = self.state, self.state.config
        act = sb3_actor(self.model)
        seed = EVAL_SEED_OFFSET + config.seed * 1000
        row = self.eval_row("eval", [run_episodes(act, e, config.eval_episodes, seed) for e in self.eval_envs])
        state.evals += 1
        state.episodes_at_eval = state.episodes
        state.next_eval = self.num_timesteps + config.eval_every_steps
        state.last_eval = {k: row[k] for k in LAST_EVAL_KEYS}
        state.rows.append(row)
        log_row(self.logger, row, EVAL_TAGS)
        walked = row["success_rate"] == 1.0 and self.robust_test(act)
        runs.write_progress(state.run, state.rows)
        self.logger.dump(row["timesteps"])
        if config.stop_on_success and walked:
            raise Stop()

    def robust_test(self, act) -> bool:
        """After an evaluation whose episodes all walked: fresh episodes in every engine; whether
        the run has walked by its success rule."""
        state, config = self.state, self.state.config
        fresh = ROBUST_SEED_OFFSET + config.seed * 100_000 + state.evals * runs.ROBUST_EPISODES
        robust = self.eval_row("robust", [run_episodes(act, e, runs.ROBUST_EPISODES, fresh) for e in self.eval_envs])
        state.rows.append(robust)
        self.logger.record(ROBUST_TAG, robust["success_rate"])
        return config.success_rule == "eval" or robust["success_rate"] >= runs.RULE_MIN[config.success_rule] - 1e-9


class CheckpointCallback(BaseCallback):
    """A checkpoint every ``checkpoint_every_steps``, inside an episode too (a policy that stands
    for a whole 1,600-step episode would otherwise put them off), at the next rollout boundary;
    a resume records the episode it cut. The failpoints of a checkpoint: SIGTERM inside its
    write (:data:`TERM_IN_CHECKPOINT_ENV`), SIGKILL at the step after it (armed in ``failpoints``)."""

    def __init__(self, state: TrainState, failpoints: FailpointCallback) -> None:
        super().__init__()
        self.state, self.failpoints = state, failpoints
        self.pending = False
        fresh = state.resumes == 0  # failpoints fire in a run never resumed: its resume goes on
        self.kill_after = failpoint(KILL_AFTER_CHECKPOINT_ENV)
        self.term_in_ckpt = failpoint(TERM_IN_CHECKPOINT_ENV) if fresh else 0

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.state.next_ckpt:
            self.pending = True
        return True

    def _on_rollout_start(self) -> None:
        if self.pending:
            self.pending = False
            self.checkpoint()

    def checkpoint(self) -> None:
        """Write the checkpoint, the rows and the status naming it, signals held throughout."""
        state = self.state
        state.next_ckpt = self.num_timesteps + state.config.checkpoint_every_steps
        saved = state.checkpoint_state(self.num_timesteps)
        fire = 0 < self.term_in_ckpt <= saved["timesteps"]  # the failpoint: SIGTERM inside the write
        if fire:
            self.term_in_ckpt = 0
        # A signal here would leave a half-written .tmp-stepN and no checkpoint: it is held
        # until the checkpoint and the status naming it are written, then stops the run.
        with deferred():
            runs.write_progress(state.run, state.rows)
            runs.save_checkpoint(state.run, self.model, saved, midway=sigterm_self if fire else None)
            state.checkpoint_steps = saved["timesteps"]
            self.failpoints.kill_now = 0 < self.kill_after <= saved["timesteps"] and state.resumes == 0
            runs.set_status(state.run, "running", timesteps=int(self.num_timesteps), checkpoint=saved["timesteps"],
                            **state.running)


@dataclass
class Callbacks:
    """The run's callbacks: ``all`` to give SB3's ``learn``, ``evaluation`` for the final one."""

    all: CallbackList
    evaluation: EvaluationCallback


def make_callbacks(state: TrainState, eval_envs: Sequence, on_update: OnUpdate) -> Callbacks:
    """The callbacks of a run, joined in their order (see the module docstring). The run's
    clock (``state.t0``) starts here, as training does."""
    state.t0 = time.perf_counter()
    failpoints = FailpointCallback(state)
    evaluation = EvaluationCallback(state, eval_envs)
    progress = ProgressCallback(state, eval_envs[0].unwrapped.dt, on_update)
    chain = CallbackList([failpoints, progress, evaluation, CheckpointCallback(state, failpoints)])
    return Callbacks(all=chain, evaluation=evaluation)
