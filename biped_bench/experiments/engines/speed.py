"""Simulation speed: each engine's raw loop against the env, measured in one run.

The raw loop is written directly against the engine (set 4 torques, run the substeps,
read 6 positions, 6 velocities and 2 foot contacts), with no env and no backend class.
The env loop is ``gym.make`` with all its wrappers. Both replay the same episodes: the
env runs first, recording where it reset and to which state, and the raw loop does the
same resets at the same steps, so both simulate the very same motion. This machine is
shared and noisy (the same loop varies by 15 % from one second to the next), so many short
rounds alternate between the two loops (in alternating order), each timed in CPU time, and
the overhead is the median over rounds of the ratio of the two times; the steps per second
are each loop's best round. The ratio is what to read.

Another robot (``robot="hopper"``, ``--robot walker2d``, a folder): the same measurement on
``gym.make("BipedBench-v0", robot=...)`` with the robot's own physics
(``PhysicsConfig.from_dict(robot.physics_for(engine))``: Hopper and Walker2d step 2 ms, 4 substeps,
125 Hz control) and its time limit; the episodes replay seeded uniform random actions (the
walker's open-loop gait is the walker's), and the raw loop is given the torques the env applies
(gear times action). A ``--dt`` keeps the robot's control period (the substeps change); speed.csv
gains a ``robot`` column (the walker's keeps its layout).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rich.table import Table

from biped_bench.backends.base import PhysicsConfig
from biped_bench.experiments.result import InputError, Result, prepare
from biped_bench.experiments.engines.torques import open_loop_torques
from biped_bench.model.robots import Robot, RobotError, load_robot
from biped_bench.process import placement

# Training's physics step (PhysicsConfig's default, 1 ms): a finished run's training speed is
# reported beside the env measured at it.
TRAINED_DT_S = PhysicsConfig().dt_s
SPEED_COLUMNS = ("engine", "dt_s", "raw_steps_per_s", "env_steps_per_s", "env_overhead_pct",
                 "train_steps_per_s", "n_steps", "rounds")
ROBOT_SPEED_COLUMNS = ("robot", *SPEED_COLUMNS)


def pin_to_one_core() -> int | None:
    """Run on one CPU core, the idlest (the figures are per core), until this process ends (for a
    benchmark script; in a library call use :func:`biped_bench.process.placement.one_cpu`, which
    gives the CPUs back); returns it, or None if not possible."""
    try:
        core, _lock = placement.choose_cpu()  # its lock, if any, is held until this process ends
        os.sched_setaffinity(0, {core})
        return core
    except (AttributeError, OSError):
        return None


@dataclass
class SpeedResult:
    engine: str
    dt_s: float
    raw_steps_per_s: float
    env_steps_per_s: float
    n_steps: int
    rounds: int
    time_ratio: float  # median over rounds of env time / raw time

    @property
    def env_overhead_pct(self) -> float:
        """How much longer an env step takes than a raw step (%), median over rounds."""
        return 100.0 * (self.time_ratio - 1.0)

    def as_row(self) -> dict:
        return {"engine": self.engine, "dt_s": self.dt_s, "raw_steps_per_s": self.raw_steps_per_s,
                "env_steps_per_s": self.env_steps_per_s, "env_overhead_pct": self.env_overhead_pct,
                "n_steps": self.n_steps, "rounds": self.rounds}


def _record_episodes(env: gym.Env, gait: np.ndarray, seed: int) -> tuple[np.ndarray, dict[int, tuple]]:
    """The env's episodes, recorded once: each step's action (the gait from its start in every
    episode) and, per step at which the env reset, the state it reset to."""
    resets: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    actions = np.empty_like(gait)
    env.reset(seed=seed)
    resets[0] = env.unwrapped.joint_state
    t_episode = 0
    for k in range(len(gait)):
        actions[k] = gait[t_episode]
        _, _, term, trunc, _ = env.step(actions[k])
        t_episode += 1
        if term or trunc:
            env.reset()
            resets[k + 1] = env.unwrapped.joint_state
            t_episode = 0
    return actions, resets


def robot_physics(robot: Robot, engine: str, dt_s: float | None = None) -> PhysicsConfig:
    """The robot's physics in ``engine``; with ``dt_s`` (s) that physics step at the robot's own
    control period (ValueError if ``dt_s`` does not divide it)."""
    physics = PhysicsConfig.from_dict(robot.physics_for(engine))
    if dt_s is None or dt_s == physics.dt_s:
        return physics
    n = physics.control_dt_s / dt_s
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ValueError(f"{robot.name}'s control step of {physics.control_dt_s} s is {n:g} physics steps of "
                         f"{dt_s} s: it must be a whole number")
    return PhysicsConfig.from_dict(robot.physics_for(engine, {"dt_s": dt_s, "substeps": int(round(n))}))


def _episode_env(engine: str, dt_s: float | None, robot: Robot | None, n_steps: int,
                 seed: int) -> tuple[gym.Env, np.ndarray, Callable[[np.ndarray], np.ndarray]]:
    """(the env, the actions its episodes start from, action -> the raw loop's torques (N m)).
    The walker: its open-loop gait at a 50 Hz control rate, the action passed as it is (as before);
    another robot: seeded uniform random actions, gear times action."""
    if robot is None or robot.is_walker:
        env = gym.make("BipedBench-v0", backend=engine, physics=PhysicsConfig.for_control_rate(50.0, dt_s))
        # Each episode replays the gait-like torques from their start (about 1 s before a fall),
        # a mix of stepping, contacts and resets like early training.
        return env, open_loop_torques(n_steps, seed).astype(np.float32), lambda a: a.astype(np.float64)
    env = gym.make("BipedBench-v0", backend=engine, robot=robot, physics=robot_physics(robot, engine, dt_s),
                   max_episode_steps=robot.max_episode_steps)
    actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (n_steps, env.action_space.shape[0]))
    gear = np.asarray(env.unwrapped.task.torques([1.0] * env.action_space.shape[0]), np.float64)
    return env, actions.astype(np.float32), lambda a: a.astype(np.float64) * gear


def env_timer(env: gym.Env, actions: np.ndarray, seed: int) -> Callable[[], float]:
    """A function that runs ``actions`` through ``env`` from a reset with ``seed`` (resetting
    where an episode ends) and returns the CPU time it took (s)."""
    def run() -> float:
        t0 = time.process_time()
        env.reset(seed=seed)
        step, reset = env.step, env.reset
        for a in actions:
            _, _, term, trunc, _ = step(a)
            if term or trunc:
                reset()
        return time.process_time() - t0
    return run


def measure_env_vs_raw(engine: str, n_steps: int = 500, rounds: int = 31, dt_s: float | None = 0.001,
                       seed: int = 0, robot: Robot | None = None) -> SpeedResult:
    """Control steps per second of the env and of the raw engine loop, same episodes; ``robot``
    (None: the walker) at its own physics, ``dt_s`` (None: the robot's) over it."""
    env, gait, to_torque = _episode_env(engine, dt_s, robot, n_steps, seed)
    backend = env.unwrapped.backend

    actions, resets = _record_episodes(env, gait, seed)
    actions64 = to_torque(actions)
    raw_step = backend.raw_loop()

    run_env = env_timer(env, actions, seed)

    def run_raw() -> float:
        t0 = time.process_time()
        set_state = backend.set_state
        for k in range(n_steps):
            if k in resets:
                set_state(*resets[k])
            raw_step(actions64[k])
        return time.process_time() - t0

    env_times, raw_times = [], []
    run_env(), run_raw()  # warm-up
    for k in range(rounds):
        if k % 2:
            raw_times.append(run_raw())
            env_times.append(run_env())
        else:
            env_times.append(run_env())
            raw_times.append(run_raw())
    env.close()
    ratio = float(np.median(np.array(env_times) / np.array(raw_times)))
    return SpeedResult(engine, env.unwrapped.physics.dt_s, n_steps / min(raw_times), n_steps / min(env_times),
                       n_steps, rounds, ratio)


def measure_training(engine: str, n_steps: int = 1000, algo: str = "ddpg", preset: str = "paper",
                     warmup_steps: int = 300, seed: int = 0, overrides: dict | None = None,
                     robot: Robot | None = None) -> float:
    """Training steps per second (env steps with one gradient step each) with a preset's
    network and batch (``overrides`` applied), after ``warmup_steps`` of learning (so every
    timed step trains); ``robot`` (None: the walker) with its own physics and task."""
    from biped_bench import agents

    config = agents.resolve(algo, preset, overrides or {})
    if robot is None or robot.is_walker:
        env = gym.make("BipedBench-v0", backend=engine, reward=config.get("reward", "original"))
    else:  # the walker's reward options are the walker's: the robot's task has its own
        env = gym.make("BipedBench-v0", backend=engine, robot=robot, max_episode_steps=robot.max_episode_steps)
    rate, _ = timed_training(env, algo, preset, overrides, n_steps, warmup_steps, seed)
    env.close()
    return rate


def timed_training(env: gym.Env, algo: str, preset: str, overrides: dict | None, n_steps: int,
                   warmup_steps: int, seed: int = 0) -> tuple[float, Any]:
    """(training steps per second on one torch thread, the model) for ``algo``/``preset`` learning
    in ``env``: ``warmup_steps`` first, half of them before learning starts, then ``n_steps``
    timed, each with its gradient step."""
    import torch

    from biped_bench import agents

    torch.set_num_threads(1)
    config = agents.resolve(algo, preset, {**(overrides or {}), "learning_starts": warmup_steps // 2})
    model = agents.build_model(algo, config, env, seed, warmup_steps + n_steps)
    model.learn(warmup_steps)
    t0 = time.perf_counter()
    model.learn(n_steps, reset_num_timesteps=False)
    return n_steps / (time.perf_counter() - t0), model


def training_rate_of_run(run) -> float:
    """Mean training steps per second of a finished run (wall clock, evaluations included)."""
    from biped_bench.store.runs import read_status

    status = read_status(run)
    try:
        rate = float(status["timesteps"]) / float(status["wall_s"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        raise ValueError(f"{run}: status.json has no training time (state {status['state']})") from None
    return rate


HATCHES = ("", "//", "..")


def plot_speed(rows: list[dict], out_png):
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style, engine_color
    from biped_bench.store.io import save_figure

    apply_style()
    fig = matplotlib.figure.Figure(figsize=(10, 4.8))
    ax = fig.subplots()
    kinds = [("raw_steps_per_s", "raw engine loop", 1.0), ("env_steps_per_s", "env (gym.make)", 0.7),
             ("train_steps_per_s", "training (DDPG)", 0.4)]
    labels = [f"{r['engine']}\n(dt {r['dt_s'] * 1000:g} ms)" for r in rows]
    width = 0.26
    for k, (key, name, alpha) in enumerate(kinds):
        for i, r in enumerate(rows):
            value = r.get(key)
            if value in (None, ""):
                continue
            bar = ax.bar(i + (k - 1) * width, value, width, color=engine_color(r["engine"]), alpha=alpha,
                         edgecolor="black", linewidth=0.6, hatch=HATCHES[k])
            ax.bar_label(bar, [f"{value:,.0f}"], fontsize=8, padding=2)
    ax.set_yscale("log")
    ax.set_xticks(range(len(rows)), labels)
    ax.set_ylabel("control steps per second (one core, log scale)")
    ax.set_title("Simulation and training speed per engine, measured in one run")
    from matplotlib.patches import Patch

    # Bars take their engine's colour; the legend tells the three kinds apart by hatching.
    ax.legend(handles=[Patch(facecolor="white", edgecolor="black", hatch=HATCHES[k], label=name)
                       for k, (_, name, _) in enumerate(kinds)], loc="upper right")
    fig.tight_layout()
    return save_figure(fig, out_png)


# --- the experiment ---------------------------------------------------------------------------


def parse_dts(text: str) -> list[float]:
    """--dt's physics steps (s), comma-separated; ValueError for one that is not a number."""
    return [float(v) for v in text.split(",")]


def run_rates(runs: list[Path]) -> dict[str, list[float]]:
    """Training steps per second of finished runs (those under ``runs``), per engine."""
    from biped_bench.store.runs import find_runs, read_config

    rates: dict[str, list[float]] = {}
    for run in (find_runs(runs) if runs else []):
        rates.setdefault(read_config(run).backend, []).append(training_rate_of_run(run))
    return rates


def measure_row(engine: str, dt_s: float | None, first_dt: bool, steps: int, rounds: int, train_steps: int,
                preset: str, rates: dict[str, list[float]], say: Callable[[str], None],
                robot: Robot | None = None) -> dict:
    """One speed.csv row: the env against the raw loop at ``dt_s`` (None: the robot's own); training
    speed from finished runs (at 1 ms only, the step they trained at), else from a short training
    (at the first dt). ``robot`` (None: the walker) adds a ``robot`` column."""
    name = "" if robot is None or robot.is_walker else f"{robot.name}, "
    say(f"{name}{engine}, dt {dt_s if dt_s is not None else 'default'} s: env vs raw loop")
    try:
        row = measure_env_vs_raw(engine, steps, rounds, dt_s, robot=robot).as_row()
    except ValueError as exc:  # a dt the env refuses (outside PhysicsConfig's range), physics gymnasium refuses
        raise InputError(f"{name}{engine}: {exc}") from exc
    if engine in rates:
        row["train_steps_per_s"] = float(np.mean(rates[engine])) if row["dt_s"] == TRAINED_DT_S else ""
    elif train_steps and first_dt:
        say(f"{name}{engine}: {train_steps} steps of DDPG training")
        row["train_steps_per_s"] = measure_training(engine, train_steps, preset=preset, robot=robot)
    return row if not name else {"robot": robot.name, **row}


def _inputs(dt: str | None, runs: list[Path], robot: "str | Robot") -> tuple[list, dict, Robot]:
    """(the dts, the finished runs' rates, the robot), :class:`InputError` for a bad one. ``dt``
    None: 1 ms for the walker, the robot's own step for another."""
    try:
        the_robot = load_robot(robot)
        dts = parse_dts(dt) if dt is not None else ([0.001] if the_robot.is_walker else [None])
        rates = run_rates(list(runs))
    except (RobotError, ValueError) as exc:
        raise InputError(str(exc)) from exc
    return dts, rates, the_robot


def run(engines: list[str], out: Path, steps: int = 500, rounds: int = 21, dt: str | None = "0.001",
        train_steps: int = 500, preset: str = "paper", runs: list[Path] = (), overwrite: bool = False,
        command: str = "biped-bench speed", progress: Callable[[str], None] = lambda what: None,
        robot: "str | Robot" = "walker") -> Result:
    """``biped-bench speed`` in ``out``: speed.csv and speed.png, then the manifest, measured pinned
    to one core. ``dt`` (comma-separated seconds; None: 1 ms for the walker, the robot's own step
    for another), ``robot``, ``runs`` and ``out`` are checked first (:class:`InputError`); so is
    each dt as its measurement starts (the env refuses it).

    Result: rows are speed.csv's; summary has ``cpu_core`` (None where it could not be pinned) and
    ``robot`` (its name).
    """
    from biped_bench.store.io import finish_out_dir, write_csv

    dts, rates, the_robot = _inputs(dt, list(runs), robot)
    prepare(out, overwrite)
    other = None if the_robot.is_walker else the_robot
    # One core for the measuring, given back after: a bench or a notebook that calls this is not left pinned.
    with placement.one_cpu() as core:
        rows = [measure_row(engine, dt_s, dt_s == dts[0], steps, rounds, train_steps, preset, rates, progress, other)
                for engine in engines for dt_s in dts]
    columns = SPEED_COLUMNS if other is None else ROBOT_SPEED_COLUMNS
    files = [write_csv(out / "speed.csv", rows, columns), plot_speed(rows, out / "speed.png")]
    extra = {"cpu_core": core} if other is None else {"cpu_core": core, "robot": the_robot.record()}
    finish_out_dir(out, command, files, extra)
    return Result(rows, files, {"cpu_core": core, "robot": the_robot.name})


def table(result: Result) -> Table:
    """Control steps per second per engine and dt: raw loop, env, the env's overhead, training."""
    robot = result.summary.get("robot", "walker")
    table = Table(title=f"Control steps per second on one core (core {result.summary['cpu_core']})"
                        + (f", {robot}" if robot != "walker" else ""))
    for col in ("engine", "dt (ms)", "raw loop", "env", "env overhead", "training"):
        table.add_column(col, justify="right")
    for r in result.rows:
        train = r.get("train_steps_per_s", "")
        table.add_row(r["engine"], f"{r['dt_s'] * 1000:g}", f"{r['raw_steps_per_s']:,.0f}", f"{r['env_steps_per_s']:,.0f}",
                      f"{r['env_overhead_pct']:+.1f} %", f"{train:,.0f}" if train != "" else "")
    return table
