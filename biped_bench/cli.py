"""The ``biped-bench`` command line. Each command is one experiment; see ``--help``.

Commands import their engines and libraries only when they run, so ``--help`` is quick.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.table import Table

from biped_bench.agents import BOUNDS_HELP
from biped_bench.console import disk_error_message, make_console, widen_help
from biped_bench.paths import DEFAULT_OUT_ROOT, check_out_dir, command_line, default_out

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


def fail(message: str, code: int = 2) -> None:
    """Print a clear error and exit: no traceback for input mistakes."""
    from rich.markup import escape

    # Escaped: rich would take "[tensorboard]" in "pip install 'biped-bench[tensorboard]'" for markup.
    err.print(f"[bold red]error:[/] {escape(message)}")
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
    from biped_bench.experiments import check as chk
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    engines = _backends(backends)
    try:
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    _say_version_drift()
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
    files.append(chk.plot_replay(runs, out / "replay.png"))
    if video:
        with err.status("filming the replay (replay.mp4, replay.gif)"):
            files += chk.replay_film(runs, out)
    summary = Table(title=f"Cross-engine replay: {steps} steps ({steps * 0.02:g} s), same torques, same start")
    for col in ("pair", "max |dz| first 0.5 s (m)", "max |dz| (m)", "max |dq| first 0.5 s (rad)", "max |dq| (rad)"):
        summary.add_column(col)
    for pair in dict.fromkeys(r["pair"] for r in div):
        prs = [r for r in div if r["pair"] == pair]
        early = [r for r in prs if r["t_s"] <= 0.5 + 1e-9]
        summary.add_row(pair, f"{max(r['dz_m'] for r in early):.2e}", f"{max(r['dz_m'] for r in prs):.2e}",
                        f"{max(r['max_joint_rad'] for r in early):.2e}", f"{max(r['max_joint_rad'] for r in prs):.2e}")
    console.print(summary)
    finish_out_dir(out, command_line(), files)
    console.print(f"wrote {', '.join(str(f) for f in files)}")
    if bad:
        err.print(f"[bold red]{len(bad)} loaded values differ from the URDF[/]")
        raise typer.Exit(1)


@app.command()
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


@app.command()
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
    from biped_bench.experiments import conformance as cf
    from biped_bench.experiments.evaluate import parse_physics
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    try:
        engine = check_backend_name(backend)
        settings = PhysicsConfig.from_dict(parse_physics(physics))
        backend_class(engine)
        for ref in BACKEND_NAMES:
            backend_class(ref)
    except (ValueError, ImportError, TypeError) as exc:
        fail(str(exc))
        raise  # unreachable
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


def _say_version_drift(paths: list[Path] | None = None) -> None:
    """Warn (on stderr) when this machine runs other versions than the runs under ``paths``
    were made with; with no paths, than the locked versions of this checkout."""
    from biped_bench import runs

    try:
        recorded = [runs.read_versions(r) for r in runs.find_runs(paths)] if paths else [runs.locked_versions()]
    except ValueError:
        return  # the command itself says what is wrong with the paths
    warning = runs.drift_warning([v for v in recorded if v])
    if warning:
        err.print(f"[yellow]note:[/] {warning}", highlight=False)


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


RANDOMIZE_HELP = ("Domain randomisation: draw this setting anew for every training episode, uniform on "
                  "[LO, HI], from the run's seed (repeatable, and a resume goes on with the same sequence); "
                  "evaluations stay on the nominal settings. Repeat it for several. Settings: friction, "
                  "mass_scale, waist_mass_scale, thigh_mass_scale, shank_mass_scale (each body part's on top), "
                  "contact_timeconst_s (s; pybullet, mujoco and drake with its sap solver only: left out of a multi-engine run's other episodes, refused by a run in none of them), "
                  "gravity_mps2, action_delay_steps, torque_noise_nm, obs_noise, push_ns, push_at_s.")


@app.command()
def train(
    backend: str = typer.Option("mujoco", help="Engine: pybullet, mujoco or dart; or several, 'pybullet,mujoco,dart' (or 'all'): each training episode then runs in one of them, drawn from the seed, and every evaluation runs in each."),
    algo: str = typer.Option("ddpg", help="Algorithm: ddpg (default), td3 or sac."),
    preset: str = typer.Option("paper", help="Preset from biped_bench/agents/presets.json: 'paper' (the paper's DDPG), 'fast', ...; td3/sprint-small walks soonest."),
    seed: int = typer.Option(0, help="Seed of the network, the noise and the env."),
    steps: int = typer.Option(200_000, min=1, help="Environment steps (50 Hz control steps) to train for."),
    out: Path = typer.Option(default_out("runs"), help="Folder in which the run folder is made."),
    name: Optional[str] = typer.Option(None, help="Run folder name (default: engine-algo-preset-seed-time)."),
    set_: list[str] = typer.Option([], "--set", help="Override a preset field: --set batch_size=128 --set 'net_arch=[64,64]' --set noise.sigma=0.2. " + BOUNDS_HELP),
    eval_every: int = typer.Option(10_000, min=1, help="Steps between deterministic evaluations (at the next episode end)."),
    eval_every_episodes: int = typer.Option(100, min=1, help="...or training episodes between evaluations, as the paper's Fig. 4."),
    eval_episodes: int = typer.Option(5, min=1, help="Episodes per evaluation."),
    checkpoint_every: int = typer.Option(20_000, min=1, help="Steps between checkpoints (taken between rollouts, inside an episode too; a resume records the episode it cut)."),
    goal_distance: float = typer.Option(10.0, help="Goal distance (m): success = walking it without a fall."),
    stop_on_success: bool = typer.Option(False, help="Stop once the run walks, by --success-rule."),
    success_rule: str = typer.Option("eval", help="When a run walks: 'eval' (an evaluation's episodes all walk the goal without a fall) or 'robust' (then also at least 9 of 10 fresh episodes, in every training engine)."),
    randomize: list[str] = typer.Option([], "--randomize", metavar="NAME=LO:HI", help=RANDOMIZE_HELP),
    resume: Optional[Path] = typer.Option(None, help="Resume this interrupted run folder from its last checkpoint (other options are ignored)."),
    progress_bar: bool = typer.Option(True, "--progress/--no-progress", help="Show a live progress bar."),
    trust: bool = typer.Option(False, "--trust", help="With --resume: open a checkpoint (pickles) this machine did not write. A pickle runs code when opened."),
    tensorboard: Optional[Path] = typer.Option(None, "--tensorboard", metavar="DIR", help=TENSORBOARD_HELP),
) -> None:
    """Train DDPG (or TD3, SAC) on the walker in one engine, or several; writes a run folder.

    --backend a,b trains in several engines (each episode in one, drawn from the seed; every
    evaluation in each); --randomize varies physics or disturbances per episode. The run folder holds config.json (resolved configuration and versions), progress.csv
    (one row per training episode and per evaluation), checkpoints/ and, when finished,
    policy.json + policy.npz (the policy as data, to share) and model.zip (a pickle, to go on
    training). Ctrl-C or a kill loses at most the steps since the last checkpoint:
    'biped-bench train --resume RUN' goes on from there; one process trains a run at a time. An SBX preset (-sbx, td3/sprint,
    td3/sprint-small) runs on one CPU, the idlest free one, so that a seed gives the same
    curve anywhere; pin it yourself with taskset -c N.

    --tensorboard DIR also logs the run for TensorBoard, into DIR/RUN-NAME ('tensorboard
    --logdir DIR'): SB3's own scalars (rollout/ep_rew_mean, train/* losses, time/fps), each
    training episode's rollout/ep_return, ep_distance_m, ep_speed_mps, ep_success, ep_fell and
    time/steps_per_s, each evaluation's eval/return, distance_m, speed_mps, success_rate,
    fall_rate, all against environment steps. The folder is not recorded in the run: give
    --tensorboard DIR again with --resume to go on logging into it (the resume hint repeats it).
    """
    from biped_bench import agents, runs

    try:
        if tensorboard is not None:
            agents.require_tensorboard()  # before anything is made
            check_out_dir(tensorboard, "--tensorboard")
        if resume is not None:
            run = resume
            config = runs.read_config(run)
        else:
            from biped_bench.backends import parse_engine_set

            config = runs.TrainConfig(
                backend=parse_engine_set(backend), algo=agents.check_algo(algo), preset=preset, seed=seed,
                total_steps=steps, overrides=agents.parse_overrides(set_), eval_every_steps=eval_every,
                eval_every_episodes=eval_every_episodes, eval_episodes=eval_episodes,
                checkpoint_every_steps=checkpoint_every, goal_distance_m=goal_distance,
                stop_on_success=stop_on_success, randomize=list(randomize), success_rule=success_rule)
            run = runs.create_run(config, out, name, command=command_line())
    except ValueError as exc:  # a bad engine, preset, field, value, physics setting or --out; not a run
        fail(str(exc))
    from biped_bench.experiments import train as tr  # after the checks: a refusal stays quick

    console.print(f"run folder: [bold]{run}[/]")
    progress, update = _progress(config.total_steps, f"{config.backend} {config.algo}/{config.preset} s{config.seed}",
                                 progress_bar and err.is_terminal)
    try:
        with progress:
            final = tr.train(run, resume=resume is not None, on_update=update, trust=trust, command=command_line(),
                             tensorboard=tensorboard)
    except ValueError as exc:  # RunError (finished, locked, corrupt), an untrusted checkpoint
        fail(str(exc))
    except KeyboardInterrupt as exc:
        from rich.markup import escape

        again = f" --tensorboard {tensorboard}" if tensorboard is not None else ""
        try:  # what a resume starts from, read back from the run: the truth, not a hope
            at = runs.resume_point(run)
            start = f"a resume starts from step {at} (its last checkpoint)" if at else "a resume starts from step 0: no checkpoint yet"
        except ValueError as why:
            start = f"its checkpoint cannot be read ({why})"
        unrecorded = ("" if getattr(exc, "status_recorded", True)
                      else f"; status.json could not be updated ({getattr(exc, 'status_error', '?')})")
        err.print(f"[yellow]interrupted[/]: {escape(str(run))}: {escape(start)}{escape(unrecorded)}; "
                  f"resume with: biped-bench train --resume {escape(str(run))}{escape(again)}", highlight=False)
        raise typer.Exit(130)
    except Exception as exc:
        if getattr(exc, "status_recorded", False):
            where = f"recorded in {run}/status.json"
        elif hasattr(exc, "status_error"):
            where = f"NOT recorded: writing {run}/status.json failed too ({exc.status_error})"
        else:
            where = f"not recorded in {run}/status.json: it failed before training began"
        fail(f"training failed: {type(exc).__name__}: {exc} ({where})", code=1)
    fe = final["final_eval"]
    console.print(f"finished: {final['timesteps']} steps, {final['episodes']} episodes, {final['wall_s']:.0f} s; "
                  f"final evaluation: return {fe['return']:.1f}, distance {fe['distance_m']:.2f} m, "
                  f"success {fe['success_rate']:.0%}")
    if final["first_walk_timesteps"] is not None:
        console.print(f"first walked the goal in every evaluation episode after {final['first_walk_timesteps']} steps "
                      f"({final['first_walk_wall_s']:.0f} s)")
    if final["robust_walk_timesteps"] is not None:
        console.print(f"first walked robustly (at least 9 of 10 fresh episodes in every training engine) after "
                      f"{final['robust_walk_timesteps']} steps ({final['robust_walk_wall_s']:.0f} s)")
    if final.get("episodes_by_backend"):
        console.print("episodes per engine: " + ", ".join(f"{b} {n}" for b, n in final["episodes_by_backend"].items()))


@app.command("eval")
def evaluate(
    run: Path = typer.Argument(..., help="A run folder made by 'biped-bench train'."),
    backend: Optional[str] = typer.Option(None, help="One engine to evaluate on (default: the run's own); for several, 'biped-bench transfer RUN --backends a,b'."),
    episodes: int = typer.Option(10, min=1, max=10_000, help="Deterministic episodes, at most 10,000."),
    seed: int = typer.Option(0, min=0, max=2 ** 31 - 1, help="Seed of the first episode's reset noise (episode i uses seed + i, at most 2**31-1)."),
    out: Optional[Path] = typer.Option(None, help=f"Output folder (default: {DEFAULT_OUT_ROOT}/eval/RUN-POLICY-TASK/ENGINE-seedS-nN); never a run folder or inside one, which eval never writes."),
    overwrite: bool = typer.Option(False, help="Replace a finished evaluation in the output folder."),
    physics: list[str] = typer.Option([], "--physics", help="Change a physics setting of the run's task, e.g. --physics mujoco_contact_timeconst_s=0.002 (null: the default); the default folder's name says so."),
    perturb: list[str] = typer.Option([], "--perturb", help="Disturb the episodes, e.g. --perturb push_ns=0.2 --perturb push_at_s=2 (action_delay_steps, torque_noise_nm, obs_noise, push_ns, push_at_s); recorded in the manifest."),
    trust: bool = typer.Option(False, "--trust", help=TRUST_HELP),
) -> None:
    """Evaluate a run's policy deterministically; writes eval.csv and trajectory.csv.

    eval.csv has one row per episode (return, distance, speed, fall, success = walked the goal
    distance without a fall); trajectory.csv one row per control step (time, waist x and z,
    every joint angle and velocity, both foot contacts, the four torques).
    """
    from biped_bench import runs
    from biped_bench.experiments import evaluate as ev
    from biped_bench.io import ResultExistsError

    if backend and len(backend.split(",")) > 1:  # it evaluated the first engine alone, saying nothing
        fail(f"--backend {backend}: eval evaluates on one engine; for several, run "
             f"'biped-bench transfer {run} --backends {backend}' (or one eval per engine)")
    engine = _backends(backend)[0] if backend else None
    try:
        ev.check_counts(episodes, seed)
        config = runs.read_config(run)
        engine = engine or config.backends[0]
        changes = {**ev.parse_physics(physics), **ev.parse_perturb(perturb)}
        _say_version_drift([run])
        with err.status(f"evaluating {run.name} on {engine}: {episodes} episodes"):
            out, eps = ev.evaluate_run(run, engine, episodes, seed, out, overwrite,
                                       command=command_line(), physics=changes, trust=trust)
    except (ValueError, ResultExistsError) as exc:  # RunError, bad --physics or --out, an untrusted pickle
        fail(str(exc))
    files = [out / "eval.csv", out / "trajectory.csv"]
    table = Table(title=f"{run.name}: trained on {config.backend}, evaluated on {engine}{ev.physics_tag(changes)}")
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


@app.command()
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

    from biped_bench.experiments import transfer as tf
    from biped_bench.experiments.evaluate import check_counts, parse_perturb, parse_physics, physics_tag
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    engines = _backends(backends)
    try:
        check_counts(episodes, seed)
        changes = {**parse_physics(physics), **parse_perturb(perturb)}
    except ValueError as exc:
        fail(str(exc))
    if train and len(paths) != 1:
        fail(f"--train trains into one folder: give exactly one PATH (got {len(paths)})")
    try:
        if train:
            from biped_bench.experiments.sweep import parse_seeds

            parse_seeds(seeds)
        else:
            _say_version_drift(paths)
        prepare_out_dir(out, overwrite)
    except (ValueError, ResultExistsError) as exc:
        fail(str(exc))
    if train:
        from biped_bench.experiments.sweep import sweep_args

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


@app.command()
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
    from biped_bench.experiments import transfer as tf
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.paths import relative_to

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


@app.command()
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
    from biped_bench.experiments import transfer as tf
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    engines = _backends(backends)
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
    from biped_bench.paths import relative_to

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


@app.command()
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
    from biped_bench.experiments import robustness as rb
    from biped_bench.experiments.sweep import default_workers
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.randomize import parse_ranges

    engines = _backends(backends)
    try:
        params = parse_ranges(param, grid=True)
        rb.check_grid(params, engines)
        _say_version_drift(paths)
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


@app.command()
def gait(
    runs: list[Path] = typer.Argument(..., help="Run folders (one per engine, say), or folders holding them."),
    reference: Optional[Path] = typer.Option(None, help="A reference gait CSV to overlay (t_s or gait_phase, hip_rad, knee_rad; see biped_bench/analysis/gait.py)."),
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
    from biped_bench.analysis import gait as ga
    from biped_bench.experiments import evaluate as ev
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.runs import find_runs, read_config

    try:
        found = find_runs(runs)
        configs = {run: read_config(run) for run in found}
        changes = {**ev.parse_physics(physics), **ev.parse_perturb(perturb)}
        ref = ga.read_reference(reference) if reference else None
        _say_version_drift(found)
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


@app.command()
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
    from biped_bench.experiments import speed as sp
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.runs import find_runs, read_config

    engines = _backends(backends)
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


@app.command()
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
    friction.png and accuracy.md. The module biped_bench/experiments/accuracy.py says how each test
    is built and why.
    """
    from biped_bench.experiments import accuracy as acc
    from biped_bench.experiments import speed as sp
    from biped_bench.io import ResultExistsError, atomic_write_text, finish_out_dir, prepare_out_dir, write_csv

    engines = _backends(backends)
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


@app.command()
def bench(
    quick: bool = typer.Option(True, "--quick/--full", help="--quick (default): three seeds per engine, TD3 with the sprint-small preset (needs SBX), each stopped once it walks, under 10 minutes on 2 cores. --full: the reference benchmark, the paper's DDPG (ddpg/paper-jax, on SBX) with 10 seeds per engine; --full --preset paper --seeds 0-4 is SB3's, as in results/reference."),
    out: Path = typer.Option(default_out("bench"), help="Results folder: runs/, curves/, speed/, transfer/, gait/, report.md."),
    workers: Optional[int] = typer.Option(None, min=1, help="Parallel training runs (default: one per core)."),
    backends: Optional[str] = typer.Option(None, help="Engines (default: all three)."),
    seeds: Optional[str] = typer.Option(None, help="Seeds, e.g. 0-4 (default: the plan's)."),
    steps: Optional[int] = typer.Option(None, min=1, help="Training steps per run (default: the plan's)."),
    preset: Optional[str] = typer.Option(None, help="The algorithm's preset (default: the plan's), e.g. --full --preset paper: the paper's DDPG on SB3 (torch)."),
    set_: list[str] = typer.Option([], "--set", help="Override a preset field in every run, as in 'biped-bench train'. " + BOUNDS_HELP),
) -> None:
    """The whole pipeline in one command: train every engine x seed, then curves, speed,
    transfer, gait and the report.

    Each step is the biped-bench command of its own name, run into a sub-folder of --out; an
    interrupted bench (Ctrl-C, or SIGTERM, which reaches its training runs too), run again,
    resumes its unfinished runs and keeps every finished step. bench.json records each session's
    wall-clock and the total, which the report shows.
    """
    from biped_bench.experiments import bench as bn
    from biped_bench.runs import RunLockedError

    import dataclasses

    plan = bn.PLANS["quick" if quick else "full"]
    changes = {k: v for k, v in (("backends", backends), ("seeds", seeds), ("steps", steps), ("preset", preset))
               if v is not None}
    if set_:
        changes["overrides"] = (*plan.overrides, *set_)
    plan = dataclasses.replace(plan, **changes)
    if backends:
        _backends(backends)
    try:
        check_out_dir(out)
        if preset or set_:
            from biped_bench import agents

            # With --set, checked in full (the constructor's signature: SB3 or SBX is imported), so that
            # a bad or out-of-bounds value is refused before bench.json or any run is written.
            agents.resolve(plan.algo, plan.preset, agents.parse_overrides(list(plan.overrides)), check=bool(set_))
        if seeds:
            from biped_bench.experiments.sweep import parse_seeds

            parse_seeds(seeds)
    except ValueError as exc:
        fail(str(exc))
    try:
        result = bn.bench(plan, out, workers, echo=lambda text: err.print(f"[bold cyan]{text}[/]"))
    except RunLockedError as exc:  # another bench is writing this folder
        fail(str(exc), code=1)
    except RuntimeError as exc:  # a step failed
        fail(f"{exc}; what finished is kept in {out}; run the same command again to go on", code=1)
    except KeyboardInterrupt:
        err.print(f"[yellow]interrupted[/]: every finished step and run is kept in {out}; "
                  "run the same command again to go on")
        raise typer.Exit(130)
    sessions = f" ({result['sessions']} sessions)" if result["sessions"] > 1 else ""
    console.print(f"bench {plan.name} finished: {result['total_s'] / 60:.1f} min of wall-clock in all{sessions}; "
                  "this session: " + ", ".join(f"{k} {v:.0f} s" for k, v in result["timings_s"].items()))
    console.print(f"report: {out / 'report.md'} and {out / 'report.html'}")


@app.command()
def status(
    paths: list[Path] = typer.Argument(..., help="Run folders, or folders holding them: a sweep's or a bench's runs/, or the bench folder itself."),
    as_json: bool = typer.Option(False, "--json", help="Print the rows and the summary as JSON (for scripts) instead of a table."),
) -> None:
    """Where the runs of a sweep or a bench stand: each run's state, steps, first and robust walk,
    best and last evaluation and rate; then how many walked and the hours of one core the rest
    needs at the runs' median rate (an upper bound: runs that stop at their first walk end
    sooner).

    It reads status.json and progress.csv and writes nothing, so it can watch a folder being
    trained, from another shell. A run whose status says running but that no process holds is
    "dead" (killed, or its machine lost): `train --resume` it, or run the sweep again.
    """
    import json

    from rich.markup import escape

    from biped_bench.experiments import status as st

    try:
        rows = st.statuses(paths)
    except ValueError as exc:
        fail(str(exc))
    info = st.summary(rows)
    if as_json:
        print(json.dumps({"runs": st.as_dicts(rows), "summary": info}, indent=2))
        return

    def num(v: float | int | None, fmt: str = "{:,}") -> str:
        return "-" if v is None else fmt.format(v)

    colour = {"finished": "green", "running": "cyan", "not started": "dim", "dead": "red", "failed": "red", "unreadable": "red",
              "interrupted": "yellow", "created": "white"}
    table = Table(title=f"{len(rows)} runs")
    for col in ("run", "state", "steps", "of", "first walk", "robust walk", "best eval", "at", "last eval",
                "steps/s", "hours"):
        table.add_column(col, justify="left" if col in ("run", "state") else "right")
    for r in rows:
        state = f"[{colour.get(r.state, 'white')}]{r.state}[/]" + (f": {escape(r.error)}" if r.error else "")
        table.add_row(escape(r.run), state, num(r.steps), num(r.total_steps), num(r.first_walk_steps),
                      num(r.robust_walk_steps), num(r.best_success, "{:.0%}"), num(r.best_at_steps),
                      num(r.last_success, "{:.0%}"), num(r.steps_per_s, "{:.0f}"), f"{r.wall_s / 3600:.2f}")
    console.print(table)
    states = ", ".join(f"{n} {k}" for k, n in sorted(info["states"].items()))
    line = (f"{states}; {info['walked']} of {info['runs']} walked (first walk), {info['walked_robustly']} robustly; "
            f"{info['steps_done']:,} steps done, {info['steps_left']:,} to go")
    if info["core_hours_left"] is not None and info["steps_left"]:
        line += (f" at most, {info['core_hours_left']:.1f} h of one core at the runs' median "
                 f"{info['median_steps_per_s']:.0f} steps/s")
        if info["expected_core_hours_left"] is not None:
            line += (f"; about {info['expected_core_hours_left']:.1f} h if each run takes the "
                     f"{info['finished_mean_steps']:,.0f} steps the finished ones took on average")
    console.print(line)


@app.command()
def video(
    paths: list[Path] = typer.Argument(..., help="Finished run folders (one row each), or a folder holding them (at most 6 runs)."),
    backends: str = typer.Option("all", help="Engines to run each policy in (the columns), comma-separated, or 'all'."),
    seed: int = typer.Option(0, min=0, max=2**31 - 1, help="Reset seed of the first episode, 0 to 2**31-1; episode i uses seed + i, as 'biped-bench eval --seed' numbers them."),
    episodes: int = typer.Option(1, min=1, max=20, help="Episodes to film, one MP4 (and GIF) each."),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Film at most this many control steps (50 Hz) of each episode (default: all of it, up to 1600)."),
    gif: bool = typer.Option(True, "--gif/--no-gif", help="Also write an animated GIF (coarser: for a page or a README)."),
    gif_max_mb: float = typer.Option(5.0, min=0.1, help="Largest GIF (MB): fewer frames and smaller panels until it fits."),
    panel_width: int = typer.Option(360, min=160, max=1920, help="Width of one engine's panel in the MP4 (pixels; 16:9)."),
    out: Path = typer.Option(default_out("video"), help="Folder for video-seedS.mp4, video-seedS.gif, events.csv and manifest.json."),
    overwrite: bool = typer.Option(False, help="Replace a finished video in --out."),
    progress_bar: bool = typer.Option(True, "--progress/--no-progress", help="Show a live progress bar."),
    trust: bool = typer.Option(False, "--trust", help=TRUST_HELP),
) -> None:
    """Film each run's policy in every engine, side by side and in step, from the same start.

    One panel per engine (columns) and one row per run: pass one run trained on each engine
    and the film is the transfer matrix (rows = trained on, columns = evaluated on). The frame
    where a row's engines' waists first part by more than 5 cm is framed, each fall and goal is
    marked in its panel and on the timeline, and events.csv lists them (step, time, distance,
    return). Frames come from biped-bench's own renderer, drawn from each engine's state: the
    same state gives the same pixels in every engine, so what differs is the physics.
    MP4 (H.264, 50 frames/s, real time) through PyAV; the GIF at 12.5 frames/s.
    """
    from biped_bench.experiments import video as vid
    from biped_bench.io import ResultExistsError
    from biped_bench.render.frame import View

    engines = _backends(backends)
    _say_version_drift(paths)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    label = {"simulate": "simulating episodes", "film": "drawing and encoding frames"}
    task: dict[str, int] = {}
    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        TextColumn("left"), TimeRemainingColumn(), console=err,
                        disable=not (progress_bar and err.is_terminal))

    def on_step(phase: str, done: int, total: int) -> None:
        if phase not in task or done == 1:  # one bar for the episodes, one per film
            task[phase] = progress.add_task(label[phase], total=total)
        progress.update(task[phase], completed=done)

    try:
        with progress:
            result = vid.make_video(paths, engines, seed, episodes, out, overwrite, command_line(), max_steps,
                                    trust, gif, View(panel_width, int(round(panel_width * 9 / 16))),
                                    int(gif_max_mb * 1e6), on_step=on_step)
    except (ValueError, ResultExistsError) as exc:  # no runs, unfinished, too many, untrusted, --out taken
        fail(str(exc))
    table = Table(title=f"Events (waists more than {vid.PART_THRESHOLD_M * 100:g} cm apart: the engines part)")
    for col in ("seed", "policy", "engine", "event", "t (s)", "distance (m)"):
        table.add_column(col, justify="left" if col in ("policy", "engine", "event") else "right")
    for ev in result["events"]:
        dist = ev["distance_m"]
        table.add_row(str(ev["seed"]), ev["policy"], ev["engine"], ev["event"], f"{ev['t_s']:.2f}",
                      "" if dist is None else f"{dist:.2f}")
    console.print(table)
    for film in result["films"]:
        gif_note = f", {film['gif']} ({film['gif_bytes'] / 1e6:.1f} MB)" if "gif" in film else ""
        console.print(f"wrote {result['out'] / film['mp4']} ({film['frames']} frames){gif_note}")


@app.command("export")
def export(
    paths: list[Path] = typer.Argument(..., help="Finished run folders, or folders holding them (searched recursively)."),
    trust: bool = typer.Option(False, "--trust", help=TRUST_HELP),
) -> None:
    """Export each finished run's policy as data: policy.json (the network, observation and
    action handling) and policy.npz (its weights), which eval, transfer and gait replay without
    opening model.zip. Runs trained by this version export it themselves; this is for older
    runs. Runs that have it already are skipped.
    """
    from biped_bench import runs

    try:
        found = runs.find_runs(paths)
    except ValueError as exc:
        fail(str(exc))
    failed = 0
    for run in found:
        if runs.has_policy(run):
            console.print(f"{run}: has policy.json already, skipped")
            continue
        try:
            policy = runs.export_run_policy(run, trust)
        except ValueError as exc:
            err.print(f"[bold red]error:[/] {exc}", highlight=False)
            failed += 1
            continue
        console.print(f"{run}: wrote policy.json and policy.npz (sha256 {policy['sha256'][:12]})")
    if failed:
        raise typer.Exit(2)


@app.command("pack")
def pack_command(
    src: Path = typer.Argument(..., help="A results folder: a bench's, a sweep's, a run's, or any folder of results."),
    out: Path = typer.Option(..., "--out", help="The new folder for the copy (it must not exist: pack never writes over one)."),
    policies: str = typer.Option("all", help="Whose policies to keep: 'all', 'none', or seeds ('0', '0-2', '0,3'). "
                                 "The other runs keep their config, curves and evaluations, not their weights."),
    trajectories: bool = typer.Option(False, "--trajectories/--no-trajectories",
                                      help="Keep the evaluations' trajectory.csv (megabytes each; eval remakes them)."),
    train_rows: bool = typer.Option(True, "--train-rows/--no-train-rows",
                                    help="Keep the training episodes' rows of each run's progress.csv (about nine "
                                    "tenths of its bytes; curves, time-to-walk and report read only the evaluation rows)."),
) -> None:
    """Copy a results folder as data only, to commit or share: CSV, JSON, PNG, Markdown, HTML,
    policy weights and films; no checkpoints, model.zip, logs or locks, and no unfinished runs
    (they could not be resumed without their checkpoints; a seeded run repeats when started
    again).

    Each kept run gets the evaluations 'transfer' cached for it (under out/eval/) in its own
    eval/ folder, so the transfer matrix of the copy is rebuilt without its policies. The copy
    is written beside --out and renamed into place when whole; pack.json lists what was left
    out. To go on with a packed bench: copy it under out/ and run the same bench command there.
    """
    from biped_bench.experiments.pack import pack
    from biped_bench.io import ResultExistsError
    from biped_bench.paths import check_out_dir, command_line

    from rich.markup import escape

    try:
        check_out_dir(out)
        record = pack(src, out, policies=policies, trajectories=trajectories, command=command_line(),
                      train_rows=train_rows, note=lambda text: err.print(f"[yellow]note:[/] {escape(text)}", highlight=False))
    except ResultExistsError as exc:
        fail(str(exc), code=1)
    except ValueError as exc:  # a bad folder, --policies, or a broken manifest.json (named)
        fail(str(exc))
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: pack removed its part-copy
        err.print(f"[yellow]interrupted[/]: pack stopped; its part-copy is removed and {escape(str(out))} was not made",
                  highlight=False)
        raise typer.Exit(130)
    left = record["runs_left_out"]
    console.print(f"packed {len(record['runs_packed'])} finished runs and {record['files']} files into {out}"
                  + (f"; {len(record['evaluations_added'])} cached evaluations added to their runs' eval/"
                     if record["evaluations_added"] else ""))
    if left:
        console.print(f"[yellow]left out {len(left)} unfinished runs[/]: "
                      + ", ".join(f"{r} ({s})" for r, s in left.items()))
    if record["policies_left_out"]:
        console.print(f"policies left out (--policies {policies}): {len(record['policies_left_out'])} runs")
    if record["train_rows_left_out"]:
        console.print(f"training rows left out of progress.csv (--no-train-rows): {record['train_rows_left_out']:,}")
    if record["files_left_out"]:
        console.print("not copied: " + ", ".join(f"{n} {k}" for k, n in record["files_left_out"].items()))


def _register_commands_defined_elsewhere() -> None:
    """Commands whose typer functions live beside their experiment (those modules import
    nothing heavy at import time, so --help stays quick)."""
    from biped_bench.experiments.curves import curves_command
    from biped_bench.experiments.report import report_command
    from biped_bench.experiments.sweep import sweep_command

    app.command("sweep")(sweep_command)
    app.command("curves")(curves_command)
    app.command("report")(report_command)


_register_commands_defined_elsewhere()


def main() -> None:
    """``biped-bench``: the app, where a command's write that fails for the machine's sake (a full or
    read-only disk, a quota, no permission) is one line naming the file and why, exit status 1, in
    place of a traceback; in one place, not a try/except in every command."""
    from biped_bench.interrupt import command_line_process

    command_line_process()  # after a stop signal, the rest are ignored until the process ends
    try:
        app()
    except OSError as exc:
        message = disk_error_message(exc)
        if message is None:
            raise
        from rich.markup import escape

        err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
        sys.exit(1)


if __name__ == "__main__":
    main()
