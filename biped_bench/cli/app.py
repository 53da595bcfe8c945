"""The typer app and what every command shares: the consoles, ``fail`` (a clear error, no traceback),
the engine-list option, the progress bar and the version-drift warning."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any
import os
from pathlib import Path
from typing import NoReturn

import typer

from biped_bench.process.console import make_console, widen_help
from biped_bench.store.paths import DEFAULT_OUT_ROOT


widen_help()
app = typer.Typer(
    name="biped-bench",
    help="How much do your results depend on the physics engine? One planar biped walker, "
         "three engines (PyBullet, MuJoCo, DART), one gymnasium env, one command per experiment. "
         f"Every command writes CSV and PNG files into a results folder, by default under ./{DEFAULT_OUT_ROOT}/ "
         "(git-ignored; BIPED_BENCH_OUT moves it). Shared results are replayed from their exported "
         "policies (data); pickles (model.zip, replay buffers) open only if this machine wrote them, or with --trust.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
console = make_console()
err = make_console(stderr=True)
TENSORBOARD_HELP = ("Also log TensorBoard scalars (SB3's, each training episode's, each evaluation's, steps/s) into "
                    "DIR/RUN-NAME, for 'tensorboard --logdir DIR'. Needs pip install 'biped-bench\\[tensorboard]'. "
                    "Not stored in the run: give it again with --resume to go on logging into the same folder.")
TRUST_HELP = ("Open pickles (model.zip) this machine did not write. A pickle runs code when opened: "
              "only for runs from someone you trust. Runs with an exported policy (policy.json) never need it.")


@app.callback()
def _root() -> None:
    """biped-bench: one walker, three engines, one env."""


def fail(message: str, code: int = 2) -> NoReturn:
    """Print a clear error and exit: no traceback for input mistakes."""
    from rich.markup import escape

    # Escaped: rich would take "[tensorboard]" in "pip install 'biped-bench[tensorboard]'" for markup.
    err.print(f"[bold red]error:[/] {escape(message)}")
    raise typer.Exit(code)


def engine_list(text: str) -> list[str]:
    from biped_bench.backends import UnknownBackendError, parse_backends

    try:
        return parse_backends(text)
    except UnknownBackendError as exc:
        fail(str(exc))


def say_version_drift(paths: list[Path] | None = None) -> None:
    """Warn (on stderr) when this machine runs other versions than the runs under ``paths``
    were made with; with no paths, than the locked versions of this checkout."""
    from biped_bench.store import runs

    try:
        recorded = [runs.read_versions(r) for r in runs.find_runs(paths)] if paths else [runs.locked_versions()]
    except ValueError:
        return  # the command itself says what is wrong with the paths
    warning = runs.drift_warning([v for v in recorded if v])
    if warning:
        err.print(f"[yellow]note:[/] {warning}", highlight=False)


def progress_bar(enabled: bool, *columns: Any):
    """The one rich progress bar of every command, on stderr: what, a bar, done/total, any extra
    ``columns``, time spent and left. ``enabled`` False (``--no-progress``, or not a terminal):
    it prints nothing."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), *columns,
                    TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), console=err,
                    disable=not enabled)


def live_progress(total: int, label: str, enabled: bool):
    """A rich progress bar: steps, steps/s, the last evaluation, time left."""
    from rich.progress import TextColumn

    progress = progress_bar(enabled, TextColumn("{task.fields[rate]}"), TextColumn("{task.fields[last_eval]}"))
    task = progress.add_task(label, total=total, rate="", last_eval="no evaluation yet")
    start = {"t": None, "steps": None}

    def update(steps: int, wall_s: float, last_eval: dict | None) -> None:
        import time

        now = time.perf_counter()
        if start["t"] is None:
            start["t"], start["steps"] = now, steps
        rate = (steps - start["steps"]) / max(now - start["t"], 1e-9)
        text = "no evaluation yet" if not last_eval else (
            f"eval: return {last_eval['return']:.1f}, {last_eval['distance_m']:.2f} m, "
            f"success {last_eval['success_rate']:.0%}")
        progress.update(task, completed=steps, rate=f"{rate:,.0f} steps/s", last_eval=text)
    return progress, update


@contextlib.contextmanager
def spinner() -> Iterator[Callable[[str], None]]:
    """A spinner on stderr that shows from the first line the work says (so nothing spins before
    the inputs have passed their checks), with that line; gone when the block ends."""
    status = err.status("")

    def say(text: str) -> None:
        status.start()
        status.update(text)

    try:
        yield say
    finally:
        status.stop()


ROBOT_HELP = ("Robot: 'walker' (the paper's, the default), 'hopper' or 'walker2d' (Gymnasium's Hopper-v5 and "
              "Walker2d-v5 in every engine), a plugin's name, or a folder with a robot.toml and its URDF "
              "('biped-bench robots' lists them).")


def robot_ref(text: str) -> str:
    """A ``--robot`` value as a run records it: a registered name as typed, a folder relative to the
    working directory (no written file holds an absolute path). RobotError (a ValueError) for one
    that does not load."""
    from biped_bench.model.robots import load_robot, registry

    key = str(text).strip()
    load_robot(key)
    if key in registry():
        return key
    return os.path.relpath(Path(key).expanduser().resolve())
