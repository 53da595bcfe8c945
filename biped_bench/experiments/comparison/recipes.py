"""``biped-bench recipes``: training recipes side by side, each one's transfer matrix (read from
the ``transfer_matrix.csv`` of finished ``biped-bench transfer`` results) on one colour scale,
and per recipe its worst cell, its mean success at home and away, how many cells reach 90 % and
how many meet the walks-everywhere target (:data:`TARGET`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from rich.table import Table

from biped_bench.experiments.comparison.common import InputError, Result, prepare
from biped_bench.experiments.comparison.transfer import cell_kind
from biped_bench.store.paths import command_line, default_out

RECIPE_COLUMNS = ("recipe", "train_backend", "eval_backend", "kind_of_cell", "n_seeds", "episodes",
                  "success_rate", "success_low", "success_high", "distance_m", "distance_low", "distance_high",
                  "return", "return_low", "return_high")
RECIPE_SUMMARY_COLUMNS = ("recipe", "cells", "worst_cell", "worst_success", "mean_home", "mean_away",
                          "cells_at_90", "n_seeds", "worst_low", "cells_on_target", "metric", "worst_value")
# What a recipe's cells are compared on: the success rate (the walker's 10 m without a fall;
# another robot's healthy to its time limit) or the mean return (another robot's usual measure).
METRICS = {"success_rate": ("success_low", "success_high"), "return": ("return_low", "return_high")}
# A cell meets the target of a recipe that walks in every engine when its pooled success rate is
# at least 90 % and the lower end of its 95 % interval at least 80 % (issue 28): the mean alone
# would let five seeds' luck pass.
TARGET = {"success": 0.9, "low": 0.8}


def on_target(cell: dict) -> bool:
    """Whether a matrix cell meets :data:`TARGET`."""
    return cell["success_rate"] >= TARGET["success"] and cell["success_low"] >= TARGET["low"]


def read_matrix(folder: Path) -> list[dict]:
    """The matrix rows of a finished transfer result (``transfer_matrix.csv``), numbers checked."""
    from biped_bench.store.io import read_csv

    path = Path(folder) / "transfer_matrix.csv"
    numeric = ("n_seeds", "episodes", "success_rate", "success_low", "success_high", "distance_m",
               "distance_low", "distance_high", "return", "return_low", "return_high")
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


def recipe_rows(recipes: dict[str, list[dict]], metric: str = "success_rate") -> tuple[list[dict], list[dict]]:
    """(every cell of every recipe, one summary row per recipe): the worst cell by ``metric``
    (its value; its success and the lower end of the lowest success interval), the mean of
    ``metric`` at home and away (engines trained in, engines never seen), how many cells reach
    90 % success and how many meet :data:`TARGET`."""
    cells, summary = [], []
    for name, matrix in recipes.items():
        rows = [{"recipe": name, **{k: m[k] for k in RECIPE_COLUMNS if k in m},
                 "kind_of_cell": cell_kind(m["train_backend"], m["eval_backend"])} for m in matrix]
        cells += rows
        worst = min(rows, key=lambda r: r[metric])
        by_kind = {k: [r[metric] for r in rows if r["kind_of_cell"] == k] for k in ("home", "away")}
        summary.append({"recipe": name, "cells": len(rows), "worst_cell": f"{worst['train_backend']} -> {worst['eval_backend']}",
                        "worst_success": worst["success_rate"],
                        "mean_home": float(np.mean(by_kind["home"])) if by_kind["home"] else "",
                        "mean_away": float(np.mean(by_kind["away"])) if by_kind["away"] else "",
                        "cells_at_90": sum(r["success_rate"] >= 0.9 for r in rows),
                        "n_seeds": int(min(r["n_seeds"] for r in rows)),
                        "worst_low": min(r["success_low"] for r in rows),
                        "cells_on_target": sum(on_target(r) for r in rows),
                        "metric": metric, "worst_value": worst[metric]})
    return cells, summary


def plot_recipes(recipes: dict[str, list[dict]], backends: list[str], out_png: Path, episodes: str = "",
                 metric: str = "success_rate") -> Path:
    """One matrix of ``metric`` per recipe, side by side, on one colour scale (success 0-1; return
    from 0 to the largest cell); cells in engines a row trained in are bold, those of engines it
    never saw framed."""
    import matplotlib.figure
    from matplotlib.patches import Rectangle

    from biped_bench.analysis.style import apply_style, engine_color, value_and_interval
    from biped_bench.store.io import save_figure

    apply_style()
    n_rows = max(len({m["train_backend"] for m in mx}) for mx in recipes.values())
    low_key, high_key = METRICS[metric]
    top = 1.0 if metric == "success_rate" else max(max(m[metric] for m in mx) for mx in recipes.values())
    text = (lambda v: f"{v:.0%}") if metric == "success_rate" else (lambda v: f"{v:,.0f}")
    # Four-digit returns and their intervals need wider cells than percentages.
    per_column = 1.3 if metric == "success_rate" else 1.55
    fig = matplotlib.figure.Figure(figsize=((0.0 if metric == "success_rate" else 0.6) + per_column * len(backends) * len(recipes),
                                            1.9 + 0.85 * n_rows))
    axes = np.atleast_1d(fig.subplots(1, len(recipes), squeeze=False)[0])
    im = None
    for ax, (name, matrix) in zip(axes, recipes.items()):
        rows = list(dict.fromkeys(m["train_backend"] for m in matrix))
        cell = {(m["train_backend"], m["eval_backend"]): m for m in matrix}
        data = np.full((n_rows, len(backends)), np.nan)
        for i, r in enumerate(rows):
            for j, c in enumerate(backends):
                if (r, c) in cell:
                    data[i, j] = cell[(r, c)][metric]
        im = ax.imshow(data, cmap="viridis", vmin=min(0.0, float(np.nanmin(data))), vmax=top, aspect="auto")
        for i, r in enumerate(rows):
            for j, c in enumerate(backends):
                m = cell.get((r, c))
                if m is None:
                    continue
                home = cell_kind(r, c) == "home"
                value_and_interval(ax, j, i, text(m[metric]), f"[{text(m[low_key])}, {text(m[high_key])}]",
                                   9.5 if metric == "success_rate" else 8.5, fontweight="bold" if home else "normal",
                                   color="black" if m[metric] > 0.6 * top else "white")
                if not home and "+" in r:  # leave-one-out: the engine never seen
                    ax.add_patch(Rectangle((j - 0.48, i - 0.48), 0.96, 0.96, fill=False, ec="#D55E00", lw=2.2))
        ax.set_xticks(range(len(backends)), backends, fontsize=9 if len(backends) <= 4 else 8,
                      rotation=0 if len(backends) <= 4 else 20)
        ax.set_yticks(range(len(rows)), [r.replace("+", "+\n") if len(r) > 12 else r for r in rows], fontsize=8)
        for lbl in ax.get_xticklabels():
            lbl.set_color(engine_color(lbl.get_text()))
        ax.set_ylim(n_rows - 0.5, -0.5)  # one cell height in every panel: a one-row recipe fills the top
        ax.set_xlabel("evaluated on")
        ax.set_title(name, fontsize=10)
        ax.grid(False)
    axes[0].set_ylabel("trained on")
    _finish(fig, axes, im, metric, episodes)
    return save_figure(fig, out_png)


def _finish(fig, axes, im, metric: str, episodes: str) -> None:
    """The recipes figure's colour bar and two-line title, above the panels whatever their rows."""
    fig.subplots_adjust(top=1.0 - 0.95 / fig.get_figheight(), left=0.09, right=0.97, wspace=0.35)
    what = "success rate" if metric == "success_rate" else "mean return"
    fig.colorbar(im, ax=list(axes), fraction=0.02, pad=0.02, label=what)
    fig.suptitle(("Success rate (10 m without a fall, or healthy to the time limit)" if metric == "success_rate"
                  else "Mean return") + " of each recipe's policies in every engine, mean and 95 % "
                 f"bootstrap interval over seeds and episodes{episodes}\nbold: an engine the row trained in; "
                 "framed: an engine a multi-engine row never saw", fontsize=9.5, x=0.01, ha="left")


def parse_recipes(items: Sequence[str]) -> dict[str, list[Path]]:
    """``NAME=TRANSFER_FOLDER[,FOLDER...]`` texts as {name: folders}; InputError naming a bad one
    or a name given twice."""
    recipes: dict[str, list[Path]] = {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep or not name.strip() or not folder.strip():
            raise InputError(f"{item!r}: expected NAME=TRANSFER_FOLDER")
        if name in recipes:
            raise InputError(f"recipe {name!r} given twice")
        recipes[name] = [Path(f) for f in folder.split(",")]
    return recipes


def run(recipes: dict[str, Sequence[Path]] | Sequence[str], backends: Sequence[str], *,
        out: Path = default_out("recipes"), overwrite: bool = False, command: str | None = None,
        metric: str = "success_rate") -> Result:
    """Each recipe's matrix (its folders' matrices merged: :func:`merge_matrices`) in the engines
    ``backends`` (the columns), into ``out``: recipes.csv (every cell: the Result's rows),
    recipes_summary.csv (the summary's "summary"), recipes.png, the manifest last. ``recipes``:
    {name: folders}, or the command's ``NAME=FOLDER`` texts; ``metric``: a key of :data:`METRICS`.
    InputError for bad input."""
    from biped_bench.store.io import finish_out_dir, write_csv
    from biped_bench.store.paths import relative_to

    if metric not in METRICS:
        raise InputError(f"unknown metric {metric!r}: valid are {', '.join(METRICS)}")
    sources = parse_recipes(recipes) if not isinstance(recipes, dict) else {n: list(f) for n, f in recipes.items()}
    try:
        matrices = {name: merge_matrices(folders) for name, folders in sources.items()}
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    prepare(out, overwrite)
    cells, summary = recipe_rows(matrices, metric)
    files = [write_csv(out / "recipes.csv", cells, RECIPE_COLUMNS),
             write_csv(out / "recipes_summary.csv", summary, RECIPE_SUMMARY_COLUMNS),
             plot_recipes(matrices, list(backends), out / "recipes.png", metric=metric)]
    finish_out_dir(out, command or command_line(), files,
                   {"recipes": {n: [relative_to(Path(f), out) for f in fs] for n, fs in sources.items()}})
    return Result(cells, files, {"summary": summary})


def table(result: Result) -> Table:
    """One line per recipe: seeds, worst cell, mean at home and away, cells at 90 % and on target."""
    rows = result.summary["summary"]
    if rows and rows[0]["metric"] == "return":
        out = Table(title="Recipes: mean return of their policies in every engine")
        for col in ("recipe", "seeds", "worst cell", "worst", "home (mean)", "away (mean)"):
            out.add_column(col, justify="left" if col in ("recipe", "worst cell") else "right")
        for r in rows:
            out.add_row(r["recipe"], str(r["n_seeds"]), r["worst_cell"], f"{r['worst_value']:,.0f}",
                        *("-" if r[k] == "" else f"{r[k]:,.0f}" for k in ("mean_home", "mean_away")))
        return out
    out = Table(title="Recipes: success rate of their policies in every engine")
    target = f"on target (>= {TARGET['success']:.0%}, low >= {TARGET['low']:.0%})"
    for col in ("recipe", "seeds", "worst cell", "worst", "home (mean)", "away (mean)", "cells >= 90 %", target):
        out.add_column(col, justify="left" if col in ("recipe", "worst cell") else "right")
    for r in rows:
        out.add_row(r["recipe"], str(r["n_seeds"]), r["worst_cell"],
                    f"{r['worst_success']:.0%} [{r['worst_low']:.0%}]",
                    "-" if r["mean_home"] == "" else f"{r['mean_home']:.0%}",
                    "-" if r["mean_away"] == "" else f"{r['mean_away']:.0%}", f"{r['cells_at_90']}/{r['cells']}",
                    f"{r['cells_on_target']}/{r['cells']}")
    return out
