"""Commands of the engines group: do the engines agree with the model, with a fine reference and
with each other; how fast is each."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.table import Table

from biped_bench.store.paths import command_line, default_out
from biped_bench.cli.app import app, console, err, fail, engine_list, say_version_drift
from biped_bench.experiments.engines.result import InputError

PANEL = 'Engines'


@app.command(rich_help_panel=PANEL)
def check(
    backends: str = typer.Option("all", help="Engines to check, comma-separated, or 'all'."),
    out: Path = typer.Option(default_out("check"), help="Folder for model.csv, replay.csv, divergence.csv and replay.png."),
    steps: int = typer.Option(150, min=1, help="Control steps (50 Hz) of the cross-engine replay."),
    seed: int = typer.Option(0, help="Seed of the open-loop torque sequence."),
    overwrite: bool = typer.Option(False, help="Replace a finished check in --out."),
    video: bool = typer.Option(True, "--video/--no-video", help="Also film the replay side by side: replay.mp4 and replay.gif."),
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
                         status=err.status)
    except InputError as exc:
        fail(str(exc))
    console.print(chk.model_table(result.rows))
    console.print(chk.divergence_table(result.summary["divergence"], steps))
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
    import warnings

    from rich.markup import escape

    from biped_bench.backends import BACKEND_NAMES, backend_class, engine_version, registry

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        entries = registry()
    table = Table(title="Engines (entry-point group biped_bench.backends)")
    for col in ("engine", "role", "registered by", "version", "status"):
        table.add_column(col)
    broken_reference = []
    for name, entry in entries.items():
        role = "reference" if name in BACKEND_NAMES else ("optional" if entry.builtin else "plugin")
        version = engine_version(name)
        try:
            cls = backend_class(name)
            status = f"[green]ok[/] ({escape(cls.__module__)}.{escape(cls.__qualname__)})"
        except (ImportError, TypeError) as exc:
            # Not installed: how to install it. Installed but broken: why (the import's own error).
            status = (f"[yellow]not installed[/]: {escape(entry.install_hint)}" if version is None and
                      isinstance(exc, ImportError) else f"[bold red]fails to load[/]: {escape(str(exc.__cause__ or exc))}")
            if name in BACKEND_NAMES:
                broken_reference.append(name)
        table.add_row(name, role, escape(entry.provider), version or "-", status)
    console.print(table)
    for w in caught:
        err.print(f"[yellow]warning:[/] {escape(str(w.message))}")
    console.print("Use one with --backend NAME (or --backends all,NAME); check a new one with "
                  "'biped-bench conformance --backend NAME'.")
    if broken_reference:
        raise typer.Exit(1)


@app.command(rich_help_panel=PANEL)
def conformance(
    backend: str = typer.Option(..., help="The engine to check (see 'biped-bench engines'), e.g. a plugin's."),
    out: Path = typer.Option(default_out("conformance"), help="Folder for conformance.csv and manifest.json."),
    physics: list[str] = typer.Option([], "--physics", help="KEY=VALUE physics setting for every engine, e.g. friction=0.8."),
    overwrite: bool = typer.Option(False, help="Replace a finished conformance result in --out."),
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
    from biped_bench.backends import BACKEND_NAMES, backend_class, check_backend_name
    from biped_bench.backends.base import PhysicsConfig
    from biped_bench.experiments.engines import conformance as cf
    from biped_bench.experiments.training.evaluate import parse_physics
    from biped_bench.store.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    try:
        engine = check_backend_name(backend)
        settings = PhysicsConfig.from_dict(parse_physics(physics))
        backend_class(engine)
        for ref in BACKEND_NAMES:
            backend_class(ref)
    except (ValueError, ImportError, TypeError) as exc:
        fail(str(exc))
    try:
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    with err.status("") as status:
        results = cf.run_conformance(engine, settings, progress=lambda name: status.update(f"checking {name}"))
    table = Table(title=f"Conformance of {engine} against the reference engines")
    for col in ("check", "result", "measured", "tolerance", "unit", "detail"):
        table.add_column(col, overflow="fold")
    for r in results:
        table.add_row(r.check, "[green]pass[/]" if r.passed else "[bold red]FAIL[/]", f"{r.measured:.3g}",
                      f"{r.tolerance:.3g}", r.unit, r.detail)
    console.print(table)
    files = [write_csv(out / "conformance.csv", [r.as_row() for r in results], cf.CONFORMANCE_COLUMNS)]
    failed = [r.check for r in results if not r.passed]
    finish_out_dir(out, command_line(), files, {"engine": engine, "passed": not failed, "failed": failed,
                                                "physics": settings.as_dict()})
    console.print(f"wrote {files[0]}")
    if failed:
        err.print(f"[bold red]{engine} fails {len(failed)} of {len(results)} checks:[/] {', '.join(failed)}")
        raise typer.Exit(1)
    console.print(f"[green]{engine} passes all {len(results)} checks[/]")


@app.command(rich_help_panel=PANEL)
def speed(
    backends: str = typer.Option("all", help="Engines, comma-separated, or 'all'."),
    steps: int = typer.Option(500, min=10, help="Control steps per timing round."),
    rounds: int = typer.Option(21, min=1, help="Alternating env/raw rounds; overhead = median ratio."),
    dt: str = typer.Option("0.001", help="Physics steps (s) to measure, comma-separated, e.g. 0.001,0.002."),
    train_steps: int = typer.Option(500, min=0, help="Steps of a short DDPG training per engine (0: skip)."),
    preset: str = typer.Option("paper", help="Preset whose network and batch the training uses."),
    runs: list[Path] = typer.Option([], "--run", help="Finished runs to take training speed from instead (repeatable)."),
    out: Path = typer.Option(default_out("speed"), help="Folder for speed.csv and speed.png."),
    overwrite: bool = typer.Option(False, help="Replace a finished speed result in --out."),
) -> None:
    """Steps per second of each engine's raw loop, of the env, and of training, on one core.

    The raw loop and the env replay the same episodes; rounds alternate between them and the
    env's overhead is the median ratio of their times (this machine is shared and noisy: read
    ratios, not absolute numbers). Training speed comes from a short DDPG training with the
    preset's network and batch, or from finished runs given with --run.
    """
    from biped_bench.experiments.engines import speed as sp
    from biped_bench.store.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.store.runs import find_runs, read_config

    engines = engine_list(backends)
    try:
        dts = [float(v) for v in dt.split(",")]
        run_rates = {}
        for run in (find_runs(runs) if runs else []):
            run_rates.setdefault(read_config(run).backend, []).append(sp.training_rate_of_run(run))
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    core = sp.pin_to_one_core()
    rows = []
    with err.status("measuring") as status:
        for engine in engines:
            for dt_s in dts:
                status.update(f"{engine}, dt {dt_s} s: env vs raw loop")
                try:
                    r = sp.measure_env_vs_raw(engine, steps, rounds, dt_s).as_row()
                except ValueError as exc:
                    fail(str(exc))
                if engine in run_rates:
                    r["train_steps_per_s"] = float(np.mean(run_rates[engine])) if dt_s == 0.001 else ""
                elif train_steps and dt_s == dts[0]:
                    status.update(f"{engine}: {train_steps} steps of DDPG training")
                    r["train_steps_per_s"] = sp.measure_training(engine, train_steps, preset=preset)
                rows.append(r)
    files = [write_csv(out / "speed.csv", rows, sp.SPEED_COLUMNS), sp.plot_speed(rows, out / "speed.png")]
    finish_out_dir(out, command_line(), files, {"cpu_core": core})
    table = Table(title=f"Control steps per second on one core (core {core})")
    for col in ("engine", "dt (ms)", "raw loop", "env", "env overhead", "training"):
        table.add_column(col, justify="right")
    for r in rows:
        train = r.get("train_steps_per_s", "")
        table.add_row(r["engine"], f"{r['dt_s'] * 1000:g}", f"{r['raw_steps_per_s']:,.0f}", f"{r['env_steps_per_s']:,.0f}",
                      f"{r['env_overhead_pct']:+.1f} %", f"{train:,.0f}" if train != "" else "")
    console.print(table)
    console.print(f"wrote {', '.join(str(f) for f in files)}")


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
) -> None:
    """Which engine to believe, and at what cost: each engine, time step and solver option against
    analytic answers and a converged reference, with the control rate held at 50 Hz.

    Contact-free motion under fixed torques (against the equations of motion integrated by DOP853
    at rtol 1e-10), energy drift over 10 s of free swinging (gravity off; and in free fall, against
    what the integrator's order predicts), penetration, rebound and settling after a drop, a joint
    limit under full torque, sliding against v0^2/(2 mu g) and a slope's stick/slip threshold, and
    the raw loop's control steps per second on one core. Writes accuracy.csv (one row per engine,
    solver, dt and test), tradeoff.png (error against speed, log-log), energy.png, contacts.png,
    friction.png and accuracy.md. The module biped_bench/experiments/engines/accuracy.py says how each test
    is built and why.
    """
    from biped_bench.experiments.engines import accuracy as acc
    from biped_bench.experiments.engines import speed as sp
    from biped_bench.store.io import ResultExistsError, atomic_write_text, finish_out_dir, prepare_out_dir, write_csv

    engines = engine_list(backends)
    try:
        dts = acc.parse_dts(dt) if dt is not None else list(acc.QUICK_DTS if quick else acc.FULL_DTS)
        grid = acc.solver_grid(engines, solvers)
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    steps = speed_steps or (50 if quick else 100)
    rounds = speed_rounds or (2 if quick else 5)
    core = sp.pin_to_one_core()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), console=err,
                        disable=not (progress_bar and err.is_terminal))
    task = progress.add_task("accuracy", total=None)
    with progress:
        rows, reference = acc.run_accuracy(
            engines, dts, grid, steps, rounds,
            progress=lambda what, done, total: progress.update(task, description=what, completed=done, total=total))
    command = command_line()
    files = [write_csv(out / "accuracy.csv", rows, acc.ACCURACY_COLUMNS),
             acc.plot_tradeoff(rows, out / "tradeoff.png"), acc.plot_energy(rows, out / "energy.png"),
             acc.plot_contacts(rows, out / "contacts.png"), acc.plot_friction(rows, out / "friction.png"),
             atomic_write_text(out / "accuracy.md", acc.summary_markdown(rows, reference, command))]
    finish_out_dir(out, command, files, {"cpu_core": core, "backends": engines, "dt_s": dts, "solvers": grid,
                                         "speed_steps": steps, "speed_rounds": rounds, **reference})
    table = Table(title=f"Accuracy and speed (core {core}); accuracy.csv has every test")
    for col in ("engine", "solver", "dt (ms)", "motion RMS (rad)", "energy drift g off", "penetration (mm)",
                "stop dist. error", "steps/s"):
        table.add_column(col, justify="left" if col in ("engine", "solver") else "right")
    index = {(r["engine"], r["solver"], r["dt_s"], r["test"]): r for r in rows}

    def cell(key: tuple, col: str, spec: str, scale: float = 1.0) -> str:
        r = index.get(key)
        if r is None:
            return "-"
        if r.get("diverged"):
            return "diverged"
        v = r.get(col, "")
        return "-" if v in ("", None) else format(float(v) * scale, spec)

    for e, s in dict.fromkeys((r["engine"], r["solver"]) for r in rows):
        for d in dts:
            table.add_row(e, s, f"{d * 1000:g}", cell((e, s, d, "motion"), "rms_error_rad", ".2e"),
                          cell((e, s, d, "energy_gravity_off"), "energy_drift_rel", ".2e"),
                          cell((e, s, d, "contact_drop"), "penetration_m", ".3g", 1000),
                          cell((e, s, d, "friction_slide"), "stop_distance_error_rel", "+.2%"),
                          cell((e, s, d, "speed"), "steps_per_s", ",.0f"))
    console.print(table)
    console.print(f"wrote {', '.join(str(f) for f in files)}")
