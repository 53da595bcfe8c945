"""Commands of the comparison group: across engines: transfer, power, recipes, robustness, gait,
curves."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Optional

import typer
from rich.markup import escape

from biped_bench.store.paths import default_out
from biped_bench.cli.app import app, console, err, fail, engine_list, say_version_drift, TRUST_HELP, progress_bar as make_progress
from biped_bench.experiments.comparison.common import prepare

PANEL = 'Comparison'


@contextlib.contextmanager
def _failing(out: Path) -> Iterator[None]:
    """An experiment's errors as the command says them: bad input (InputError, found before any
    work) as it is, exit status 2; a failed training with its own status; a failure during the
    work (ValueError: runs not finished, an untrusted pickle, an engine refusing a setting) with
    "nothing written to OUT"."""
    from biped_bench.experiments.comparison.common import InputError
    from biped_bench.experiments.comparison.transfer import TrainingFailed

    existed = Path(out).exists()
    try:
        yield
    except InputError as exc:
        fail(str(exc))
    except TrainingFailed as exc:
        fail(str(exc), code=exc.code)
    except ValueError as exc:
        # The folder the command made ready and then wrote nothing into goes too, so that
        # "nothing written" leaves nothing behind (an empty folder would look like a result).
        if not existed and Path(out).is_dir() and not any(Path(out).iterdir()):
            Path(out).rmdir()
        fail(f"{exc} (nothing written to {out})")


def _note(text: str) -> None:
    """A note for the user (a run trained on another walker, the training command run) on stderr."""
    err.print(escape(text), highlight=False)


def _wrote(result: Any) -> None:
    console.print(f"wrote {', '.join(str(f) for f in result.files)}")


@app.command(rich_help_panel=PANEL)
def transfer(
    paths: list[Path] = typer.Argument(..., help="Run folders, or folders holding run folders (searched recursively)."),
    backends: str = typer.Option("all", help="Engines to evaluate on, comma-separated, or 'all'."),
    episodes: int = typer.Option(10, min=1, max=10_000, help="Seeded evaluation episodes per policy and engine, at most 10,000."),
    seed: int = typer.Option(0, min=0, max=2 ** 31 - 1, help="Seed of the first evaluation episode's reset noise (at most 2**31-1)."),
    out: Path = typer.Option(default_out("transfer"), help="Folder for transfer.csv, transfer_matrix.csv and transfer.png."),
    overwrite: bool = typer.Option(False, help="Replace a finished transfer result in --out."),
    train: bool = typer.Option(False, "--train", help="First train the runs that are missing (--backends x --seeds) into the one PATH folder, through 'biped-bench sweep' (finished runs are kept, unfinished ones resumed)."),
    seeds: str = typer.Option("0-4", help="With --train: seeds per engine, '0-4' or '0,2,5'."),
    algo: str = typer.Option("ddpg", help="With --train: algorithm."),
    preset: str = typer.Option("paper", help="With --train: preset."),
    steps: int = typer.Option(200_000, min=1, help="With --train: step budget per run (each stops at its first walk)."),
    workers: Optional[int] = typer.Option(None, min=1, help="Evaluations at a time, each in its own process, and with --train runs at a time (default: the cores here)."),
    set_: list[str] = typer.Option([], "--set", help="With --train: override a preset field, as in 'biped-bench train'."),
    physics: list[str] = typer.Option([], "--physics", help="Evaluate with a physics setting changed in every engine, e.g. --physics friction=0.6 (as in 'biped-bench eval')."),
    perturb: list[str] = typer.Option([], "--perturb", help="Disturb every evaluation episode, e.g. --perturb action_delay_steps=1 (as in 'biped-bench eval')."),
    trust: bool = typer.Option(False, "--trust", help=TRUST_HELP),
    progress_bar: bool = typer.Option(True, "--progress/--no-progress", help="Show which evaluation finished last."),
) -> None:
    """Sim-to-sim transfer: evaluate every policy on every engine and build the matrix.

    Rows: the engine trained on; columns: the engine evaluated on. Each cell gives the success
    rate (goal distance without a fall), mean distance and mean return with a 95 % bootstrap
    interval over seeds and episodes, and the transfer gap (the cell minus its row's diagonal,
    paired by seed). improvement.csv has rliable's probabilities of improvement with 95 %
    intervals: home against away cells per row, and row against row in the same engines (an
    interval holding 0.5 does not tell them apart). Evaluations are cached (a run's own eval/
    folder is read where it is of the run's current policy and task; new ones go to out/eval/,
    keyed by policy, walker, task and physics) and reused. With --train,
    the runs (ENGINE-ALGO-PRESET-sSEED) are first trained into PATH by the sweep runner.
    """
    from biped_bench.experiments.comparison import transfer as tf

    engines = engine_list(backends)
    training = tf.Training(seeds, algo, preset, steps, workers, tuple(set_)) if train else None
    with _failing(out):
        changes = tf.parse_changes(episodes, seed, physics, perturb)
        if training:
            tf.check_training(paths, training)
        else:
            say_version_drift(paths)
        prepare(out, overwrite)
        if training:
            console.print(tf.training_table(tf.train_missing(paths[0], engines, training, out, note=_note)))
        with err.status("evaluating") if progress_bar else contextlib.nullcontext() as status:
            result = tf.run(paths, engines, episodes, seed, out=out, overwrite=overwrite, changes=changes, trust=trust,
                            workers=workers, note=_note,
                            progress=(lambda text: status.update(f"evaluated {text}")) if status else None)
    console.print(tf.table(result))
    for line in tf.improvement_lines(result.summary["improvement"]):
        console.print(line, highlight=False)
    _wrote(result)


@app.command(rich_help_panel=PANEL)
def power(
    folder: Path = typer.Argument(..., metavar="TRANSFER_FOLDER", help="A finished 'biped-bench transfer' result."),
    width: float = typer.Option(0.3, min=0.001, max=2.0, help="The widest 95 % interval wanted, as a fraction of success rate (0.3: 30 points)."),
    out: Path = typer.Option(default_out("power"), help="Folder for power.csv."),
    overwrite: bool = typer.Option(False, help="Replace a finished power result in --out."),
) -> None:
    """How many seeds each transfer cell needs for its interval to be --width wide.

    A small power analysis from the seeds a transfer result has: n = (2 z s / width)^2, s the
    standard deviation of the seeds' success rates in the cell (normal approximation; it
    assumes the spread seen is the spread there is). Policies either walk or they do not, so
    seeds vary a lot and intervals shrink only as 1/sqrt(n).
    """
    from biped_bench.experiments.comparison import power as pw

    with _failing(out):
        result = pw.run(folder, width, out=out, overwrite=overwrite)
    console.print(pw.table(result))
    _wrote(result)


@app.command(rich_help_panel=PANEL)
def recipes(
    recipes_: list[str] = typer.Argument(..., metavar="NAME=TRANSFER_FOLDER...", help="A name for each training recipe and the folder of its finished 'biped-bench transfer' result, e.g. plain=out/transfer-plain all3=out/transfer-all3; several folders joined by commas give one recipe the rows of each (say its PyBullet runs' matrix and its MuJoCo and DART runs')."),
    backends: str = typer.Option("all", help="Engines (columns), comma-separated, or 'all'."),
    out: Path = typer.Option(default_out("recipes"), help="Folder for recipes.csv, recipes_summary.csv and recipes.png."),
    overwrite: bool = typer.Option(False, help="Replace a finished recipes result in --out."),
    metric: str = typer.Option("success_rate", help="What the cells show and the summary compares: 'success_rate' (the walker's 10 m without a fall; another robot's healthy to its time limit) or 'return' (mean return, another robot's usual measure)."),
) -> None:
    """Training recipes side by side: each one's transfer matrix, on one colour scale.

    Reads only the transfer_matrix.csv of each folder (data). Per recipe: the worst cell, the
    mean success rate in the engines its runs trained in ('home') and in those they never saw
    ('away': every other column, the held-out engine for leave-one-out), how many cells reach
    90 %, and how many meet the target of a recipe that walks in every engine: 90 % pooled, with
    the lower end of the 95 % interval at 80 % or above. Add a column for an engine nobody
    trained in (--backends all,drake) to see a held-out engine.
    """
    from biped_bench.experiments.comparison import recipes as rc

    engines = engine_list(backends)
    with _failing(out):
        result = rc.run(recipes_, engines, out=out, overwrite=overwrite, metric=metric)
    console.print(rc.table(result))
    _wrote(result)


@app.command(rich_help_panel=PANEL)
def robustness(
    paths: list[Path] = typer.Argument(..., help="Run folders, or folders holding run folders (searched recursively)."),
    param: list[str] = typer.Option(..., "--param", metavar="NAME=LO:HI:N", help="A setting and its grid: N values from LO to HI, e.g. --param friction=0.4:1.6:7; repeat for several. Settings: friction, mass_scale, waist_mass_scale, thigh_mass_scale, shank_mass_scale, contact_timeconst_s (s; pybullet, mujoco and drake only), gravity_mps2, action_delay_steps, torque_noise_nm (N m), obs_noise, push_ns (N s, at push_at_s), push_at_s."),
    backends: str = typer.Option("all", help="Engines to evaluate on, comma-separated, or 'all'."),
    episodes: int = typer.Option(10, min=1, help="Fresh seeded episodes per policy, engine and grid point."),
    seed: int = typer.Option(0, help="Base seed: point j of a grid starts its episodes at seed + 1000 (j + 1)."),
    workers: Optional[int] = typer.Option(None, min=1, help="Evaluations at a time, each in its own process (default: the cores here)."),
    out: Path = typer.Option(default_out("robustness"), help="Folder for robustness.csv and robustness.png."),
    overwrite: bool = typer.Option(False, help="Replace a finished robustness result in --out."),
    progress_bar: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    trust: bool = typer.Option(False, "--trust", help=TRUST_HELP),
) -> None:
    """What the gap is made of: every policy in every engine over a grid of one setting at a time.

    Success rate and distance at each grid point, with 95 % bootstrap intervals over seeds
    (policies of one training group) and episodes; a figure with a panel per setting and
    training group, a line and band per engine, the nominal value dashed. Settings an engine
    lacks are left out for it (DART has no contact time constant). E.g. whether softening
    PyBullet's contacts (contact_timeconst_s) does to a policy what MuJoCo does. Each point's
    episodes are kept in out/robustness-cache as they finish, so a grid that was stopped goes on
    where it stopped.
    """
    from biped_bench.experiments.comparison import robustness as rb

    engines = engine_list(backends)
    progress = make_progress(progress_bar and err.is_terminal)
    task = progress.add_task("evaluating grid points", total=None)
    with _failing(out):
        params = rb.parse_params(param, engines)
        say_version_drift(paths)
        prepare(out, overwrite)
        with progress:
            result = rb.run(paths, params, engines, episodes, seed, out=out, overwrite=overwrite, workers=workers,
                            trust=trust, progress=lambda done, total: progress.update(task, completed=done, total=total))
    console.print(rb.table(result))
    _wrote(result)


@app.command(rich_help_panel=PANEL)
def gait(
    runs: list[Path] = typer.Argument(..., help="Run folders (one per engine, say), or folders holding them."),
    reference: Optional[Path] = typer.Option(None, help="A reference gait CSV to overlay (t_s or gait_phase, hip_rad, knee_rad; see biped_bench/experiments/comparison/gait.py)."),
    seed: int = typer.Option(0, help="Seed of the evaluation episode analysed."),
    out: Path = typer.Option(default_out("gait"), help="Folder for gait.csv and gait.png."),
    overwrite: bool = typer.Option(False, help="Replace a finished gait result in --out."),
    physics: list[str] = typer.Option([], "--physics", help="Change a physics setting of the episode, e.g. --physics friction=0.6 (as in 'biped-bench eval')."),
    perturb: list[str] = typer.Option([], "--perturb", help="Disturb the episode, e.g. --perturb push_ns=0.2 --perturb push_at_s=2 (as in 'biped-bench eval'): how the gait recovers."),
    trust: bool = typer.Option(False, "--trust", help=TRUST_HELP),
) -> None:
    """The learned gait against the paper's: hip and knee angles over time, gait cycles and features.

    From one deterministic evaluation episode of each run on its own engine (made now if the run
    has none): left/right hip phase difference (the paper: about 180 deg), knee-to-hip frequency
    ratio (the paper: 2), stride length, cadence, duty factor and average speed. With --physics or
    --perturb the episode runs with those changes (recorded in the manifest).
    """
    from biped_bench.experiments.comparison import gait as ga

    with _failing(out):
        configs = ga.runs_of(runs)
        changes = ga.parse_changes(physics, perturb)
        ref = ga.reference_of(reference)
        say_version_drift(list(configs))
        prepare(out, overwrite)
        result = ga.run(list(configs), ref, seed, out=out, overwrite=overwrite, changes=changes, trust=trust,
                        status=lambda text: err.status(text), note=_note)
    console.print(ga.table(result))
    _wrote(result)


@app.command("curves", rich_help_panel=PANEL)
def curves_command(
    paths: list[Path] = typer.Argument(..., metavar="RUNS_OR_FOLDER...",
                                       help="Run folders, or folders searched recursively for run folders."),
    out: Path = typer.Option(default_out("curves"), help="Folder for curves.csv, curves.png, final.csv, final_seeds.csv, improvement.csv and profiles.png."),
    metric: str = typer.Option("return", help="Evaluation metric: return, distance_m or success_rate."),
    n_boot: int = typer.Option(2000, "--n-boot", min=1, help="Bootstrap resamples (over seeds) for the bands and intervals."),
    seed: int = typer.Option(0, help="Seed of the bootstrap: the same seed gives the same files."),
    allow_mixed: bool = typer.Option(False, "--allow-mixed", help="Compare runs of different tasks or settings (e.g. one engine with two contact settings): each setting becomes a group of its own, labelled by what differs."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a finished curves result in --out."),
) -> None:
    """Learning curves and final performance over seeds, per engine, algorithm and preset.

    Groups the runs by (engine, algorithm, preset) and, from their periodic deterministic
    evaluations, plots the mean over seeds with a 95 % bootstrap band against environment
    steps and against wall-clock time (curves.png, curves.csv). final.csv summarises each
    group's final evaluation by its interquartile mean over seeds with a bootstrap interval,
    and counts the seeds that walked the goal distance, with the median steps and time it
    took over all seeds (a seed that never walked counts as the slowest, so the median is
    empty when half or more never walked); final_seeds.csv has the numbers per seed. Runs that stopped on success hold their
    last evaluation to the end of the group's largest step budget. improvement.csv has, for
    each pair of groups, the probability that a seed of one beats a seed of the other (on the
    final metric, and on steps to the first walk) with a 95 % interval (rliable's probability of
    improvement: an interval that holds 0.5 does not tell them apart); profiles.png the
    performance profiles (fraction of seeds above each final value; seeds walked by each step).
    """
    from biped_bench.experiments.comparison import curves as cv
    from biped_bench.store.io import ResultExistsError

    try:
        result = cv.run(paths, out, metric=metric, n_boot=n_boot, seed=seed, allow_mixed=allow_mixed,
                        overwrite=overwrite)
    except (ValueError, ResultExistsError) as exc:
        err.print(f"[bold red]error:[/] {exc}")
        if not isinstance(exc, ResultExistsError):
            err.print(cv.nothing_finished(out))
        raise typer.Exit(2)
    except Exception as exc:
        err.print(f"[bold red]error:[/] curves failed: {type(exc).__name__}: {exc}; {cv.nothing_finished(out)}")
        raise typer.Exit(1)
    if unfinished := cv.unfinished_runs(result.summary["seeds"]):
        err.print(f"[yellow]note:[/] {len(unfinished)} run(s) not finished; their last evaluation "
                  f"counts as final: {', '.join(unfinished)}")
    console.print(cv.final_table(result.rows, metric, cv.wording(result.summary["groups"]).robot))
    for line in cv.improvement_lines(result.summary["improvement"]):
        console.print(line, highlight=False)
    _wrote(result)
