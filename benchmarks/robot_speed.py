"""Hopper and Walker2d speed: biped-bench's env and raw loop in every engine, and Gymnasium's own env.

For each robot (hopper, walker2d) and engine (mujoco, pybullet, dart, drake, gymnasium), in one
run on one core:

- env: ``gym.make("BipedBench-Hopper-v0", backend=E)`` (Walker2d: ``BipedBench-Walker2d-v0``),
  seeded uniform random actions, reset when an episode ends;
- raw: that backend's ``raw_loop()`` (the robot's own physics, ``robot.physics_for(E)``) on the
  torques the env applied (gear times action), resetting to the states the env reset to, so
  both simulate the same motion;
- Gymnasium's own ``gym.make("Hopper-v5")`` (``Walker2d-v5``) on the same actions, reset on end
  (its wrappers as gym.make gives them: OrderEnforcing, the passive env checker, TimeLimit).

Every measurement runs ``--repeats`` times (default 3), interleaved: each repeat times every
(robot, engine, kind) once, in reversed order every other repeat; the median time is kept (CPU
time: the machine is shared). Ratios: env overhead (env time / raw time - 1, %) per engine and
biped-bench's MuJoCo env / Gymnasium's env (steps/s). Writes robot_speed.csv and robot_speed.md
to ``--out`` (default out/robot-speed).

    .venv/bin/python benchmarks/robot_speed.py [--steps 1000] [--repeats 3] [--out out/robot-speed]
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

import biped_bench  # noqa: F401  (registers the envs)
from biped_bench import ROBOT_ENV_IDS
from biped_bench.experiments.engines.speed import _record_episodes, env_timer
from biped_bench.model.robots import load_robot
from biped_bench.process import placement

ROBOTS = ("hopper", "walker2d")
ENGINES = ("mujoco", "pybullet", "dart", "drake", "gymnasium")
COLUMNS = ("robot", "engine", "env_steps_per_s", "raw_steps_per_s", "env_overhead_pct",
           "gymnasium_env_steps_per_s", "mujoco_env_vs_gymnasium_env", "n_steps", "repeats")
Timer = Callable[[], float]




def raw_timer(backend, torques: np.ndarray, resets: dict[int, tuple]) -> Timer:
    """The backend's raw loop on ``torques`` (N m), resetting to ``resets[k]`` before step k; CPU time (s)."""
    raw_step, set_state = backend.raw_loop(), backend.set_state

    def run() -> float:
        t0 = time.process_time()
        for k in range(len(torques)):
            if k in resets:
                set_state(*resets[k])
            raw_step(torques[k])
        return time.process_time() - t0
    return run


def build(robot_name: str, n_steps: int, seed: int) -> tuple[dict[tuple[str, str], Timer], list]:
    """The timers of one robot: (engine, "env" / "raw") per engine and ("gymnasium-env", "env");
    and what to close after."""
    robot = load_robot(robot_name)
    timers, envs = {}, []
    actions = None
    for engine in ENGINES:
        env = gym.make(ROBOT_ENV_IDS[robot_name], backend=engine)
        if actions is None:
            n = env.action_space.shape[0]
            actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (n_steps, n)).astype(np.float32)
        gear = np.asarray(env.unwrapped.task.torques([1.0] * len(actions[0])), np.float64)
        recorded, resets = _record_episodes(env, actions, seed)
        timers[(engine, "env")] = env_timer(env, recorded, seed)
        timers[(engine, "raw")] = raw_timer(env.unwrapped.backend, recorded.astype(np.float64) * gear, resets)
        envs.append(env)
    reference = gym.make(robot.reference_env)
    timers[("gymnasium-env", "env")] = env_timer(reference, actions, seed)
    envs.append(reference)
    return timers, envs


def measure(n_steps: int, repeats: int, seed: int) -> dict[tuple[str, str, str], float]:
    """Median steps per second of every (robot, engine, kind), timed interleaved."""
    timers: dict[tuple[str, str, str], Timer] = {}
    envs = []
    for robot in ROBOTS:
        made, closing = build(robot, n_steps, seed)
        timers.update({(robot, *key): t for key, t in made.items()})
        envs += closing
    for t in timers.values():  # warm-up: first calls, caches
        t()
    times: dict[tuple[str, str, str], list[float]] = {key: [] for key in timers}
    keys = list(timers)
    for r in range(repeats):
        for key in (keys if r % 2 == 0 else keys[::-1]):
            times[key].append(timers[key]())
    for env in envs:
        env.close()
    return {key: n_steps / float(np.median(v)) for key, v in times.items()}


def rows_of(rates: dict[tuple[str, str, str], float], n_steps: int, repeats: int) -> list[dict]:
    """robot_speed.csv's rows: one per robot and engine, the ratios with them."""
    rows = []
    for robot in ROBOTS:
        gym_env = rates[(robot, "gymnasium-env", "env")]
        for engine in ENGINES:
            env, raw = rates[(robot, engine, "env")], rates[(robot, engine, "raw")]
            rows.append({"robot": robot, "engine": engine, "env_steps_per_s": env, "raw_steps_per_s": raw,
                         "env_overhead_pct": 100.0 * (raw / env - 1.0), "gymnasium_env_steps_per_s": gym_env,
                         "mujoco_env_vs_gymnasium_env": env / gym_env if engine == "mujoco" else "",
                         "n_steps": n_steps, "repeats": repeats})
    return rows


def markdown(rows: list[dict], core: int | None, command: str) -> str:
    """robot_speed.md: the table of rows."""
    lines = [f"# Hopper and Walker2d: control steps per second (one core: {core})", "",
             f"`{command}`: median of interleaved repeats, CPU time. Overhead = env time / raw loop time - 1.", "",
             "| robot | engine | env steps/s | raw loop steps/s | env overhead | Gymnasium env steps/s | "
             "mujoco env / Gymnasium env |", "|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = f"{r['mujoco_env_vs_gymnasium_env']:.2f}" if r["mujoco_env_vs_gymnasium_env"] != "" else ""
        lines.append(f"| {r['robot']} | {r['engine']} | {r['env_steps_per_s']:,.0f} | {r['raw_steps_per_s']:,.0f} | "
                     f"{r['env_overhead_pct']:+.1f} % | {r['gymnasium_env_steps_per_s']:,.0f} | {ratio} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="control steps per timing")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (median kept)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/robot-speed"))
    args = parser.parse_args()
    with placement.one_cpu() as core:
        rates = measure(args.steps, args.repeats, args.seed)
    rows = rows_of(rates, args.steps, args.repeats)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "robot_speed.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    command = f"benchmarks/robot_speed.py --steps {args.steps} --repeats {args.repeats} --seed {args.seed}"
    text = markdown(rows, core, command)
    (args.out / "robot_speed.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
