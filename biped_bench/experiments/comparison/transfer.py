"""``biped-bench transfer``: sim-to-sim transfer, train on one engine, evaluate on every engine.

The matrix has one row per engine trained on (or set of engines, ``pybullet+mujoco``, for runs
trained in several: the other column is then the engine never seen) and one column per engine
evaluated on. Each
cell is the success rate (goal distance without a fall), mean distance and mean return over
every run (seed) trained on the row's engine, each evaluated for N seeded episodes on the
column's engine, with a 95 % confidence interval from a two-level bootstrap (seeds, then
episodes). The transfer gap of a cell is the cell minus its row's diagonal, paired by seed.

Evaluations are read from a run's own ``eval/`` only where its manifest records the run's
current policy (and, where it records them, the same task), else from the evaluation cache,
keyed by policy, walker and task (:func:`~biped_bench.experiments.training.evaluate.evaluation_dir`).
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from biped_bench.analysis.stats import bootstrap_ci, hierarchical_bootstrap_ci
from biped_bench.experiments.training.evaluate import check_counts, evaluation, physics_tag
from biped_bench.store.runs import find_runs, read_config, run_state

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
    return (c.algo, c.preset, json.dumps({**c.env_kwargs(), "randomize": sorted(c.randomize)}, sort_keys=True))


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


def transfer(paths: list[Path], backends: list[str], episodes: int = 10, seed: int = 0,
             n_boot: int = 2000, progress=None, physics: dict | None = None,
             trust: bool = False, workers: int = 1) -> tuple[list[dict], list[dict]]:
    """Per-seed rows and matrix rows; evaluations (with ``physics`` fields changed, if given)
    are cached (see :func:`~biped_bench.experiments.training.evaluate.evaluation_dir`), ``workers`` at a
    time. ValueError for counts out of bounds, runs not finished or of different tasks, and a
    cached evaluation of another policy or task."""
    check_counts(episodes, seed)
    runs = find_runs(paths)
    configs = {r: read_config(r) for r in runs}  # every config checked before any evaluation
    unfinished = [f"{r} ({run_state(r)})" for r in runs if run_state(r) != "finished"]
    if unfinished:
        raise ValueError(f"runs not finished (resume them first): {', '.join(unfinished)}")
    tasks = defaultdict(list)
    for r in runs:
        tasks[_task(r)].append(r)
    if len(tasks) > 1:
        groups = "; ".join(f"{t[0]}/{t[1]} {t[2]}: {len(rs)} runs" for t, rs in tasks.items())
        raise ValueError(f"runs of different tasks are mixed together ({groups}): compare one task at a time")
    per_seed: list[dict] = []
    episodes_of: dict[tuple[str, str], list[tuple[int, dict[str, np.ndarray]]]] = defaultdict(list)
    jobs = [(run, engine) for run in runs for engine in backends]
    for (run, engine), rows in zip(jobs, _evaluations(jobs, episodes, seed, physics, trust, workers, progress)):
        config = configs[run]
        success = np.array([float(r["success"]) for r in rows])
        distance = np.array([float(r["distance_m"]) for r in rows])
        ret = np.array([float(r["return"]) for r in rows])
        episodes_of[(config.backend, engine)].append(
            (config.seed, {"success": success, "distance": distance, "return": ret}))
        per_seed.append({"kind": "seed", "train_backend": config.backend, "eval_backend": engine,
                         "seed": config.seed, "run": run.name, "n_seeds": 1, "episodes": len(rows),
                         "success_rate": success.mean(), "distance_m": distance.mean(), "return": ret.mean()})
    matrix: list[dict] = []
    train_engines = [e for e in backends if any(k[0] == e for k in episodes_of)]
    train_engines += sorted({k[0] for k in episodes_of} - set(train_engines))
    for trained in train_engines:
        diag = {s: v for s, v in episodes_of.get((trained, trained), [])}
        for engine in backends:
            cells = episodes_of.get((trained, engine))
            if not cells:
                continue
            row = {"kind": "matrix", "train_backend": trained, "eval_backend": engine, "seed": "", "run": "",
                   "n_seeds": len(cells), "episodes": sum(len(v["success"]) for _, v in cells)}
            for key, name in (("success", "success"), ("distance", "distance"), ("return", "return")):
                point, low, high = hierarchical_bootstrap_ci([v[key] for _, v in cells], n_boot=n_boot, seed=0)
                col = {"success": "success_rate", "distance": "distance_m", "return": "return"}[key]
                row[col], row[f"{name}_low"], row[f"{name}_high"] = point, low, high
            for key, name in (("success", "gap_success"), ("distance", "gap_distance")):
                gaps = [v[key].mean() - diag[s][key].mean() for s, v in cells if s in diag]
                if gaps:
                    point, low, high = bootstrap_ci(gaps, n_boot=n_boot, seed=0)
                    col = "gap_success" if key == "success" else "gap_distance_m"
                    row[col], row[f"{name}_low"], row[f"{name}_high"] = point, low, high
            matrix.append(row)
    return per_seed, matrix


IMPROVEMENT_COLUMNS = ("comparison", "x", "y", "tasks", "n_x", "n_y", "probability", "low", "high", "confidence", "n_boot")


def improvement_rows(per_seed: list[dict], n_boot: int = 2000, seed: int = 0) -> list[dict]:
    """Probabilities of improvement (rliable's, on seed success rates, ties half; 95 %
    stratified-bootstrap intervals, each cell's seeds resampled on their own):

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
        scores[(r["train_backend"], r["eval_backend"])].append(float(r["success_rate"]))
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


POWER_COLUMNS = ("train_backend", "eval_backend", "n_seeds", "seed_sd", "width_now", "width_asked", "seeds_needed",
                 "confidence")


def power_rows(folder: Path, width: float, confidence: float = 0.95) -> list[dict]:
    """For each cell of a finished transfer result: how many seeds its success rate would need
    for a ``confidence`` interval at most ``width`` wide (a fraction: 0.3 is 30 points), from
    how much its seeds' success rates vary (:func:`~biped_bench.analysis.stats.seeds_for_width`);
    next to the width its interval has now. Reads ``transfer.csv`` (data) only."""
    from biped_bench.analysis.stats import seeds_for_width
    from biped_bench.store.io import read_csv

    path = Path(folder) / "transfer.csv"
    rows = read_csv(path, ("kind", "train_backend", "eval_backend", "success_rate", "success_low", "success_high"))
    seeds: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in rows:
        if r["kind"] == "seed":
            seeds[(r["train_backend"], r["eval_backend"])].append(float(r["success_rate"]))
    out = []
    for r in rows:
        if r["kind"] != "matrix":
            continue
        values = seeds[(r["train_backend"], r["eval_backend"])]
        sd = float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")
        needed = seeds_for_width(values, width, confidence) if len(values) > 1 and sd > 0 else ""
        out.append({"train_backend": r["train_backend"], "eval_backend": r["eval_backend"], "n_seeds": len(values),
                    "seed_sd": sd, "width_now": float(r["success_high"]) - float(r["success_low"]),
                    "width_asked": width, "seeds_needed": needed, "confidence": confidence})
    if not out:
        raise ValueError(f"{path}: no matrix rows")
    return out


def plot_transfer(matrix: list[dict], backends: list[str], out_png: Path, episodes: int,
                  physics: dict | None = None) -> Path:
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style, engine_color
    from biped_bench.store.io import save_figure

    apply_style()
    rows = list(dict.fromkeys(m["train_backend"] for m in matrix))  # engines, then engine sets ("a+b")
    cols = [b for b in backends if any(m["eval_backend"] == b for m in matrix)]
    cell = {(m["train_backend"], m["eval_backend"]): m for m in matrix}
    fig = matplotlib.figure.Figure(figsize=(12, 2.4 + 0.8 * max(len(rows), 3)))
    axes = fig.subplots(1, 2)
    panels = [("success_rate", "success", "Success rate (10 m without a fall)", 0.0, 1.0, "{:.0%}"),
              ("distance_m", "distance", "Mean distance walked (m)", None, None, "{:.1f}")]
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
                text = f"{fmt.format(m[key])}\n[{fmt.format(m[ci + '_low'])}, {fmt.format(m[ci + '_high'])}]"
                ax.text(j, i, text, ha="center", va="center", fontsize=10,
                        color="black" if frac > 0.6 else "white", fontweight="bold" if c in r.split("+") else "normal")
        ax.set_xticks(range(len(cols)), cols)
        ax.set_yticks(range(len(rows)), rows)
        for lbl in ax.get_xticklabels() + ax.get_yticklabels():
            lbl.set_color(engine_color(lbl.get_text()))
        ax.set_xlabel("evaluated on")
        ax.set_ylabel("trained on")
        ax.set_title(title)
        ax.grid(False)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.suptitle(f"Sim-to-sim transfer: {n_seeds} seed(s) per engine x {episodes} episodes{physics_tag(physics)}, "
                 "mean and 95 % bootstrap interval", fontsize=12)
    fig.tight_layout()
    return save_figure(fig, out_png)


# -- recipes: several transfer matrices side by side -------------------------------------------

RECIPE_COLUMNS = ("recipe", "train_backend", "eval_backend", "kind_of_cell", "n_seeds", "episodes",
                  "success_rate", "success_low", "success_high", "distance_m", "distance_low", "distance_high")
RECIPE_SUMMARY_COLUMNS = ("recipe", "cells", "worst_cell", "worst_success", "mean_home", "mean_away",
                          "cells_at_90", "n_seeds")


def cell_kind(trained: str, engine: str) -> str:
    """"home" (evaluated in an engine it trained in) or "away" (an engine it never saw)."""
    return "home" if engine in trained.split("+") else "away"


def read_matrix(folder: Path) -> list[dict]:
    """The matrix rows of a finished transfer result (``transfer_matrix.csv``), numbers checked."""
    from biped_bench.store.io import read_csv

    path = Path(folder) / "transfer_matrix.csv"
    numeric = ("n_seeds", "episodes", "success_rate", "success_low", "success_high", "distance_m",
               "distance_low", "distance_high")
    rows = read_csv(path, ("train_backend", "eval_backend", *numeric), numeric=numeric)
    return [{**r, **{k: float(r[k]) for k in numeric}} for r in rows]


def merge_matrices(folders: Sequence[Path]) -> list[dict]:
    """The rows of the transfer_matrix.csv of each folder, as one matrix (ValueError if two
    folders have a cell of the same training and evaluation engine)."""
    rows, seen = [], {}
    for folder in folders:
        for m in read_matrix(folder):
            cell = (m["train_backend"], m["eval_backend"])
            if cell in seen:
                raise ValueError(f"{folder} and {seen[cell]} both have the cell {cell[0]} -> {cell[1]}")
            seen[cell] = folder
            rows.append(m)
    return rows


def recipe_rows(recipes: dict[str, list[dict]]) -> tuple[list[dict], list[dict]]:
    """(every cell of every recipe, one summary row per recipe): the worst cell, the mean success
    at home and away (engines trained in, engines never seen), how many cells reach 90 %."""
    cells, summary = [], []
    for name, matrix in recipes.items():
        rows = [{"recipe": name, **{k: m[k] for k in RECIPE_COLUMNS if k in m},
                 "kind_of_cell": cell_kind(m["train_backend"], m["eval_backend"])} for m in matrix]
        cells += rows
        worst = min(rows, key=lambda r: r["success_rate"])
        by_kind = {k: [r["success_rate"] for r in rows if r["kind_of_cell"] == k] for k in ("home", "away")}
        summary.append({"recipe": name, "cells": len(rows), "worst_cell": f"{worst['train_backend']} -> {worst['eval_backend']}",
                        "worst_success": worst["success_rate"],
                        "mean_home": float(np.mean(by_kind["home"])) if by_kind["home"] else "",
                        "mean_away": float(np.mean(by_kind["away"])) if by_kind["away"] else "",
                        "cells_at_90": sum(r["success_rate"] >= 0.9 for r in rows),
                        "n_seeds": int(min(r["n_seeds"] for r in rows))})
    return cells, summary


def plot_recipes(recipes: dict[str, list[dict]], backends: list[str], out_png: Path, episodes: str = "") -> Path:
    """One success-rate matrix per recipe, side by side, on one colour scale; cells in engines a
    row trained in are bold, those of engines it never saw framed."""
    import matplotlib.figure
    from matplotlib.patches import Rectangle

    from biped_bench.analysis.style import apply_style, engine_color
    from biped_bench.store.io import save_figure

    apply_style()
    n_rows = max(len({m["train_backend"] for m in mx}) for mx in recipes.values())
    fig = matplotlib.figure.Figure(figsize=(3.9 * len(recipes), 1.2 + 0.85 * n_rows))
    axes = np.atleast_1d(fig.subplots(1, len(recipes), squeeze=False)[0])
    im = None
    for ax, (name, matrix) in zip(axes, recipes.items()):
        rows = list(dict.fromkeys(m["train_backend"] for m in matrix))
        cell = {(m["train_backend"], m["eval_backend"]): m for m in matrix}
        data = np.full((n_rows, len(backends)), np.nan)
        for i, r in enumerate(rows):
            for j, c in enumerate(backends):
                if (r, c) in cell:
                    data[i, j] = cell[(r, c)]["success_rate"]
        im = ax.imshow(data, cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
        for i, r in enumerate(rows):
            for j, c in enumerate(backends):
                m = cell.get((r, c))
                if m is None:
                    continue
                home = cell_kind(r, c) == "home"
                ax.text(j, i, f"{m['success_rate']:.0%}\n[{m['success_low']:.0%}, {m['success_high']:.0%}]",
                        ha="center", va="center", fontsize=9, color="black" if m["success_rate"] > 0.6 else "white",
                        fontweight="bold" if home else "normal")
                if not home and "+" in r:  # leave-one-out: the engine never seen
                    ax.add_patch(Rectangle((j - 0.48, i - 0.48), 0.96, 0.96, fill=False, ec="#D55E00", lw=2.2))
        ax.set_xticks(range(len(backends)), backends)
        ax.set_yticks(range(len(rows)), [r.replace("+", "+\n") if len(r) > 12 else r for r in rows], fontsize=8)
        for lbl in ax.get_xticklabels():
            lbl.set_color(engine_color(lbl.get_text()))
        ax.set_ylim(n_rows - 0.5, -0.5)  # one cell height in every panel: a one-row recipe fills the top
        ax.set_xlabel("evaluated on")
        ax.set_title(name, fontsize=10)
        ax.grid(False)
    axes[0].set_ylabel("trained on")
    fig.subplots_adjust(top=0.8, left=0.09, right=0.97, wspace=0.35)
    fig.colorbar(im, ax=list(axes), fraction=0.02, pad=0.02, label="success rate")
    fig.suptitle("Success rate (10 m without a fall) of each recipe's policies in every engine, mean and 95 % "
                 f"bootstrap interval over seeds and episodes{episodes}\nbold: an engine the row trained in; "
                 "framed: the engine a leave-one-out row never saw", fontsize=9.5, x=0.01, ha="left")
    return save_figure(fig, out_png)
