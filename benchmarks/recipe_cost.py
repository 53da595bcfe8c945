"""Seconds to walk on one core, for each training recipe (issue 12): its runs' steps, priced at
rates measured in one run of this script.

    .venv/bin/python benchmarks/recipe_cost.py plain=results/time-to-walk/sprint-small/runs \
        randomized=results/recipes/randomized/runs,results/recipes/randomized2/mujoco-runs,results/recipes/randomized2/dart-runs \
        all-three=results/recipes/all3/runs leave-one-out=results/recipes/loo/runs --core 1 --out results/recipes/cost

The recipes' runs shared this 2-core machine with tests and other runs, so their own clocks say
more about the machine than about the recipe. Here each distinct training setup of a recipe (its
engines and randomised settings, its algorithm and preset) trains ``--steps`` steps in a fresh
process pinned to ``--core`` after a warm-up, in alternating rounds (best kept), which gives its
training steps per second; the same process then runs the trained policy in each of its engines
(``--steps`` env steps each, deterministic actions, resets included), which gives each engine's
evaluation steps per second. A run's seconds on one core are then

    training steps / training rate + evaluation steps / evaluation rate,

with the evaluation steps read from its progress.csv (each evaluation row's mean episode length
times its episodes, robust-walk tests included) and split evenly over the run's engines (a row
does not say how they split). The rates are those of this run on this machine: compare recipes
with each other, not with another machine. Writes recipe_cost.csv (a row per run),
recipe_cost_summary.csv (per recipe: runs that reached their stop, median steps and seconds; the
runs that reached a robust walk, their share with its exact 95 % interval and their median
core-minutes to it; the core-minutes of every run together) and rates.csv.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from biped_bench.store.io import write_csv, write_json
from biped_bench.store.paths import portable_arg

CHILD = r"""
import json, sys, time
import gymnasium as gym
import biped_bench
from biped_bench.store import runs
from biped_bench.experiments.engines.speed import timed_training
from biped_bench.env.randomize import make_training_env
run, steps, warm = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
config = runs.read_config(run)
env = make_training_env(config.backends, config.randomize_ranges(), 0, config.env_kwargs())
rate, model = timed_training(env, config.algo, config.preset, config.overrides, steps, warm)
out = {"train": rate}
env.close()
for engine in config.backends:
    env = gym.make("BipedBench-v0", backend=engine, **config.env_kwargs())
    obs, _ = env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(model.predict(obs, deterministic=True)[0])
        if term or trunc:
            obs, _ = env.reset()
    out[engine] = steps / (time.perf_counter() - t0)
    env.close()
print(json.dumps(out))
"""


def setup_of(run: Path) -> str:
    """A run's training setup: what its training rate depends on (not its seed)."""
    from biped_bench.store import runs

    c = runs.read_config(run)
    return " ".join([c.backend, c.algo, c.preset, *c.randomize, json.dumps(c.overrides, sort_keys=True)])


def measure(run: Path, steps: int, warm: int, core: int) -> dict[str, float]:
    """The training rate of ``run``'s setup and each of its engines' evaluation rate (steps/s)."""
    cmd = [sys.executable, "-c", CHILD, str(run), str(steps), str(warm)]
    if hasattr(os, "sched_setaffinity"):
        cmd = ["taskset", "-c", str(core), *cmd]
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def evaluation_steps(progress: list[dict[str, str]]) -> float:
    """Env steps a run spent evaluating: each evaluation or robust-walk row's mean length x episodes."""
    return sum(float(r["length"]) * float(r["eval_episodes"]) for r in progress
               if r["kind"] in ("eval", "robust") and r.get("eval_episodes"))


def robust_summary(rows: list[dict]) -> dict[str, float | int | str]:
    """A recipe's runs against a robust walk: how many reached it within their budget, that share
    with its exact 95 % interval, their median core-minutes and steps to it ("" if none did),
    and the core-minutes all the runs took (those that spent their budget included)."""
    from biped_bench.analysis.stats import share_ci

    robust = [x for x in rows if x["robust"]]
    share, low, high = share_ci(len(robust), len(rows))
    return {"budget_steps": max(x["budget_steps"] for x in rows), "robust_runs": len(robust),
            "robust_share": share, "robust_share_low": low, "robust_share_high": high,
            "median_core_min_to_robust": float(np.median([x["core_min"] for x in robust])) if robust else "",
            "median_steps_to_robust": float(np.median([x["train_steps"] for x in robust])) if robust else "",
            "core_min_all_runs": float(sum(x["core_min"] for x in rows))}


def main() -> None:
    from biped_bench.store.io import read_csv
    from biped_bench.store.runs import find_runs, read_config, read_status

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recipes", nargs="+", help="NAME=RUNS_FOLDER[,RUNS_FOLDER...]")
    parser.add_argument("--steps", type=int, default=2000, help="timed training steps, and evaluation steps per engine")
    parser.add_argument("--warmup", type=int, default=600)
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds; the best of each is kept")
    parser.add_argument("--core", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("out/benchmarks/recipe-cost"))
    args = parser.parse_args()
    recipes = dict(r.split("=", 1) for r in args.recipes)
    found = {name: find_runs([Path(f) for f in folder.split(",")]) for name, folder in recipes.items()}
    setups: dict[str, Path] = {}
    for name, runs_ in found.items():
        for run in runs_:
            setups.setdefault(setup_of(run), run)
    rates: dict[str, dict[str, float]] = {}
    for k in range(args.rounds):
        for setup, run in setups.items():
            got = measure(run, args.steps, args.warmup, args.core)
            print(f"round {k + 1}: {setup}: {got}", flush=True)
            rates[setup] = {key: max(v, rates.get(setup, {}).get(key, 0.0)) for key, v in got.items()}
    rows = []
    for name, runs_ in found.items():
        for run in runs_:
            c, r, status = read_config(run), rates[setup_of(run)], read_status(run)
            progress = read_csv(run / "progress.csv")
            steps, evals = float(status["timesteps"]), evaluation_steps(progress)
            eval_s = sum(evals / len(c.backends) / r[e] for e in c.backends)
            rows.append({"recipe": name, "run": run.name, "seed": c.seed, "state": status["state"],
                         "stopped_on_success": bool(status.get("stopped_on_success")),
                         "rule": c.success_rule, "train_steps": int(steps),
                         "eval_steps": int(evals), "train_s": steps / r["train"], "eval_s": eval_s,
                         "seconds": steps / r["train"] + eval_s,
                         "core_min": (steps / r["train"] + eval_s) / 60.0,
                         "budget_steps": int(c.total_steps),
                         "robust": bool(status.get("stopped_on_success")) and c.success_rule in ("robust", "strict")})
    summary = []
    for name in found:
        mine = [x for x in rows if x["recipe"] == name]
        summary.append({"recipe": name, "runs": len(mine), "stopped_on_success": sum(x["stopped_on_success"] for x in mine),
                        "median_train_steps": float(np.median([x["train_steps"] for x in mine])),
                        "median_seconds": float(np.median([x["seconds"] for x in mine])),
                        "max_seconds": float(max(x["seconds"] for x in mine)),
                        "eval_share": float(np.sum([x["eval_s"] for x in mine]) / np.sum([x["seconds"] for x in mine])),
                        **robust_summary(mine)})
    args.out.mkdir(parents=True, exist_ok=True)
    engines = sorted({e for r in rates.values() for e in r if e != "train"})
    write_csv(args.out / "rates.csv", [{"setup": s, **{f"{k}_steps_per_s": v for k, v in r.items()}}
                                       for s, r in rates.items()],
              ["setup", "train_steps_per_s", *(f"{e}_steps_per_s" for e in engines)])
    write_csv(args.out / "recipe_cost.csv", rows, list(rows[0]))
    write_csv(args.out / "recipe_cost_summary.csv", summary, list(summary[0]))
    write_json(args.out / "manifest.json", {
        "command": " ".join(["python", "benchmarks/recipe_cost.py", *(portable_arg(a) for a in sys.argv[1:])]),
        "steps": args.steps, "warmup": args.warmup, "rounds": args.rounds, "core": args.core,
        "load_average_at_end": os.getloadavg()[0]})
    for s in summary:
        print(f"{s['recipe']}: {s['stopped_on_success']}/{s['runs']} stopped on success; median {s['median_train_steps']:,.0f} steps, {s['median_seconds']:.0f} s "
              f"(max {s['max_seconds']:.0f} s; evaluations {100 * s['eval_share']:.0f} %); robust {s['robust_runs']}/{s['runs']} "
              f"[{s['robust_share_low']:.0%}, {s['robust_share_high']:.0%}] within {s['budget_steps']:,} steps, "
              f"{s['core_min_all_runs']:.0f} core-min in all")


if __name__ == "__main__":
    main()
