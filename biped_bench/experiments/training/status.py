"""``biped-bench status``: where the runs of a sweep or a bench stand, read from their folders.

A long benchmark (the 10-seed reference is hours of a core per engine) is watched from another
shell: which runs are finished, which one is training and how far it is, which walked and when,
and about how long the rest will take. Everything comes from each run's status.json and
progress.csv, through :mod:`biped_bench.store.runs`; nothing is written, nothing is locked, and a
folder being trained can be read at any time.
"""

from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

from biped_bench.store import runs

TO_DO = ("not started", "created", "running", "dead", "interrupted")  # states that training will go on from


@dataclass
class RunStatus:
    """One run, as far as its folder says (steps are environment steps: for an interrupted,
    failed or dead run those of its last checkpoint, where a resume starts; seconds are the
    run's own training clock, resumes included)."""

    run: str
    state: str
    steps: int
    total_steps: int
    wall_s: float
    first_walk_steps: int | None
    robust_walk_steps: int | None
    best_success: float | None
    best_at_steps: int | None
    last_success: float | None
    error: str = ""

    @property
    def steps_per_s(self) -> float | None:
        return self.steps / self.wall_s if self.wall_s > 0 and self.steps > 0 else None

    @property
    def steps_left(self) -> int:
        """Steps until its budget, for a run that will go on (0 for the others); a run that stops
        at its first walk may need fewer."""
        return max(self.total_steps - self.steps, 0) if self.state in TO_DO else 0


def run_status(run: Path) -> RunStatus:
    """The status of one run folder; an unreadable one is a row with its error, not an exception."""
    name = Path(run).name
    try:
        state = runs.run_state(run)
        status = runs.read_status(run)
        config = runs.read_config(run)
        rows = runs.read_progress(run)
    except (OSError, ValueError) as exc:  # RunError included: a broken file is named, the rest go on
        return RunStatus(name, "unreadable", 0, 0, 0.0, None, None, None, None, None, str(exc))
    evals = [r for r in rows if r["kind"] == "eval"]
    if state in ("interrupted", "failed", "dead"):
        # What the run holds is its last checkpoint, where a resume starts: the rows after it
        # (written on the way out) are steps a resume does again, not steps done.
        steps = runs.resume_point(run)
    else:
        steps = max([int(status.get("timesteps") or 0), *(int(r["timesteps"]) for r in rows)])
    wall = max([float(status.get("wall_s") or 0.0), *(float(r["wall_s"]) for r in rows)])
    best = max(evals, key=lambda r: (r["success_rate"], -r["timesteps"]), default=None)
    first = runs.first_walk(rows, "eval")
    robust = runs.first_walk(rows, "robust")
    return RunStatus(
        run=name, state=state, steps=steps, total_steps=int(config.total_steps), wall_s=wall,
        first_walk_steps=int(first["timesteps"]) if first else None,
        robust_walk_steps=int(robust["timesteps"]) if robust else None,
        best_success=float(best["success_rate"]) if best else None,
        best_at_steps=int(best["timesteps"]) if best else None,
        last_success=float(evals[-1]["success_rate"]) if evals else None,
        error=str(status.get("error") or ""))


def planned(paths: Sequence[Path]) -> list[str]:
    """The run names that a sweep.csv in one of ``paths`` (or in its runs/) lists: a sweep
    writes every run of its grid there, those it has not started too."""
    from biped_bench.store.io import read_csv

    names: list[str] = []
    for p in map(Path, paths):
        for csv in (p / "sweep.csv", p / "runs" / "sweep.csv"):
            if csv.is_file() and not csv.is_symlink():
                try:
                    names += [row["name"] for row in read_csv(csv, ("name",))]
                except (OSError, ValueError, KeyError):
                    pass  # a broken sweep.csv adds nothing; the runs themselves are read anyway
    return names


def statuses(paths: Sequence[Path]) -> list[RunStatus]:
    """Every run under ``paths`` (see :func:`biped_bench.store.runs.find_runs`), and every run a
    sweep.csv there plans that has no folder yet ("not started", with the others' budget), in
    name order. Raises ValueError when there is none."""
    found = [run_status(r) for r in runs.find_runs(paths)]
    budgets = [r.total_steps for r in found if r.total_steps]
    budget = statistics.median_high(budgets) if budgets else 0
    have = {r.run for r in found}
    later = [RunStatus(name, "not started", 0, budget, 0.0, None, None, None, None, None)
             for name in dict.fromkeys(planned(paths)) if name not in have]
    return sorted(found + later, key=lambda s: s.run)


def summary(rows: Sequence[RunStatus]) -> dict[str, Any]:
    """Counts per state, walks, steps done and to go, and the hours of one core the rest needs at
    the runs' own median rate: ``core_hours_left`` if every run used its whole budget (an upper
    bound), ``expected_core_hours_left`` if each took as many steps as the finished runs did on
    average (the estimate for runs that stop at their first walk)."""
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.state] = counts.get(r.state, 0) + 1
    rates = [r.steps_per_s for r in rows if r.steps_per_s]
    rate = statistics.median_high(rates) if rates else None
    left = sum(r.steps_left for r in rows)
    # Runs that stop at their first walk: the finished ones say how many steps a run takes.
    finished = [r.steps for r in rows if r.state == "finished"]
    typical = sum(finished) / len(finished) if finished else None
    expected = (sum(max(min(typical, r.total_steps) - r.steps, 0.0) for r in rows if r.steps_left)
                if typical is not None else None)
    hours = (lambda steps: steps / rate / 3600 if rate and steps is not None else None)
    return {"runs": len(rows), "states": counts,
            "walked": sum(r.first_walk_steps is not None for r in rows),
            "walked_robustly": sum(r.robust_walk_steps is not None for r in rows),
            "steps_done": sum(r.steps for r in rows), "steps_left": left,
            "median_steps_per_s": rate, "core_hours_left": hours(left),
            "finished_mean_steps": typical, "expected_steps_left": expected,
            "expected_core_hours_left": hours(expected)}


def as_dicts(rows: Sequence[RunStatus]) -> list[dict[str, Any]]:
    return [{**asdict(r), "steps_per_s": r.steps_per_s, "steps_left": r.steps_left} for r in rows]


def _num(v: float | int | None, fmt: str = "{:,}") -> str:
    return "-" if v is None else fmt.format(v)


STATE_COLOURS = {"finished": "green", "running": "cyan", "not started": "dim", "dead": "red", "failed": "red",
                 "unreadable": "red", "interrupted": "yellow", "created": "white"}


def status_table(rows: Sequence[RunStatus]):
    """The rich table ``biped-bench status`` prints: one row per run (state, steps, first and
    robust walk, best and last evaluation, steps/s, hours of training so far)."""
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=f"{len(rows)} runs")
    for col in ("run", "state", "steps", "of", "first walk", "robust walk", "best eval", "at", "last eval",
                "steps/s", "hours"):
        table.add_column(col, justify="left" if col in ("run", "state") else "right")
    for r in rows:
        state = f"[{STATE_COLOURS.get(r.state, 'white')}]{r.state}[/]" + (f": {escape(r.error)}" if r.error else "")
        table.add_row(escape(r.run), state, _num(r.steps), _num(r.total_steps), _num(r.first_walk_steps),
                      _num(r.robust_walk_steps), _num(r.best_success, "{:.0%}"), _num(r.best_at_steps),
                      _num(r.last_success, "{:.0%}"), _num(r.steps_per_s, "{:.0f}"), f"{r.wall_s / 3600:.2f}")
    return table


def summary_line(info: dict[str, Any]) -> str:
    """The line under the table: states, how many walked, steps done and to go, and the hours of
    one core the rest needs at the runs' median rate (:func:`summary`'s ``info``)."""
    states = ", ".join(f"{n} {k}" for k, n in sorted(info["states"].items()))
    line = (f"{states}; {info['walked']} of {info['runs']} walked (first walk), {info['walked_robustly']} robustly; "
            f"{info['steps_done']:,} steps done, {info['steps_left']:,} to go")
    if info["core_hours_left"] is not None and info["steps_left"]:
        line += (f" at most, {info['core_hours_left']:.1f} h of one core at the runs' median "
                 f"{info['median_steps_per_s']:.0f} steps/s")
        if info["expected_core_hours_left"] is not None:
            line += (f"; about {info['expected_core_hours_left']:.1f} h if each run takes the "
                     f"{info['finished_mean_steps']:,.0f} steps the finished ones took on average")
    return line
