"""Env steps per second against each engine's raw loop, in one run, on one core.

    .venv/bin/python benchmarks/env_speed.py [--steps 500] [--rounds 31] [--out results/speed/benchmarks]

Target: the env (as gym.make returns it, wrappers included) costs at most 10 % over the
raw loop on every engine.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

from biped_bench.backends import BACKEND_NAMES
from biped_bench.experiments.engines.speed import measure_env_vs_raw, pin_to_one_core
from biped_bench.store.io import write_csv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=500, help="control steps per round")
    parser.add_argument("--rounds", type=int, default=31, help="alternating rounds; overhead = median ratio over rounds")
    parser.add_argument("--out", type=Path, default=None, help="folder for env_speed.csv")
    args = parser.parse_args()
    core = pin_to_one_core()
    rows = []
    print(f"one core ({core}), {platform.processor() or platform.machine()}, "
          f"{args.steps} control steps x {args.rounds} rounds")
    print(f"| engine | raw loop (steps/s) | env (steps/s) | env overhead |")
    print(f"|---|---:|---:|---:|")
    for engine in BACKEND_NAMES:
        r = measure_env_vs_raw(engine, args.steps, args.rounds)
        rows.append(r.as_row())
        print(f"| {engine} | {r.raw_steps_per_s:,.0f} | {r.env_steps_per_s:,.0f} | {r.env_overhead_pct:+.1f} % |")
    if args.out:
        cols = [c for c in rows[0]]
        print("wrote", write_csv(args.out / "env_speed.csv", rows, cols))


if __name__ == "__main__":
    main()
