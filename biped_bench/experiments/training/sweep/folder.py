"""A sweep's results folder: which of its run folders a grid may train (a folder holding another
run refuses the grid), and sweep.csv's rows."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from biped_bench.experiments.training.sweep.grid import RunSpec
from biped_bench.store import runs

SWEEP_COLUMNS = ("name", "backend", "algo", "preset", "seed", "status", "attempts", "wall_s", "timesteps",
                 "train_wall_s", "final_return", "final_distance_m", "final_success_rate", "error", "log")


LOG_NAME = "sweep.log"


SWEEP_LOCK = ".sweep.lock"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _status(run: Path) -> dict[str, Any]:
    """The run's status.json, or {} where it has none (yet) or it is unreadable."""
    try:
        return runs.read_status(run)
    except (OSError, ValueError):
        return {}


def _read_text(path: Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""


def _config_mismatch(run: Path, spec: RunSpec, steps: int, overrides: dict[str, Any]) -> str | None:
    """Why the existing run folder is not this grid point's run (None when it is)."""
    try:
        have = runs.read_config_json(run)["train"]
    except (KeyError, ValueError) as exc:
        return f"its config.json is unreadable ({exc})"
    want = {**asdict(spec), "total_steps": steps, "overrides": overrides}
    if _stopped_on_success_within(run, have, steps):
        # It walked and stopped before either step budget ran out: a finished run of this grid
        # point (the budget only caps the replay buffer, which never filled).
        want["total_steps"] = have.get("total_steps")
    diff = [f"{k} {have.get(k)!r} (sweep: {v!r})" for k, v in want.items() if have.get(k) != v]
    return ", ".join(diff) or None


def _stopped_on_success_within(run: Path, have: dict[str, Any], steps: int) -> bool:
    """Whether the finished run in ``run`` stopped on success before ``steps`` and its own budget."""
    status = _status(run)
    done = status.get("timesteps")
    return (status.get("state") == "finished" and bool(status.get("stopped_on_success"))
            and isinstance(done, int) and done < min(steps, int(have.get("total_steps") or 0)))


def _row(spec: RunSpec, run: Path, status: str, attempts: int, wall_s: float, error: str = "") -> dict[str, Any]:
    st = _status(run)
    final = st.get("final_eval") or {}

    def num(key: str) -> float | str:
        return float(final[key]) if final.get(key) not in (None, "") else ""

    return {**asdict(spec), "name": spec.name, "status": status, "attempts": attempts, "wall_s": round(wall_s, 3),
            "timesteps": st.get("timesteps", ""), "train_wall_s": st.get("wall_s", ""),
            "final_return": num("return"), "final_distance_m": num("distance_m"),
            "final_success_rate": num("success_rate"),
            # Paths in sweep.csv are relative to its folder (the run's parent): it travels.
            "error": " ".join(error.replace(f"{run.parent.absolute()}{os.sep}", "").split()),
            "log": f"{run.name}/{LOG_NAME}" if (run / LOG_NAME).exists() else ""}


def _failed_row(spec: RunSpec, out: Path, status: str, error: str) -> dict[str, Any]:
    return _row(spec, out / spec.name, status, 0, 0.0, error)


def _not_reached(spec: RunSpec, out: Path, earlier: dict[str, Any] | None) -> dict[str, Any]:
    """The row of a grid point an interrupted sweep did not get to: its earlier row if it has
    one (nothing of it changed), "skipped" for a finished run, else "interrupted"."""
    if earlier is not None:
        return earlier
    if _status(out / spec.name).get("state") == "finished":
        return _row(spec, out / spec.name, "skipped", 0, 0.0)
    return _failed_row(spec, out, "interrupted", "the sweep was interrupted before this run ended")


def _is_debris(run: Path) -> bool:
    """A folder left by a ``train`` killed between making it and writing config.json and status.json."""
    return run.is_dir() and not runs.is_run(run) and all(
        p.name == LOG_NAME or (p.name.startswith(".") and p.name.endswith(".tmp")) for p in run.iterdir())


class SweepRefusedError(ValueError):
    """A grid this results folder cannot take (a folder of its holds another run, its sweep.csv
    is unreadable): refused before anything is started or written."""


def _refusal(spec: RunSpec, run: Path, steps: int, overrides: dict[str, Any]) -> str | None:
    """Why ``run`` (grid point ``spec``'s folder) holds something this sweep must not train
    (None when it is missing, debris, or this grid point's run)."""
    if not run.exists() or _is_debris(run):
        return None
    if not runs.is_run(run):
        return f"{run} exists but is not a run folder (no config.json and status.json); move it away"
    mismatch = _config_mismatch(run, spec, steps, overrides)
    if mismatch:
        return f"{run} holds a different run: {mismatch}; use another --out"
    return None


def check_grid(specs: Sequence[RunSpec], out: Path, steps: int, overrides: Sequence[str] = ()) -> None:
    """SweepRefusedError naming the grid points whose folders in ``out`` hold another run (or
    no run), before anything is made: a finished run of another configuration is never
    trained over, nor called failed in sweep.csv."""
    from biped_bench import agents

    parsed = agents.parse_overrides(list(overrides))
    problems = [p for spec in specs if (p := _refusal(spec, Path(out) / spec.name, steps, parsed))]
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise SweepRefusedError(f"{_plural(len(problems), 'grid point')} of {len(specs)} cannot be trained in {out}: "
                                + "; ".join(problems[:3]) + more)


def _earlier_rows(out: Path) -> list[dict[str, Any]]:
    """The rows of ``out/sweep.csv`` written by earlier sweeps ([] where there is none), kept for
    the runs this sweep does not train: sweep.csv lists every run the folder's sweeps planned.
    SweepRefusedError for a sweep.csv that cannot be read (rewriting it would lose it)."""
    from biped_bench.store.io import read_csv

    path = Path(out) / "sweep.csv"
    if not path.exists():
        return []
    try:
        rows = read_csv(path, ("name",))
    except ValueError as exc:
        raise SweepRefusedError(f"{exc}; move it away to sweep into {out}") from None
    return [{c: r.get(c) or "" for c in SWEEP_COLUMNS} for r in rows]


def _merged(earlier: Sequence[dict[str, Any]], now: dict[str, dict[str, Any]],
            specs: Sequence[RunSpec]) -> list[dict[str, Any]]:
    """sweep.csv's rows: the earlier rows in their order, each replaced by this sweep's row of
    the same run, then this grid's new runs in grid order."""
    names = {r["name"] for r in earlier}
    return [now.get(r["name"], r) for r in earlier] + [now[s.name] for s in specs if s.name not in names]
