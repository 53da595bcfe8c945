"""What ``biped-bench sweep`` (:mod:`biped_bench.cli.training`) prints, :func:`results_table`, and its exit
status and failpoint."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

EXIT_INTERRUPTED = 130
# With this set, a SIGTERM as the command starts checking its input (before the sweep began).
SIGNAL_AT_START_ENV = "BIPED_BENCH_FAILPOINT_SWEEP_SIGNAL_AT_START"


def results_table(rows: Sequence[dict[str, Any]], title: str):
    """A rich table of sweep.csv's main columns."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("run", "status", "attempts", "wall (s)", "steps", "final return", "distance (m)", "success", "error"):
        table.add_column(col, justify="left" if col in ("run", "status", "error") else "right")
    style = {"finished": "green", "skipped": "dim", "failed": "bold red"}
    for r in rows:
        def fmt(key: str, spec: str) -> str:
            return format(r[key], spec) if isinstance(r[key], (int, float)) else str(r[key])

        table.add_row(r["name"], f"[{style.get(r['status'], 'yellow')}]{r['status']}[/]", str(r["attempts"]),
                      fmt("wall_s", ".0f"), str(r["timesteps"]), fmt("final_return", ".1f"),
                      fmt("final_distance_m", ".2f"), fmt("final_success_rate", ".0%"), r["error"])
    return table
