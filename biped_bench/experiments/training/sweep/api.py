"""The sweep as Python: :class:`SweepSpec` in, :class:`SweepResult` out (:func:`run`); and
:func:`sweep`, the runner both executors share."""

from __future__ import annotations

import collections
import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from biped_bench.experiments.training.sweep.folder import (SWEEP_COLUMNS, SWEEP_LOCK, SweepRefusedError,  # noqa: F401
                                                           _earlier_rows, _merged, _not_reached, check_grid)
from biped_bench.experiments.training.sweep.grid import RunSpec, check_randomized, expand_grid, parse_names, parse_seeds
from biped_bench.experiments.training.sweep.live import _Summary
from biped_bench.experiments.training.sweep.local import _run_local, default_workers, run_one
from biped_bench.experiments.training.sweep.ray_tasks import _run_ray
from biped_bench.process.interrupt import stoppable
from biped_bench.store import runs
from biped_bench.store.paths import check_out_dir, command_line

EXECUTORS = ("local", "ray")


def sweep(specs: Sequence[RunSpec], out: Path, steps: int, overrides: Sequence[str] = (),
          train_args: Sequence[str] = (), workers: int | None = None, executor: str = "local",
          address: str | None = None, retries: int = 2, live: bool = True,
          tensorboard: Path | None = None) -> list[dict[str, Any]]:
    """Bring every grid point in ``specs`` to finished; writes ``out/sweep.csv``; returns its rows.

    ``steps``: environment steps per run; ``overrides``: ``key=value`` preset fields for every
    run; ``train_args``: further ``biped-bench train`` options for new runs; ``workers``: runs at
    a time (default: the cores here; with a Ray ``address``, the cluster's CPUs decide);
    ``live``: show the live summary on stderr when it is a terminal; ``tensorboard``: a folder
    for every run's TensorBoard events, one sub-folder per run. On Ctrl-C the runs are
    stopped at their next step (their folders stay resumable), sweep.csv is written with what
    is known, and KeyboardInterrupt is re-raised.

    sweep.csv keeps the rows of earlier sweeps into ``out`` (another seed list adds rows, never
    drops them); this sweep's rows replace those of the same runs. A grid whose folders hold
    other runs, or a ``out`` whose sweep.csv is unreadable, raises SweepRefusedError before
    anything is started or written.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}: valid executors are {', '.join(EXECUTORS)}")
    out = Path(out).resolve()  # workers (threads here, Ray tasks elsewhere) may not share our cwd
    check_grid(specs, out, steps, overrides)
    _earlier_rows(out)  # refused before the folder is made
    out.mkdir(parents=True, exist_ok=True)
    workers = workers or default_workers()
    call_args = {"steps": steps, "overrides": list(overrides), "train_args": list(train_args), "retries": retries,
                 # absolute: made relative to each run's results folder when its command is made
                 "tensorboard": Path(tensorboard).absolute() if tensorboard is not None else None}
    summary = _Summary(specs, out, steps, live)
    with stoppable(), runs.locked(out, command_line(), name=SWEEP_LOCK, doing="written by a sweep"):
        return _sweep_locked(specs, out, workers, executor, address, call_args, summary)


def _sweep_locked(specs: Sequence[RunSpec], out: Path, workers: int, executor: str, address: str | None,
                  call_args: dict[str, Any], summary: "_Summary") -> list[dict[str, Any]]:
    """This grid's rows (grid order); writes sweep.csv, earlier sweeps' rows kept."""
    check_grid(specs, out, call_args["steps"], call_args["overrides"])  # again, under the lock
    earlier = _earlier_rows(out)
    earlier_of = {r["name"]: r for r in earlier}
    rows: dict[str, dict[str, Any]] = {}  # filled as runs end, so an interruption keeps what is known
    try:
        with summary:
            if executor == "local":
                _run_local(specs, out, lambda spec, stop: run_one(spec, out, stop=stop, **call_args),
                           workers, summary, rows)
            else:
                _run_ray(specs, out, call_args, workers, address, summary, rows)
    finally:
        ordered = [rows.get(s.name) or _not_reached(s, out, earlier_of.get(s.name)) for s in specs]
        from biped_bench.store.io import write_csv

        write_csv(out / "sweep.csv", _merged(earlier, {r["name"]: r for r in ordered}, specs), SWEEP_COLUMNS)
    return ordered


def sweep_args(backends: str, algo: str, preset: str, seeds: str, steps: int, out: Path, *, eval_every: int,
               eval_episodes: int | None = None, workers: int | None = None, stop_on_success: bool = True,
               overrides: Sequence[str] = ()) -> list[str]:
    """The ``biped-bench sweep`` arguments for one algorithm and preset (for bench and transfer --train)."""
    args = ["sweep", "--backends", backends, "--algos", algo, "--presets", preset, "--seeds", seeds,
            "--steps", str(steps), "--out", str(out), "--eval-every", str(eval_every)]
    if eval_episodes is not None:
        args += ["--eval-episodes", str(eval_episodes)]
    if workers:
        args += ["--workers", str(workers)]
    if stop_on_success:
        args += ["--stop-on-success"]
    for item in overrides:
        args += ["--set", item]
    return args


@dataclass(frozen=True)
class SweepSpec:
    """A sweep as ``biped-bench sweep`` takes it: the grid's names as its options' texts
    (engines, algorithms and presets comma-separated, engines of one run joined by ``+``; seeds
    as ``0-4``, ``0,2,5`` or ``3``), and the options of every run."""

    out: Path  # the results folder: one run folder per grid point, and sweep.csv
    backends: str = "all"
    algos: str = "ddpg"
    presets: str = "paper"
    seeds: str = "0-4"
    steps: int = 200_000  # environment steps (50 Hz control steps) per run
    workers: int | None = None  # runs at a time (default: the cores here; a Ray cluster's CPUs with address)
    executor: str = "local"  # "local" (subprocesses here) or "ray" (one Ray task per run)
    address: str | None = None  # the Ray cluster to join (default: start a local one)
    retries: int = 2  # retries of a failed run, each a resume
    overrides: tuple[str, ...] = ()  # "key=value" preset fields for every run (train --set)
    eval_every: int = 10_000  # steps between evaluations
    eval_episodes: int = 5
    checkpoint_every: int = 20_000
    stop_on_success: bool = False
    success_rule: str = "eval"
    randomize: tuple[str, ...] = ()  # "NAME=LO:HI" (train --randomize)
    tensorboard: Path | None = None  # one TensorBoard sub-folder per run in it
    robot: str = "walker"  # every run's robot (train --robot)

    def train_args(self) -> list[str]:
        """The further ``biped-bench train`` options of every new run."""
        from biped_bench.env.randomize import parse_ranges

        randomized = [r.as_text() for r in parse_ranges(list(self.randomize))]
        return ["--eval-every", str(self.eval_every), "--eval-episodes", str(self.eval_episodes),
                "--checkpoint-every", str(self.checkpoint_every), *(["--stop-on-success"] if self.stop_on_success else []),
                *(["--success-rule", self.success_rule] if self.success_rule != "eval" else []),
                *[x for r in randomized for x in ("--randomize", r)],
                *(["--robot", self.robot] if self.robot != "walker" else [])]


@dataclass(frozen=True)
class SweepResult:
    """A sweep's end: this grid's sweep.csv rows (grid order), the files written, the counts."""

    out: Path
    rows: list[dict[str, Any]]
    files: list[Path]
    counts: dict[str, int]  # status -> runs (finished, skipped, failed, interrupted)
    wall_s: float  # this sweep's wall-clock (s)

    @property
    def failed(self) -> int:
        """How many runs failed (the command then exits 1)."""
        return self.counts.get("failed", 0)


def plan(spec: SweepSpec) -> list[RunSpec]:
    """Every input of ``spec`` checked, before anything is made or started; the grid's runs.

    ValueError with the message the command prints (an unknown engine, algorithm, preset or
    field; seeds that do not parse; an empty grid; a bad executor, ``--address`` or
    ``--out``); :class:`SweepRefusedError` for a folder of the grid that holds another run."""
    from biped_bench import agents
    from biped_bench.backends import parse_backends
    from biped_bench.env.randomize import parse_ranges, solver_of

    if spec.tensorboard is not None:
        agents.require_tensorboard()  # first: the checks below import SB3, which takes seconds
        check_out_dir(spec.tensorboard, "--tensorboard")
    backends, overrides = spec.backends, list(spec.overrides)
    engines = parse_backends(backends) if "+" not in backends else parse_names(backends)
    if spec.success_rule not in runs.SUCCESS_RULES:
        raise ValueError(f"unknown success rule {spec.success_rule!r}: valid are {', '.join(runs.SUCCESS_RULES)}")
    algo_list = list(agents.ALGORITHMS) if spec.algos.strip().lower() == "all" else parse_names(spec.algos)
    parsed = agents.parse_overrides(overrides)
    for algo, preset in itertools.product(algo_list, parse_names(spec.presets)):
        agents.resolve(algo, preset, parsed)
    specs = expand_grid(engines, algo_list, parse_names(spec.presets), parse_seeds(spec.seeds))
    check_randomized(engines, parse_ranges(list(spec.randomize)), solver_of(parsed.get("env")))
    _check_executor(spec, specs)
    check_out_dir(spec.out)
    check_grid(specs, Path(spec.out).resolve(), spec.steps, overrides)  # sweep() checks again, under the lock
    _earlier_rows(Path(spec.out).resolve())
    return specs


def _check_executor(spec: SweepSpec, specs: Sequence[RunSpec]) -> None:
    """ValueError for an empty grid, an unknown executor, an address without Ray or Ray missing."""
    if not specs:
        raise ValueError("the grid is empty: give at least one engine, algorithm, preset and seed")
    if spec.executor not in EXECUTORS:
        raise ValueError(f"unknown executor {spec.executor!r}: valid executors are {', '.join(EXECUTORS)}")
    if spec.address and spec.executor != "ray":
        raise ValueError("--address is for --executor ray")
    if spec.executor == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError("--executor ray needs Ray: pip install 'biped-bench[ray]'")


def run(spec: SweepSpec, grid: Sequence[RunSpec] | None = None, live: bool = True) -> SweepResult:
    """Bring every run of ``spec``'s grid to finished (see :func:`sweep`); the notebook's
    ``biped-bench sweep``. ``grid``: the runs :func:`plan` returned (planned here if None).
    Raises what :func:`plan` raises, :class:`~biped_bench.store.runs.RunLockedError` when
    another sweep writes the folder, KeyboardInterrupt on a stop signal (sweep.csv written);
    a failed run is a row, not an exception (see :attr:`SweepResult.failed`)."""
    specs = list(grid) if grid is not None else plan(spec)
    t0 = time.perf_counter()
    rows = sweep(specs, spec.out, spec.steps, list(spec.overrides), spec.train_args(), spec.workers, spec.executor,
                 spec.address, spec.retries, live=live, tensorboard=spec.tensorboard)
    counts = dict(collections.Counter(r["status"] for r in rows))
    return SweepResult(out=Path(spec.out), rows=rows, files=[Path(spec.out) / "sweep.csv"], counts=counts,
                       wall_s=time.perf_counter() - t0)
