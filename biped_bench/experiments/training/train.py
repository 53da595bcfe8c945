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
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from biped_bench import agents
from biped_bench.process import placement
from biped_bench.store import runs
from biped_bench.process.interrupt import interruptible
from biped_bench.store.paths import command_line
from biped_bench.experiments.training.evaluate import make_env
from biped_bench.store.runs import PROGRESS_COLUMNS, RunError, TrainConfig  # noqa: F401  (the names users import)

from biped_bench.experiments.training.callbacks import (  # noqa: F401  (the names tests and users import)
    EPISODE_TAGS, EVAL_TAGS, KILL_AFTER_CHECKPOINT_ENV, ROBUST_SEED_OFFSET, ROBUST_TAG, STEPS_PER_S_TAG,
    TERM_AT_STEP_ENV, TERM_IN_CHECKPOINT_ENV, OnUpdate, Stop, TrainState, log_row, make_callbacks, train_row)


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


# -- the training loop ---------------------------------------------------------------------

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
    argv += ["--robot", config.robot] if not config.is_walker else []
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


# -- what the command (and a sweep's worker) says --------------------------------------------

def check_tensorboard(tensorboard: Path | None) -> None:
    """ValueError for a ``--tensorboard`` folder that cannot be one, or the package missing."""
    from biped_bench.store.paths import check_out_dir

    if tensorboard is not None:
        agents.require_tensorboard()  # before anything is made
        check_out_dir(tensorboard, "--tensorboard")


def finished_lines(final: dict[str, Any]) -> list[str]:
    """A finished run's lines (status ``final``): steps, final evaluation, first walks, episodes
    per engine."""
    fe = final["final_eval"]
    lines = [f"finished: {final['timesteps']} steps, {final['episodes']} episodes, {final['wall_s']:.0f} s; "
             f"final evaluation: return {fe['return']:.1f}, distance {fe['distance_m']:.2f} m, "
             f"success {fe['success_rate']:.0%}"]
    if final["first_walk_timesteps"] is not None:
        lines.append(f"first walked the goal in every evaluation episode after {final['first_walk_timesteps']} steps "
                     f"({final['first_walk_wall_s']:.0f} s)")
    if final["robust_walk_timesteps"] is not None:
        lines.append(f"first walked robustly (at least 9 of 10 fresh episodes in every training engine) after "
                     f"{final['robust_walk_timesteps']} steps ({final['robust_walk_wall_s']:.0f} s)")
    if final.get("episodes_by_backend"):
        lines.append("episodes per engine: " + ", ".join(f"{b} {n}" for b, n in final["episodes_by_backend"].items()))
    return lines


def interrupted_line(run: Path, tensorboard: Path | None, exc: BaseException) -> str:
    """An interrupted run's line (rich markup, the rest escaped): where a resume starts, read
    back from the run, and the command that resumes it."""
    from rich.markup import escape

    again = f" --tensorboard {tensorboard}" if tensorboard is not None else ""
    try:  # what a resume starts from, read back from the run: the truth, not a hope
        at = runs.resume_point(run)
        start = f"a resume starts from step {at} (its last checkpoint)" if at else "a resume starts from step 0: no checkpoint yet"
    except ValueError as why:
        start = f"its checkpoint cannot be read ({why})"
    unrecorded = ("" if getattr(exc, "status_recorded", True)
                  else f"; status.json could not be updated ({getattr(exc, 'status_error', '?')})")
    return (f"[yellow]interrupted[/]: {escape(str(run))}: {escape(start)}{escape(unrecorded)}; "
            f"resume with: biped-bench train --resume {escape(str(run))}{escape(again)}")


def fault_where(run: Path, exc: BaseException) -> str:
    """Whether (and where) a training failure was recorded, for its message."""
    if getattr(exc, "status_recorded", False):
        return f"recorded in {run}/status.json"
    if hasattr(exc, "status_error"):
        return f"NOT recorded: writing {run}/status.json failed too ({exc.status_error})"
    return f"not recorded in {run}/status.json: it failed before training began"


def _refuse_finished(run: Path) -> dict[str, Any]:
    status = runs.read_status(run)
    if status["state"] == "finished":
        raise RunError(f"{run}: this run is finished ({status.get('timesteps')} steps); "
                       "a finished run is never changed")
    return status


@dataclass
class _Session:
    """One process's training of a run: what it opened (closed at the end) and the steps it
    started from (a checkpoint's, or 0)."""

    done_steps: int = 0
    env: Any = None
    plan_env: Any = None  # a multi-engine or randomised run's TrainingEnv (None: a plain run)
    eval_envs: list = field(default_factory=list)
    model: Any = None
    logger: Any = None

    def steps_now(self) -> int:
        """The steps reached so far (the model's, once it exists)."""
        return int(self.model.num_timesteps) if self.model is not None else self.done_steps

    def close(self) -> None:
        for e in (self.env, *self.eval_envs):
            if e is not None:
                e.close()
        if self.logger is not None:
            self.logger.close()  # flushes the events


def _train(run: Path, config: TrainConfig, ckpt: Path | None, status: dict[str, Any], on_update,
           board: Path | None, resume_hint: str, cpu: int | None = None,
           blobs: dict[str, bytes] | None = None) -> dict[str, Any]:
    """The training itself; ``blobs``: the checkpoint's pickles (model.zip, replay_buffer.pkl)
    as the bytes the trust check read. Returns the finished run's status."""
    import socket

    import torch

    held = {} if cpu is None else {"cpu": cpu}  # the CPU an SBX run is held to
    state = TrainState(run=run, config=config, next_eval=config.eval_every_steps,
                       next_ckpt=config.checkpoint_every_steps,
                       running={"pid": os.getpid(), "host": socket.gethostname(), **held})
    session = _Session(done_steps=int(status.get("timesteps") or 0) if ckpt is not None else 0)
    # SIGTERM and Ctrl-C both end the run cleanly (SIGINT not where the process inherited it
    # ignored, as a shell's '&' starts it), a second one changes nothing: see biped_bench.process.interrupt.
    signals = contextlib.ExitStack()
    signals.enter_context(interruptible())
    try:
        torch.set_num_threads(config.torch_threads)
        callbacks = _prepare(session, state, ckpt, blobs, board, on_update or (lambda *a: None))
        stopped_early = _learn(session, state, callbacks, fresh=ckpt is None)
        runs.write_progress(run, state.rows)
        policy = runs.save_final(run, session.model, config)
    except RunError:
        raise  # the folder cannot be trained as it is: nothing in it was changed
    except KeyboardInterrupt as exc:
        # timesteps: what the run holds (its checkpoint, where a resume starts), not the steps
        # reached after it, which a resume does again.
        _record_fault(exc, run, state.rows, "interrupted", timesteps=state.checkpoint_steps,
                      steps_reached=session.steps_now(), resume=resume_hint)
        raise
    except BaseException as exc:
        _record_fault(exc, run, state.rows, "failed", timesteps=state.checkpoint_steps,
                      steps_reached=session.steps_now(), error=f"{type(exc).__name__}: {exc}")
        raise
    finally:
        signals.close()
        session.close()
    return _finish(session, state, stopped_early, policy, held)


def _prepare(session: _Session, state: TrainState, ckpt: Path | None, blobs: dict[str, bytes] | None,
             board: Path | None, on_update: OnUpdate):
    """The envs, the model (built, or loaded from ``ckpt``), its logger and the callbacks."""
    config = state.config
    session.env, session.plan_env = _training_env(config)
    session.eval_envs = [make_env(b, config.env_kwargs()) for b in config.backends]  # nominal settings
    resolved = config.resolved()
    # Imported here, not inside the load below: SBX missing is no corrupt checkpoint.
    agents.algorithm_class(config.algo, config.impl, config.policy)
    cut = None
    if ckpt is not None:
        cut = _restore(session, state, ckpt, blobs)
    else:
        # No checkpoint yet: start over (rows written so far belong to no checkpoint).
        session.model = agents.build_model(config.algo, resolved, session.env, config.seed, config.total_steps)
        session.done_steps = 0
    if session.plan_env is not None:  # the episodes of the plan go on where the checkpoint left them
        session.plan_env.next_episode = state.episodes
    # Always a logger of our own: SB3 would make one in a new SB3-<date> temp folder.
    session.logger = make_logger(board, purge_step=session.done_steps + 1 if ckpt is not None else 0)
    session.model.set_logger(session.logger)
    if cut:
        log_row(session.logger, cut, EPISODE_TAGS)
        session.logger.dump(cut["timesteps"])
    callbacks = make_callbacks(state, session.eval_envs, on_update)
    callbacks.all.init_callback(session.model)
    return callbacks


def _restore(session: _Session, state: TrainState, ckpt: Path, blobs: dict[str, bytes]) -> dict[str, Any] | None:
    """Load the model, its replay buffer and the counters of checkpoint ``ckpt``, and the rows it
    holds; returns the row of the episode it cut, if new (see :func:`_record_cut_episode`)."""
    import io

    config = state.config
    try:
        saved = runs.read_checkpoint_state(ckpt)
        session.model = agents.load_model(config.algo, config.impl, blobs[runs.MODEL], config.policy, env=session.env)
        session.model.load_replay_buffer(io.BytesIO(blobs["replay_buffer.pkl"]))
    except Exception as exc:  # zip, pickle and torch errors all mean the same thing here
        raise RunError(f"{ckpt}: checkpoint is corrupt and cannot be loaded ({type(exc).__name__}: {exc})") from exc
    state.rows = runs.read_progress(state.run, until_steps=int(saved["timesteps"]))
    state.restore(saved)
    engine = session.plan_env.plan.episode(state.episodes)[0] if session.plan_env else config.backend
    cut = _record_cut_episode(state, saved, session.eval_envs[0].unwrapped.dt, engine)
    # Start a fresh episode (checkpoints sit at episode boundaries), seeded anew.
    session.model._last_obs = None
    session.model.set_random_seed(config.seed + 7919 * state.resumes)
    session.done_steps = int(saved["timesteps"])
    return cut


def _learn(session: _Session, state: TrainState, callbacks, fresh: bool) -> bool:
    """Train the steps left, then evaluate the final policy; whether the run stopped early
    (stop_on_success)."""
    model = session.model
    remaining = state.config.total_steps - session.done_steps
    runs.set_status(state.run, "running", timesteps=session.done_steps, **state.running)
    try:
        if remaining > 0:
            # log_interval=1: SB3 logs its rollout/ep_rew_mean at every episode, as we do ours.
            model.learn(remaining, callback=callbacks.all, reset_num_timesteps=fresh, progress_bar=False,
                        log_interval=1)
        evals = [r for r in state.rows if r["kind"] == "eval"]
        if not evals or evals[-1]["timesteps"] != model.num_timesteps:
            callbacks.evaluation.evaluate()  # always end on an evaluation of the final policy
    except Stop:
        return True
    return False


def _finish(session: _Session, state: TrainState, stopped_early: bool, policy: dict[str, Any],
            held: dict[str, Any]) -> dict[str, Any]:
    """The finished run's status (written into status.json): steps, clocks, first walks, policy."""
    rows = state.rows
    walk = runs.first_walk(rows)
    robust = runs.first_walk(rows, "robust")
    evals = [r for r in rows if r["kind"] == "eval"]
    final = {"timesteps": int(session.model.num_timesteps), "episodes": state.episodes,
             "wall_s": state.wall_s(), "stopped_on_success": stopped_early,
             "final_eval": evals[-1] if evals else None,
             "first_walk_timesteps": walk["timesteps"] if walk else None,
             "first_walk_wall_s": walk["wall_s"] if walk else None,
             "robust_walk_timesteps": robust["timesteps"] if robust else None,
             "robust_walk_wall_s": robust["wall_s"] if robust else None, "policy": policy, **held,
             "niceness": os.nice(0)}  # its clocks compare with another run's only at the same niceness
    if session.plan_env is not None:  # every episode's engine, from the plan (resumed runs included)
        final["episodes_by_backend"] = session.plan_env.plan.engine_counts(state.episodes)
    runs.set_status(state.run, "finished", **final)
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


def _record_cut_episode(state: TrainState, saved: dict[str, Any], dt: float, engine: str) -> dict[str, Any] | None:
    """The episode checkpoint ``saved`` cut, as a train row ending at the checkpoint (the
    resumed run starts a fresh one): its steps, return and distance so far, not fallen, not a
    success; ``engine`` is the one it ran in; ``dt``: the control step (s).
    Returns the row if it is new (None: no episode was cut, or an earlier resume recorded it)."""
    cut = saved.get("open_episode") or {}
    length = int(cut.get("length", 0))
    if length <= 0:
        return None  # the checkpoint fell between two episodes
    state.episodes += 1
    rows = state.rows
    if rows and rows[-1]["kind"] == "train" and rows[-1]["timesteps"] == saved["timesteps"]:
        return None  # an earlier resume from this checkpoint recorded it
    row = train_row(saved["timesteps"], state.episodes, float(saved["wall_s"]), cut["return"], length,
                    cut["distance_m"], dt, fell=False, walked=False, engine=engine)
    rows.append(row)
    return row

