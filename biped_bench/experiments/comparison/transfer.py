"""``biped-bench transfer``: sim-to-sim transfer, train on one engine, evaluate on every engine.

The matrix has one row per engine trained on (or set of engines, ``pybullet+mujoco``, for runs
trained in several: the other column is then the engine never seen) and one column per engine
evaluated on. Each
cell is the success rate (the walker's: its goal distance without a fall; another robot's: healthy
to its time limit), mean distance and mean return over
every run (seed) trained on the row's engine, each evaluated for N seeded episodes on the
column's engine, with a 95 % confidence interval from a two-level bootstrap (seeds, then
episodes). The transfer gap of a cell is the cell minus its row's diagonal, paired by seed.

Evaluations are read from a run's own ``eval/`` only where its manifest records the run's
current policy (and, where it records them, the same task), else from the evaluation cache,
keyed by policy, walker and task (:func:`~biped_bench.experiments.training.evaluate.evaluation_dir`).
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from biped_bench.analysis.stats import bootstrap_ci, hierarchical_bootstrap_ci
from biped_bench.experiments.training.evaluate import check_counts, evaluation, physics_tag
from biped_bench.experiments.comparison.common import InputError, Note, Result, prepare, replay_notes, to_stderr
from biped_bench.store.paths import command_line, default_out
from biped_bench.store.runs import find_runs, read_config, robots_of, run_state

TRANSFER_COLUMNS = (
    "kind", "train_backend", "eval_backend", "seed", "run", "n_seeds", "episodes",
    "success_rate", "success_low", "success_high",
    "distance_m", "distance_low", "distance_high",
    "return", "return_low", "return_high",
    "gap_success", "gap_success_low", "gap_success_high",
    "gap_distance_m", "gap_distance_low", "gap_distance_high",
)
MATRIX_COLUMNS = tuple(c for c in TRANSFER_COLUMNS if c not in ("kind", "seed", "run"))


def _task(run: Path) -> tuple[str, str, str]:
    """(algorithm, preset, env settings and randomisation as sorted JSON): runs of one task share
    it. JSON, since env settings may nest (physics={...})."""
    c = read_config(run)
    return (c.algo, c.preset, json.dumps({**c.task_env(), "randomize": sorted(c.randomize),
                                          **({"robot_files": r} if (r := c.robot_record()) else {})}, sort_keys=True))


def _evaluations(jobs: list[tuple[Path, str]], episodes: int, seed: int, physics: dict | None, trust: bool,
                 workers: int, progress=None) -> list[list[dict[str, str]]]:
    """``evaluation``'s rows for each (run, engine) job, in the jobs' order, ``workers`` at a time
    (each job writes its own cached folder)."""
    from biped_bench.process.pool import as_completed

    done: dict[int, list[dict[str, str]]] = {}
    calls = [(run, engine, episodes, seed, physics, trust) for run, engine in jobs]
    for k, rows in as_completed(evaluation, calls, workers):
        done[k] = rows
        if progress:
            progress(f"{jobs[k][0].name} on {jobs[k][1]}")
    return [done[k] for k in range(len(jobs))]


def check_runs(paths: Sequence[Path]) -> tuple[list[Path], dict[Path, Any]]:
    """The runs under ``paths`` and their configs, every one read before any evaluation;
    ValueError for a run not finished and for runs of different tasks."""
    runs = find_runs(paths)
    configs = {r: read_config(r) for r in runs}
    unfinished = [f"{r} ({run_state(r)})" for r in runs if run_state(r) != "finished"]
    if unfinished:
        raise ValueError(f"runs not finished (resume them first): {', '.join(unfinished)}")
    tasks = defaultdict(list)
    for r in runs:
        tasks[_task(r)].append(r)
    if len(tasks) > 1:
        groups = "; ".join(f"{t[0]}/{t[1]} {t[2]}: {len(rs)} runs" for t, rs in tasks.items())
        raise ValueError(f"runs of different tasks are mixed together ({groups}): compare one task at a time")
    return runs, configs


def _matrix_row(trained: str, engine: str, cells: list[tuple[int, dict[str, np.ndarray]]],
                diag: dict[int, dict[str, np.ndarray]], n_boot: int) -> dict[str, Any]:
    """One cell of the matrix: success rate, distance (m) and return over seeds and episodes with
    two-level bootstrap intervals, and the gaps to its row's diagonal, paired by seed."""
    row = {"kind": "matrix", "train_backend": trained, "eval_backend": engine, "seed": "", "run": "",
           "n_seeds": len(cells), "episodes": sum(len(v["success"]) for _, v in cells)}
    for key, col in (("success", "success_rate"), ("distance", "distance_m"), ("return", "return")):
        row[col], row[f"{key}_low"], row[f"{key}_high"] = hierarchical_bootstrap_ci(
            [v[key] for _, v in cells], n_boot=n_boot, seed=0)
    for key, name, col in (("success", "gap_success", "gap_success"), ("distance", "gap_distance", "gap_distance_m")):
        gaps = [v[key].mean() - diag[s][key].mean() for s, v in cells if s in diag]
        if gaps:
            row[col], row[f"{name}_low"], row[f"{name}_high"] = bootstrap_ci(gaps, n_boot=n_boot, seed=0)
    return row


def _matrix(episodes_of: dict[tuple[str, str], list[tuple[int, dict[str, np.ndarray]]]], backends: Sequence[str],
            n_boot: int) -> list[dict[str, Any]]:
    """The matrix rows: training rows in the order of ``backends`` (then engine sets), a cell per
    engine evaluated on."""
    train_engines = [e for e in backends if any(k[0] == e for k in episodes_of)]
    train_engines += sorted({k[0] for k in episodes_of} - set(train_engines))
    matrix = []
    for trained in train_engines:
        diag = {s: v for s, v in episodes_of.get((trained, trained), [])}
        matrix += [_matrix_row(trained, engine, episodes_of[(trained, engine)], diag, n_boot)
                   for engine in backends if episodes_of.get((trained, engine))]
    return matrix


def transfer(paths: list[Path], backends: list[str], episodes: int = 10, seed: int = 0,
             n_boot: int = 2000, progress=None, physics: dict | None = None,
             trust: bool = False, workers: int = 1, note: Note | None = None) -> tuple[list[dict], list[dict]]:
    """Per-seed rows and matrix rows; evaluations (with ``physics`` fields changed, if given)
    are cached (see :func:`~biped_bench.experiments.training.evaluate.evaluation_dir`), ``workers`` at a
    time. ValueError for counts out of bounds, runs not finished or of different tasks, and a
    cached evaluation of another policy or task. ``note`` gets each walker note of the runs
    (:func:`~biped_bench.experiments.comparison.common.replay_notes`) before any evaluation."""
    check_counts(episodes, seed)
    runs, configs = check_runs(paths)
    for text in replay_notes(runs) if note else ():
        note(text)
    per_seed: list[dict] = []
    episodes_of: dict[tuple[str, str], list[tuple[int, dict[str, np.ndarray]]]] = defaultdict(list)
    jobs = [(run, engine) for run in runs for engine in backends]
    for (run, engine), rows in zip(jobs, _evaluations(jobs, episodes, seed, physics, trust, workers, progress)):
        config = configs[run]
        values = {key: np.array([float(r[col]) for r in rows])
                  for key, col in (("success", "success"), ("distance", "distance_m"), ("return", "return"))}
        episodes_of[(config.backend, engine)].append((config.seed, values))
        per_seed.append({"kind": "seed", "train_backend": config.backend, "eval_backend": engine,
                         "seed": config.seed, "run": run.name, "n_seeds": 1, "episodes": len(rows),
                         "success_rate": values["success"].mean(), "distance_m": values["distance"].mean(),
                         "return": values["return"].mean()})
    return per_seed, _matrix(episodes_of, backends, n_boot)


IMPROVEMENT_COLUMNS = ("comparison", "x", "y", "tasks", "n_x", "n_y", "probability", "low", "high", "confidence", "n_boot")


def improvement_rows(per_seed: list[dict], n_boot: int = 2000, seed: int = 0, score: str = "success_rate") -> list[dict]:
    """Probabilities of improvement (rliable's, on each seed's ``score``: its success rate for the
    walker, its mean return for another robot, whose success (healthy to the time limit) early
    policies seldom reach; ties half; 95 % stratified-bootstrap intervals, each cell's seeds
    resampled on their own):

    - ``home vs away``, per training row: that a seed evaluated at home (an engine it trained
      in) beats a seed of the same row in an engine it never saw, averaged over those engines:
      how much of the gap is transfer, with seeds that settle it or not (0.5 inside);
    - ``row vs row``, per pair of training rows: that a seed of the first beats a seed of the
      second in the same engine, averaged over every engine: which training engine's policies
      do better everywhere.
    """
    from biped_bench.analysis.stats import probability_of_improvement

    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in per_seed:
        scores[(r["train_backend"], r["eval_backend"])].append(float(r[score]))
    engines = list(dict.fromkeys(r["eval_backend"] for r in per_seed))  # the order asked for
    rows_of = set(r["train_backend"] for r in per_seed)
    trained = [e for e in engines if e in rows_of] + sorted(rows_of - set(engines))  # as the matrix
    rows = []

    def add(comparison: str, x: str, y: str, tasks: list[str], xs: list, ys: list) -> None:
        point, low, high = probability_of_improvement(xs, ys, n_boot=n_boot, seed=seed)
        rows.append({"comparison": comparison, "x": x, "y": y, "tasks": " ".join(tasks),
                     "n_x": min(len(v) for v in xs), "n_y": min(len(v) for v in ys), "probability": point,
                     "low": low, "high": high, "confidence": 0.95, "n_boot": n_boot})

    for t in trained:
        home = [e for e in engines if cell_kind(t, e) == "home" and scores.get((t, e))]
        away = [e for e in engines if cell_kind(t, e) == "away" and scores.get((t, e))]
        if home and away:
            # the home scores of a multi-engine row: each seed's mean over its training engines
            home_scores = np.mean([scores[(t, e)] for e in home], axis=0)
            add("home vs away", f"{t} at home", f"{t} away", away, [home_scores] * len(away),
                [scores[(t, e)] for e in away])
    for i, a in enumerate(trained):
        for b in trained[i + 1:]:
            shared = [e for e in engines if scores.get((a, e)) and scores.get((b, e))]
            if shared:
                add("row vs row", a, b, shared, [scores[(a, e)] for e in shared], [scores[(b, e)] for e in shared])
    return rows


def plot_transfer(matrix: list[dict], backends: list[str], out_png: Path, episodes: int,
                  physics: dict | None = None, robot: str = "walker") -> Path:
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style, matrix_axes, value_and_interval
    from biped_bench.store.io import save_figure

    apply_style()
    rows = list(dict.fromkeys(m["train_backend"] for m in matrix))  # engines, then engine sets ("a+b")
    cols = [b for b in backends if any(m["eval_backend"] == b for m in matrix)]
    cell = {(m["train_backend"], m["eval_backend"]): m for m in matrix}
    if robot == "walker":
        panels = [("success_rate", "success", "Success rate (10 m without a fall)", 0.0, 1.0, "{:.0%}"),
                  ("distance_m", "distance", "Mean distance walked (m)", None, None, "{:.1f}")]
    else:  # another robot: its return first, then the share healthy to the time limit, the distance
        panels = [("return", "return", f"{robot}: mean return", None, None, "{:.0f}"),
                  ("success_rate", "success", "Healthy to the time limit", 0.0, 1.0, "{:.0%}"),
                  ("distance_m", "distance", "Mean distance (m)", None, None, "{:.2f}")]
    # Wide enough for "[1,234, 5,678]" in each of up to six columns.
    fig = matplotlib.figure.Figure(figsize=(max(6.0, 1.45 * len(cols)) * len(panels), 2.4 + 0.8 * max(len(rows), 3)))
    axes = fig.subplots(1, len(panels))
    n_seeds = max((m["n_seeds"] for m in matrix), default=0)
    for ax, (key, ci, title, vmin, vmax, fmt) in zip(axes, panels):
        data = np.full((len(rows), len(cols)), np.nan)
        for i, r in enumerate(rows):
            for j, c in enumerate(cols):
                if (r, c) in cell:
                    data[i, j] = cell[(r, c)][key]
        im = ax.imshow(data, cmap="viridis", vmin=vmin if vmin is not None else np.nanmin(data),
                       vmax=vmax if vmax is not None else np.nanmax(data))
        for i, r in enumerate(rows):
            for j, c in enumerate(cols):
                m = cell.get((r, c))
                if m is None:
                    continue
                frac = (data[i, j] - im.norm.vmin) / max(im.norm.vmax - im.norm.vmin, 1e-12)
                value_and_interval(ax, j, i, fmt.format(m[key]),
                                   f"[{fmt.format(m[ci + '_low'])}, {fmt.format(m[ci + '_high'])}]",
                                   10 if len(cols) <= 4 else 9, color="black" if frac > 0.6 else "white",
                                   fontweight="bold" if c in r.split("+") else "normal")
        matrix_axes(ax, rows, cols)
        ax.set_title(title)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.suptitle(f"Sim-to-sim transfer: {n_seeds} seed(s) per engine x {episodes} episodes{physics_tag(physics)}, "
                 "mean and 95 % bootstrap interval", fontsize=12)
    fig.tight_layout()
    return save_figure(fig, out_png)


def cell_kind(trained: str, engine: str) -> str:
    """"home" (evaluated in an engine it trained in) or "away" (an engine it never saw)."""
    return "home" if engine in trained.split("+") else "away"


# -- the experiment: evaluate, write, report ---------------------------------------------------

def parse_changes(episodes: int, seed: int, physics: Sequence[str] = (), perturb: Sequence[str] = ()) -> dict:
    """The evaluation changes of ``--physics`` and ``--perturb`` texts (``friction=0.6``), the
    counts checked too; :class:`InputError` naming what is wrong."""
    from biped_bench.experiments.training.evaluate import parse_perturb, parse_physics

    try:
        check_counts(episodes, seed)
        return {**parse_physics(list(physics)), **parse_perturb(list(perturb))}
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def run(paths: Sequence[Path], backends: Sequence[str], episodes: int = 10, seed: int = 0, *,
        out: Path = default_out("transfer"), overwrite: bool = False, changes: dict | None = None,
        trust: bool = False, workers: int | None = None, progress: Callable[[str], None] | None = None,
        note: Note = to_stderr, command: str | None = None) -> Result:
    """Every policy under ``paths`` evaluated on every engine of ``backends``, ``episodes`` seeded
    episodes each (from reset seed ``seed``, with ``changes`` from :func:`parse_changes`), into
    ``out``: transfer.csv (seed and matrix rows: the Result's rows), transfer_matrix.csv,
    improvement.csv, transfer.png and the manifest (last). Summary: "matrix", "improvement",
    "engines", "episodes", "changes". InputError for bad input before any work; ValueError for
    runs that cannot be compared or evaluated (nothing written then)."""
    from biped_bench.store.io import finish_out_dir, write_csv

    changes = dict(changes or {})
    parse_changes(episodes, seed)
    prepare(out, overwrite)
    engines = list(backends)
    per_seed, matrix = transfer(list(paths), engines, episodes, seed, physics=changes, trust=trust, progress=progress,
                                workers=workers or os.cpu_count() or 1, note=note)
    robot = robot_of(paths)
    improvement = improvement_rows(per_seed, score="success_rate" if robot == "walker" else "return")
    files = [write_csv(out / "transfer.csv", per_seed + matrix, TRANSFER_COLUMNS),
             write_csv(out / "transfer_matrix.csv", matrix, MATRIX_COLUMNS),
             write_csv(out / "improvement.csv", improvement, IMPROVEMENT_COLUMNS),
             plot_transfer(matrix, engines, out / "transfer.png", episodes, changes, robot)]
    finish_out_dir(out, command or command_line(), files, {"physics": changes} if changes else None)
    return Result(per_seed + matrix, files, {"matrix": matrix, "improvement": improvement, "engines": engines,
                                             "episodes": episodes, "changes": changes, "robot": robot})


def robot_of(paths: Sequence[Path]) -> str:
    """The robot of the runs under ``paths`` ("walker" where none says otherwise); ValueError for
    runs of several robots, which one matrix cannot compare."""
    robots = robots_of(read_config(run) for run in find_runs(list(paths)))
    if len(robots) > 1:
        raise ValueError(f"the runs are of several robots ({', '.join(sorted(robots.values()))}): a transfer matrix "
                         "compares policies of one; give each robot's runs a transfer of their own")
    return next(iter(robots)) if robots else "walker"


def table(result: Result) -> Table:
    """The matrix as the command prints it: success rate [95 % CI] and mean distance per cell (for
    another robot than the walker: mean return [95 % CI], share healthy to the time limit, distance)."""
    engines, matrix = result.summary["engines"], result.summary["matrix"]
    walker = result.summary.get("robot", "walker") == "walker"
    what = "success rate [95 % CI], mean distance" if walker else \
        f"{result.summary['robot']}: mean return [95 % CI], healthy to the time limit, mean distance"
    out = Table(title=f"Transfer: {what}; {result.summary['episodes']} episodes "
                      f"per policy and engine{physics_tag(result.summary['changes'])}")
    out.add_column("trained on \\ evaluated on")
    for e in engines:
        out.add_column(e, justify="center")
    for trained in dict.fromkeys(m["train_backend"] for m in matrix):
        cells = {m["eval_backend"]: m for m in matrix if m["train_backend"] == trained}
        out.add_row(f"{trained} (n={cells[next(iter(cells))]['n_seeds']})", *[
            (_cell_text(c, walker) if (c := cells.get(e)) else "") for e in engines])
    return out


def _cell_text(c: dict, walker: bool) -> str:
    if walker:
        return f"{c['success_rate']:.0%} [{c['success_low']:.0%}, {c['success_high']:.0%}]  {c['distance_m']:.2f} m"
    return f"{c['return']:.0f} [{c['return_low']:.0f}, {c['return_high']:.0f}]  {c['success_rate']:.0%}  {c['distance_m']:.2f} m"


def improvement_lines(improvement: Sequence[dict]) -> list[str]:
    """One line per probability of improvement, "(settled: 0.5 outside)" where its interval says."""
    from biped_bench.experiments.comparison.common import settled

    lines = []
    for row in improvement:
        lines.append(f"P({row['x']} beats {row['y']}) = {row['probability']:.2f} [{row['low']:.2f}, "
                     f"{row['high']:.2f}] over {row['tasks']}{settled(row)}")
    return lines


# -- --train: the runs that are missing, first ---------------------------------------------------

class TrainingFailed(RuntimeError):
    """Training the missing runs failed; ``code`` is the exit status the command gives."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Training:
    """What ``transfer --train`` trains into its one folder: ``seeds`` ('0-4' or '0,2,5') per
    engine, of ``algo`` and ``preset``, ``steps`` env steps each (stopping at its first walk),
    ``workers`` at a time, preset fields overridden by ``overrides`` ('field=value')."""

    seeds: str = "0-4"
    algo: str = "ddpg"
    preset: str = "paper"
    steps: int = 200_000
    workers: int | None = None
    overrides: tuple[str, ...] = ()


def check_training(paths: Sequence[Path], training: Training) -> None:
    """InputError unless there is exactly one folder to train into and the seeds parse."""
    from biped_bench.experiments.training.sweep import parse_seeds

    if len(paths) != 1:
        raise InputError(f"--train trains into one folder: give exactly one PATH (got {len(paths)})")
    try:
        parse_seeds(training.seeds)
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def train_missing(folder: Path, backends: Sequence[str], training: Training, out: Path,
                  note: Note = to_stderr) -> Any:
    """Train into ``folder`` the runs ENGINE-ALGO-PRESET-sSEED that are missing, by the sweep
    runner's Python API (:func:`biped_bench.experiments.training.sweep.run`: finished runs kept,
    unfinished ones resumed, each stopping at its first walk); its SweepResult. TrainingFailed
    (nothing written to ``out``) for a grid refused, a folder another sweep writes, a run that
    failed, or a stop signal."""
    from biped_bench.experiments.training import sweep

    spec = sweep.SweepSpec(out=Path(folder), backends=",".join(backends), algos=training.algo,
                           presets=training.preset, seeds=training.seeds, steps=training.steps,
                           workers=training.workers, overrides=tuple(training.overrides), eval_every=5000,
                           stop_on_success=True)
    try:
        grid = sweep.plan(spec)
        note(f"[transfer --train] sweep: {len(grid)} run{'' if len(grid) == 1 else 's'} x {spec.steps:,} steps "
             f"into {folder}")
        result = sweep.run(spec, grid)
    except ValueError as exc:  # a grid refused, another sweep in the folder
        raise TrainingFailed(f"training the missing runs failed ({exc}); nothing written to {out}", 2) from exc
    except KeyboardInterrupt as exc:  # a stop signal: every run stays resumable
        raise TrainingFailed(f"training the missing runs was stopped ({exc}; {folder}/sweep.csv has what is known, "
                             f"every run is resumable); nothing written to {out}", 1) from exc
    if result.failed:
        raise TrainingFailed(f"training the missing runs failed ({result.failed} run(s) failed: see the error "
                             f"column of {result.out / 'sweep.csv'}); nothing written to {out}", 1)
    return result


def training_table(result: Any) -> Table:
    """The sweep's runs (finished, skipped, ...) as ``biped-bench sweep`` prints them."""
    from biped_bench.experiments.training.sweep import results_table

    return results_table(result.rows, f"sweep: {len(result.rows)} runs in {result.wall_s:.0f} s: "
                                      + ", ".join(f"{n} {s}" for s, n in result.counts.items()))
