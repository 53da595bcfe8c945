"""Commands of the engines group: do the engines agree with the model, with a fine reference and
with each other; how fast is each."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from biped_bench.store.paths import command_line, default_out
from biped_bench.cli.app import app, console, err, fail, engine_list, say_version_drift, spinner, progress_bar as make_progress
from biped_bench.experiments.result import InputError

PANEL = 'Engines'


@app.command(rich_help_panel=PANEL)
def check(
    backends: str = typer.Option("all", help="Engines to check, comma-separated, or 'all'."),
    out: Path = typer.Option(default_out("check"), help="Folder for model.csv, replay.csv, divergence.csv and replay.png."),
    steps: int = typer.Option(150, min=1, help="Control steps (50 Hz) of the cross-engine replay."),
    seed: int = typer.Option(0, help="Seed of the open-loop torque sequence."),
    overwrite: bool = typer.Option(False, help="Replace a finished check in --out."),
    video: bool = typer.Option(True, "--video/--no-video", help="Also film the replay side by side: replay.mp4 and replay.gif."),
    robot: str = typer.Option("walker", help="The robot: walker, hopper, walker2d, a plugin's, or a folder with a robot.toml "
                                             "(see 'biped-bench robots')."),
) -> None:
    """Show what each engine loaded beside the URDF, and replay one torque sequence in all engines.

    Part 1 compares masses, COMs, inertias, joint limits, DOF and contact geometry, flagging any
    difference. Part 2 runs the same open-loop torques from the same slightly bent start in every
    engine and writes how far waist height and joint angles drift apart between each pair,
    and films it (one panel per engine, the step where the waists part by 5 cm framed).
    Exits with status 1 if any loaded value differs from the URDF.
    """
    from biped_bench.experiments.engines import check as chk

    engines = engine_list(backends)
    try:
        result = chk.run(engines, out, steps, seed, video, overwrite, command_line(), ready=say_version_drift,
                         status=err.status, robot=robot)
    except InputError as exc:
        fail(str(exc))
    console.print(chk.model_table(result.rows))
    console.print(chk.divergence_table(result.summary["divergence"], steps, result.summary.get("control_dt_s", 0.02)))
    for note in result.summary.get("notes", []):
        err.print(f"note: {note}")
    console.print(f"wrote {', '.join(str(f) for f in result.files)}")
    if result.summary["bad"]:
        err.print(f"[bold red]{len(result.summary['bad'])} loaded values differ from the URDF[/]")
        raise typer.Exit(1)


@app.command(rich_help_panel=PANEL)
def engines() -> None:
    """List the engines biped-bench knows: the three reference engines, Drake, and any plugin.

    An engine is a backend class registered in the ``biped_bench.backends`` entry-point group
    (biped-bench registers its own the same way); a package that declares one adds an engine
    without touching biped-bench. For each: who registers it, whether its engine is installed
    and at which version, and how to install it if not. Exits with status 1 if a reference
    engine cannot be imported.
    """
    from rich.markup import escape

    from biped_bench.experiments.engines import listing

    result = listing.run()
    console.print(listing.table(result))
    for warning in result.summary["warnings"]:
        err.print(f"[yellow]warning:[/] {escape(warning)}")
    console.print("Use one with --backend NAME (or --backends all,NAME); check a new one with "
                  "'biped-bench conformance --backend NAME'.")
    if result.summary["broken_reference"]:
        raise typer.Exit(1)


@app.command(rich_help_panel=PANEL)
def robots(
    path: Optional[str] = typer.Argument(None, help="A robot folder (or its robot.toml) to check instead of listing."),
    as_json: bool = typer.Option(False, "--json", help="Print the rows as JSON."),
) -> None:
    """List the robots biped-bench knows (its own, plugins', or the folder PATH) and check them.

    For each: where it comes from (biped-bench, an installed package through the
    ``biped_bench.robots`` entry points, or a folder), its degrees of freedom, actuated joints,
    contact links, mass (kg), control rate (Hz) and the gymnasium env it copies. Use one with
    --robot NAME or --robot FOLDER. With PATH, checks that folder's robot.toml and URDF and says
    what is wrong with them; exits with status 2 if a robot is broken.
    """
    import json

    from rich.markup import escape

    from biped_bench.experiments.engines import listing

    result = listing.robots(path)
    if as_json:
        print(json.dumps({"robots": result.rows, "broken": result.summary["broken"],
                          "warnings": result.summary["warnings"]}, indent=2))
    else:
        if result.rows:
            console.print(listing.robots_table(result))
        for warning in result.summary["warnings"]:
            err.print(f"[yellow]warning:[/] {escape(warning)}")
    for broken in result.summary["broken"]:
        err.print(f"[bold red]error:[/] {escape(broken)}")
    if result.summary["broken"]:
        raise typer.Exit(2)
    if path is not None and not as_json:
        console.print(f"[green]{escape(result.rows[0]['robot'])} loads[/]: use it with --robot {escape(path)}")


@app.command(rich_help_panel=PANEL)
def conformance(
    backend: str = typer.Option(..., help="The engine to check (see 'biped-bench engines'), e.g. a plugin's."),
    out: Path = typer.Option(default_out("conformance"), help="Folder for conformance.csv and manifest.json."),
    physics: list[str] = typer.Option([], "--physics", help="KEY=VALUE physics setting for every engine, e.g. friction=0.8."),
    overwrite: bool = typer.Option(False, help="Replace a finished conformance result in --out."),
    robot: str = typer.Option("walker", help="The robot: walker, hopper, walker2d, a plugin's, or a folder with a robot.toml "
                                             "(its own physics; walker-only checks are skipped with the reason)."),
) -> None:
    """Check an engine against the reference engines: does it run the same walker?

    Twelve checks, each with its measured number and tolerance: loaded masses, inertias and
    COMs against the URDF; DOF and joint limits; mass matrix and bias forces against PyBullet,
    MuJoCo and DART (relative 1e-9); 1 s of contact-free motion (to 1e-6); rest height after a
    drop (within 3 mm of the references); joint limits in a drop and under full torque (no
    worse than the references); foot contact sensors; determinism and snapshot replay (bit for
    bit); gymnasium's and SB3's env checkers; bad inputs (NaN actions, NaN states). Writes
    conformance.csv; exits with status 1 if any check fails. Takes about half a minute.
    """
    from biped_bench.experiments.engines import conformance as cf

    with spinner() as say:
        try:
            result = cf.run(backend, out, physics, overwrite, command_line(), lambda name: say(f"checking {name}"),
                            robot=robot)
        except InputError as exc:
            fail(str(exc))
    console.print(cf.table(result))
    console.print(f"wrote {result.files[0]}")
    engine, failed, n = result.summary["engine"], result.summary["failed"], len(result.rows)
    if failed:
        err.print(f"[bold red]{engine} fails {len(failed)} of {n} checks:[/] {', '.join(failed)}")
        raise typer.Exit(1)
    console.print(f"[green]{engine} passes all {n} checks[/]")


@app.command(rich_help_panel=PANEL)
def speed(
    backends: str = typer.Option("all", help="Engines, comma-separated, or 'all'."),
    steps: int = typer.Option(500, min=10, help="Control steps per timing round."),
    rounds: int = typer.Option(21, min=1, help="Alternating env/raw rounds; overhead = median ratio."),
    dt: Optional[str] = typer.Option(None, help="Physics steps (s) to measure, comma-separated, e.g. 0.001,0.002. "
                                                "Default 0.001 for the walker, the robot's own (2 ms) for another, "
                                                "whose control period is kept."),
    train_steps: int = typer.Option(500, min=0, help="Steps of a short DDPG training per engine (0: skip)."),
    preset: str = typer.Option("paper", help="Preset whose network and batch the training uses."),
    runs: list[Path] = typer.Option([], "--run", help="Finished runs to take training speed from instead (repeatable)."),
    out: Path = typer.Option(default_out("speed"), help="Folder for speed.csv and speed.png."),
    overwrite: bool = typer.Option(False, help="Replace a finished speed result in --out."),
    robot: str = typer.Option("walker", help="The robot: walker, hopper, walker2d, a plugin's, or a folder with a robot.toml "
                                             "(its own physics; speed.csv gains a robot column)."),
) -> None:
    """Steps per second of each engine's raw loop, of the env, and of training, on one core.

    The raw loop and the env replay the same episodes; rounds alternate between them and the
    env's overhead is the median ratio of their times (this machine is shared and noisy: read
    ratios, not absolute numbers). Training speed comes from a short DDPG training with the
    preset's network and batch, or from finished runs given with --run.
    """
    from biped_bench.experiments.engines import speed as sp

    engines = engine_list(backends)
    with spinner() as say:
        try:
            result = sp.run(engines, out, steps, rounds, dt, train_steps, preset, runs, overwrite, command_line(), say,
                            robot=robot)
        except InputError as exc:
            fail(str(exc))
    console.print(sp.table(result))
    console.print(f"wrote {', '.join(str(f) for f in result.files)}")


@app.command(rich_help_panel=PANEL)
def accuracy(
    backends: str = typer.Option("all", help="Engines, comma-separated, or 'all'."),
    dt: Optional[str] = typer.Option(None, help="Physics steps (s), comma-separated; each must divide the 20 ms control "
                                                "step (0.008 does not). Default 0.00025,0.0005,0.001,0.002,0.004,0.005,0.01 "
                                                "(--quick: 0.002,0.004)."),
    solvers: str = typer.Option("all", help="Solver options per engine: 'default', 'all' (every option each engine "
                                            "offers: MuJoCo's integrators, PyBullet's solver iterations, DART's LCP "
                                            "solvers), or option names, comma-separated."),
    quick: bool = typer.Option(False, help="A small grid for a check that runs in well under a minute of CPU: dt 2 and "
                                           "4 ms, 2 speed rounds of 50 steps."),
    speed_steps: Optional[int] = typer.Option(None, min=10, help="Control steps per speed round (default 100; --quick 50)."),
    speed_rounds: Optional[int] = typer.Option(None, min=1, help="Alternating speed rounds (default 5; --quick 2)."),
    out: Path = typer.Option(default_out("accuracy"), help="Folder for accuracy.csv, the figures and accuracy.md."),
    overwrite: bool = typer.Option(False, help="Replace a finished accuracy result in --out."),
    progress_bar: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    robot: str = typer.Option("walker", help="The robot: walker, hopper, walker2d, a plugin's, or a folder with a robot.toml. "
                                             "Another than the walker runs the contact-free tests only (motion, speed; "
                                             "default dt 0.0005,0.001,0.002,0.004, each dividing its control step); "
                                             "the skipped ones are listed with the reason."),
) -> None:
    """Which engine to believe, and at what cost: each engine, time step and solver option against
    analytic answers and a converged reference, with the control rate held at 50 Hz.

    Contact-free motion under fixed torques (against the equations of motion integrated by DOP853
    at rtol 1e-10), energy drift over 10 s of free swinging (gravity off; and in free fall, against
    what the integrator's order predicts), penetration, rebound and settling after a drop, a joint
    limit under full torque, sliding against v0^2/(2 mu g) and a slope's stick/slip threshold, and
    the raw loop's control steps per second on one core. Writes accuracy.csv (one row per engine,
    solver, dt and test), tradeoff.png (error against speed, log-log), energy.png, contacts.png,
    friction.png and accuracy.md. The package biped_bench/experiments/engines/accuracy says how each
    test is built and why.
    """
    from biped_bench.experiments.engines import accuracy as acc

    engines = engine_list(backends)
    progress = make_progress(progress_bar and err.is_terminal)
    task = progress.add_task("accuracy", total=None)

    def update(what: str, done: int, total: int) -> None:
        progress.start()  # at the first step of the work, once the inputs have passed
        progress.update(task, description=what, completed=done, total=total)

    try:
        result = acc.run(engines, out, dt, solvers, quick, speed_steps, speed_rounds, overwrite, command_line(), update,
                         robot=robot)
    except InputError as exc:
        fail(str(exc))
    finally:
        progress.stop()
    console.print(acc.table(result))
    for test, why in result.summary.get("skipped", {}).items():
        err.print(f"skipped {test}: {why}")
    for note in result.summary.get("notes", []):
        err.print(f"note: {note}")
    console.print(f"wrote {', '.join(str(f) for f in result.files)}")
