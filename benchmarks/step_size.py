"""Does the engine and step that is most accurate give the policies that transfer best?

Policies trained at the default step (1 ms, 20 physics steps per 50 Hz control step) are
evaluated in every engine at other physics steps, the control rate held at 50 Hz: the
transfer matrix at each step size, by ``biped-bench transfer``'s own code (its cached,
seeded evaluations; the 1 ms matrix is the plain one). Next to it, each engine's
contact-free motion error at the same steps from a ``biped-bench accuracy`` result, so that
accuracy and transfer can be read side by side: if the more accurate setting were the one
whose policies walk elsewhere, success would rise where the error falls.

Writes step_size.csv (one row per step, training engine and evaluation engine: success with
its 95 % interval over seeds and episodes), step_size.png and step_size.md.

    python benchmarks/step_size.py out/issue14/sprint4/runs --accuracy results/accuracy/engines \
        --out results/accuracy/step-size
"""

from __future__ import annotations

import argparse
import csv
import os
import shlex
import sys
from pathlib import Path

import numpy as np

from biped_bench.backends import parse_backends
from biped_bench.store.io import finish_out_dir, prepare_out_dir, write_csv

DEFAULT_DT_S = 0.001  # the step every policy here was trained at
COLUMNS = ("dt_s", "substeps", "train_backend", "eval_backend", "n_seeds", "episodes", "success_rate",
           "success_low", "success_high", "distance_m", "motion_rms_error_rad", "limit_excursion_rad",
           "penetration_mm", "creep_below_mm")


def physics_at(dt_s: float) -> dict | None:
    """The physics change for a step of ``dt_s`` at 50 Hz control (None: the default step)."""
    from biped_bench.experiments.engines.accuracy import substeps_for

    return None if dt_s == DEFAULT_DT_S else {"dt_s": dt_s, "substeps": substeps_for(dt_s)}


def matrix_at(paths: list[str], engines: list[str], episodes: int, dt_s: float, workers: int) -> list[dict]:
    """The transfer matrix's rows with every engine stepping at ``dt_s``, ``workers``
    evaluations at a time."""
    from biped_bench.experiments.comparison.transfer import transfer

    _, matrix = transfer([Path(p) for p in paths], engines, episodes, physics=physics_at(dt_s), workers=workers)
    return matrix


ACCURACY = {"motion_rms_error_rad": ("motion", "rms_error_rad", 1.0),
            "limit_excursion_rad": ("joint_limit", "limit_violation_max_rad", 1.0),
            "penetration_mm": ("contact_drop", "penetration_m", 1e3),
            "creep_below_mm": ("friction_slope", "creep_below_m", 1e3)}


def accuracy_at(accuracy: Path | None) -> dict[tuple[str, float], dict[str, float]]:
    """(engine, dt_s) -> the accuracy benchmark's errors with the engine's default solver
    (:data:`ACCURACY`: contact-free motion, joint-limit excursion under full torque, drop
    penetration, creep below the slope's stick threshold), from an accuracy result's
    accuracy.csv (empty without one)."""
    if accuracy is None:
        return {}
    from biped_bench.backends import backend_class

    out: dict[tuple[str, float], dict[str, float]] = {}
    with open(accuracy / "accuracy.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            if r["solver"] != backend_class(r["engine"]).DEFAULT_SOLVER:
                continue
            for name, (test, column, scale) in ACCURACY.items():
                if r["test"] == test and r[column]:
                    out.setdefault((r["engine"], float(r["dt_s"])), {})[name] = scale * float(r[column])
    return out


def plot(rows: list[dict], engines: list[str], out_png: Path, episodes: int) -> Path:
    """A panel per evaluation engine (success against dt, a line and band per training
    engine), and a last panel with each engine's joint-limit excursion against dt (the
    contact-free motion error is the same in every engine: they all integrate semi-implicit
    Euler on the same equations of motion; limits and contacts are where they differ)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from biped_bench.analysis import engine_color

    fig, axes = plt.subplots(1, len(engines) + 1, figsize=(4.2 * (len(engines) + 1), 4.0), constrained_layout=True)
    trained = list(dict.fromkeys(r["train_backend"] for r in rows))  # the matrix's row order
    for ax, engine in zip(axes, engines):
        for t in trained:
            pts = sorted((r for r in rows if r["train_backend"] == t and r["eval_backend"] == engine), key=lambda r: r["dt_s"])
            if not pts:
                continue
            x = [1e3 * r["dt_s"] for r in pts]
            color = engine_color(t)
            ax.plot(x, [100 * r["success_rate"] for r in pts], "o-", color=color, lw=2.2 if t == engine else 1.4,
                    label=f"trained on {t} ({pts[0]['n_seeds']} seeds)" + (" (home)" if t == engine else ""))
            ax.fill_between(x, [100 * r["success_low"] for r in pts], [100 * r["success_high"] for r in pts],
                            color=color, alpha=0.12)
        ax.axvline(1e3 * DEFAULT_DT_S, color="grey", ls="--", lw=1)
        ax.set_xscale("log", base=2)
        ax.set_xticks([1e3 * d for d in sorted({r["dt_s"] for r in rows})])
        ax.get_xaxis().set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.set_ylim(-3, 103)
        ax.set_xlabel("physics step (ms), control at 50 Hz")
        ax.set_title(f"evaluated on {engine}")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"success (% of {episodes} episodes per seed), 95 % CI")
    axes[0].legend(fontsize=8, loc="lower left")
    ax = axes[-1]
    for engine in engines:
        pts = sorted({(r["dt_s"], max(r["limit_excursion_rad"], 1e-4)) for r in rows
                      if r["eval_backend"] == engine and r["limit_excursion_rad"] is not None})
        if pts:
            ax.plot([1e3 * d for d, _ in pts], [e for _, e in pts], "s-", color=engine_color(engine), label=engine)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.get_xaxis().set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.axvline(1e3 * DEFAULT_DT_S, color="grey", ls="--", lw=1)
    ax.set_xlabel("physics step (ms)")
    ax.set_ylabel("joint-limit excursion under full torque (rad; floor 1e-4)")
    ax.set_title("accuracy: limits (biped-bench accuracy)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.suptitle("Policies trained at 1 ms, evaluated at other steps: does accuracy predict transfer?")
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def summary_markdown(rows: list[dict], engines: list[str], command: str) -> str:
    """A table per step: success (95 % CI) of each training engine in each evaluation engine."""
    lines = ["# Step size, accuracy and transfer", "", f"Made by `{command}`.", ""]
    for dt in sorted({r["dt_s"] for r in rows}):
        lines += [f"## {1e3 * dt:g} ms ({round(0.02 / dt)} physics steps per control step)", "",
                  "| trained on | " + " | ".join(engines) + " |", "|---|" + "---|" * len(engines)]
        for t in sorted({r["train_backend"] for r in rows}):
            cells = {r["eval_backend"]: r for r in rows if r["dt_s"] == dt and r["train_backend"] == t}
            lines.append(f"| {t} | " + " | ".join(
                f"{100 * c['success_rate']:.0f} % [{100 * c['success_low']:.0f}, {100 * c['success_high']:.0f}]"
                if (c := cells.get(e)) else "" for e in engines) + " |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", help="run folders, or folders holding them (trained at 1 ms)")
    parser.add_argument("--dt", default="0.0005,0.001,0.002,0.004", help="physics steps (s), comma-separated")
    parser.add_argument("--backends", default="all", help="engines to evaluate on (default: the three)")
    parser.add_argument("--episodes", type=int, default=10, help="seeded episodes per policy, engine and step")
    parser.add_argument("--accuracy", type=Path, default=None, help="an accuracy result's folder, for the errors")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="evaluations at a time")
    parser.add_argument("--out", type=Path, default=Path("out/benchmarks/step-size"))
    args = parser.parse_args()
    from biped_bench.experiments.engines.accuracy import parse_dts

    engines, dts = parse_backends(args.backends), parse_dts(args.dt)
    errors = accuracy_at(args.accuracy)
    prepare_out_dir(args.out)  # refuses a finished result before anything runs
    matrices = []
    for dt in dts:
        print(f"evaluating at {1e3 * dt:g} ms", flush=True)
        matrices.append(matrix_at(args.paths, engines, args.episodes, dt, args.workers))
    rows = []
    for dt, matrix in zip(dts, matrices):
        for m in matrix:
            rows.append({"dt_s": dt, "substeps": round(0.02 / dt), "train_backend": m["train_backend"],
                         "eval_backend": m["eval_backend"], "n_seeds": m["n_seeds"], "episodes": m["episodes"],
                         "success_rate": m["success_rate"], "success_low": m["success_low"],
                         "success_high": m["success_high"], "distance_m": m["distance_m"],
                         **{k: errors.get((m["eval_backend"], dt), {}).get(k) for k in ACCURACY}})
    command = shlex.join(["python", "benchmarks/step_size.py", *sys.argv[1:]])
    md = args.out / "step_size.md"
    md.write_text(summary_markdown(rows, engines, command))
    files = [write_csv(args.out / "step_size.csv", rows, list(COLUMNS)),
             plot(rows, engines, args.out / "step_size.png", args.episodes), md]
    finish_out_dir(args.out, command, files, {"dt_s": dts, "backends": engines, "episodes": args.episodes,
                                              "trained_dt_s": DEFAULT_DT_S})
    print((args.out / "step_size.md").read_text())


if __name__ == "__main__":
    main()
