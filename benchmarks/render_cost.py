"""What rendering costs an env that does not render: env steps/s before and after, in one run.

    .venv/bin/python benchmarks/render_cost.py [--base REV] [--rounds 11] [--steps 4000] [--out results/speed/benchmarks]

Target: an env made without ``render_mode`` steps as fast as before rendering existed (the
ratio within noise of 1). Each round runs, in turn and on one core, a fresh process of the
code at ``--base`` (default: the commit before the renderer came) and of this checkout, with
and without ``render_mode="rgb_array"`` (``render()`` never called, so only the bookkeeping
for it is paid); the same seeded actions on MuJoCo, the fastest engine, where any overhead
shows most. Ratios are per round, then the median over rounds with the 2.5-97.5 % range of a
bootstrap of that median (this machine is shared: only ratios within one run mean anything).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

import numpy as np

from biped_bench.experiments.engines.speed import pin_to_one_core
from biped_bench.store.io import write_csv

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import sys, time
import numpy as np, gymnasium as gym
import biped_bench
mode, steps = sys.argv[1] or None, int(sys.argv[2])
env = gym.make("BipedBench-v0", backend="mujoco", **({"render_mode": mode} if mode else {}))
actions = (0.4 * np.random.default_rng(0).uniform(-1, 1, (steps, 4))).astype(np.float32)
env.reset(seed=0)
for a in actions[:200]:  # warm-up
    env.step(a)
env.reset(seed=0)
t = time.perf_counter()
for i, a in enumerate(actions):
    _, _, terminated, truncated, _ = env.step(a)
    if terminated or truncated:
        env.reset(seed=i)
print(steps / (time.perf_counter() - t))
"""


def first_render_commit() -> str:
    """The commit before the one that added the renderer."""
    added = subprocess.run(["git", "log", "--diff-filter=A", "--format=%H", "--", "biped_bench/render/frame.py"],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    if not added:
        raise SystemExit("no commit adds biped_bench/render/frame.py: give --base")
    return f"{added[-1]}^"


def export_tree(rev: str, dest: Path) -> None:
    data = subprocess.run(["git", "archive", "--format=tar", rev, "biped_bench"], cwd=ROOT, capture_output=True,
                          check=True).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(dest, filter="data")


def steps_per_s(tree: Path, mode: str, steps: int) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", CHILD, mode, str(steps)], cwd=tree, env=env, capture_output=True,
                         text=True, check=True).stdout
    return float(out.split()[-1])


def median_ci(ratios: np.ndarray, n_boot: int = 4000) -> tuple[float, float, float]:
    rng = np.random.default_rng(0)
    boots = np.median(rng.choice(ratios, (n_boot, len(ratios))), axis=1)
    return float(np.median(ratios)), float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default=None, help="revision to compare with (default: before the renderer)")
    parser.add_argument("--rounds", type=int, default=11)
    parser.add_argument("--steps", type=int, default=4000, help="env steps per measurement")
    parser.add_argument("--out", type=Path, default=None, help="folder for render_cost.csv")
    args = parser.parse_args()
    base = args.base or first_render_commit()
    core = pin_to_one_core()  # the child processes inherit it
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        export_tree(base, Path(tmp))
        for r in range(args.rounds):
            before = steps_per_s(Path(tmp), "", args.steps)
            plain = steps_per_s(ROOT, "", args.steps)
            bookkeeping = steps_per_s(ROOT, "rgb_array", args.steps)
            rows.append({"round": r, "base_steps_per_s": before, "no_render_mode_steps_per_s": plain,
                         "rgb_array_unrendered_steps_per_s": bookkeeping})
            print(f"round {r}: base {before:,.0f}, now {plain:,.0f}, now with render_mode {bookkeeping:,.0f} steps/s")
    base_rate = np.array([r["base_steps_per_s"] for r in rows])
    print(f"\none core ({core}); MuJoCo env, {args.steps} steps a measurement, {args.rounds} rounds; base {base}")
    print("| env | steps/s (median) | ratio to base (median, 95 % bootstrap interval) |")
    print("|---|---:|---:|")
    for key, label in (("no_render_mode_steps_per_s", "no render_mode (now)"),
                       ("rgb_array_unrendered_steps_per_s", "render_mode='rgb_array', render() not called")):
        rate = np.array([r[key] for r in rows])
        m, lo, hi = median_ci(rate / base_rate)
        print(f"| {label} | {np.median(rate):,.0f} | {m:.3f} [{lo:.3f}, {hi:.3f}] |")
    print(f"| base ({base}) | {np.median(base_rate):,.0f} | 1 |")
    if args.out:
        print("wrote", write_csv(args.out / "render_cost.csv", rows, list(rows[0])))


if __name__ == "__main__":
    main()
