"""Commands of the comparison group: across engines: transfer, power, recipes, robustness, gait,
curves."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from biped_bench.store.paths import command_line, default_out
from biped_bench.cli.app import app, console, err, fail, engine_list, say_version_drift, TRUST_HELP

PANEL = 'Comparison'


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
    import subprocess

    from biped_bench.experiments.comparison import transfer as tf
    from biped_bench.experiments.training.evaluate import check_counts, parse_perturb, parse_physics, physics_tag
    from biped_bench.store.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    engines = engine_list(backends)
    try:
        check_counts(episodes, seed)
        changes = {**parse_physics(physics), **parse_perturb(perturb)}
    except ValueError as exc:
        fail(str(exc))
    if train and len(paths) != 1:
        fail(f"--train trains into one folder: give exactly one PATH (got {len(paths)})")
    try:
        if train:
            from biped_bench.experiments.training.sweep import parse_seeds

            parse_seeds(seeds)
        else:
            say_version_drift(paths)
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    if train:
        from biped_bench.experiments.training.sweep import sweep_args

        argv = sweep_args(",".join(engines), algo, preset, seeds, steps, paths[0], eval_every=5000,
                          workers=workers, overrides=set_)
        err.print(f"[transfer --train] biped-bench {' '.join(argv)}", highlight=False)
        rc = subprocess.run([sys.executable, "-m", "biped_bench.cli", *argv]).returncode
        if rc != 0:
            fail(f"training the missing runs failed (biped-bench sweep exited with {rc}); nothing written to {out}",
                 code=rc if rc in (1, 2) else 1)
    try:
        import contextlib

        with err.status("evaluating") if progress_bar else contextlib.nullcontext() as status:
            per_seed, matrix = tf.transfer(paths, engines, episodes, seed, physics=changes, trust=trust,
                                           progress=(lambda text: status.update(f"evaluated {text}")) if status else None,
                                           workers=workers or os.cpu_count() or 1)
    except ValueError as exc:
        fail(f"{exc} (nothing written to {out})")
    improvement = tf.improvement_rows(per_seed)
    files = [write_csv(out / "transfer.csv", per_seed + matrix, tf.TRANSFER_COLUMNS),
             write_csv(out / "transfer_matrix.csv", matrix, tf.MATRIX_COLUMNS),
             write_csv(out / "improvement.csv", improvement, tf.IMPROVEMENT_COLUMNS),
             tf.plot_transfer(matrix, engines, out / "transfer.png", episodes, changes)]
    finish_out_dir(out, command_line(), files, {"physics": changes} if changes else None)
    table = Table(title=f"Transfer: success rate [95 % CI], mean distance; {episodes} episodes per policy and engine"
                        f"{physics_tag(changes)}")
    table.add_column("trained on \\ evaluated on")
    for e in engines:
        table.add_column(e, justify="center")
    for trained in dict.fromkeys(m["train_backend"] for m in matrix):
        cells = {m["eval_backend"]: m for m in matrix if m["train_backend"] == trained}
        table.add_row(f"{trained} (n={cells[next(iter(cells))]['n_seeds']})", *[
            (f"{c['success_rate']:.0%} [{c['success_low']:.0%}, {c['success_high']:.0%}]  {c['distance_m']:.2f} m"
             if (c := cells.get(e)) else "") for e in engines])
    console.print(table)
    for row in improvement:
        settled = "" if row["low"] <= 0.5 <= row["high"] else "  (settled: 0.5 outside)"
        console.print(f"P({row['x']} beats {row['y']}) = {row['probability']:.2f} [{row['low']:.2f}, {row['high']:.2f}] "
                      f"over {row['tasks']}{settled}", highlight=False)
    console.print(f"wrote {', '.join(str(f) for f in files)}")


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
    from biped_bench.experiments.comparison import transfer as tf
    from biped_bench.store.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.store.paths import relative_to

    try:
        rows = tf.power_rows(folder, width)
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    files = [write_csv(out / "power.csv", rows, tf.POWER_COLUMNS)]
    finish_out_dir(out, command_line(), files, {"transfer": relative_to(Path(folder), out), "width": width})
    table = Table(title=f"Seeds for a 95 % interval at most {width:.0%} wide (success rate)")
    for col in ("trained on", "evaluated on", "seeds", "seed s.d.", "width now", "seeds needed"):
        table.add_column(col, justify="left" if col in ("trained on", "evaluated on") else "right")
    for r in rows:
        table.add_row(r["train_backend"], r["eval_backend"], str(r["n_seeds"]),
                      "-" if r["seed_sd"] != r["seed_sd"] else f"{r['seed_sd']:.2f}", f"{r['width_now']:.0%}",
                      str(r["seeds_needed"]) if r["seeds_needed"] != "" else "any (no spread)")
    console.print(table)
    console.print(f"wrote {', '.join(str(f) for f in files)}")


@app.command(rich_help_panel=PANEL)
def recipes(
    recipes_: list[str] = typer.Argument(..., metavar="NAME=TRANSFER_FOLDER...", help="A name for each training recipe and the folder of its finished 'biped-bench transfer' result, e.g. plain=out/transfer-plain all3=out/transfer-all3; several folders joined by commas give one recipe the rows of each (say its PyBullet runs' matrix and its MuJoCo and DART runs')."),
    backends: str = typer.Option("all", help="Engines (columns), comma-separated, or 'all'."),
    out: Path = typer.Option(default_out("recipes"), help="Folder for recipes.csv, recipes_summary.csv and recipes.png."),
    overwrite: bool = typer.Option(False, help="Replace a finished recipes result in --out."),
) -> None:
    """Training recipes side by side: each one's transfer matrix, on one colour scale.

    Reads only the transfer_matrix.csv of each folder (data). Per recipe: the worst cell, the
    mean success rate in the engines its runs trained in ('home') and in those they never saw
    ('away': every other column, the held-out engine for leave-one-out), and how many cells reach
    90 %.
    """
    from biped_bench.experiments.comparison import transfer as tf
    from biped_bench.store.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    engines = engine_list(backends)
    matrices: dict[str, list[dict]] = {}
    sources: dict[str, str] = {}
    try:
        for item in recipes_:
            name, sep, folder = item.partition("=")
            if not sep or not name.strip() or not folder.strip():
                raise ValueError(f"{item!r}: expected NAME=TRANSFER_FOLDER")
            if name in matrices:
                raise ValueError(f"recipe {name!r} given twice")
            matrices[name] = tf.merge_matrices([Path(f) for f in folder.split(",")])
            sources[name] = folder.split(",")
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    cells, summary = tf.recipe_rows(matrices)
    files = [write_csv(out / "recipes.csv", cells, tf.RECIPE_COLUMNS),
             write_csv(out / "recipes_summary.csv", summary, tf.RECIPE_SUMMARY_COLUMNS),
             tf.plot_recipes(matrices, engines, out / "recipes.png")]
    from biped_bench.store.paths import relative_to

    finish_out_dir(out, command_line(), files,
                   {"recipes": {n: [relative_to(Path(f), out) for f in fs] for n, fs in sources.items()}})
    table = Table(title="Recipes: success rate of their policies in every engine")
    for col in ("recipe", "seeds", "worst cell", "worst", "home (mean)", "away (mean)", "cells >= 90 %"):
        table.add_column(col, justify="left" if col in ("recipe", "worst cell") else "right")
    for r in summary:
        table.add_row(r["recipe"], str(r["n_seeds"]), r["worst_cell"], f"{r['worst_success']:.0%}",
                      "-" if r["mean_home"] == "" else f"{r['mean_home']:.0%}",
                      "-" if r["mean_away"] == "" else f"{r['mean_away']:.0%}", f"{r['cells_at_90']}/{r['cells']}")
    console.print(table)
    console.print(f"wrote {', '.join(str(f) for f in files)}")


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
    from biped_bench.experiments.training.sweep import default_workers
    from biped_bench.store.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.env.randomize import parse_ranges

    engines = engine_list(backends)
    try:
        params = parse_ranges(param, grid=True)
        rb.check_grid(params, engines)
        say_version_drift(paths)
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    progress = Progress(TextColumn("[bold]evaluating grid points"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), console=err,
                        disable=not (progress_bar and err.is_terminal))
    task = progress.add_task("grid", total=None)
    try:
        with progress:
            rows = rb.robustness(paths, params, engines, episodes, seed, workers or default_workers(), trust=trust,
                                 progress=lambda done, total: progress.update(task, completed=done, total=total))
    except ValueError as exc:  # no runs, unfinished, untrusted, an engine refusing a setting
        fail(f"{exc} (nothing written to {out})")
    files = [write_csv(out / "robustness.csv", rows, rb.ROBUSTNESS_COLUMNS),
             rb.plot_robustness(rows, params, engines, out / "robustness.png", episodes)]
    finish_out_dir(out, command_line(), files, {"params": [p.as_text() for p in params], "backends": engines,
                                                "episodes": episodes, "seed": seed})
    table = Table(title=f"Robustness: success rate per grid point ({episodes} episodes per policy)")
    for col in ("trained on", "setting", "value", *engines):
        table.add_column(col, justify="left" if col in ("trained on", "setting") else "right")
    points = [r for r in rows if r["kind"] == "point"]
    for key in dict.fromkeys((r["train_backend"], r["param"], r["value"]) for r in points):
        cells = {r["eval_backend"]: r for r in points if (r["train_backend"], r["param"], r["value"]) == key}
        table.add_row(key[0], key[1], f"{key[2]:g}",
                      *[f"{c['success_rate']:.0%}" if (c := cells.get(e)) else "-" for e in engines])
    console.print(table)
    console.print(f"wrote {', '.join(str(f) for f in files)}")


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
    from biped_bench.experiments.training import evaluate as ev
    from biped_bench.store.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.store.runs import find_runs, read_config

    try:
        found = find_runs(runs)
        configs = {run: read_config(run) for run in found}
        changes = {**ev.parse_physics(physics), **ev.parse_perturb(perturb)}
        ref = ga.read_reference(reference) if reference else None
        say_version_drift(found)
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    trajectories, rows = {}, []
    for run in found:
        config = configs[run]
        try:
            with err.status(f"evaluating {run.name}"):
                folder = ev.evaluation_dir(run, config.backend, 1, seed, changes, trust=trust)
            traj = ga.read_trajectory(folder / "trajectory.csv")
        except ValueError as exc:  # an unfinished run, an untrusted pickle, a broken trajectory
            fail(f"{exc} (nothing written to {out})")
        label = config.backend if sum(c.backend == config.backend for c in configs.values()) == 1 \
            else f"{config.backend} s{config.seed}"
        trajectories[label] = traj
        rows.append({"label": label, "backend": config.backend, "run": run.name, **ga.gait_features(traj).as_row()})
    columns = ["label", "backend", "run", *[k for k in rows[0] if k not in ("label", "backend", "run")]]
    files = [write_csv(out / "gait.csv", rows, columns), ga.plot_gait(trajectories, out / "gait.png", reference=ref)]
    physics_changes, perturb_changes = ev.split_changes(changes)
    finish_out_dir(out, command_line(), files, {**({"physics": physics_changes} if physics_changes else {}),
                                                **({"perturb": perturb_changes} if perturb_changes else {})})
    table = Table(title="Learned gait vs the paper's (hips about 180 deg apart, knees at 2x the hip frequency)"
                        + ev.physics_tag(changes))
    for col in ("", "hip phase (deg)", "knee/hip freq", "stride (m)", "cadence (steps/min)", "duty factor",
                "speed (m/s)", "paper-like"):
        table.add_column(col, justify="right")
    table.add_row("paper", "~180", "~2", "", "", "", "0.83 (run)", "")
    for r in rows:
        table.add_row(r["label"], f"{r['hip_phase_diff_deg']:.0f}", f"{r['knee_to_hip_freq_ratio']:.2f}",
                      f"{r['stride_length_m']:.3f}", f"{r['cadence_spm']:.0f}", f"{r['duty_factor']:.2f}",
                      f"{r['speed_mps']:.3f}", "yes" if r["paper_like"] else "no")
    console.print(table)
    console.print(f"wrote {', '.join(str(f) for f in files)}")


def _register_curves() -> None:
    """`curves`, whose typer function lives beside its experiment (that module imports nothing
    heavy at import time, so --help stays quick)."""
    from biped_bench.experiments.comparison.curves import curves_command

    app.command("curves", rich_help_panel=PANEL)(curves_command)


_register_curves()
