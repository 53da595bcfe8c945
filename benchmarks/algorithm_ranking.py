"""Does the ranking of two algorithms change with the engine? Two transfer matrices, cell by cell.

Reads the per-seed rows of two ``biped-bench transfer`` results of one robot (say TD3's and
SAC's runs, each trained on the same engines with the same budget) and, for each cell (trained
on, evaluated on), gives both algorithms' mean return over seeds and the probability that a
seed of the first beats a seed of the second, with its 95 % stratified-bootstrap interval
(rliable's probability of improvement). A cell whose interval lies above 0.5 ranks the first
algorithm ahead, below 0.5 the second; one that holds 0.5 does not tell them apart. The ranking
changes with the engine when some cells rank one algorithm ahead and others the other.

    .venv/bin/python benchmarks/algorithm_ranking.py results/robots/hopper/transfer \
        results/robots/hopper/sac/transfer --names TD3,SAC --out results/robots/hopper/ranking

Writes ranking.csv (one row per cell, plus one per evaluation engine over all training engines,
and one over every home cell), ranking.png (the probability per cell) and ranking.md.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

from biped_bench.analysis.stats import probability_of_improvement

COLUMNS = ("scope", "train_backend", "eval_backend", "n_a", "n_b", "return_a", "return_b",
           "probability", "low", "high", "ahead")


def seed_returns(transfer: Path) -> dict[tuple[str, str], list[float]]:
    """(trained on, evaluated on) -> each seed's mean return, from transfer.csv's seed rows."""
    out: dict[tuple[str, str], list[float]] = defaultdict(list)
    with open(transfer / "transfer.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row["kind"] == "seed":
                out[(row["train_backend"], row["eval_backend"])].append(float(row["return"]))
    return dict(out)


def ahead(low: float, high: float, names: tuple[str, str]) -> str:
    """Which algorithm the interval ranks ahead: the first above 0.5, the second below, else a tie."""
    return names[0] if low > 0.5 else names[1] if high < 0.5 else "tie"


def ranking(a: dict, b: dict, names: tuple[str, str], n_boot: int = 2000) -> list[dict]:
    """The rows of ranking.csv: every cell both matrices have, each evaluation engine over the
    training engines both have there, and the home cells (trained and evaluated on one engine)."""
    cells = [k for k in a if k in b]
    rows = []

    def add(scope: str, trained: str, evaluated: str, keys: list[tuple[str, str]]) -> None:
        p, lo, hi = probability_of_improvement([a[k] for k in keys], [b[k] for k in keys], n_boot=n_boot, seed=0)
        rows.append({"scope": scope, "train_backend": trained, "eval_backend": evaluated,
                     "n_a": sum(len(a[k]) for k in keys), "n_b": sum(len(b[k]) for k in keys),
                     "return_a": float(np.mean([np.mean(a[k]) for k in keys])),
                     "return_b": float(np.mean([np.mean(b[k]) for k in keys])),
                     "probability": p, "low": lo, "high": hi, "ahead": ahead(lo, hi, names)})

    for k in cells:
        add("cell", k[0], k[1], [k])
    for evaluated in dict.fromkeys(k[1] for k in cells):
        keys = [k for k in cells if k[1] == evaluated]
        add("evaluated on", "all", evaluated, keys)
    home = [k for k in cells if k[0] == k[1]]
    if home:
        add("home", "each", "its own", home)
    return rows


def plot(rows: list[dict], names: tuple[str, str], out_png: Path, robot: str) -> None:
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style, matrix_axes
    from biped_bench.store.io import save_figure

    apply_style()
    cells = [r for r in rows if r["scope"] == "cell"]
    evaluated = list(dict.fromkeys(r["eval_backend"] for r in cells))
    trained = sorted(dict.fromkeys(r["train_backend"] for r in cells),  # in the columns' order
                     key=lambda t: evaluated.index(t) if t in evaluated else len(evaluated))
    data = np.full((len(trained), len(evaluated)), np.nan)
    at = {(r["train_backend"], r["eval_backend"]): r for r in cells}
    for i, t in enumerate(trained):
        for j, e in enumerate(evaluated):
            if (t, e) in at:
                data[i, j] = at[(t, e)]["probability"]
    fig = matplotlib.figure.Figure(figsize=(1.9 * len(evaluated) + 3, 1.0 * len(trained) + 2.2))
    ax = fig.subplots()
    im = ax.imshow(data, cmap="coolwarm_r", vmin=0.0, vmax=1.0)
    for (t, e), r in at.items():
        i, j = trained.index(t), evaluated.index(e)
        mark = {names[0]: f"{names[0]} ahead", names[1]: f"{names[1]} ahead", "tie": "no rank"}[r["ahead"]]
        ax.text(j, i, f"{r['probability']:.2f} [{r['low']:.2f}, {r['high']:.2f}]\n{mark}\n"
                      f"{r['return_a']:.0f} vs {r['return_b']:.0f}",
                ha="center", va="center", fontsize=9, fontweight="bold" if t == e else "normal")
    matrix_axes(ax, trained, evaluated)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label=f"P({names[0]} seed beats {names[1]} seed)")
    n = max(r["n_a"] for r in cells) if cells else 0
    ax.set_title(f"{robot}: {names[0]} against {names[1]}, per cell ({n} seeds each; mean returns below)\n"
                 "probability of improvement [95 % interval]; bold: trained and evaluated on one engine",
                 fontsize=11)
    save_figure(fig, out_png)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", type=Path, help="the first algorithm's transfer folder (transfer.csv)")
    parser.add_argument("second", type=Path, help="the second algorithm's transfer folder")
    parser.add_argument("--names", default="A,B", help="the two algorithms' names, comma-separated")
    parser.add_argument("--robot", default="hopper", help="the robot, for the titles")
    parser.add_argument("--n-boot", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=Path("out/ranking"))
    args = parser.parse_args(argv)
    names = tuple(args.names.split(","))
    if len(names) != 2:
        parser.error("--names takes two names, e.g. TD3,SAC")
    rows = ranking(seed_returns(args.first), seed_returns(args.second), names, args.n_boot)
    if not rows:
        parser.error(f"{args.first} and {args.second} share no cell (trained on, evaluated on)")
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "ranking.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    plot(rows, names, args.out / "ranking.png", args.robot)
    a, b = names
    lines = [f"# {args.robot}: does the ranking of {a} and {b} change with the engine?", "",
             f"`.venv/bin/python benchmarks/algorithm_ranking.py {args.first} {args.second} --names {args.names} "
             f"--robot {args.robot} --out {args.out}`", "",
             f"P({a} seed beats {b} seed) [95 % stratified bootstrap], and mean returns over seeds.", "",
             f"| scope | trained on | evaluated on | {a} | {b} | P({a} > {b}) | ahead |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scope']} | {r['train_backend']} | {r['eval_backend']} | {r['return_a']:.0f} | "
                     f"{r['return_b']:.0f} | {r['probability']:.2f} [{r['low']:.2f}, {r['high']:.2f}] | {r['ahead']} |")
    verdicts = {r["ahead"] for r in rows if r["scope"] == "cell"} - {"tie"}
    lines += ["", f"Cells ranking {a} ahead: {sum(r['ahead'] == a for r in rows if r['scope'] == 'cell')}; "
                  f"{b} ahead: {sum(r['ahead'] == b for r in rows if r['scope'] == 'cell')}; "
                  f"not told apart: {sum(r['ahead'] == 'tie' for r in rows if r['scope'] == 'cell')}. "
                  + ("The ranking changes with the engine." if len(verdicts) == 2 else
                     "No two cells rank the algorithms the opposite way.")]
    (args.out / "ranking.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
