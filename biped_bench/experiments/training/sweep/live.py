"""The sweep's live summary on stderr: runs done, running, failed and queued, the steps per
second of them all and the time left."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from biped_bench.experiments.training.sweep.folder import LOG_NAME, _status
from biped_bench.experiments.training.sweep.grid import RunSpec
from biped_bench.store import runs

class _Summary:
    """Runs done / running / failed / queued, aggregate steps/s and time left, on stderr.

    Progress is read from the runs' own status.json (written at every checkpoint), so it works
    the same for threads here and Ray tasks on other machines sharing the folder.
    """

    def __init__(self, specs: Sequence[RunSpec], out: Path, steps: int, enabled: bool) -> None:
        from biped_bench.process.console import make_console
        from rich.live import Live

        self.specs, self.out, self.steps = list(specs), out, steps
        self.console = make_console(stderr=True)
        self.enabled = enabled and self.console.is_terminal
        self.t0 = time.time()
        self.rows: dict[str, dict[str, Any]] = {}
        self.start_steps = sum(self._steps_of(s) for s in self.specs)
        self.live = Live(console=self.console, refresh_per_second=2, transient=False) if self.enabled else None

    def _steps_of(self, spec: RunSpec) -> int:
        st = _status(self.out / spec.name)
        try:
            return int(st.get("timesteps") or 0)
        except (TypeError, ValueError):
            return 0

    def _started(self, spec: RunSpec) -> bool:
        # Started in this sweep: its log or status written since the sweep began.
        for f in (LOG_NAME, runs.STATUS):
            try:
                if (self.out / spec.name / f).stat().st_mtime >= self.t0 - 1.0:
                    return True
            except OSError:
                pass
        return False

    def __enter__(self) -> "_Summary":
        if self.live is not None:
            self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.live is not None:
            self.refresh()
            self.live.__exit__(*exc)

    def done(self, row: dict[str, Any]) -> None:
        """Record a finished grid point and say so in one line."""
        self.rows[row["name"]] = row
        style = {"finished": "green", "skipped": "dim", "failed": "bold red"}.get(row["status"], "yellow")
        extra = f": {row['error']}" if row["error"] else ""
        n = row["attempts"]
        self.console.print(f"[{len(self.rows)}/{len(self.specs)}] {row['name']} [{style}]{row['status']}[/] "
                           f"({n} attempt{'' if n == 1 else 's'}, {row['wall_s']:.0f} s){extra}", highlight=False)
        self.refresh()

    def refresh(self) -> None:
        if self.live is None:
            return
        from rich.table import Table
        from rich.text import Text

        now_steps, target, running = 0, 0, []
        for spec in self.specs:
            n = self._steps_of(spec)
            now_steps += n
            row = self.rows.get(spec.name)
            target += n if row and row["status"] == "failed" else self.steps
            if row is None and self._started(spec):
                running.append((spec.name, n))
        elapsed = max(time.time() - self.t0, 1e-9)
        rate = (now_steps - self.start_steps) / elapsed
        failed = sum(r["status"] == "failed" for r in self.rows.values())
        queued = len(self.specs) - len(self.rows) - len(running)
        left = f"~{_duration((target - now_steps) / rate)} left" if rate > 0 else "time left: after the first checkpoints"
        line = (f"sweep: {len(self.rows)}/{len(self.specs)} done ({failed} failed), {len(running)} running, "
                f"{queued} queued; {rate:,.0f} steps/s; {left}")
        if not running:
            self.live.update(Text(line))
            return
        table = Table(title=line, title_justify="left")
        table.add_column("running")
        table.add_column("steps (last checkpoint)", justify="right")
        for name, n in running:
            table.add_row(name, f"{n:,} / {self.steps:,}")
        self.live.update(table)


def _duration(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s" if m else f"{s}s"
