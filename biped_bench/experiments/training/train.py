"""``biped-bench train``: one DDPG (or TD3, SAC) run on one engine, in one run folder.

The run folder's layout, reading and state belong to :mod:`biped_bench.store.runs`; this module is
the training loop. Checkpoints are taken between rollouts (where SB3 has stored every
transition and done its updates). A resumed run starts a fresh episode there; the episode the
checkpoint cut (with ``train_freq`` > 1 a rollout can end inside one) is recorded as a train
row ending at the checkpoint, with what it had scored and walked, as a time limit would cut it,
so ``progress.csv`` continues without a gap or a duplicate row. A finished run is never touched
again. One process trains a run at a time (:func:`biped_bench.store.runs.locked`).

A checkpoint write is never cut by SIGINT or SIGTERM (they are held through it, see
:func:`biped_bench.process.interrupt.deferred`, and stop the run right after it). An interrupted or
failed run's status.json says, as ``timesteps``, the steps its latest checkpoint holds (where
a resume starts; 0 without one) and, as ``steps_reached``, how far it had trained; a failure
that status.json could not take (a full or read-only disk) is marked on the exception
(``status_recorded`` False), so that nobody claims it was recorded.

TensorBoard (``--tensorboard DIR``, off by default) is written through SB3's own logger into
``DIR/RUN-NAME`` (see :func:`make_logger` for the tags). It is a view of the run, not part of
it: the folder is recorded nowhere in the run (config.json is the run's identity, and no file
of a run holds an absolute path), so a resume logs on into it when given the same
``--tensorboard DIR`` again; the resume hint in status.json repeats it. Without it SB3 gets a
logger that writes nothing, so that it makes no ``SB3-<date>`` folder in the temp directory.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from biped_bench import agents
from biped_bench.process import placement
from biped_bench.store import runs
from biped_bench.process.interrupt import deferred, interruptible
from biped_bench.store.paths import command_line
from biped_bench.experiments.training.evaluate import EVAL_SEED_OFFSET, make_env, run_episodes, sb3_actor, summarize
from biped_bench.store.runs import PROGRESS_COLUMNS, RunError, TrainConfig  # noqa: F401  (the names users import)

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


def _failpoint(name: str) -> int:
    """A failpoint's step count (0: off)."""
    return int(os.environ.get(name, "0") or 0)


def _sigterm_self() -> None:
    """Send this process SIGTERM, as ``kill PID`` would (the signal failpoints)."""
    os.kill(os.getpid(), signal.SIGTERM)


# -- TensorBoard -----------------------------------------------------------------------------

def tensorboard_dir(root: Path, run: Path) -> Path:
    """The folder of ``run``'s TensorBoard events under ``--tensorboard root``: ``root/RUN-NAME``
    (SB3's and the RL Zoo's convention: one sub-folder per run, so ``tensorboard --logdir root``
    compares them)."""
    return Path(root) / Path(run).absolute().name


def make_logger(folder: Path | None, purge_step: int = 0):
    """SB3's logger for a run: TensorBoard events in ``folder``, or nothing anywhere (None).

    Scalars, all against ``num_timesteps``: SB3's own (``rollout/ep_rew_mean``,
    ``rollout/ep_len_mean``, ``time/fps``, the ``train/*`` losses); at each training episode's
    end :data:`EPISODE_TAGS` and ``time/steps_per_s``; at each evaluation :data:`EVAL_TAGS`,
    the numbers of progress.csv's rows. ``purge_step``: the step this process starts from plus
    one (0 for a run started afresh). It writes a session-start marker there, as torch's
    ``SummaryWriter(purge_step=...)`` does, so TensorBoard hides what an earlier process of the
    run logged from that step on (what it did after its last checkpoint, redone now); what it
    logged up to the checkpoint stays, as the rows of progress.csv do.
    """
    from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat

    from biped_bench.agents import quiet_logger

    if folder is None:
        return quiet_logger()
    from tensorboard.compat.proto.event_pb2 import Event, SessionLog

    board = TensorBoardOutputFormat(str(folder))
    board.writer.file_writer.add_event(Event(step=purge_step, wall_time=time.time(),
                                             session_log=SessionLog(status=SessionLog.START)))
    return Logger(folder=str(folder), output_formats=[board])


def _log_row(logger, row: dict[str, Any], tags: dict[str, str]) -> None:
    """Record a progress.csv row's numbers under ``tags`` (tag -> column); the caller dumps."""
    for tag, column in tags.items():
        logger.record(tag, float(row[column]))


# -- the training loop ---------------------------------------------------------------------

class _Stop(Exception):
    """Raised inside SB3's loop to end a run early (stop_on_success)."""


def _make_callback(run: Path, config: TrainConfig, progress_rows: list[dict], counters: dict[str, Any],
                   eval_envs: list, on_update):
    from stable_baselines3.common.callbacks import BaseCallback

    dt = eval_envs[0].unwrapped.dt

    class ProgressCallback(BaseCallback):
        """Rows for progress.csv and periodic evaluations at episode boundaries; checkpoints every
        ``checkpoint_every_steps``, between rollouts."""

        def __init__(self) -> None:
            super().__init__()
            self.t0 = time.perf_counter()
            self.pending_eval = False
            self.pending_ckpt = False
            # The episode under way (a checkpoint may cut it): steps, return, last distance (m).
            self.open_episode = {"length": 0, "return": 0.0, "distance_m": 0.0}
            # (num_timesteps, perf_counter s) at the last training episode's end: its steps/s.
            self.rate_mark = (0, self.t0)
            self.kill_after = _failpoint(KILL_AFTER_CHECKPOINT_ENV)
            self.kill_now = False
            fresh = counters["resumes"] == 0  # failpoints fire in a run never resumed: its resume goes on
            self.term_at = _failpoint(TERM_AT_STEP_ENV) if fresh else 0
            self.term_in_ckpt = _failpoint(TERM_IN_CHECKPOINT_ENV) if fresh else 0

        def wall_s(self) -> float:
            return counters["wall_s_before"] + time.perf_counter() - self.t0

        def _on_training_start(self) -> None:
            self.rate_mark = (int(self.model.num_timesteps), time.perf_counter())

        def log_episode(self, row: dict[str, Any]) -> None:
            """The training episode's scalars and the steps per wall second since the last one
            (evaluations and checkpoints in between included), at its last step."""
            now = time.perf_counter()
            steps, since = row["timesteps"] - self.rate_mark[0], now - self.rate_mark[1]
            self.rate_mark = (row["timesteps"], now)
            _log_row(self.logger, row, EPISODE_TAGS)
            self.logger.record(STEPS_PER_S_TAG, steps / max(since, 1e-9))
            self.logger.dump(row["timesteps"])

        def _on_step(self) -> bool:
            if self.kill_now:
                os.kill(os.getpid(), signal.SIGKILL)
            if 0 < self.term_at <= self.num_timesteps:
                self.term_at = 0
                _sigterm_self()
            for done, info, reward in zip(self.locals["dones"], self.locals["infos"], self.locals["rewards"]):
                if not done:
                    self.open_episode["length"] += 1
                    self.open_episode["return"] += float(reward)
                    self.open_episode["distance_m"] = float(info["distance_m"])
                    continue
                self.open_episode = {"length": 0, "return": 0.0, "distance_m": 0.0}
                counters["episodes"] += 1
                ep = info["episode"]
                length = int(ep["l"])
                row = {
                    "kind": "train", "timesteps": int(self.num_timesteps), "episode": counters["episodes"],
                    "wall_s": self.wall_s(), "return": float(ep["r"]), "length": float(length),
                    "distance_m": float(info["distance_m"]), "speed_mps": float(info["distance_m"]) / (length * dt),
                    "fell": float(bool(info.get("fell", False))),
                    "success_rate": float(bool(info.get("reached_goal")) and not info.get("fell")),
                    "eval_episodes": None, "backend": info.get("backend", config.backend)}
                progress_rows.append(row)
                self.log_episode(row)
                if (self.num_timesteps >= counters["next_eval"]
                        or counters["episodes"] - counters["episodes_at_eval"] >= config.eval_every_episodes):
                    self.pending_eval = True
            # Checkpoints every checkpoint_every_steps, inside an episode too (a policy that stands
            # for a whole 1,600-step episode would otherwise put them off); a resume records the
            # episode a checkpoint cut and starts a fresh one.
            if self.num_timesteps >= counters["next_ckpt"]:
                self.pending_ckpt = True
            if self.num_timesteps % 25 == 0:
                on_update(self.num_timesteps, self.wall_s(), counters.get("last_eval"))
            return True

        def _on_rollout_start(self) -> None:
            # Here the last step's transition is stored and its gradient steps done: the
            # consistent point for an evaluation and a checkpoint.
            if self.pending_eval:
                self.pending_eval = False
                self.evaluate()
            if self.pending_ckpt:
                self.pending_ckpt = False
                self.checkpoint()

        def eval_row(self, kind: str, per_engine: list[list]) -> dict[str, Any]:
            """A progress row for evaluation episodes (one list per training engine): means over
            all of them; a robust test's success rate is its worst engine's."""
            eps = [e for engine in per_engine for e in engine]
            s = summarize(eps)
            rate = min(summarize(e)["success_rate"] for e in per_engine) if kind == "robust" else s["success_rate"]
            return {"kind": kind, "timesteps": int(self.num_timesteps), "episode": counters["episodes"],
                    "wall_s": self.wall_s(), "return": s["return"],
                    "length": float(np.mean([e.steps for e in eps])), "distance_m": s["distance_m"],
                    "speed_mps": s["speed_mps"], "fell": s["fell"], "success_rate": rate,
                    "eval_episodes": len(eps), "backend": config.backend}

        def evaluate(self) -> None:
            """The periodic evaluation (the same ``eval_episodes`` seeds every time, in every
            training engine, on the nominal settings); when all of its episodes walk, the robust
            test: ROBUST_EPISODES fresh episodes per engine, seeds never used before."""
            act = sb3_actor(self.model)
            seed = EVAL_SEED_OFFSET + config.seed * 1000
            row = self.eval_row("eval", [run_episodes(act, e, config.eval_episodes, seed) for e in eval_envs])
            counters["evals"] += 1
            counters["episodes_at_eval"] = counters["episodes"]
            counters["next_eval"] = self.num_timesteps + config.eval_every_steps
            counters["last_eval"] = {k: row[k] for k in ("return", "distance_m", "speed_mps", "fell", "success_rate")}
            progress_rows.append(row)
            _log_row(self.logger, row, EVAL_TAGS)
            walked = row["success_rate"] == 1.0
            if walked:
                fresh = ROBUST_SEED_OFFSET + config.seed * 100_000 + counters["evals"] * runs.ROBUST_EPISODES
                robust = self.eval_row("robust", [run_episodes(act, e, runs.ROBUST_EPISODES, fresh) for e in eval_envs])
                progress_rows.append(robust)
                self.logger.record(ROBUST_TAG, robust["success_rate"])
                walked = config.success_rule == "eval" or robust["success_rate"] >= runs.ROBUST_MIN - 1e-9
            runs.write_progress(run, progress_rows)
            self.logger.dump(row["timesteps"])
            if config.stop_on_success and walked:
                raise _Stop()

        def checkpoint(self) -> None:
            counters["next_ckpt"] = self.num_timesteps + config.checkpoint_every_steps
            state = {k: v for k, v in counters.items() if k not in ("wall_s_before", "running", "checkpoint_steps")}
            state.update(timesteps=int(self.num_timesteps), wall_s=self.wall_s(), open_episode=dict(self.open_episode))
            fire = 0 < self.term_in_ckpt <= state["timesteps"]  # the failpoint: SIGTERM inside the write
            if fire:
                self.term_in_ckpt = 0
            # A signal here would leave a half-written .tmp-stepN and no checkpoint: it is held
            # until the checkpoint and the status naming it are written, then stops the run.
            with deferred():
                runs.write_progress(run, progress_rows)
                runs.save_checkpoint(run, self.model, state, midway=_sigterm_self if fire else None)
                counters["checkpoint_steps"] = state["timesteps"]
                self.kill_now = 0 < self.kill_after <= state["timesteps"] and counters["resumes"] == 0
                runs.set_status(run, "running", timesteps=int(self.num_timesteps), checkpoint=state["timesteps"],
                                **counters["running"])

    return ProgressCallback()


def train(run: Path, resume: bool = False, on_update=None, trust: bool = False, command: str = "",
          tensorboard: Path | None = None) -> dict[str, Any]:
    """Train (or resume) the run in folder ``run``; returns its final status.

    ``tensorboard``: log TensorBoard events into ``tensorboard/RUN-NAME`` (see
    :func:`make_logger`; ValueError if the tensorboard package is missing); a resume given the
    same folder goes on logging where its checkpoint left off.

    Holds the run's lock throughout (:class:`~biped_bench.store.runs.RunLockedError` if another
    process trains it). Raises :class:`RunError` for a folder that cannot be trained (a link
    as its ``.lock`` or ``checkpoints/`` included) and
    :class:`~biped_bench.store.trust.UntrustedFileError` for a checkpoint this machine did not write,
    unless ``trust`` (the pickles are loaded from the very bytes checked); any other error is
    recorded in status.json as ``failed`` and re-raised with ``status_recorded`` set on it
    (False where status.json could not be written, or the error came before training began);
    ``KeyboardInterrupt`` marks the run ``interrupted`` at its last checkpoint's steps (nothing
    is lost that a checkpoint holds). An SBX run is held to one CPU while it trains (see :mod:`biped_bench.process.placement`):
    its learning curve then does not depend on the cores.
    """
    run = Path(run)
    if tensorboard is not None:
        agents.require_tensorboard()
    config = runs.read_config(run)
    _refuse_finished(run)  # before the lock: a finished run's folder is not written at all
    with runs.locked(run, command):
        status = _refuse_finished(run)  # again: another process may have finished it meanwhile
        runs.clean_leftovers(run)
        ckpt = runs.latest_checkpoint(run) if resume else None
        runs.checkpoints_dir(run)  # a fresh start writes checkpoints too: never through a link
        blobs = None
        if ckpt is not None:
            from biped_bench.store import trust as trust_mod

            # Read once, checked, and loaded from these bytes: a file swapped after the check
            # (during the seconds of imports before the load) is never opened.
            blobs = {name: trust_mod.read_trusted(ckpt / name, trust) for name in (runs.MODEL, "replay_buffer.pkl")}
        board = tensorboard_dir(tensorboard, run) if tensorboard is not None else None
        resume_hint = command_line(["train", "--resume", str(run)]
                                   + (["--tensorboard", str(tensorboard)] if tensorboard is not None else []))
        if config.impl != "sbx":
            return _train(run, config, ckpt, status, on_update, board, resume_hint, blobs=blobs)
        with placement.one_cpu() as cpu:
            return _train(run, config, ckpt, status, on_update, board, resume_hint, cpu, blobs=blobs)


# -- the Python API ------------------------------------------------------------------------

# on_update(steps, wall_s, last_eval): called every 25 steps (steps done, training seconds so
# far, the last evaluation's means or None), e.g. to move a progress bar.
OnUpdate = Callable[[int, float, "dict[str, Any] | None"], None]


@dataclass(frozen=True)
class TrainResult:
    """A trained run: its folder, its final state and what it wrote."""

    run: Path  # the run folder
    state: str  # status.json's state: "finished"
    steps: int  # environment steps trained (50 Hz control steps)
    first_walk: int | None  # steps at the first evaluation whose episodes all walked (None: never)
    files: list[Path] = field(default_factory=list)  # the run folder's files (config.json, progress.csv, ...)
    summary: dict[str, Any] = field(default_factory=dict)  # status.json's final fields (final_eval, wall_s, ...)


def create(config: TrainConfig, out: Path, name: str | None = None, command: str | None = None) -> Path:
    """Make the run folder of ``config`` under ``out`` (named ``name``, default
    ENGINE-ALGO-PRESET-sSEED-TIME); ValueError (nothing written) for a bad configuration.
    ``command``: what config.json records as the command that made it (default: the
    ``biped-bench train`` command line that makes the same run, see :func:`train_argv`)."""
    if command is None:
        command = command_line(train_argv(config, out, name))
    return runs.create_run(config, out, name, command=command)


def train_argv(config: TrainConfig, out: Path, name: str | None = None) -> list[str]:
    """The ``biped-bench train`` arguments (without ``biped-bench``) that make ``config``'s run
    in ``out``: every field as its option, so that config.json's command makes the same run."""
    argv = ["train", "--backend", config.backend, "--algo", config.algo, "--preset", config.preset,
            "--seed", str(config.seed), "--steps", str(config.total_steps), "--out", str(out)]
    if name is not None:
        argv += ["--name", name]
    argv += [x for item in _set_items(config.overrides) for x in ("--set", item)]
    argv += ["--eval-every", str(config.eval_every_steps), "--eval-every-episodes", str(config.eval_every_episodes),
             "--eval-episodes", str(config.eval_episodes), "--checkpoint-every", str(config.checkpoint_every_steps),
             "--goal-distance", str(config.goal_distance_m)]
    argv += ["--stop-on-success"] if config.stop_on_success else []
    argv += ["--success-rule", config.success_rule] if config.success_rule != "eval" else []
    return argv + [x for r in config.randomize for x in ("--randomize", r)]


def _set_items(overrides: dict[str, Any]) -> list[str]:
    """``--set`` items of parsed overrides (``key=JSON``): each parses back to the same value."""
    import json

    return [f"{key}={json.dumps(value)}" for key, value in overrides.items()]


def run(config: TrainConfig, out: Path, name: str | None = None, *, on_update: OnUpdate | None = None,
        tensorboard: Path | None = None, command: str | None = None) -> TrainResult:
    """Make a new run of ``config`` under ``out`` and train it to its end (``config.total_steps``
    steps, or its first walk with ``stop_on_success``); the notebook's ``biped-bench train``.

    ValueError (nothing written) for a bad configuration or ``out``; a failure during training
    is recorded in the run's status.json and raised (see :func:`train`); Ctrl-C leaves the run
    resumable with :func:`resume`."""
    if tensorboard is not None:
        agents.require_tensorboard()  # before the folder is made
    folder = create(config, out, name, command)
    return resume(folder, on_update=on_update, tensorboard=tensorboard, command=command, fresh=True)


def resume(run_dir: Path, *, trust: bool = False, on_update: OnUpdate | None = None, tensorboard: Path | None = None,
           command: str | None = None, fresh: bool = False) -> TrainResult:
    """Train the run in ``run_dir`` on from its last checkpoint (from step 0 with ``fresh``, or
    where it has none) to its end; returns its :class:`TrainResult`. ``trust``: open a
    checkpoint this machine did not write (see :func:`train`)."""
    run_dir = Path(run_dir)
    argv = ["train", "--resume", str(run_dir)] + (["--tensorboard", str(tensorboard)] if tensorboard else [])
    final = train(run_dir, resume=not fresh, on_update=on_update, trust=trust,
                  command=command if command is not None else command_line(argv), tensorboard=tensorboard)
    return result_of(run_dir, final)


def result_of(run_dir: Path, final: dict[str, Any]) -> TrainResult:
    """The :class:`TrainResult` of a run that :func:`train` finished with status ``final``."""
    files = sorted(p for p in Path(run_dir).iterdir() if p.is_file() and not p.name.startswith("."))
    return TrainResult(run=Path(run_dir), state="finished", steps=int(final["timesteps"]),
                       first_walk=final.get("first_walk_timesteps"), files=files, summary=dict(final))


def _refuse_finished(run: Path) -> dict[str, Any]:
    status = runs.read_status(run)
    if status["state"] == "finished":
        raise RunError(f"{run}: this run is finished ({status.get('timesteps')} steps); "
                       "a finished run is never changed")
    return status


def _train(run: Path, config: TrainConfig, ckpt: Path | None, status: dict[str, Any], on_update,
           board: Path | None, resume_hint: str, cpu: int | None = None,
           blobs: dict[str, bytes] | None = None) -> dict[str, Any]:
    """The training itself; ``blobs``: the checkpoint's pickles (model.zip, replay_buffer.pkl)
    as the bytes the trust check read."""
    import io
    import socket

    import torch

    held = {} if cpu is None else {"cpu": cpu}  # the CPU an SBX run is held to
    counters: dict[str, Any] = {"episodes": 0, "episodes_at_eval": 0, "evals": 0, "wall_s_before": 0.0,
                                "next_eval": config.eval_every_steps, "next_ckpt": config.checkpoint_every_steps,
                                "resumes": 0, "running": {"pid": os.getpid(), "host": socket.gethostname(), **held},
                                "checkpoint_steps": 0}  # the steps the latest checkpoint holds
    done_steps = int(status.get("timesteps") or 0) if ckpt is not None else 0
    model = logger = None

    def steps_now() -> int:
        return int(model.num_timesteps) if model is not None else done_steps

    env, eval_envs, plan_env = None, [], None
    # SIGTERM and Ctrl-C both end the run cleanly (SIGINT not where the process inherited it
    # ignored, as a shell's '&' starts it), a second one changes nothing: see biped_bench.process.interrupt.
    signals = contextlib.ExitStack()
    signals.enter_context(interruptible())
    progress_rows: list[dict[str, Any]] = []
    stopped_early = False
    try:
        torch.set_num_threads(config.torch_threads)
        on_update = on_update or (lambda *a: None)
        env, plan_env = _training_env(config)
        eval_envs = [make_env(b, config.env_kwargs()) for b in config.backends]  # nominal settings
        resolved = config.resolved()
        # Imported here, not inside the load below: SBX missing is no corrupt checkpoint.
        agents.algorithm_class(config.algo, config.impl, config.policy)
        if ckpt is not None:
            try:
                state = runs.read_checkpoint_state(ckpt)
                model = agents.load_model(config.algo, config.impl, blobs[runs.MODEL], config.policy, env=env)
                model.load_replay_buffer(io.BytesIO(blobs["replay_buffer.pkl"]))
            except Exception as exc:  # zip, pickle and torch errors all mean the same thing here
                raise RunError(f"{ckpt}: checkpoint is corrupt and cannot be loaded ({type(exc).__name__}: {exc})") from exc
            progress_rows = runs.read_progress(run, until_steps=int(state["timesteps"]))
            counters.update({k: state[k] for k in ("episodes", "episodes_at_eval", "evals", "next_eval", "next_ckpt")})
            cut = _record_cut_episode(progress_rows, counters, state, eval_envs[0].unwrapped.dt,
                                      plan_env.plan.episode(counters["episodes"])[0] if plan_env else config.backend)
            counters["last_eval"] = state.get("last_eval")
            counters["wall_s_before"] = float(state["wall_s"])
            counters["resumes"] = int(state.get("resumes", 0)) + 1
            # Start a fresh episode (checkpoints sit at episode boundaries), seeded anew.
            model._last_obs = None
            model.set_random_seed(config.seed + 7919 * counters["resumes"])
            done_steps = int(state["timesteps"])
            counters["checkpoint_steps"] = done_steps
        else:
            # No checkpoint yet: start over (rows written so far belong to no checkpoint).
            model = agents.build_model(config.algo, resolved, env, config.seed, config.total_steps)
            done_steps, cut = 0, None
        if plan_env is not None:  # the episodes of the plan go on where the checkpoint left them
            plan_env.next_episode = counters["episodes"]
        # Always a logger of our own: SB3 would make one in a new SB3-<date> temp folder.
        logger = make_logger(board, purge_step=done_steps + 1 if ckpt is not None else 0)
        model.set_logger(logger)
        if cut:
            _log_row(logger, cut, EPISODE_TAGS)
            logger.dump(cut["timesteps"])
        callback = _make_callback(run, config, progress_rows, counters, eval_envs, on_update)
        callback.init_callback(model)
        remaining = config.total_steps - done_steps
        runs.set_status(run, "running", timesteps=done_steps, **counters["running"])
        try:
            if remaining > 0:
                # log_interval=1: SB3 logs its rollout/ep_rew_mean at every episode, as we do ours.
                model.learn(remaining, callback=callback, reset_num_timesteps=ckpt is None, progress_bar=False,
                            log_interval=1)
            evals = [r for r in progress_rows if r["kind"] == "eval"]
            if not evals or evals[-1]["timesteps"] != model.num_timesteps:
                callback.evaluate()  # always end on an evaluation of the final policy
        except _Stop:
            stopped_early = True
        runs.write_progress(run, progress_rows)
        policy = runs.save_final(run, model, config)
    except RunError:
        raise  # the folder cannot be trained as it is: nothing in it was changed
    except KeyboardInterrupt as exc:
        # timesteps: what the run holds (its checkpoint, where a resume starts), not the steps
        # reached after it, which a resume does again.
        _record_fault(exc, run, progress_rows, "interrupted", timesteps=counters["checkpoint_steps"],
                      steps_reached=steps_now(), resume=resume_hint)
        raise
    except BaseException as exc:
        _record_fault(exc, run, progress_rows, "failed", timesteps=counters["checkpoint_steps"],
                      steps_reached=steps_now(), error=f"{type(exc).__name__}: {exc}")
        raise
    finally:
        signals.close()
        for e in (env, *eval_envs):
            if e is not None:
                e.close()
        if logger is not None:
            logger.close()  # flushes the events
    walk = runs.first_walk(progress_rows)
    robust = runs.first_walk(progress_rows, "robust")
    evals = [r for r in progress_rows if r["kind"] == "eval"]
    final = {"timesteps": int(model.num_timesteps), "episodes": counters["episodes"],
             "wall_s": callback.wall_s(), "stopped_on_success": stopped_early,
             "final_eval": evals[-1] if evals else None,
             "first_walk_timesteps": walk["timesteps"] if walk else None,
             "first_walk_wall_s": walk["wall_s"] if walk else None,
             "robust_walk_timesteps": robust["timesteps"] if robust else None,
             "robust_walk_wall_s": robust["wall_s"] if robust else None, "policy": policy, **held,
             "niceness": os.nice(0)}  # its clocks compare with another run's only at the same niceness
    if plan_env is not None:  # every episode's engine, from the plan (resumed runs included)
        final["episodes_by_backend"] = plan_env.plan.engine_counts(counters["episodes"])
    runs.set_status(run, "finished", **final)
    return final


def _record_fault(exc: BaseException, run: Path, progress_rows: list[dict[str, Any]], state: str,
                  **extra: Any) -> None:
    """Write ``state`` (interrupted, failed) into status.json, and the rows so far; mark on
    ``exc`` whether that worked (``status_recorded``, and ``status_error``: why not), so that
    the message says the truth on a full or read-only disk."""
    try:
        if progress_rows:
            runs.write_progress(run, progress_rows)
    except Exception:  # noqa: BLE001  the last checkpoint wrote the rows it holds; status.json matters more
        pass
    try:
        runs.set_status(run, state, **extra)
    except Exception as err:  # noqa: BLE001  (the first fault is the one to raise)
        exc.status_recorded = False  # type: ignore[attr-defined]
        exc.status_error = f"{type(err).__name__}: {err}"  # type: ignore[attr-defined]
    else:
        exc.status_recorded = True  # type: ignore[attr-defined]


def _training_env(config: TrainConfig):
    """The env a run trains in and, for a multi-engine or randomised run, its
    :class:`~biped_bench.env.randomize.TrainingEnv` (None for a plain run, which trains in the
    registered env exactly as before)."""
    if len(config.backends) == 1 and not config.randomize:
        return make_env(config.backend, config.env_kwargs()), None
    from biped_bench.env.randomize import make_training_env

    env = make_training_env(config.backends, config.randomize_ranges(), config.seed, config.env_kwargs())
    return env, env.unwrapped


def _record_cut_episode(rows: list[dict[str, Any]], counters: dict[str, Any], state: dict[str, Any],
                        dt: float, engine: str) -> dict[str, Any] | None:
    """The episode a checkpoint cut, as a train row ending at the checkpoint (the resumed run
    starts a fresh one): its steps, return and distance so far, not fallen, not a success;
    ``engine`` is the one it ran in.
    Returns the row if it is new (None: no episode was cut, or an earlier resume recorded it)."""
    cut = state.get("open_episode") or {}
    length = int(cut.get("length", 0))
    if length <= 0:
        return None  # the checkpoint fell between two episodes
    counters["episodes"] += 1
    if rows and rows[-1]["kind"] == "train" and rows[-1]["timesteps"] == state["timesteps"]:
        return None  # an earlier resume from this checkpoint recorded it
    row = {"kind": "train", "timesteps": int(state["timesteps"]), "episode": counters["episodes"],
           "wall_s": float(state["wall_s"]), "return": float(cut["return"]), "length": float(length),
           "distance_m": float(cut["distance_m"]), "speed_mps": float(cut["distance_m"]) / (length * dt),
           "fell": 0.0, "success_rate": 0.0, "eval_episodes": None, "backend": engine}
    rows.append(row)
    return row
