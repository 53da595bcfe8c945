"""Training throughput: env steps per second during DDPG training with the paper's network
and batch, biped-bench's paper preset against plain SB3 DDPG, in one run; and the TD3 presets
behind the time-to-walk figures, SB3 against SBX.

    .venv/bin/python benchmarks/train_speed.py [--engine mujoco] [--steps 1000] [--out results/speed/benchmarks]

Rows (all on one core, after 300 warm-up steps so that every timed step trains):
- plain SB3 DDPG, MlpPolicy 400-300, batch 64, torch's default thread count;
- the same with one torch thread;
- biped-bench's ddpg/paper preset (batch-normalised actor, critic L2), one torch thread;
- biped-bench's ddpg/paper-sbx preset: the same settings on SBX (JAX), no batch norm;
- biped-bench's ddpg/paper-jax preset: the paper's DDPG (batch norm, critic L2) on JAX, its
  updates fused 8 at a time, and the same unfused (train_freq 1, gradient_steps 1);
- td3/fast (SB3, 256-256, batch 256), td3/fast-sbx (the same on SBX), td3/sprint (fast-sbx
  with its updates fused 8 at a time) and td3/sprint-small (sprint with 128-128 layers and
  batch 128, the time-to-walk preset), against td3/fast.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from biped_bench.store.io import write_csv

CHILD = r"""
import sys, time, numpy as np, torch, gymnasium as gym, biped_bench
from stable_baselines3 import DDPG
from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise
from biped_bench.experiments.engines.speed import measure_training
kind, engine, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
if kind in ("preset", "preset-sbx"):
    print(measure_training(engine, steps, preset="paper" if kind == "preset" else "paper-sbx"))
elif kind.startswith(("td3/", "ddpg/")):
    name, _, unfused = kind.partition("+")
    algo, preset = name.split("/")
    print(measure_training(engine, steps, algo=algo, preset=preset,
                           overrides={"train_freq": 1, "gradient_steps": 1} if unfused else None))
else:
    if kind == "sb3-1thread":
        torch.set_num_threads(1)
    env = gym.make("BipedBench-v0", backend=engine)
    model = DDPG("MlpPolicy", env, learning_rate=1e-3, buffer_size=steps + 300, learning_starts=150, batch_size=64,
                 tau=0.001, gamma=0.99, policy_kwargs={"net_arch": [400, 300]}, seed=0, device="cpu",
                 action_noise=OrnsteinUhlenbeckActionNoise(np.zeros(4), 0.1 * np.ones(4), theta=0.15, dt=0.01))
    model.learn(300)
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    print(steps / (time.perf_counter() - t0))
"""

KINDS = {"sb3": "plain SB3 DDPG, default torch threads", "sb3-1thread": "plain SB3 DDPG, 1 torch thread",
         "preset": "biped-bench ddpg/paper (SB3, batch-norm actor), 1 torch thread",
         "preset-sbx": "biped-bench ddpg/paper-sbx (SBX, JAX; no batch norm)",
         "ddpg/paper-jax+unfused": "biped-bench ddpg/paper-jax (JAX, batch-norm actor, critic L2), unfused",
         "ddpg/paper-jax": "biped-bench ddpg/paper-jax (the same, updates fused 8 at a time)",
         "td3/fast": "biped-bench td3/fast (SB3, 256-256, batch 256)",
         "td3/fast-sbx": "biped-bench td3/fast-sbx (the same on SBX)",
         "td3/sprint": "biped-bench td3/sprint (fast-sbx, updates fused 8 at a time)",
         "td3/sprint-small": "biped-bench td3/sprint-small (sprint, 128-128, batch 128)"}
# Each row's ratio is against the first row of its group.
BASELINE = {kind: ("td3/fast" if kind.startswith("td3/") else "sb3") for kind in KINDS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--engine", default="mujoco")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds; the best of each is kept")
    parser.add_argument("--core", type=int, default=1, help="the core every measurement is pinned to")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    best: dict[str, float] = {}
    for _ in range(args.rounds):
        for kind in KINDS:
            # Each measurement in a fresh process pinned to one core, so none inherits another's threads.
            out = subprocess.run(["taskset", "-c", str(args.core), sys.executable, "-c", CHILD, kind, args.engine, str(args.steps)],
                                 capture_output=True, text=True, check=True)
            best[kind] = max(best.get(kind, 0.0), float(out.stdout.strip().splitlines()[-1]))
    print(f"{args.engine}, {args.steps} training steps, best of {args.rounds} rounds, one core")
    print("| configuration | steps/s | vs the group's first row |")
    print("|---|---:|---:|")
    rows = []
    for kind, label in KINDS.items():
        ratio = best[kind] / best[BASELINE[kind]]
        print(f"| {label} | {best[kind]:.0f} | {ratio:.2f}x |")
        rows.append({"configuration": label, "engine": args.engine, "steps_per_s": best[kind],
                     "baseline": KINDS[BASELINE[kind]], "ratio_to_baseline": ratio})
    if args.out:
        print("wrote", write_csv(args.out / "train_speed.csv", rows, list(rows[0])))


if __name__ == "__main__":
    main()
