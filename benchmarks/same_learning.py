"""Did a change of the walker or the code change any learning result? Two sets of runs of the
same names (say, one from before the hip and knee spheres and one from after), compared run by
run: whether every training episode and evaluation in progress.csv is the same (its columns
but the wall-clock ones and the ``robust`` rows, which later versions add), and the steps at
which each stopped (its first walk, with ``--stop-on-success``).

Writes same_learning.csv (one row per run) and, in manifest.json, the identical runs per engine and
each engine's steps to walk before and after.

    python benchmarks/same_learning.py results/time-to-walk/sprint-small/runs out/issue14/sprint4/runs \
        --out results/leg-spheres/same-learning
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import statistics
import sys
from pathlib import Path

from biped_bench.store.io import finish_out_dir, prepare_out_dir, write_csv

IGNORED = {"wall_s", "backend"}  # the clock, and a column later versions add


def learning_rows(run: Path) -> list[tuple]:
    """progress.csv without the clock, the added columns and the ``robust`` rows."""
    with open(run / "progress.csv", newline="") as fh:
        return [tuple(v for k, v in row.items() if k not in IGNORED)
                for row in csv.DictReader(fh) if row["kind"] != "robust"]


def stopped_at(run: Path) -> tuple[int, bool]:
    """(steps trained, whether it walked) from status.json and the last evaluation."""
    steps = int(json.loads((run / "status.json").read_text())["timesteps"])
    with open(run / "progress.csv", newline="") as fh:
        evals = [r for r in csv.DictReader(fh) if r["kind"] == "eval"]
    return steps, bool(evals) and float(evals[-1]["success_rate"]) == 1.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path, help="folder of the runs before the change")
    parser.add_argument("after", type=Path, help="folder of the same runs after it")
    parser.add_argument("--out", type=Path, default=Path("out/benchmarks/same-learning"))
    args = parser.parse_args()
    prepare_out_dir(args.out)
    names = sorted(p.name for p in args.before.iterdir() if (p / "progress.csv").is_file()
                   and (args.after / p.name / "progress.csv").is_file())
    if not names:
        sys.exit(f"no run names in both {args.before} and {args.after}")
    rows = []
    for name in names:
        a, b = args.before / name, args.after / name
        (sa, wa), (sb, wb) = stopped_at(a), stopped_at(b)
        rows.append({"run": name, "engine": name.split("-")[0], "identical": learning_rows(a) == learning_rows(b),
                     "steps_before": sa, "walked_before": wa, "steps_after": sb, "walked_after": wb})
    summary: dict = {"command": shlex.join(["python", "benchmarks/same_learning.py", *sys.argv[1:]]), "engines": {}}
    for engine in dict.fromkeys(r["engine"] for r in rows):
        rs = [r for r in rows if r["engine"] == engine]
        summary["engines"][engine] = {
            "runs": len(rs), "identical": sum(r["identical"] for r in rs),
            "walked_before": sum(r["walked_before"] for r in rs), "walked_after": sum(r["walked_after"] for r in rs),
            "median_steps_before": statistics.median(r["steps_before"] for r in rs),
            "median_steps_after": statistics.median(r["steps_after"] for r in rs)}
    files = [write_csv(args.out / "same_learning.csv", rows, list(rows[0]))]
    finish_out_dir(args.out, summary["command"], files, {"engines": summary["engines"]})
    print(json.dumps(summary["engines"], indent=1))


if __name__ == "__main__":
    main()
