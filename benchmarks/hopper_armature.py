"""What Hopper's (or Walker2d's) engine gap is made of: the rotor inertia (armature) that PyBullet and DART lack.

Gymnasium's hopper.xml gives each hinge an armature of 1 kg m^2, most of the foot hinge's
inertia; PyBullet and DART have no such parameter and leave it out. Every policy of a Hopper
sweep is evaluated in MuJoCo as it is, in MuJoCo with the armature removed (the same robot
folder with an empty ``[armature]``), and in PyBullet: if MuJoCo without its armature scores
what PyBullet scores, the armature is the gap.

    .venv/bin/python benchmarks/hopper_armature.py out/hopper-td3-sprint-small --out out/hopper-armature

Writes armature.csv (one row per policy and variant: mean return, episode length, share healthy
to the time limit over N seeded episodes) and armature.md (means over the policies of each
training engine, with 95 % bootstrap intervals over seeds).
"""

from __future__ import annotations

import argparse
import csv
import shutil
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np

import biped_bench  # noqa: F401  (registers the envs)
from biped_bench.analysis.stats import bootstrap_ci
from biped_bench.experiments.training.evaluate import policy_actor, run_episodes
from biped_bench.model.robots import HERE as MODEL_DIR
from biped_bench.store.runs import find_runs, read_config

VARIANTS = ("mujoco", "mujoco-no-armature", "pybullet")
COLUMNS = ("run", "trained_on", "seed", "variant", "episodes", "return", "length", "healthy_to_limit")


def no_armature_robot(folder: Path, robot: str = "hopper") -> Path:
    """A copy of ``robot``'s folder (biped-bench's Hopper or Walker2d) whose robot.toml has an
    empty [armature] table."""
    copy = folder / f"{robot}-no-armature"
    shutil.copytree(MODEL_DIR / robot, copy)
    toml = (copy / "robot.toml").read_text()
    start = toml.index("[armature]")
    end = toml.index("\n[", start + 1)
    (copy / "robot.toml").write_text(toml[:start] + "[armature]  # removed: what PyBullet and DART run\n" + toml[end:])
    return copy


def evaluate(run: Path, variant: str, robot: str, episodes: int) -> dict[str, float]:
    """Mean return, length and share healthy to the time limit of ``run``'s policy in ``variant``."""
    engine = "pybullet" if variant == "pybullet" else "mujoco"
    env = gym.make("BipedBench-v0", backend=engine, robot=robot, max_episode_steps=1000)
    eps = run_episodes(policy_actor(run), env, episodes, seed=0)
    env.close()
    return {"return": float(np.mean([e.ret for e in eps])), "length": float(np.mean([e.steps for e in eps])),
            "healthy_to_limit": float(np.mean([e.success for e in eps]))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="a folder of Hopper (or Walker2d) runs")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("out/hopper-armature"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    found = find_runs([args.sweep])
    robots = sorted({read_config(run).robot for run in found})
    if len(robots) != 1 or robots[0] not in ("hopper", "walker2d"):
        parser.error(f"{args.sweep}: want the runs of one of hopper, walker2d; found {', '.join(robots) or 'none'}")
    name = robots[0]
    with tempfile.TemporaryDirectory() as tmp:
        bare = str(no_armature_robot(Path(tmp), name))
        for run in found:
            config = read_config(run)
            for variant in VARIANTS:
                robot = bare if variant == "mujoco-no-armature" else name
                rows.append({"run": run.name, "trained_on": config.backend, "seed": config.seed, "variant": variant,
                             "episodes": args.episodes, **evaluate(run, variant, robot, args.episodes)})
                print(rows[-1], flush=True)
    with open(args.out / "armature.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    lines = [f"# {name.capitalize()}: the armature that PyBullet and DART lack", "",
             f"`.venv/bin/python benchmarks/hopper_armature.py {args.sweep} --episodes {args.episodes}`: each policy's mean "
             "return over seeded episodes; mean over seeds [95 % bootstrap interval].", "",
             "| trained on | seeds | " + " | ".join(VARIANTS) + " |", "|---|---|" + "---|" * len(VARIANTS)]
    for trained in dict.fromkeys(r["trained_on"] for r in rows):
        cells = []
        for variant in VARIANTS:
            values = [r["return"] for r in rows if r["trained_on"] == trained and r["variant"] == variant]
            mean, low, high = bootstrap_ci(np.array(values))
            cells.append(f"{mean:.0f} [{low:.0f}, {high:.0f}]")
        n = len({r["seed"] for r in rows if r["trained_on"] == trained})
        lines.append(f"| {trained} | {n} | " + " | ".join(cells) + " |")
    (args.out / "armature.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
