"""Where td3/sprint's training time goes: its steps per second with one setting changed at a
time (the probe behind td3/sprint-small; results/time-to-walk/tuning/README.md).

    .venv/bin/python benchmarks/update_cost.py [--engine mujoco] [--steps 3000] [--core 1] [--out results/speed/benchmarks]

Each row in a fresh process pinned to one core, after 300 warm-up steps (so every timed step
trains), best of ``--rounds`` alternating rounds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from biped_bench.store.io import write_csv

CHILD = r"""
import json, sys
from biped_bench.experiments.engines.speed import measure_training
print(measure_training(sys.argv[1], int(sys.argv[2]), algo="td3", preset="sprint", overrides=json.loads(sys.argv[3])))
"""

CHANGES = {"none": {}, "batch_size=128": {"batch_size": 128}, "net_arch=[128,128]": {"net_arch": [128, 128]},
           "train_freq=32, gradient_steps=32": {"train_freq": 32, "gradient_steps": 32},
           "net_arch=[128,128], batch_size=128 (= td3/sprint-small)": {"net_arch": [128, 128], "batch_size": 128}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--engine", default="mujoco")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--core", type=int, default=1, help="the core every measurement is pinned to")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    best: dict[str, float] = {}
    for _ in range(args.rounds):
        for label, change in CHANGES.items():
            out = subprocess.run(["taskset", "-c", str(args.core), sys.executable, "-c", CHILD, args.engine,
                                  str(args.steps), json.dumps(change)], capture_output=True, text=True, check=True)
            best[label] = max(best.get(label, 0.0), float(out.stdout.strip().splitlines()[-1]))
    print(f"td3/sprint on {args.engine}, {args.steps} training steps, best of {args.rounds} rounds, one core")
    print("| change to td3/sprint | training steps/s | vs none |")
    print("|---|---:|---:|")
    rows = []
    for label in CHANGES:
        print(f"| {label} | {best[label]:.0f} | {best[label] / best['none']:.2f}x |")
        rows.append({"change": label, "engine": args.engine, "steps_per_s": best[label],
                     "ratio_to_none": best[label] / best["none"]})
    if args.out:
        print("wrote", write_csv(args.out / "update_cost.csv", rows, list(rows[0])))


if __name__ == "__main__":
    main()
