"""How a sweep scales with workers, and what one run needs (CPU, memory, disk).

    .venv/bin/python benchmarks/sweep_scaling.py [--runs 4] [--steps 2000] [--workers 1,2]
                                                 [--backend mujoco] [--out results/speed/benchmarks]

Runs the same ``--runs`` short runs (one engine, seeds 0..runs-1, a small network) once per
worker count, each time in a fresh folder, with the local executor, and prints Markdown tables:
wall time and speed-up per worker count, and per run its CPU time, peak memory and disk use.
Run it on an otherwise idle machine: other processes on the same cores make the speed-up
meaningless (the load average before each sweep is printed to make that visible).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

from biped_bench.experiments.training.sweep import default_workers, expand_grid, sweep
from biped_bench.store.io import write_csv


def folder_bytes(folder: Path) -> int:
    """Bytes of every file under ``folder`` (what ``du --apparent-size`` counts)."""
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def children_cpu_s() -> float:
    """User + system CPU seconds of every finished child process so far (s)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=4, help="runs per sweep (seeds 0..runs-1)")
    parser.add_argument("--steps", type=int, default=2000, help="environment steps per run")
    parser.add_argument("--workers", default="1,2", help="worker counts to compare, comma-separated")
    parser.add_argument("--backend", default="mujoco", help="engine of every run")
    parser.add_argument("--net", default="[64,64]", help="network (net_arch) of every run")
    parser.add_argument("--out", type=Path, default=None, help="folder for sweep_scaling.csv (default: print only)")
    args = parser.parse_args()
    worker_counts = [int(w) for w in args.workers.split(",")]
    specs = expand_grid([args.backend], ["ddpg"], ["fast"], range(args.runs))
    overrides = [f"net_arch={args.net}", "batch_size=64", f"learning_starts={min(500, args.steps // 4)}"]
    half = str(max(args.steps // 2, 1))
    train_args = ["--eval-every", half, "--eval-episodes", "1", "--checkpoint-every", half]
    print(f"{platform.machine()}, {default_workers()} cores here; {args.runs} runs x {args.steps} steps of "
          f"{args.backend} ddpg/fast, net {args.net}")

    results = []
    with tempfile.TemporaryDirectory(prefix="sweep-scaling-") as tmp:
        for workers in worker_counts:
            out = Path(tmp) / f"workers{workers}"
            load = os.getloadavg()[0]
            cpu0, t0 = children_cpu_s(), time.perf_counter()
            rows = sweep(specs, out, args.steps, overrides, train_args, workers=workers, live=False)
            wall = time.perf_counter() - t0
            bad = [r["name"] for r in rows if r["status"] != "finished"]
            if bad:
                raise SystemExit(f"runs did not finish: {bad}; see their sweep.log under {out}")
            disk = [folder_bytes(out / r["name"]) for r in rows]
            results.append({"workers": workers, "wall_s": wall, "load_before": load,
                            "cpu_s_per_run": (children_cpu_s() - cpu0) / len(rows),
                            "train_wall_s_per_run": sum(float(r["train_wall_s"]) for r in rows) / len(rows),
                            "disk_mb_per_run": sum(disk) / len(disk) / 1e6, "disk_mb_max": max(disk) / 1e6})
    # ru_maxrss of RUSAGE_CHILDREN: the largest single child, in KiB on Linux: one run's peak.
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024

    print()
    print("| workers | wall time (s) | speed-up | load average before |")
    print("|---:|---:|---:|---:|")
    for r in results:
        r["speed_up"] = results[0]["wall_s"] / r["wall_s"]
        print(f"| {r['workers']} | {r['wall_s']:.1f} | {r['speed_up']:.2f}x | {r['load_before']:.1f} |")
    cpu = sum(r["cpu_s_per_run"] for r in results) / len(results)
    disk = max(r["disk_mb_max"] for r in results)
    train = sum(r["train_wall_s_per_run"] for r in results) / len(results)
    print()
    print("| per run | value |")
    print("|---|---:|")
    print(f"| CPU time (user + system, process start and imports included) | {cpu:.1f} s |")
    print(f"| training loop (wall, from status.json) | {train:.1f} s ({args.steps / train:,.0f} steps/s) |")
    print(f"| peak memory (max RSS) | {peak_mb:.0f} MB |")
    print(f"| disk (run folder, checkpoints included) | {disk:.1f} MB |")
    print()
    print(f"On a cluster the work divides by runs: each run is one process on one CPU (OMP_NUM_THREADS=1) "
          f"needing about {cpu:.0f} CPU-seconds for {args.steps} steps, {peak_mb:.0f} MB of memory and "
          f"{disk:.1f} MB of disk; runs never communicate, so N runs on N free CPUs take about as long as "
          f"one (ideal speed-up: min(workers, runs, free cores)). "
          f"The only shared resource is the results folder, which every node must mount at the same path "
          f"(biped-bench sweep --executor ray --address HEAD:6379 --out /shared/path).")
    if args.out:
        print("wrote", write_csv(args.out / "sweep_scaling.csv", results, list(results[0])))


if __name__ == "__main__":
    main()
