"""``biped-bench bench``: the whole pipeline in one command.

Trains every engine x seed through the sweep runner, then runs curves, speed, transfer,
gait and report, each as the real command line writes it, into one results folder. Every
step is a ``biped-bench`` command of its own, so each sub-folder's manifest names the
command that reproduces it, and a bench that was interrupted picks up where it stopped
(the sweep resumes unfinished runs; finished steps are kept and skipped).
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from biped_bench.io import MANIFEST, write_json
from biped_bench.paths import command_line


@dataclass(frozen=True)
class BenchPlan:
    """What a bench trains and measures."""

    name: str
    algo: str
    preset: str
    seeds: str
    steps: int
    overrides: tuple[str, ...] = ()
    eval_every: int = 5000
    eval_episodes: int = 3
    transfer_episodes: int = 5
    stop_on_success: bool = True
    speed_args: tuple[str, ...] = ("--steps", "300", "--rounds", "11", "--train-steps", "0")
    backends: str = "all"
    extra: dict = field(default_factory=dict)


PLANS = {
    # Under 10 minutes on this 2-core machine: three seeds per engine (enough for a band), the
    # preset that walks soonest (TD3, velocity-shaped reward, small networks, on SBX), each run
    # stopped once it walks.
    "quick": BenchPlan("quick", algo="td3", preset="sprint-small", seeds="0-2", steps=50_000, eval_every=2500),
    # The reference benchmark: the paper's DDPG, 5 seeds per engine.
    "full": BenchPlan("full", algo="ddpg", preset="paper", seeds="0-4", steps=250_000, eval_every=5000, eval_episodes=5,
                      transfer_episodes=10, speed_args=("--steps", "500", "--rounds", "31", "--train-steps", "0")),
}


def steps_of(plan: BenchPlan, out: Path, workers: int | None) -> list[tuple[str, list[str]]]:
    """The bench as a list of (step name, biped-bench arguments)."""
    from biped_bench.experiments.sweep import sweep_args

    runs = out / "runs"
    sweep = sweep_args(plan.backends, plan.algo, plan.preset, plan.seeds, plan.steps, runs,
                       eval_every=plan.eval_every, eval_episodes=plan.eval_episodes, workers=workers,
                       stop_on_success=plan.stop_on_success, overrides=plan.overrides)
    return [
        ("sweep", sweep),
        ("curves", ["curves", str(runs), "--out", str(out / "curves")]),
        ("speed", ["speed", "--backends", plan.backends, "--run", str(runs), *plan.speed_args,
                   "--out", str(out / "speed")]),
        ("transfer", ["transfer", str(runs), "--backends", plan.backends, "--episodes",
                      str(plan.transfer_episodes), "--out", str(out / "transfer")]),
        ("gait", ["gait", *[str(p) for p in sorted(runs.glob("*-s0")) or [runs]], "--out", str(out / "gait")]),
        ("report", ["report", str(out), "--out", str(out)]),
    ]


def bench(plan: BenchPlan, out: Path, workers: int | None = None, echo=print) -> dict:
    """Run every step of ``plan`` into ``out``; returns the timings. Raises RuntimeError
    naming the step that failed (the folder keeps every finished step)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    for name, args in steps_of(plan, out, workers):
        if name == "gait":  # the runs exist only now
            args = dict(steps_of(plan, out, workers))["gait"]
        target = out / name if name not in ("sweep", "report") else None
        if target is not None and (target / MANIFEST).exists():
            echo(f"[{name}] already finished in {target}: kept")
            continue
        command = ["biped-bench", *args]
        echo(f"[{name}] {shlex.join(command)}")
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "biped_bench.cli", *args])
        timings[name] = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"bench step {name!r} failed with exit code {proc.returncode}: {shlex.join(command)}")
    total = time.perf_counter() - t_start
    write_json(out / "bench.json", {"plan": plan.name, "algo": plan.algo, "preset": plan.preset, "seeds": plan.seeds,
                                    "steps": plan.steps, "timings_s": timings, "total_s": total,
                                    "command": command_line()})
    return {"timings_s": timings, "total_s": total}
