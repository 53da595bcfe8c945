"""The accuracy grid's speed test: each setting's raw loop timed on one core, in alternating rounds."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from biped_bench.backends.base import PhysicsDivergedError
from biped_bench.experiments.engines.accuracy.grid import make, physics_config
from biped_bench.model.spec import load_spec


def measure_speed(settings: Sequence[tuple[str, str, float]], default_solvers: dict[str, str],
                  n_steps: int = 100, rounds: int = 5,
                  progress: Callable[[int, int], None] | None = None) -> dict[tuple[str, str, float], dict]:
    """Control steps per second of each (engine, solver, dt)'s raw loop, on one core, in rounds
    that time every setting once (order alternating); best round, and the median ratio of each
    setting's time to its engine's default at 1 ms in the same round (where that is measured)."""
    from biped_bench.experiments.engines.check import bent_start
    from biped_bench.experiments.engines.torques import open_loop_torques

    spec = load_spec()
    start = bent_start(spec)
    gait = open_loop_torques(n_steps, 0)
    loops = {}
    for engine, solver, dt_s in settings:
        backend = make(engine, spec, physics_config(dt_s, solver))
        loops[(engine, solver, dt_s)] = (backend, backend.raw_loop())

    def run(key) -> float:
        backend, step = loops[key]
        t0 = time.process_time()
        for k in range(n_steps):
            if k % 50 == 0:  # 1 s episodes from the bent start: stepping, falling, contacts
                backend.set_state(start, np.zeros(6))
            step(gait[k % 50])
        return time.process_time() - t0

    keys = list(loops)
    times: dict = {k: [] for k in keys}
    diverged: dict = {}  # a setting whose gait blows up (Drake's TAMSI at 5 ms): no speed, said so

    def timed(k) -> None:
        try:
            times[k].append(run(k))
        except PhysicsDivergedError as exc:
            diverged[k] = str(exc).splitlines()[0][:200]

    for k in keys:
        timed(k)  # warm-up (and the first check that it runs)
        times[k].clear()
    for r in range(rounds):
        for k in (keys if r % 2 == 0 else keys[::-1]):
            if k not in diverged:
                timed(k)
        if progress:
            progress(r + 1, rounds)
    for backend, _ in loops.values():
        backend.close()
    return {k: _speed_row(k, times, diverged, default_solvers, n_steps, rounds) for k in keys}


def _speed_row(key: tuple[str, str, float], times: dict, diverged: dict, default_solvers: dict[str, str],
               n_steps: int, rounds: int) -> dict:
    """The speed row of one setting from every setting's round times (s): its best round, and its
    median ratio to its engine's default solver at 1 ms (NaN where that was not measured)."""
    if key in diverged:
        return {"test": "speed", "diverged": True, "steps_per_s": float("nan"),
                "time_ratio_to_default_1ms": float("nan"), "note": f"diverged: {diverged[key]}"}
    engine = key[0]
    base = (engine, default_solvers.get(engine), 0.001)
    ratio = (float(np.median(np.array(times[key]) / np.array(times[base]))) if base in times and base not in diverged
             else float("nan"))
    return {"test": "speed", "diverged": False, "steps_per_s": n_steps / min(times[key]),
            "time_ratio_to_default_1ms": ratio, "note": f"{n_steps} steps x {rounds} rounds"}
