"""Do two envs of one engine in one process part? Lockstep pairs over seeded random actions.

For each engine (DART twice: with FCL, its default detector, and with its own detector,
``solver=dantzig-dart-detector``) and each of ``--trials`` action seeds: two envs made side
by side, the same reset seeds and actions, stepped in lockstep for ``--steps`` steps (a reset
after every fall). A pair "parted" when any observation, reward or joint position differs in
any bit; the step where it first did is reported. Writes ``neighbours.csv`` into ``--out``.

    .venv/bin/python benchmarks/neighbours.py --trials 20 --steps 400 --out out/neighbours
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import biped_bench  # noqa: F401  (registers the env)
from biped_bench.backends import BACKEND_NAMES, registry
from biped_bench.store.io import write_csv

VARIANTS = [(e, None) for e in BACKEND_NAMES] + [("dart", "dantzig-dart-detector")]
if "drake" in registry():
    VARIANTS.append(("drake", None))


def first_parting(engine: str, solver: str | None, seed: int, steps: int) -> int | None:
    """The first step at which two lockstep envs differ (None: never)."""
    physics = {"solver": solver} if solver else None
    envs = [gym.make("BipedBench-v0", backend=engine, physics=physics) for _ in range(2)]
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 4)).astype(np.float32)
    for env in envs:
        env.reset(seed=seed)
    try:
        for i, action in enumerate(actions):
            out = [env.step(action) for env in envs]
            (o1, r1, t1, tr1, _), (o2, r2, _, _, _) = out
            q1, q2 = (env.unwrapped.joint_state[0] for env in envs)
            if not (np.array_equal(o1, o2) and r1 == r2 and np.array_equal(q1, q2)):
                return i
            if t1 or tr1:
                for env in envs:
                    env.reset(seed=seed + 1000 + i)
        return None
    finally:
        for env in envs:
            env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="action seeds per engine")
    parser.add_argument("--steps", type=int, default=400, help="control steps per trial (50 Hz)")
    parser.add_argument("--out", type=Path, default=Path("out/neighbours"))
    args = parser.parse_args()
    rows = []
    for engine, solver in VARIANTS:
        t0 = time.perf_counter()
        parted = [first_parting(engine, solver, seed, args.steps) for seed in range(args.trials)]
        steps = [p for p in parted if p is not None]
        rows.append({"engine": engine, "solver": solver or "default", "trials": args.trials, "steps": args.steps,
                     "parted": len(steps), "first_parting_step_min": min(steps) if steps else "",
                     "first_parting_step_median": float(np.median(steps)) if steps else "",
                     "wall_s": time.perf_counter() - t0})
        print(f"{engine:8s} {solver or 'default':22s} parted {len(steps)}/{args.trials}"
              + (f", first at step {min(steps)}" if steps else ""), flush=True)
    path = write_csv(args.out / "neighbours.csv", rows, list(rows[0]))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
