"""``biped-bench bench``: the whole pipeline in one command.

Trains every engine x seed through the sweep runner, then runs curves, speed, transfer, gait
and report into one results folder, each through its experiment's Python API in this process
(no CLI in a subprocess). Each step stands for a ``biped-bench`` command of its own, which its
sub-folder's manifest records as the command that reproduces it, and a bench that was interrupted picks up where it stopped
(the sweep resumes unfinished runs; finished steps are kept and skipped).

Another robot (``--robot hopper``, ``walker2d``, a folder): its plans train TD3 with rl-baselines3-zoo's
hyperparameters (td3/zoo; --quick: td3/zoo-sprint, the same updates done 8 at a time) without
stopping on success (for such a robot success is staying healthy to the time limit, which a
policy that only stands reaches: a run trains its whole budget, as rl-zoo3's do); speed measures
the robot's env; transfer evaluates on drake and gymnasium (Gymnasium's own env, for a robot with
a reference_env) too, where installed; the gait step, the walker's analysis, is skipped, as
bench.json records.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import shlex
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

from biped_bench.store import runs
from biped_bench.process.interrupt import interruptible
from biped_bench.store.io import MANIFEST, write_json
from biped_bench.store.paths import command_line
from biped_bench.store.io import utc_timestamp


@dataclass(frozen=True)
class BenchPlan:
    """What a bench trains and measures."""

    name: str
    algo: str
    preset: str
    seeds: str
    steps: int
    overrides: tuple[str, ...] = ()
    eval_every: int = 5000
    eval_episodes: int = 3
    transfer_episodes: int = 5
    stop_on_success: bool = True
    speed_args: tuple[str, ...] = ("--steps", "300", "--rounds", "11", "--train-steps", "0")
    backends: str = "all"
    extra: dict = field(default_factory=dict)
    robot: str = "walker"  # the robot's name or folder (train --robot)
    # Engines transfer evaluates on besides ``backends``, where installed and able to run the robot.
    transfer_extra: tuple[str, ...] = ()

    @property
    def is_walker(self) -> bool:
        return self.robot == "walker"


PLANS = {
    # Under 10 minutes on this 2-core machine: three seeds per engine (enough for a band), the
    # preset that walks soonest (TD3, velocity-shaped reward, small networks, on SBX), each run
    # stopped once it walks.
    "quick": BenchPlan("quick", algo="td3", preset="sprint-small", seeds="0-2", steps=50_000, eval_every=2500),
    # The reference benchmark: the paper's DDPG, 10 seeds per engine, on JAX (ddpg/paper-jax: the
    # paper's networks, batch norm and critic L2; it learns as SB3's ddpg/paper does, over 10 and
    # 5 seeds, at 2.5-4 times the speed). `--preset paper --seeds 0-4` is the SB3 benchmark that
    # results/reference holds.
    "full": BenchPlan("full", algo="ddpg", preset="paper-jax", seeds="0-9", steps=250_000, eval_every=5000, eval_episodes=5,
                      transfer_episodes=10, speed_args=("--steps", "500", "--rounds", "31", "--train-steps", "0")),
}


# Another robot's plans (Hopper, Walker2d: Gymnasium's v5 tasks at 125 Hz control): rl-zoo3's TD3.
ROBOT_PLANS = {
    # Two seeds per engine, 30,000 steps each (10,000 of them random, as td3/zoo starts): a first
    # look at the learning, in about the walker's quick bench's time.
    "quick": BenchPlan("quick", algo="td3", preset="zoo-sprint", seeds="0-1", steps=30_000, eval_every=2500,
                       eval_episodes=5, stop_on_success=False, transfer_extra=("drake", "gymnasium")),
    # rl-zoo3's budget (1e6 steps; its benchmark: Hopper 3,606, Walker2d 4,718) over 5 seeds,
    # evaluated every 10,000 steps on 10 episodes as rl-zoo3 evaluates.
    "full": BenchPlan("full", algo="td3", preset="zoo", seeds="0-4", steps=1_000_000, eval_every=10_000,
                      eval_episodes=10, transfer_episodes=10, stop_on_success=False,
                      speed_args=("--steps", "500", "--rounds", "31", "--train-steps", "0"),
                      transfer_extra=("drake", "gymnasium")),
}
# Steps a robot's bench leaves out, and why (bench.json records them).
ROBOT_SKIPS = {"gait": "the gait analysis is the walker's (hip phase, knee-to-hip ratio, strides of its two feet)"}


def skipped_steps(plan: BenchPlan) -> dict[str, str]:
    """The steps ``plan`` leaves out -> why (none for the walker)."""
    if plan.is_walker:
        return {}
    import inspect

    from biped_bench.experiments.engines import speed

    # A speed without robot= measures the walker only: no number of this robot's to show.
    lacking = {} if "robot" in inspect.signature(speed.run).parameters else {
        "speed": "this biped-bench's speed measures the walker only"}
    return {**lacking, **ROBOT_SKIPS}


def plan_of(quick: bool = True, backends: str | None = None, seeds: str | None = None, steps: int | None = None,
            preset: str | None = None, overrides: Sequence[str] = (), robot: str = "walker") -> BenchPlan:
    """The quick (or full) plan of ``robot`` (the walker's, or :data:`ROBOT_PLANS` for another)
    with the given fields changed (None: the plan's own), checked: ValueError for an unknown
    robot or preset, a bad or out-of-bounds ``--set`` value or bad seeds, before bench.json or
    any run is written."""
    if robot == "walker":
        plan = PLANS["quick" if quick else "full"]
    else:
        from biped_bench.model.robots import load_robot

        # A name as the user typed it (a folder too: the sweep's runs record it so); RobotError is a ValueError.
        plan = dataclasses.replace(ROBOT_PLANS["quick" if quick else "full"],
                                   robot="walker" if load_robot(robot).is_walker else robot)
    changes: dict = {k: v for k, v in (("backends", backends), ("seeds", seeds), ("steps", steps), ("preset", preset))
                     if v is not None}
    if overrides:
        changes["overrides"] = (*plan.overrides, *overrides)
    plan = dataclasses.replace(plan, **changes)
    if preset or overrides:
        from biped_bench import agents

        # With --set, checked in full (the constructor's signature: SB3 or SBX is imported), so that
        # a bad or out-of-bounds value is refused before bench.json or any run is written.
        agents.resolve(plan.algo, plan.preset, agents.parse_overrides(list(plan.overrides)), check=bool(overrides))
    if seeds:
        from biped_bench.experiments.training.sweep import parse_seeds

        parse_seeds(seeds)
    return plan


def finished_lines(plan: BenchPlan, result: dict, out: Path) -> list[str]:
    """A finished bench's lines: its wall-clock over every session, this session's steps (s),
    and where the report is."""
    sessions = f" ({result['sessions']} sessions)" if result["sessions"] > 1 else ""
    return [f"bench {plan.name} finished: {result['total_s'] / 60:.1f} min of wall-clock in all{sessions}; "
            "this session: " + ", ".join(f"{k} {v:.0f} s" for k, v in result["timings_s"].items()),
            f"report: {Path(out) / 'report.md'} and {Path(out) / 'report.html'}"]


def steps_of(plan: BenchPlan, out: Path, workers: int | None) -> list[tuple[str, list[str]]]:
    """The bench as a list of (step name, biped-bench arguments)."""
    from biped_bench.experiments.training.sweep import sweep_args

    runs_dir = out / "runs"
    robot = [] if plan.is_walker else ["--robot", plan.robot]
    sweep = sweep_args(plan.backends, plan.algo, plan.preset, plan.seeds, plan.steps, runs_dir,
                       eval_every=plan.eval_every, eval_episodes=plan.eval_episodes, workers=workers,
                       stop_on_success=plan.stop_on_success, overrides=plan.overrides) + robot
    steps = [
        ("sweep", sweep),
        ("curves", ["curves", str(runs_dir), "--out", str(out / "curves")]),
        ("speed", ["speed", "--backends", plan.backends, *robot, "--run", str(runs_dir), *plan.speed_args,
                   "--out", str(out / "speed")]),
        ("transfer", ["transfer", str(runs_dir), "--backends", ",".join(transfer_engines(plan)), "--episodes",
                      str(plan.transfer_episodes), "--out", str(out / "transfer")]),
        ("gait", ["gait", *[str(p) for p in sorted(runs_dir.glob("*-s0")) or [runs_dir]], "--out", str(out / "gait")]),
        ("report", ["report", str(out), "--out", str(out)]),
    ]
    return [(name, args) for name, args in steps if name not in skipped_steps(plan)]


def transfer_engines(plan: BenchPlan) -> list[str]:
    """The engines transfer evaluates on: the plan's, then each of ``plan.transfer_extra`` that is
    installed and can run the robot (gymnasium: only a robot with a reference_env)."""
    from biped_bench.backends import engine_version, parse_backends, registry

    engines = parse_backends(plan.backends)
    for name in plan.transfer_extra:
        if name in engines or name not in registry() or engine_version(name) is None:
            continue
        if name == "gymnasium":
            from biped_bench.model.robots import load_robot

            if load_robot(plan.robot).reference_env is None:
                continue
        engines.append(name)
    return engines


BENCH_JSON = "bench.json"
BENCH_LOCK = ".bench.lock"


def sessions_of(data: dict) -> list[dict]:
    """The sessions of a bench.json's contents. One written before sessions were recorded (it had
    only its last session's ``timings_s`` and ``total_s``) is that one session."""
    sessions = data.get("sessions")
    if sessions is None and "total_s" in data:
        return [{"started_utc": "?", "wall_s": float(data["total_s"]), "timings_s": data.get("timings_s", {}),
                 "ended": "finished"}]
    return [s for s in sessions if isinstance(s, dict)] if isinstance(sessions, list) else []


def total_s(sessions: list[dict]) -> float:
    """A bench's wall-clock: the sum of its sessions' (seconds)."""
    return sum(float(s.get("wall_s") or 0.0) for s in sessions)


def read_sessions(out: Path) -> list[dict]:
    """The sessions recorded in ``out``'s bench.json so far (none where it is missing or broken:
    it is rewritten whole at the next step). Call it holding the bench's lock: a session that
    still says ``running`` then ended without a word (killed, or its machine lost), and is
    returned as ``killed``, with the wall-clock of its last heartbeat."""
    try:
        sessions = sessions_of(json.loads((Path(out) / BENCH_JSON).read_text()))
    except (OSError, ValueError, AttributeError, TypeError):
        return []
    return [{**s, "ended": "killed"} if s.get("ended") == "running" else s for s in sessions]


HEARTBEAT_S = 60.0  # how often bench.json's wall-clock is brought up to date during a step


@contextlib.contextmanager
def beating(heartbeat: Callable[[], None], every_s: float = HEARTBEAT_S) -> Iterator[None]:
    """Call ``heartbeat`` every ``every_s`` seconds, from a thread, while the block runs (a step:
    a killed bench then keeps its time up to the last call)."""
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(every_s):
            heartbeat()

    thread = threading.Thread(target=beat, name="bench-heartbeat", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def _sweep_step(plan: BenchPlan, out: Path, workers: int | None, heartbeat: Callable[[], None] = lambda: None,
                every_s: float = HEARTBEAT_S) -> int:
    """The bench's training, in this process (no CLI): :func:`~biped_bench.experiments.training.sweep.run`
    of the plan's grid into ``out/runs``, its table printed as ``biped-bench sweep`` prints it,
    ``heartbeat`` called every ``every_s`` seconds meanwhile. Returns the sweep command's exit
    status: 0, 1 (a run failed) or 2 (the grid refused: bad input, another run in a folder,
    another sweep writing it). Ctrl-C and SIGTERM stop the sweep's runs (resumable), then go on
    up as KeyboardInterrupt."""
    from rich.markup import escape

    from biped_bench.experiments.training import sweep as sw
    from biped_bench.process.console import make_console

    err = make_console(stderr=True)
    spec = sw.SweepSpec(out=Path(out) / "runs", backends=plan.backends, algos=plan.algo, presets=plan.preset,
                        seeds=plan.seeds, steps=plan.steps, workers=workers, overrides=tuple(plan.overrides),
                        eval_every=plan.eval_every, eval_episodes=plan.eval_episodes,
                        stop_on_success=plan.stop_on_success, robot=plan.robot)
    err.print(f"sweep: {plan.steps:,} steps per run into {spec.out} "
              f"({'local, ' + str(workers) + ' workers' if workers else 'local'})", highlight=False)
    try:
        with beating(heartbeat, every_s):
            result = sw.run(spec)
    except ValueError as exc:  # a refused grid (SweepRefusedError), another sweep's lock (RunLockedError)
        err.print(f"[bold red]error:[/] {escape(str(exc))}; nothing was started or written", highlight=False)
        return 2
    make_console().print(sw.results_table(result.rows, f"sweep: {len(result.rows)} runs in {result.wall_s:.0f} s: "
                                          + ", ".join(f"{n} {s}" for s, n in result.counts.items())))
    if result.failed:
        err.print(f"[bold red]{result.failed} run(s) failed[/]; see the error column of {spec.out}/sweep.csv")
    return 1 if result.failed else 0


def _step_call(name: str, plan: BenchPlan, out: Path, command: str,
               workers: int | None = None) -> Callable[[], list[Path]]:
    """Step ``name`` of the bench (not its training) as its experiment's Python API, its manifest
    recording ``command`` (the biped-bench command that remakes it); the call returns the files
    it wrote."""
    from biped_bench.backends import parse_backends

    out, runs_dir = Path(out), Path(out) / "runs"
    engines = parse_backends(plan.backends)
    if name == "curves":
        from biped_bench.experiments.comparison import curves

        # Its manifest's command is curves' own (every option spelled out), as the command's is.
        return lambda: curves.run([runs_dir], out / "curves").files
    if name == "speed":
        from biped_bench.experiments.engines import speed

        opts = dict(zip(plan.speed_args[::2], plan.speed_args[1::2]))
        # Another robot at its own physics step (dt None), the walker at 1 ms as it trained.
        robot = {} if plan.is_walker else {"robot": plan.robot, "dt": None}
        return lambda: speed.run(engines, out / "speed", int(opts["--steps"]), int(opts["--rounds"]),
                                 train_steps=int(opts["--train-steps"]), runs=[runs_dir], command=command,
                                 **robot).files
    if name in ("transfer", "gait"):
        return _comparison_call(name, plan, out, transfer_engines(plan), command, workers)
    from biped_bench.experiments.publishing import report

    return lambda: report.run(out, out).files


def _comparison_call(name: str, plan: BenchPlan, out: Path, engines: list[str], command: str,
                     workers: int | None = None) -> Callable[[], list[Path]]:
    """The transfer or gait step: its folder prepared as the command prepares it, then the run."""
    from biped_bench.experiments.comparison import gait, transfer
    from biped_bench.experiments.comparison.common import prepare

    runs_dir, target = Path(out) / "runs", Path(out) / name

    def transfer_step() -> list[Path]:
        prepare(target, False)
        # The bench's workers (one: evaluations in this process, no pool forked from it).
        return transfer.run([runs_dir], engines, plan.transfer_episodes, 0, out=target, changes={},
                            command=command, workers=workers).files

    def gait_step() -> list[Path]:
        configs = gait.runs_of(sorted(runs_dir.glob("*-s0")) or [runs_dir])
        prepare(target, False)
        return gait.run(list(configs), None, 0, out=target, changes={}, command=command).files

    return transfer_step if name == "transfer" else gait_step


def _call_step(name: str, plan: BenchPlan, out: Path, command: str, heartbeat: Callable[[], None] = lambda: None,
               every_s: float = HEARTBEAT_S, workers: int | None = None) -> int:
    """Run step ``name`` in this process (:func:`_step_call`), ``heartbeat`` every ``every_s``
    seconds meanwhile; returns the exit status its command would give: 0, 2 (bad input, said
    as ``error: ...``) or 1 (it failed)."""
    from rich.markup import escape

    from biped_bench.process.console import make_console

    err = make_console(stderr=True)
    try:
        with beating(heartbeat, every_s):
            files = _step_call(name, plan, out, command, workers)()
    except ValueError as exc:  # InputError, a folder or runs it cannot take
        err.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False)
        return 2
    except Exception as exc:  # noqa: BLE001  a step that failed: the bench says which
        err.print(f"[bold red]error:[/] {name} failed: {escape(f'{type(exc).__name__}: {exc}')}", highlight=False)
        return 1
    make_console().print(f"wrote {', '.join(str(f) for f in files)}", highlight=False)
    return 0


def bench(plan: BenchPlan, out: Path, workers: int | None = None, echo=print) -> dict:
    """Run every step of ``plan`` into ``out``; returns this session's timings and the total wall-clock
    over every session of the bench (seconds). Raises RuntimeError naming the step that failed (the
    folder keeps every finished step) and KeyboardInterrupt on Ctrl-C or SIGTERM, after the step
    running then has stopped.

    bench.json records each session (each time the command ran on this folder): when it started,
    its wall-clock, each step's seconds and how it ended. It is rewritten after every step and
    every minute within one, so an interrupted or killed bench's time counts in the total, which
    is what a bench resumed over days took."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with runs.locked(out, command_line(), name=BENCH_LOCK, doing="written by a bench"), interruptible():
        earlier = read_sessions(out)
        session = {"started_utc": utc_timestamp(), "wall_s": 0.0,
                   "timings_s": {}, "ended": "running", "command": command_line()}
        t_start = time.perf_counter()

        def record(ended: str) -> float:
            session.update(wall_s=time.perf_counter() - t_start, ended=ended)
            total = total_s([*earlier, session])
            robot = {} if plan.is_walker else {"robot": plan.robot, "skipped": skipped_steps(plan)}
            write_json(out / BENCH_JSON, {"plan": plan.name, **robot, "algo": plan.algo, "preset": plan.preset,
                                          "seeds": plan.seeds, "steps": plan.steps, "total_s": total,
                                          "sessions": [*earlier, session]})
            return total

        record("running")
        for name, why in skipped_steps(plan).items():
            echo(f"[{name}] skipped for {plan.robot}: {why}")
        try:
            for name, args in steps_of(plan, out, workers):
                if name == "gait":  # the runs exist only now
                    args = dict(steps_of(plan, out, workers))["gait"]
                target = out / name if name not in ("sweep", "report") else None
                if target is not None and (target / MANIFEST).exists():
                    echo(f"[{name}] already finished in {target}: kept")
                    continue
                command = ["biped-bench", *args]
                echo(f"[{name}] {shlex.join(command)}")
                t0 = time.perf_counter()
                try:
                    rc = (_sweep_step(plan, out, workers, lambda: record("running")) if name == "sweep" else
                          _call_step(name, plan, out, command_line(args), lambda: record("running"), workers=workers))
                finally:  # an interrupted step counts for the time it ran
                    session["timings_s"][name] = time.perf_counter() - t0
                if rc != 0:
                    raise RuntimeError(f"bench step {name!r} failed with exit code {rc}: {shlex.join(command)}")
                record("running")
        except KeyboardInterrupt:
            record("interrupted")
            raise
        except BaseException:
            record("failed")
            raise
        total = record("finished")
    return {"timings_s": session["timings_s"], "total_s": total, "sessions": len(earlier) + 1}
