"""``biped-bench sweep``: the command, a thin parser of :class:`~.api.SweepSpec` that prints
:func:`results_table`."""

from __future__ import annotations

import os
import signal
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn, Optional

import typer

from biped_bench.agents import BOUNDS_HELP
from biped_bench.experiments.training.sweep.api import SweepResult, SweepSpec, plan, run
from biped_bench.experiments.training.sweep.folder import LOG_NAME, SweepRefusedError, _plural
from biped_bench.experiments.training.sweep.grid import MAX_RUNS, MAX_SEEDS
from biped_bench.experiments.training.sweep.local import EXIT_BAD_INPUT, _signal_again_failpoint, default_workers
from biped_bench.process.interrupt import catch_stop_signals
from biped_bench.store import runs
from biped_bench.store.paths import default_out

EXIT_INTERRUPTED = 130


# ...and with this set, a SIGTERM as the command starts checking its input (before the sweep began).
SIGNAL_AT_START_ENV = "BIPED_BENCH_FAILPOINT_SWEEP_SIGNAL_AT_START"


def results_table(rows: Sequence[dict[str, Any]], title: str):
    """A rich table of sweep.csv's main columns."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("run", "status", "attempts", "wall (s)", "steps", "final return", "distance (m)", "success", "error"):
        table.add_column(col, justify="left" if col in ("run", "status", "error") else "right")
    style = {"finished": "green", "skipped": "dim", "failed": "bold red"}
    for r in rows:
        def fmt(key: str, spec: str) -> str:
            return format(r[key], spec) if isinstance(r[key], (int, float)) else str(r[key])

        table.add_row(r["name"], f"[{style.get(r['status'], 'yellow')}]{r['status']}[/]", str(r["attempts"]),
                      fmt("wall_s", ".0f"), str(r["timesteps"]), fmt("final_return", ".1f"),
                      fmt("final_distance_m", ".2f"), fmt("final_success_rate", ".0%"), r["error"])
    return table


SWEEP_HELP = """Train every combination of engines x algorithms x presets x seeds; writes OUT/sweep.csv.

Each grid point is a run folder OUT/ENGINE-ALGO-PRESET-sSEED trained by 'biped-bench train'
in its own process (one thread each, OMP_NUM_THREADS=1). Run the same command again to go
on after a crash or a kill: finished runs are skipped untouched, the others resume from
their last checkpoint. A failing run is retried (--retries, each a resume), then recorded
as failed with its error while the others go on; the command exits with status 1 if any
run failed. '--executor ray' runs one Ray task per run, on a local Ray instance or, with
--address, on a cluster whose nodes all mount OUT at the same path. SIGTERM (or Ctrl-C)
stops every run resumable and exits 130. --tensorboard DIR
passes 'train --tensorboard DIR' to every run, new or resumed (see 'biped-bench train
--help' for the tags).
"""


def sweep_command(
    backends: str = typer.Option("all", help="Engines, comma-separated, or 'all' (pybullet, mujoco, dart). Join engines with '+' for a run that trains in several: 'pybullet+mujoco,pybullet+dart,mujoco+dart' is leave-one-out."),
    algos: str = typer.Option("ddpg", help="Algorithms, comma-separated: ddpg, td3, sac (or 'all')."),
    presets: str = typer.Option("paper", help="Presets, comma-separated (biped_bench/agents/presets.json): paper, fast."),
    seeds: str = typer.Option("0-4", help=f"Seeds: a range '0-4' (both ends included), a list '0,2,5' or one '3'; at most {MAX_SEEDS:,} seeds, and a grid of at most {MAX_RUNS:,} runs."),
    steps: int = typer.Option(200_000, min=1, help="Environment steps (50 Hz control steps) per run."),
    out: Path = typer.Option(default_out("sweep"), help="Results folder: one run folder per grid point, and sweep.csv."),
    workers: Optional[int] = typer.Option(None, min=1, help="Runs at a time (default: the number of cores). With --address, the cluster's CPUs decide."),
    executor: str = typer.Option("local", help="'local' (subprocesses on this machine) or 'ray' (one Ray task per run)."),
    address: Optional[str] = typer.Option(None, help="Ray cluster to join, e.g. 'auto' or 'HEAD:6379' (default: start a local one). Needs a results folder shared by every node."),
    retries: int = typer.Option(2, min=0, help="Retries of a failed run, each resuming it from its last checkpoint."),
    set_: list[str] = typer.Option([], "--set", help="Override a preset field in every run: --set batch_size=128 --set 'net_arch=[64,64]'. " + BOUNDS_HELP),
    eval_every: int = typer.Option(10_000, min=1, help="Steps between deterministic evaluations (at the next episode end)."),
    eval_episodes: int = typer.Option(5, min=1, help="Episodes per evaluation."),
    checkpoint_every: int = typer.Option(20_000, min=1, help="Steps between checkpoints (at the next episode end)."),
    stop_on_success: bool = typer.Option(False, help="End each run once it walks, by --success-rule."),
    success_rule: str = typer.Option("eval", help="When a run walks: 'eval' (an evaluation's episodes all walk) or 'robust' (then also 9 of 10 fresh episodes in every training engine)."),
    randomize: list[str] = typer.Option([], "--randomize", metavar="NAME=LO:HI", help="Domain randomisation in every run (see 'biped-bench train --help')."),
    tensorboard: Optional[Path] = typer.Option(None, "--tensorboard", metavar="DIR", help="Log every run for TensorBoard into DIR/ENGINE-ALGO-PRESET-sSEED, one sub-folder per run, named as its run folder ('tensorboard --logdir DIR' compares them); resumed runs log on into theirs. Needs pip install 'biped-bench\\[tensorboard]'."),
) -> None:
    """``biped-bench sweep`` (its help: SWEEP_HELP): a thin parser of :class:`SweepSpec` for :func:`run`."""
    from biped_bench.process.console import make_console

    err = make_console(stderr=True)
    catch_stop_signals()  # a stop signal from here on exits 130, whenever it comes
    if os.environ.get(SIGNAL_AT_START_ENV):
        os.kill(os.getpid(), signal.SIGTERM)

    def fail(message: str) -> NoReturn:
        _refuse(err, message)

    spec = SweepSpec(out=out, backends=backends, algos=algos, presets=presets, seeds=seeds, steps=steps,
                     workers=workers, executor=executor, address=address, retries=retries, overrides=tuple(set_),
                     eval_every=eval_every, eval_episodes=eval_episodes, checkpoint_every=checkpoint_every,
                     stop_on_success=stop_on_success, success_rule=success_rule, randomize=tuple(randomize),
                     tensorboard=tensorboard)
    try:  # every input is checked before anything is made or started
        grid = plan(spec)
    except SweepRefusedError as exc:
        fail(f"{exc}; nothing was started or written")
    except ValueError as exc:  # unknown engine, algorithm, preset or field; seeds that do not parse
        fail(str(exc))
    err.print(f"sweep: {len(grid)} run{'' if len(grid) == 1 else 's'} x {steps:,} steps into {out} ({executor}, "
              f"{'cluster CPUs' if address else _plural(workers or default_workers(), 'worker')})", highlight=False)
    try:
        result = run(spec, grid)
    except runs.RunLockedError as exc:  # another sweep writes this folder
        fail(f"{exc}; nothing was started")
    except SweepRefusedError as exc:  # a folder of the grid holds another run: nothing was started or written
        fail(f"{exc}; nothing was started or written")
    except KeyboardInterrupt as exc:  # SIGTERM, or SIGINT unless ignored; any later one is ignored
        err.print(f"[yellow]interrupted[/] ({exc}): {out}/sweep.csv has what is known; every run folder is "
                  "resumable: run the same command again to go on", highlight=False)
        _signal_again_failpoint()  # where a second SIGTERM once ended the process with -15
        raise typer.Exit(EXIT_INTERRUPTED)
    _print_result(result, err)


def _refuse(err, message: str) -> NoReturn:
    """The sweep's bad-input error on stderr, exit status 2."""
    from rich.markup import escape

    # Escaped: rich would take "[ray]" in "pip install 'biped-bench[ray]'" for markup.
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
    raise typer.Exit(EXIT_BAD_INPUT)


def _print_result(result: SweepResult, err) -> None:
    """The sweep's table on stdout; exit status 1 (said on stderr) if a run failed."""
    from biped_bench.process.console import make_console

    rows, counts = result.rows, result.counts
    console = make_console()
    console.print(results_table(rows, f"sweep: {len(rows)} runs in {result.wall_s:.0f} s: "
                                      + ", ".join(f"{n} {s}" for s, n in counts.items())))
    console.print(f"wrote {result.out / 'sweep.csv'}", highlight=False)
    if result.failed:
        err.print(f"[bold red]{result.failed} run(s) failed[/]; see the error column of sweep.csv and each "
                  f"run's {LOG_NAME}; rerun the same command to retry them")
        raise typer.Exit(1)
