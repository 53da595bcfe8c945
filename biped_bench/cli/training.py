"""Commands of the training group: train, evaluate, sweep, benchmark, status, export."""

from __future__ import annotations

from pathlib import Path
from typing import NoReturn, Optional

import typer
from rich.table import Table

from biped_bench.agents import BOUNDS_HELP
from biped_bench.experiments.training.sweep.grid import MAX_RUNS, MAX_SEEDS
from biped_bench.experiments.training.sweep.table import EXIT_INTERRUPTED
from biped_bench.store.paths import DEFAULT_OUT_ROOT, check_out_dir, command_line, default_out
from biped_bench.cli.app import (ROBOT_HELP, TENSORBOARD_HELP, TRUST_HELP, app, console, engine_list, err, fail, live_progress,
                                 robot_ref, say_version_drift)

PANEL = 'Training'


RANDOMIZE_HELP = ("Domain randomisation: draw this setting anew for every training episode, uniform on "
                  "[LO, HI], from the run's seed (repeatable, and a resume goes on with the same sequence); "
                  "evaluations stay on the nominal settings. Repeat it for several. Settings: friction, "
                  "mass_scale, waist_mass_scale, thigh_mass_scale, shank_mass_scale (each body part's on top), "
                  "contact_timeconst_s (s; pybullet, mujoco and drake with its sap solver only: left out of a multi-engine run's other episodes, refused by a run in none of them), "
                  "gravity_mps2, action_delay_steps, torque_noise_nm, obs_noise, push_ns, push_at_s.")


TRAIN_HELP = """Train DDPG (or TD3, SAC) on the walker in one engine, or several; writes a run folder.

--backend a+b trains in several engines (each episode in one, drawn from the seed; every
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


@app.command(rich_help_panel=PANEL, help=TRAIN_HELP)
def train(
    backend: str = typer.Option("mujoco", help="Engine: pybullet, mujoco or dart; or several joined by '+', 'pybullet+mujoco+dart' (or 'all'; 'a,b' is accepted too): each training episode then runs in one of them, drawn from the seed, and every evaluation runs in each."),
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
    success_rule: str = typer.Option("eval", help="When a run walks: 'eval' (an evaluation's episodes all walk the goal without a fall), 'robust' (then also at least 9 of 10 fresh episodes, in every training engine) or 'strict' (then all 10, in every training engine)."),
    randomize: list[str] = typer.Option([], "--randomize", metavar="NAME=LO:HI", help=RANDOMIZE_HELP),
    robot: str = typer.Option("walker", metavar="NAME|FOLDER", help=ROBOT_HELP),
    resume: Optional[Path] = typer.Option(None, help="Resume this interrupted run folder from its last checkpoint (other options are ignored)."),
    progress_bar: bool = typer.Option(True, "--progress/--no-progress", help="Show a live progress bar."),
    trust: bool = typer.Option(False, "--trust", help="With --resume: open a checkpoint (pickles) this machine did not write. A pickle runs code when opened."),
    tensorboard: Optional[Path] = typer.Option(None, "--tensorboard", metavar="DIR", help=TENSORBOARD_HELP),
) -> None:
    """``biped-bench train`` (its help: TRAIN_HELP): a thin parser of :func:`biped_bench.experiments.training.train.resume`."""
    from biped_bench import agents
    from biped_bench.store import runs

    try:  # a bad engine, preset, field, value, physics setting or --out: refused, not a run
        if tensorboard is not None:
            agents.require_tensorboard()  # before anything is made
            check_out_dir(tensorboard, "--tensorboard")
        if resume is not None:
            run, config = resume, runs.read_config(resume)
        else:
            config = _train_config(backend, algo, preset, seed, steps, set_, eval_every, eval_every_episodes,
                                   eval_episodes, checkpoint_every, goal_distance, stop_on_success, randomize,
                                   success_rule, robot)
            run = runs.create_run(config, out, name, command=command_line())
    except ValueError as exc:
        fail(str(exc))
    from biped_bench.experiments.training import train as tr  # after the checks: a refusal stays quick

    console.print(f"run folder: [bold]{run}[/]")
    progress, update = live_progress(config.total_steps, f"{config.backend} {config.algo}/{config.preset} s{config.seed}",
                                     progress_bar and err.is_terminal)
    try:
        with progress:
            result = tr.resume(run, trust=trust, on_update=update, tensorboard=tensorboard, command=command_line(),
                               fresh=resume is None)
    except ValueError as exc:  # RunError (finished, locked, corrupt), an untrusted checkpoint
        fail(str(exc))
    except KeyboardInterrupt as exc:
        err.print(tr.interrupted_line(run, tensorboard, exc), highlight=False)
        raise typer.Exit(130)
    except Exception as exc:
        fail(f"training failed: {type(exc).__name__}: {exc} ({tr.fault_where(run, exc)})", code=1)
    for line in tr.finished_lines(result.summary):
        console.print(line)


def _train_config(backend: str, algo: str, preset: str, seed: int, steps: int, set_: list[str], eval_every: int,
                  eval_every_episodes: int, eval_episodes: int, checkpoint_every: int, goal_distance: float,
                  stop_on_success: bool, randomize: list[str], success_rule: str, robot: str = "walker"):
    """The TrainConfig of ``train``'s options (ValueError for a bad one)."""
    from biped_bench import agents
    from biped_bench.backends import parse_engine_set
    from biped_bench.store import runs

    return runs.TrainConfig(
        backend=parse_engine_set(backend), algo=agents.check_algo(algo), preset=preset, seed=seed,
        total_steps=steps, overrides=agents.parse_overrides(set_), eval_every_steps=eval_every,
        eval_every_episodes=eval_every_episodes, eval_episodes=eval_episodes,
        checkpoint_every_steps=checkpoint_every, goal_distance_m=goal_distance,
        stop_on_success=stop_on_success, randomize=list(randomize), success_rule=success_rule,
        robot=robot_ref(robot))


@app.command("eval", rich_help_panel=PANEL)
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
    from biped_bench.store import runs
    from biped_bench.experiments.training import evaluate as ev
    from biped_bench.store.io import ResultExistsError

    if backend and len(backend.replace("+", ",").split(",")) > 1:  # it evaluated the first engine alone, saying nothing
        fail(f"--backend {backend}: eval evaluates on one engine; for several, run "
             f"'biped-bench transfer {run} --backends {backend.replace('+', ',')}' (or one eval per engine)")
    engine = engine_list(backend)[0] if backend else None
    try:
        ev.check_counts(episodes, seed)
        config = runs.read_config(run)
        engine = engine or config.backends[0]
        changes = {**ev.parse_physics(physics), **ev.parse_perturb(perturb)}
        say_version_drift([run])
        _say_replay_note(run)
        with err.status(f"evaluating {run.name} on {engine}: {episodes} episodes"):
            out, eps = ev.evaluate_run(run, engine, episodes, seed, out, overwrite,
                                       command=command_line(), physics=changes, trust=trust)
    except (ValueError, ResultExistsError) as exc:  # RunError, bad --physics or --out, an untrusted pickle
        fail(str(exc))
    title = f"{run.name}: trained on {config.backend}, evaluated on {engine}{ev.physics_tag(changes)}"
    console.print(ev.episodes_table(eps, title))
    console.print(f"wrote {out / 'eval.csv'} and {out / 'trajectory.csv'}")


def _say_replay_note(run: Path) -> None:
    """One yellow line on stderr where ``run`` was trained on another walker than this checkout's."""
    from rich.markup import escape

    from biped_bench.model.versions import replay_note
    from biped_bench.store import runs

    note = replay_note(runs.read_config_json(run), run.name)
    if note is not None:
        err.print(f"[yellow]{escape(note)}[/]", highlight=False)


@app.command(rich_help_panel=PANEL)
def bench(
    quick: bool = typer.Option(True, "--quick/--full", help="--quick (default): three seeds per engine, TD3 with the sprint-small preset (needs SBX), each stopped once it walks, under 10 minutes on 2 cores. --full: the reference benchmark, the paper's DDPG (ddpg/paper-jax, on SBX) with 10 seeds per engine; --full --preset paper --seeds 0-4 is SB3's, as in results/reference."),
    out: Path = typer.Option(default_out("bench"), help="Results folder: runs/, curves/, speed/, transfer/, gait/, report.md."),
    workers: Optional[int] = typer.Option(None, min=1, help="Parallel training runs (default: one per core)."),
    backends: Optional[str] = typer.Option(None, help="Engines (default: all three)."),
    seeds: Optional[str] = typer.Option(None, help="Seeds, e.g. 0-4 (default: the plan's)."),
    steps: Optional[int] = typer.Option(None, min=1, help="Training steps per run (default: the plan's)."),
    preset: Optional[str] = typer.Option(None, help="The algorithm's preset (default: the plan's), e.g. --full --preset paper: the paper's DDPG on SB3 (torch)."),
    set_: list[str] = typer.Option([], "--set", help="Override a preset field in every run, as in 'biped-bench train'. " + BOUNDS_HELP),
    robot: str = typer.Option("walker", metavar="NAME|FOLDER", help=ROBOT_HELP + " Another robot's bench trains TD3 with rl-zoo3's hyperparameters (--quick: td3/zoo-sprint, 2 seeds x 30,000 steps; --full: td3/zoo, 5 seeds x 1e6 steps), transfers to drake and gymnasium too where installed, and skips the walker's gait step."),
) -> None:
    """The whole pipeline in one command: train every engine x seed, then curves, speed,
    transfer, gait and the report.

    Each step is the biped-bench command of its own name, run into a sub-folder of --out; an
    interrupted bench (Ctrl-C, or SIGTERM, which reaches its training runs too), run again,
    resumes its unfinished runs and keeps every finished step. bench.json records each session's
    wall-clock and the total, which the report shows.
    """
    from biped_bench.experiments.training import bench as bn
    from biped_bench.store.runs import RunLockedError

    if backends:
        engine_list(backends)
    try:
        check_out_dir(out)
        plan = bn.plan_of(quick, backends, seeds, steps, preset, set_, robot)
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
    for line in bn.finished_lines(plan, result, out):
        console.print(line)


@app.command(rich_help_panel=PANEL)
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

    from biped_bench.experiments.training import status as st

    try:
        rows = st.statuses(paths)
    except ValueError as exc:
        fail(str(exc))
    info = st.summary(rows)
    if as_json:
        print(json.dumps({"runs": st.as_dicts(rows), "summary": info}, indent=2))
        return

    console.print(st.status_table(rows))
    console.print(st.summary_line(info))


@app.command("export", rich_help_panel=PANEL)
def export(
    paths: list[Path] = typer.Argument(..., help="Finished run folders, or folders holding them (searched recursively)."),
    trust: bool = typer.Option(False, "--trust", help=TRUST_HELP),
) -> None:
    """Export each finished run's policy as data: policy.json (the network, observation and
    action handling) and policy.npz (its weights), which eval, transfer and gait replay without
    opening model.zip. Runs trained by this version export it themselves; this is for older
    runs. Runs that have it already are skipped.
    """
    from biped_bench.store import runs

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


@app.command("sweep", rich_help_panel=PANEL, help=SWEEP_HELP)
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
    success_rule: str = typer.Option("eval", help="When a run walks: 'eval' (an evaluation's episodes all walk), 'robust' (then also 9 of 10 fresh episodes in every training engine) or 'strict' (then all 10, in every training engine)."),
    randomize: list[str] = typer.Option([], "--randomize", metavar="NAME=LO:HI", help="Domain randomisation in every run (see 'biped-bench train --help')."),
    robot: str = typer.Option("walker", metavar="NAME|FOLDER", help=ROBOT_HELP),
    tensorboard: Optional[Path] = typer.Option(None, "--tensorboard", metavar="DIR", help="Log every run for TensorBoard into DIR/ENGINE-ALGO-PRESET-sSEED, one sub-folder per run, named as its run folder ('tensorboard --logdir DIR' compares them); resumed runs log on into theirs. Needs pip install 'biped-bench\\[tensorboard]'."),
) -> None:
    """``biped-bench sweep`` (its help: SWEEP_HELP): a thin parser of
    :class:`~biped_bench.experiments.training.sweep.SweepSpec` for its ``run``."""
    from biped_bench.experiments.training.sweep import SweepRefusedError, SweepSpec, default_workers, plan, run
    from biped_bench.experiments.training.sweep.folder import _plural
    from biped_bench.store import runs

    _sweep_stops()
    spec = SweepSpec(out=out, backends=backends, algos=algos, presets=presets, seeds=seeds, steps=steps,
                     workers=workers, executor=executor, address=address, retries=retries, overrides=tuple(set_),
                     eval_every=eval_every, eval_episodes=eval_episodes, checkpoint_every=checkpoint_every,
                     stop_on_success=stop_on_success, success_rule=success_rule, randomize=tuple(randomize),
                     tensorboard=tensorboard, robot=robot)  # a name; a folder as the user typed it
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
        _sweep_interrupted(exc, out)
    _print_sweep(result)


def _sweep_stops() -> None:
    """From here on a stop signal exits the sweep with 130, whenever it comes (and the failpoint
    that sends one as the command starts)."""
    import os
    import signal

    from biped_bench.experiments.training.sweep import SIGNAL_AT_START_ENV
    from biped_bench.process.interrupt import catch_stop_signals

    catch_stop_signals()
    if os.environ.get(SIGNAL_AT_START_ENV):
        os.kill(os.getpid(), signal.SIGTERM)


def _sweep_interrupted(exc: BaseException, out: Path) -> NoReturn:
    """A stopped sweep: what is kept and how to go on; exit status 130."""
    from biped_bench.experiments.training.sweep.local import _signal_again_failpoint

    err.print(f"[yellow]interrupted[/] ({exc}): {out}/sweep.csv has what is known; every run folder is "
              "resumable: run the same command again to go on", highlight=False)
    _signal_again_failpoint()  # where a second SIGTERM once ended the process with -15
    raise typer.Exit(EXIT_INTERRUPTED)


def _print_sweep(result) -> None:
    """The sweep's table on stdout; exit status 1 (said on stderr) if a run failed."""
    from biped_bench.experiments.training.sweep import LOG_NAME, results_table

    rows, counts = result.rows, result.counts
    console.print(results_table(rows, f"sweep: {len(rows)} runs in {result.wall_s:.0f} s: "
                                      + ", ".join(f"{n} {s}" for s, n in counts.items())))
    console.print(f"wrote {result.out / 'sweep.csv'}", highlight=False)
    if result.failed:
        err.print(f"[bold red]{result.failed} run(s) failed[/]; see the error column of sweep.csv and each "
                  f"run's {LOG_NAME}; rerun the same command to retry them")
        raise typer.Exit(1)
