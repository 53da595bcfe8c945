"""What the thighs' and shanks' collision spheres cost, and whether they change any result.

Two walkers in one run: the URDF as it is (feet, hips and knees collide) and the same URDF
with the hip and knee spheres taken out (feet only, as biped-bench had it before).

1. Cost: each engine's raw control step (biped-bench's ``Backend.raw_loop``) for both, in
   alternating rounds of the same open-loop gait from the same starts (restarted before it
   falls, so both walkers make the same motion), on one core; the ratio of the median CPU
   times per round is what to read (this machine is shared).
2. Results: the reference policies (results/reference/runs, the paper's DDPG) evaluated in
   every engine with both walkers, the same seeded episodes: how many episodes differ at all
   (return, distance, steps), and the success rate with each.

    python benchmarks/link_collisions.py --out results/leg-spheres/link-collisions
"""

from __future__ import annotations

import argparse
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from biped_bench.backends import BACKEND_NAMES, make_backend, parse_backends
from biped_bench.backends.base import PhysicsConfig
from biped_bench.experiments.engines.check import bent_start, open_loop_torques
from biped_bench.experiments.engines.speed import pin_to_one_core
from biped_bench.store.io import write_csv, write_json
from biped_bench.model.spec import DEFAULT_URDF, feet_only_urdf, load_spec

def step_cost(engine: str, urdfs: dict[str, Path], steps: int, rounds: int) -> dict[str, float]:
    """Median CPU seconds per control step of each walker's raw loop, rounds alternating."""
    torques = open_loop_torques(steps, seed=0)
    loops, backends = {}, {}
    for name, urdf in urdfs.items():
        spec = load_spec(urdf)
        backends[name] = make_backend(engine, spec, PhysicsConfig())
        loops[name] = (backends[name].raw_loop(), bent_start(spec))
    times: dict[str, list[float]] = {name: [] for name in urdfs}
    for r in range(rounds):
        for name in (list(urdfs) if r % 2 == 0 else list(reversed(urdfs))):
            step, q0 = loops[name]
            b = backends[name]
            t0 = time.process_time()
            for k, tau in enumerate(torques):
                # A fresh start every 0.5 s, before the gait falls (at about 0.9 s): both walkers then
                # make the same motion, in which no hip or knee touches the ground, so the ratio is
                # the price of the extra spheres alone (a fall costs its contacts on top).
                if k % 25 == 0:
                    b.set_state(q0, np.zeros(6))
                step(tau)
            times[name].append((time.process_time() - t0) / steps)
    for b in backends.values():
        b.close()
    return {name: statistics.median(t) for name, t in times.items()}


def episodes_compared(runs: list[Path], urdfs: dict[str, Path], episodes: int,
                      engines: list[str] = list(BACKEND_NAMES)) -> list[dict]:
    """Each reference policy in each engine, the same seeded episodes with each walker."""
    import gymnasium as gym

    import biped_bench  # noqa: F401  (registers the env)
    from biped_bench.store import runs as runs_mod
    from biped_bench.experiments.training.evaluate import policy_actor, run_episodes

    rows = []
    for run in runs:
        config = runs_mod.read_config(run)
        act = policy_actor(run, config)
        for engine in engines:
            result = {}
            for name, urdf in urdfs.items():
                env = gym.make("BipedBench-v0", backend=engine, **{**config.env_kwargs(), "urdf_path": str(urdf)})
                result[name] = run_episodes(act, env, episodes, seed=1000)
                env.close()
            for a, b in zip(result["feet_only"], result["legs_collide"]):
                rows.append({"run": run.name, "trained_on": config.backend, "engine": engine, "seed": a.seed,
                             "identical": (a.ret, a.distance_m, a.steps) == (b.ret, b.distance_m, b.steps),
                             "return_feet_only": a.ret, "return_legs_collide": b.ret,
                             "success_feet_only": a.success, "success_legs_collide": b.success,
                             "steps_feet_only": a.steps, "steps_legs_collide": b.steps})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/benchmarks/link-collisions"))
    parser.add_argument("--steps", type=int, default=500, help="control steps per round")
    parser.add_argument("--rounds", type=int, default=11)
    parser.add_argument("--episodes", type=int, default=3, help="episodes per policy and engine")
    parser.add_argument("--runs", type=Path, default=Path("results/reference/runs"))
    parser.add_argument("--engines", default="all", help="engines, comma-separated (default: the three)")
    args = parser.parse_args()
    core = pin_to_one_core()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        urdfs = {"feet_only": feet_only_urdf(Path(tmp)), "legs_collide": DEFAULT_URDF}
        cost = []
        engines = parse_backends(args.engines)
        for engine in engines:
            t = step_cost(engine, urdfs, args.steps, args.rounds)
            cost.append({"engine": engine, "us_per_step_feet_only": 1e6 * t["feet_only"],
                         "us_per_step_legs_collide": 1e6 * t["legs_collide"],
                         "cost_ratio": t["legs_collide"] / t["feet_only"], "steps": args.steps,
                         "rounds": args.rounds})
            print(f"{engine}: {cost[-1]['cost_ratio']:.3f}x per control step")
        write_csv(args.out / "cost.csv", cost, list(cost[0]))
        runs = sorted(p for p in args.runs.iterdir() if (p / "policy.json").exists())
        rows = episodes_compared(runs, urdfs, args.episodes, engines)
    write_csv(args.out / "episodes.csv", rows, list(rows[0]))
    same = sum(r["identical"] for r in rows)
    summary = {"command": shlex.join(["python", "benchmarks/link_collisions.py", *sys.argv[1:]]), "core": core, "episodes": len(rows), "identical": same,
               "success_feet_only": sum(r["success_feet_only"] for r in rows),
               "success_legs_collide": sum(r["success_legs_collide"] for r in rows),
               "cost_ratio": {c["engine"]: round(c["cost_ratio"], 4) for c in cost}}
    write_json(args.out / "summary.json", summary)
    print(summary)


if __name__ == "__main__":
    main()
