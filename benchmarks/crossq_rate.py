"""CrossQ's training rate against td3/sprint-small's, on the all-three training env (issue 28):
whether a more sample-efficient learner could make a run that walks in every engine cheaper here.

    .venv/bin/python benchmarks/crossq_rate.py [--steps 1000] [--rounds 2] [--out results/recipes/everywhere/crossq-rate]

CrossQ (SBX 0.28) drops the target networks and puts batch renormalisation in its critic; its
authors pair it with 2048-wide critics. Here each learner shares td3/sprint-small's settings where
it has them (8 fused updates every 8 steps, batch 128, a 128-128 actor) and trains from step 500
on, so every timed step updates. All of them run in one process, in alternating rounds (best of
each kept), so a busy machine slows them alike: read the ratio to TD3's rate, not the rates.
The widest critic times fewer steps (``--wide-steps``), at the same per-step cost. Writes
crossq_rate.csv and manifest.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from biped_bench.store.io import write_csv, write_json
from biped_bench.store.paths import portable_arg

ENGINES = ["pybullet", "mujoco", "dart"]
CRITICS = (128, 256, 1024)  # CrossQ's critic widths (two layers each)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="timed steps per round and learner")
    parser.add_argument("--wide-steps", type=int, default=200, help="timed steps of the 1024-wide critic")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("out/benchmarks/crossq-rate"))
    args = parser.parse_args()

    from biped_bench.agents import build_model, prepare_jax, resolve

    prepare_jax(os.environ)
    import flax.linen as nn
    from sbx import CrossQ

    from biped_bench.env.randomize import make_training_env

    def env():
        return make_training_env(ENGINES, [], 0, {"reward": "shaped", "goal_distance_m": 10.0})

    models = {"td3/sprint-small": build_model("td3", resolve("td3", "sprint-small", {"learning_starts": 500}), env(), 0, 10_000)}
    for width in CRITICS:
        models[f"crossq, critic {width}-{width}"] = CrossQ(
            "MlpPolicy", env(), seed=0, device="cpu", learning_starts=500, batch_size=128, train_freq=8, gradient_steps=8,
            policy_kwargs={"net_arch": {"pi": [128, 128], "qf": [width, width]}, "activation_fn": nn.relu}, verbose=0)
    for model in models.values():
        model.learn(600)  # past learning_starts, and every function compiled
    best: dict[str, float] = {}
    for k in range(args.rounds):
        for name, model in models.items():
            n = args.wide_steps if name.endswith(f"{CRITICS[-1]}-{CRITICS[-1]}") else args.steps
            t = time.perf_counter()
            model.learn(n, reset_num_timesteps=False)
            best[name] = max(best.get(name, 0.0), n / (time.perf_counter() - t))
            print(f"round {k + 1}: {name}: {n / (time.perf_counter() - t):.0f} steps/s", flush=True)
    td3 = best["td3/sprint-small"]
    rows = [{"learner": name, "steps_per_s": rate, "of_td3": rate / td3} for name, rate in best.items()]
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(args.out / "crossq_rate.csv", rows, ["learner", "steps_per_s", "of_td3"])
    write_json(args.out / "manifest.json", {
        "command": " ".join(["python", "benchmarks/crossq_rate.py", *(portable_arg(a) for a in sys.argv[1:])]),
        "engines": ENGINES, "steps": args.steps, "wide_steps": args.wide_steps, "rounds": args.rounds,
        "load_average_at_end": os.getloadavg()[0], "files": ["crossq_rate.csv"]})
    for r in rows:
        print(f"{r['learner']}: {r['steps_per_s']:.0f} steps/s ({r['of_td3']:.2f} of TD3's)")


if __name__ == "__main__":
    main()
