"""``biped-bench video``: one policy, the same start, every engine, side by side, in step.

For each run (a row) and each engine (a column) the run's exported policy walks one
deterministic episode from the same start state (the env reset with the same seed gives the
same state in every engine). The panels run in step; a row's frame where its engines' waists
first part by more than 5 cm is framed in vermillion, each fall and goal is badged, and the
timeline under the grid shows every event. Several runs (say one trained on each engine)
make the transfer matrix as a film: rows = trained on, columns = evaluated on.

Episode ``i`` is reset with seed ``seed + i``, as ``biped-bench eval --seed`` numbers its
episodes, so a film shows the very episodes of an evaluation with the same seed.

Runs of another robot (``"train": {"robot": "hopper"}``: Hopper, Walker2d) are filmed the same
way, drawn as their collision shapes, at their own control rate (125 frames a second for
Hopper's 8 ms steps), with no goal (their task has none: an episode ends by a fall, "unhealthy",
or at the time limit). The runs of one film are all of one robot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from biped_bench.experiments.result import Result, to_stderr
from biped_bench.store.io import finish_out_dir, prepare_out_dir, write_csv
from biped_bench.render.film import (GIF_MAX_BYTES, PART_THRESHOLD_M, Film, FilmRow, Track, parted_links, write_gif_within,
                                     write_mp4)
from biped_bench.render.frame import View

if TYPE_CHECKING:
    from biped_bench.model.spec import RobotSpec
    from biped_bench.store.runs import TrainConfig

EVENT_COLUMNS = ("seed", "row", "policy", "engine", "event", "step", "t_s", "distance_m", "return")
MAX_ROWS = 6  # a taller grid is no longer watchable (and its GIF no longer small)
MAX_SEED = 2**31 - 1  # reset seeds 0 to 2**31-1 (gymnasium refuses a negative one with a traceback)


@dataclass
class Recorded:
    """A track and the episode's totals."""

    track: Track
    distance_m: float
    ret: float
    cut: bool  # stopped by max_steps before the episode ended
    step_s: float  # the control period (s)


def record_episode(act: Callable[[np.ndarray], np.ndarray], engine: str, env_kwargs: dict[str, Any],
                   seed: int, max_steps: int | None = None) -> Recorded:
    """One deterministic episode of ``act`` in ``engine`` from the reset with ``seed`` (the
    evaluation's own loop, :func:`~biped_bench.experiments.training.evaluate.run_episodes`): the state at
    every control step, at most ``max_steps`` steps (the episode's own limit otherwise)."""
    from biped_bench.experiments.training.evaluate import make_env, run_episodes

    qs: list[np.ndarray] = []
    cs: list[np.ndarray] = []

    def keep(base) -> None:
        q, _, c = base.backend.read()
        qs.append(q.copy())
        cs.append(c.copy())

    env = make_env(engine, env_kwargs)
    try:
        (ep,) = run_episodes(act, env, 1, seed, max_steps=max_steps, on_state=keep)
    finally:
        env.close()
    # Another robot has no goal: an episode that stays healthy to its time limit just ends there.
    walker = env_kwargs.get("robot", "walker") == "walker"
    end = "fell" if ep.fell else "goal" if ep.reached_goal and walker else ""
    return Recorded(Track(engine, np.array(qs), np.array(cs), end), ep.distance_m, ep.ret, ep.cut, ep.dt_s)


def _check(paths: list[Path], seed: int, episodes: int, max_steps: int | None) -> tuple[list[Path], dict]:
    """The run folders to film (rows) and their configs; ValueError for too many, an unfinished
    run, a bad --max-steps or seeds out of range, before anything is written."""
    from biped_bench.store import runs
    from biped_bench.experiments.training.evaluate import _require_finished

    # Runs named one by one keep their order (the rows); a folder's runs come sorted.
    run_paths = [Path(p) for p in paths] if all(runs.is_run(Path(p)) for p in paths) else runs.find_runs(paths)
    if len(run_paths) > MAX_ROWS:
        raise ValueError(f"{len(run_paths)} runs found in {', '.join(map(str, paths))}: a film shows at most "
                         f"{MAX_ROWS} (one row each); name the run folders you want to see")
    configs = {r: runs.read_config(r) for r in run_paths}
    for r in run_paths:
        _require_finished(r)
    robots = sorted(runs.robots_of(configs.values()).values())
    if len(robots) > 1:
        raise ValueError(f"the runs are of {len(robots)} robots ({', '.join(robots)}): a film shows one robot; "
                         "film each robot's runs apart")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be at least 1, got {max_steps}")
    if not (0 <= seed and seed + episodes - 1 <= MAX_SEED):
        raise ValueError(f"--seed {seed} with --episodes {episodes}: the episodes' seeds (seed to seed + episodes - 1) "
                         f"must lie in [0, {MAX_SEED}]")
    return run_paths, configs


def _say_replay_notes(run_paths: list[Path], note: Callable[[str], None]) -> None:
    """Each run trained on another walker than this checkout's: one note per run."""
    from biped_bench.model.versions import replay_note
    from biped_bench.store.runs import read_config_json

    for r in run_paths:
        if (text := replay_note(read_config_json(r), r.name)) is not None:
            note(text)


@dataclass
class _Shoot:
    """What every episode's film shares: the rows' runs, configs and actors, the engines, the
    frame and GIF settings, where to write and the progress callback."""

    run_paths: list[Path]
    configs: dict
    actors: dict
    backends: list[str]
    max_steps: int | None
    panel: View
    gif: bool
    gif_max_bytes: int
    out: Path
    report: Callable[[str, int, int], None]
    episodes: int
    done: int = 0  # episodes recorded so far, of all films


def _spec_and_goal(config: "TrainConfig") -> "tuple[RobotSpec, float | None]":
    """The robot's spec to draw a run of ``config`` with (a TrainConfig) and its goal distance
    (m; None for another robot than the walker, whose task has no goal)."""
    if config.is_walker:
        from biped_bench.model.spec import load_spec

        return load_spec(), config.goal_distance_m
    from biped_bench.model.robots import load_robot

    return load_robot(config.robot).spec, None


def _film_episode(shoot: _Shoot, ep_seed: int, files: list[Path], events: list[dict]) -> dict:
    """One episode of every run in every engine, filmed: MP4 (and GIF) written and added to
    ``files``, its events added to ``events``; returns the film's manifest entry."""
    total = len(shoot.run_paths) * len(shoot.backends)
    rows, totals = [], {}
    for i, r in enumerate(shoot.run_paths):
        tracks = []
        for engine in shoot.backends:
            rec = record_episode(shoot.actors[r], engine, shoot.configs[r].env_kwargs(), ep_seed, shoot.max_steps)
            tracks.append(rec.track)
            totals[(i, engine)] = rec
            shoot.done += 1
            shoot.report("simulate", shoot.done, total * shoot.episodes)  # of all the films
        rows.append(FilmRow(f"{r.name}  (trained in {shoot.configs[r].backend})", tracks))
    spec, goal = _spec_and_goal(shoot.configs[shoot.run_paths[0]])
    film = Film(rows, spec, step_s=rec.step_s, goal_distance_m=goal, panel=shoot.panel,
                title=f"biped-bench video: same policy, same start (seed {ep_seed}), every engine")
    mp4 = shoot.out / f"video-seed{ep_seed}.mp4"
    # At the control rate: real time (the walker's 50 Hz, Hopper's 125 Hz).
    n = write_mp4(film.frames(), mp4, fps=1 / film.step_s, on_frame=lambda k: shoot.report("film", k, film.n_frames))
    info = {"seed": ep_seed, "mp4": mp4.name, "frames": n, "size": list(film.size)}
    files.append(mp4)
    if shoot.gif:
        gif_path = shoot.out / f"video-seed{ep_seed}.gif"
        info.update(gif=gif_path.name, **write_gif_within(film, gif_path, shoot.gif_max_bytes))
        files.append(gif_path)
    for ev in film.events():
        rec = totals.get((ev["row"], ev["engine"]))
        if rec is not None and rec.cut:
            ev["event"] = "cut"  # by --max-steps
        events.append({"seed": ep_seed, **ev, "distance_m": rec.distance_m if rec else None,
                       "return": rec.ret if rec else None})
    return info



def run(paths: list[Path], backends: list[str], seed: int = 0, episodes: int = 1,
        out: Path | None = None, overwrite: bool = False, command: str = "",
        max_steps: int | None = None, trust: bool = False, gif: bool = True,
        panel: View = View(360, 202), gif_max_bytes: int = GIF_MAX_BYTES,
        on_step: Callable[[str, int, int], None] | None = None,
        note: Callable[[str], None] = to_stderr) -> Result:
    """Films of the runs in ``paths`` (rows) in ``backends`` (columns), one MP4 (and GIF) per
    episode, ``events.csv`` and the manifest in ``out``. ``on_step(phase, done, total)``
    reports progress ("simulate": episodes recorded; "film": frames drawn); ``note`` gets one
    line per run trained on another walker than this checkout's. Result: rows (the events, as
    events.csv holds them), files (the films, events.csv) and summary {"out", "films"}."""
    from biped_bench.experiments.training.evaluate import policy_actor, policy_sha256
    from biped_bench.store.paths import default_out, relative_to

    run_paths, configs = _check(paths, seed, episodes, max_steps)
    out = Path(out) if out else default_out("video")
    actors = {r: policy_actor(r, configs[r], trust) for r in run_paths}  # refusals before anything is written
    _say_replay_notes(run_paths, note)
    prepare_out_dir(out, overwrite)
    shoot = _Shoot(run_paths, configs, actors, backends, max_steps, panel, gif, gif_max_bytes, out,
                   on_step or (lambda *a: None), episodes)
    events: list[dict] = []
    files: list[Path] = []
    films = [_film_episode(shoot, seed + e, files, events) for e in range(episodes)]
    files.append(write_csv(out / "events.csv", events, EVENT_COLUMNS))
    finish_out_dir(out, command, files, {
        "runs": [relative_to(r, out) for r in run_paths], "policy_sha256": [policy_sha256(r) for r in run_paths],
        "backends": backends, "seed": seed, "episodes": episodes, "max_steps": max_steps,
        "part_threshold_m": PART_THRESHOLD_M,
        "films": films})
    spec, _ = _spec_and_goal(configs[run_paths[0]])
    return Result(rows=events, files=files, summary={"out": out, "films": films, "parts": parted_links(spec)})


def make_video(paths: list[Path], backends: list[str], seed: int = 0, episodes: int = 1,
               out: Path | None = None, overwrite: bool = False, command: str = "",
               max_steps: int | None = None, trust: bool = False, gif: bool = True,
               panel: View = View(360, 202), gif_max_bytes: int = GIF_MAX_BYTES,
               on_step: Callable[[str, int, int], None] | None = None) -> dict:
    """:func:`run` as a dict {"out", "films", "events"} (as before ``run``)."""
    res = run(paths, backends, seed, episodes, out, overwrite, command, max_steps, trust, gif, panel, gif_max_bytes,
              on_step)
    return {"out": res.summary["out"], "films": res.summary["films"], "events": res.rows}


def events_table(result: Result):
    """The events of a :func:`run` as a rich table: seed, policy, engine, event, time, distance."""
    from rich.table import Table

    parts = result.summary.get("parts", "waists")
    table = Table(title=f"Events ({parts} more than {PART_THRESHOLD_M * 100:g} cm apart: the engines part)")
    for col in ("seed", "policy", "engine", "event", "t (s)", "distance (m)"):
        table.add_column(col, justify="left" if col in ("policy", "engine", "event") else "right")
    for ev in result.rows:
        dist = ev["distance_m"]
        table.add_row(str(ev["seed"]), ev["policy"], ev["engine"], ev["event"], f"{ev['t_s']:.2f}",
                      "" if dist is None else f"{dist:.2f}")
    return table


def film_lines(result: Result) -> list[str]:
    """One line per film written: its MP4, frames and GIF (with its size)."""
    lines = []
    for film in result.summary["films"]:
        gif_note = f", {film['gif']} ({film['gif_bytes'] / 1e6:.1f} MB)" if "gif" in film else ""
        lines.append(f"wrote {result.summary['out'] / film['mp4']} ({film['frames']} frames){gif_note}")
    return lines
