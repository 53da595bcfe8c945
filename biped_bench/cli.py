"""The ``biped-bench`` command line. Each command is one experiment; see ``--help``.

Commands import their engines and libraries only when they run, so ``--help`` is quick.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(
    name="biped-bench",
    help="How much do your results depend on the physics engine? One planar biped walker, "
         "three engines (PyBullet, MuJoCo, DART), one gymnasium env, one command per experiment. "
         "Every command writes CSV and PNG files into a results folder.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
console = Console(soft_wrap=True)  # never break a path or a command across lines
err = Console(stderr=True, soft_wrap=True)


@app.callback()
def _root() -> None:
    """biped-bench: one walker, three engines, one env."""


def fail(message: str, code: int = 2) -> None:
    """Print a clear error and exit: no traceback for input mistakes."""
    err.print(f"[bold red]error:[/] {message}")
    raise typer.Exit(code)


def _backends(text: str) -> list[str]:
    from biped_bench.backends import UnknownBackendError, parse_backends

    try:
        return parse_backends(text)
    except UnknownBackendError as exc:
        fail(str(exc))
        raise  # unreachable


@app.command()
def check(
    backends: str = typer.Option("all", help="Engines to check, comma-separated, or 'all'."),
    out: Path = typer.Option(Path("results/check"), help="Folder for model.csv, replay.csv, divergence.csv and replay.png."),
    steps: int = typer.Option(150, min=1, help="Control steps (50 Hz) of the cross-engine replay."),
    seed: int = typer.Option(0, help="Seed of the open-loop torque sequence."),
    overwrite: bool = typer.Option(False, help="Replace a finished check in --out."),
) -> None:
    """Show what each engine loaded beside the URDF, and replay one torque sequence in all engines.

    Part 1 compares masses, COMs, inertias, joint limits, DOF and contact geometry, flagging any
    difference. Part 2 runs the same open-loop torques from the same slightly bent start in every
    engine and writes how far waist height and joint angles drift apart between each pair.
    Exits with status 1 if any loaded value differs from the URDF.
    """
    from biped_bench.experiments import check as chk
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    engines = _backends(backends)
    try:
        prepare_out_dir(out, overwrite)
    except ResultExistsError as exc:
        fail(str(exc))
    rows = []
    for engine in engines:
        rows += [r.as_dict() for r in chk.compare_model(engine)]
    table = Table(title="Loaded model vs URDF (model.csv has every value)")
    for col in ("engine", "quantity", "items", "max rel. diff", "status"):
        table.add_column(col)
    bad = [r for r in rows if not r["ok"]]
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if r["quantity"] != "contact_geometry":
            groups.setdefault((r["engine"], r["quantity"]), []).append(r)
    for (engine, quantity), grp in groups.items():
        n_ok = sum(r["ok"] for r in grp)
        status = "[green]match[/]" if n_ok == len(grp) else f"[bold red]{len(grp) - n_ok} DIFFER[/]"
        table.add_row(engine, quantity, str(len(grp)), f"{max(r['rel_diff'] for r in grp):.1e}", status)
    for r in bad:
        table.add_row(r["engine"], r["quantity"], r["item"], f"URDF {r['urdf']}", f"[red]loaded {r['loaded']}[/]")
    console.print(table)
    files = [write_csv(out / "model.csv", rows, chk.MODEL_COLUMNS)]
    runs = chk.replay(engines, steps, seed)
    files.append(write_csv(out / "replay.csv", chk.replay_rows(runs), chk.REPLAY_COLUMNS))
    div = chk.divergence_rows(runs)
    files.append(write_csv(out / "divergence.csv", div, chk.DIVERGENCE_COLUMNS))
    if len(engines) > 0:
        files.append(chk.plot_replay(runs, out / "replay.png"))
    summary = Table(title=f"Cross-engine replay: {steps} steps ({steps * 0.02:g} s), same torques, same start")
    for col in ("pair", "max |dz| first 0.5 s (m)", "max |dz| (m)", "max |dq| first 0.5 s (rad)", "max |dq| (rad)"):
        summary.add_column(col)
    for pair in dict.fromkeys(r["pair"] for r in div):
        prs = [r for r in div if r["pair"] == pair]
        early = [r for r in prs if r["t_s"] <= 0.5 + 1e-9]
        summary.add_row(pair, f"{max(r['dz_m'] for r in early):.2e}", f"{max(r['dz_m'] for r in prs):.2e}",
                        f"{max(r['max_joint_rad'] for r in early):.2e}", f"{max(r['max_joint_rad'] for r in prs):.2e}")
    console.print(summary)
    finish_out_dir(out, "biped-bench " + " ".join(sys.argv[1:]), files)
    console.print(f"wrote {', '.join(str(f) for f in files)}")
    if bad:
        err.print(f"[bold red]{len(bad)} loaded values differ from the URDF[/]")
        raise typer.Exit(1)


def _progress(total: int, label: str, enabled: bool):
    """A rich progress bar: steps, steps/s, the last evaluation, time left."""
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[rate]}"), TextColumn("{task.fields[last_eval]}"),
                        TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                        console=err, disable=not enabled, transient=False)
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


@app.command()
def train(
    backend: str = typer.Option("mujoco", help="Engine: pybullet, mujoco or dart."),
    algo: str = typer.Option("ddpg", help="Algorithm: ddpg (default), td3 or sac."),
    preset: str = typer.Option("paper", help="Preset from biped_bench/agents/presets.json: 'paper' (the paper's DDPG) or 'fast'."),
    seed: int = typer.Option(0, help="Seed of the network, the noise and the env."),
    steps: int = typer.Option(200_000, min=1, help="Environment steps (50 Hz control steps) to train for."),
    out: Path = typer.Option(Path("results/runs"), help="Folder in which the run folder is made."),
    name: Optional[str] = typer.Option(None, help="Run folder name (default: engine-algo-preset-seed-time)."),
    set_: list[str] = typer.Option([], "--set", help="Override a preset field: --set batch_size=128 --set 'net_arch=[64,64]' --set noise.sigma=0.2."),
    eval_every: int = typer.Option(10_000, min=1, help="Steps between deterministic evaluations (at the next episode end)."),
    eval_every_episodes: int = typer.Option(100, min=1, help="...or training episodes between evaluations, as the paper's Fig. 4."),
    eval_episodes: int = typer.Option(5, min=1, help="Episodes per evaluation."),
    checkpoint_every: int = typer.Option(20_000, min=1, help="Steps between checkpoints (at the next episode end)."),
    goal_distance: float = typer.Option(10.0, help="Goal distance (m): success = walking it without a fall."),
    stop_on_success: bool = typer.Option(False, help="Stop at the first evaluation in which every episode succeeds."),
    resume: Optional[Path] = typer.Option(None, help="Resume this interrupted run folder from its last checkpoint (other options are ignored)."),
    progress_bar: bool = typer.Option(True, "--progress/--no-progress", help="Show a live progress bar."),
) -> None:
    """Train DDPG (or TD3, SAC) on the walker in one engine; writes a run folder.

    The run folder holds config.json (resolved configuration and versions), progress.csv
    (one row per training episode and per evaluation), checkpoints/ and, when finished,
    model.zip. Ctrl-C or a kill loses at most the steps since the last checkpoint:
    'biped-bench train --resume RUN' goes on from there.
    """
    from biped_bench import agents
    from biped_bench.experiments import train as tr

    try:
        if resume is not None:
            run = resume
            config = tr.read_config(run)
        else:
            config = tr.TrainConfig(
                backend=backend, algo=agents.check_algo(algo), preset=preset, seed=seed, total_steps=steps,
                overrides=agents.parse_overrides(set_), eval_every_steps=eval_every,
                eval_every_episodes=eval_every_episodes, eval_episodes=eval_episodes,
                checkpoint_every_steps=checkpoint_every, goal_distance_m=goal_distance,
                stop_on_success=stop_on_success)
            _backends(backend)
            run = tr.create_run(config, out, name)
    except (agents.PresetError, tr.RunError) as exc:
        fail(str(exc))
    console.print(f"run folder: [bold]{run}[/]")
    progress, update = _progress(config.total_steps, f"{config.backend} {config.algo}/{config.preset} s{config.seed}",
                                 progress_bar and err.is_terminal)
    try:
        with progress:
            final = tr.train(run, resume=resume is not None, on_update=update)
    except tr.RunError as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        err.print(f"[yellow]interrupted[/]: {run} is consistent up to its last checkpoint; "
                  f"resume with: biped-bench train --resume {run}")
        raise typer.Exit(130)
    except Exception as exc:
        fail(f"training failed: {type(exc).__name__}: {exc} (recorded in {run}/status.json)", code=1)
    fe = final["final_eval"]
    console.print(f"finished: {final['timesteps']} steps, {final['episodes']} episodes, {final['wall_s']:.0f} s; "
                  f"final evaluation: return {fe['return']:.1f}, distance {float(fe['distance_m']):.2f} m, "
                  f"success {float(fe['success_rate']):.0%}")
    if final["first_walk_timesteps"] is not None:
        console.print(f"first walked the goal in every evaluation episode after {final['first_walk_timesteps']} steps "
                      f"({final['first_walk_wall_s']:.0f} s)")


@app.command("eval")
def evaluate(
    run: Path = typer.Argument(..., help="A run folder made by 'biped-bench train'."),
    backend: Optional[str] = typer.Option(None, help="Engine to evaluate on (default: the run's own)."),
    episodes: int = typer.Option(10, min=1, help="Deterministic episodes."),
    seed: int = typer.Option(0, help="Seed of the first episode's reset noise (episode i uses seed + i)."),
    out: Optional[Path] = typer.Option(None, help="Output folder (default: RUN/eval/ENGINE-seedS-nN)."),
    overwrite: bool = typer.Option(False, help="Replace a finished evaluation in the output folder."),
) -> None:
    """Evaluate a run's policy deterministically; writes eval.csv and trajectory.csv.

    eval.csv has one row per episode (return, distance, speed, fall, success = walked the goal
    distance without a fall); trajectory.csv one row per control step (time, waist x and z,
    every joint angle and velocity, both foot contacts, the four torques).
    """
    from biped_bench.experiments import evaluate as ev
    from biped_bench.experiments import train as tr
    from biped_bench.io import ResultExistsError

    engine = _backends(backend)[0] if backend else None
    try:
        config = tr.read_config(run)
        engine = engine or config.backend
        with err.status(f"evaluating {run.name} on {engine}: {episodes} episodes"):
            out, eps = ev.evaluate_run(run, engine, episodes, seed, out, overwrite,
                                       command="biped-bench " + " ".join(sys.argv[1:]))
    except (tr.RunError, ResultExistsError) as exc:
        fail(str(exc))
    files = [out / "eval.csv", out / "trajectory.csv"]
    table = Table(title=f"{run.name}: trained on {config.backend}, evaluated on {engine}")
    for col in ("episode", "return", "distance (m)", "speed (m/s)", "steps", "fell", "success"):
        table.add_column(col, justify="right")
    for e in eps:
        table.add_row(str(e.episode), f"{e.ret:.1f}", f"{e.distance_m:.2f}", f"{e.mean_speed_mps:.3f}",
                      str(e.steps), "yes" if e.fell else "no", "yes" if e.success else "no")
    s = ev.summarize(eps)
    table.add_row("mean", f"{s['return']:.1f}", f"{s['distance_m']:.2f}", f"{s['speed_mps']:.3f}", "",
                  f"{s['fell']:.0%}", f"{s['success_rate']:.0%}")
    console.print(table)
    console.print(f"wrote {files[0]} and {files[1]}")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
