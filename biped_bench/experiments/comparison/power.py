"""``biped-bench power``: how many seeds each cell of a finished transfer result needs for its
95 % interval of success rate to be at most a given width (a small power analysis: n = (2 z s /
width)^2, s the spread of the seeds' success rates seen in the cell)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.table import Table

from biped_bench.experiments.comparison.common import InputError, Result, prepare
from biped_bench.store.paths import command_line, default_out

POWER_COLUMNS = ("train_backend", "eval_backend", "n_seeds", "seed_sd", "width_now", "width_asked", "seeds_needed",
                 "confidence")


def power_rows(folder: Path, width: float, confidence: float = 0.95) -> list[dict]:
    """For each cell of a finished transfer result: how many seeds its success rate would need
    for a ``confidence`` interval at most ``width`` wide (a fraction: 0.3 is 30 points), from
    how much its seeds' success rates vary (:func:`~biped_bench.analysis.stats.seeds_for_width`);
    next to the width its interval has now. Reads ``transfer.csv`` (data) only."""
    from biped_bench.analysis.stats import seeds_for_width
    from biped_bench.store.io import read_csv

    path = Path(folder) / "transfer.csv"
    rows = read_csv(path, ("kind", "train_backend", "eval_backend", "success_rate", "success_low", "success_high"))
    seeds: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in rows:
        if r["kind"] == "seed":
            seeds[(r["train_backend"], r["eval_backend"])].append(float(r["success_rate"]))
    out = []
    for r in rows:
        if r["kind"] != "matrix":
            continue
        values = seeds[(r["train_backend"], r["eval_backend"])]
        sd = float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")
        needed = seeds_for_width(values, width, confidence) if len(values) > 1 and sd > 0 else ""
        out.append({"train_backend": r["train_backend"], "eval_backend": r["eval_backend"], "n_seeds": len(values),
                    "seed_sd": sd, "width_now": float(r["success_high"]) - float(r["success_low"]),
                    "width_asked": width, "seeds_needed": needed, "confidence": confidence})
    if not out:
        raise ValueError(f"{path}: no matrix rows")
    return out

def run(folder: Path, width: float = 0.3, *, out: Path = default_out("power"), overwrite: bool = False,
        command: str | None = None) -> Result:
    """:func:`power_rows` of the transfer result in ``folder`` for intervals at most ``width``
    wide (a fraction of success rate), written to ``out`` (power.csv, then the manifest).
    InputError for a folder that is not a finished transfer result and for a finished ``out``."""
    from biped_bench.store.io import finish_out_dir, write_csv
    from biped_bench.store.paths import relative_to

    try:
        rows = power_rows(folder, width)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    prepare(out, overwrite)
    files = [write_csv(out / "power.csv", rows, POWER_COLUMNS)]
    finish_out_dir(out, command or command_line(), files, {"transfer": relative_to(Path(folder), out), "width": width})
    return Result(rows, files, {"width": width})


def table(result: Result) -> Table:
    """The seeds each cell needs, as the command prints them."""
    out = Table(title=f"Seeds for a 95 % interval at most {result.summary['width']:.0%} wide (success rate)")
    for col in ("trained on", "evaluated on", "seeds", "seed s.d.", "width now", "seeds needed"):
        out.add_column(col, justify="left" if col in ("trained on", "evaluated on") else "right")
    for r in result.rows:
        out.add_row(r["train_backend"], r["eval_backend"], str(r["n_seeds"]),
                    "-" if r["seed_sd"] != r["seed_sd"] else f"{r['seed_sd']:.2f}", f"{r['width_now']:.0%}",
                    str(r["seeds_needed"]) if r["seeds_needed"] != "" else "any (no spread)")
    return out
