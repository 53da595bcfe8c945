"""How long a side-by-side film of a 1,600-step episode in the three engines takes, on one core.

    .venv/bin/python benchmarks/video_speed.py [--run RUN] [--seed 0] [--out results/speed/benchmarks]

Target: under 60 s on one core for the whole film (simulation, drawing, MP4 and GIF) of an
episode of 1,600 control steps (32 s) in PyBullet, MuJoCo and DART side by side.

Two films are timed. "policy": what ``biped-bench video RUN`` does, the run's policy for one
episode in each engine (a panel whose episode ended early is drawn once and held, so it costs
less). "1,600 steps": 1,600 control steps of the policy in every engine (an episode that ends
is followed by the next, seed + 1, ...), simulated and filmed: every panel drawn at every
step, the cost of three episodes that all run to the time limit. Times are wall seconds of
this one process on one core (this machine is shared: compare them with each other, in one run).
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from biped_bench.store import runs
from biped_bench.backends import BACKEND_NAMES
from biped_bench.experiments.training.evaluate import policy_actor
from biped_bench.experiments.engines.speed import pin_to_one_core
from biped_bench.experiments.publishing.video import record_episode
from biped_bench.store.io import write_csv
from biped_bench.model.spec import load_spec
from biped_bench.render.film import Film, FilmRow, Track, write_gif_within, write_mp4

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RUN = ROOT / "results" / "reference" / "runs" / "mujoco-ddpg-paper-s0"


FULL_STEPS = 1600  # an episode's time limit: 32 s at 50 Hz


def steps_of(act, engine: str, env_kwargs: dict, seed: int, steps: int) -> Track:
    """``steps`` control steps of ``act`` in ``engine``: episodes from seed, seed + 1, ... one
    after another, as one track."""
    qs, cs = [], []
    need = steps + 1  # states: the start and one after each step
    while need > 0:
        t = record_episode(act, engine, env_kwargs, seed + len(qs), max_steps=max(need - 1, 1)).track
        qs.append(t.q)
        cs.append(t.contacts)
        need -= len(t.q)
    return Track(engine, np.concatenate(qs)[:steps + 1], np.concatenate(cs)[:steps + 1])


def timed_film(film: Film, folder: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    n = write_mp4(film.frames(), folder / "film.mp4", fps=1 / film.step_s)
    t1 = time.perf_counter()
    gif = write_gif_within(film, folder / "film.gif")
    t2 = time.perf_counter()
    return {"frames": n, "mp4_s": t1 - t0, "gif_s": t2 - t1, "mp4_mb": (folder / "film.mp4").stat().st_size / 1e6,
            "gif_mb": gif["gif_bytes"] / 1e6}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, default=DEFAULT_RUN, help="finished run whose policy walks")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the episode")
    parser.add_argument("--out", type=Path, default=None, help="folder for video_speed.csv")
    args = parser.parse_args()
    core = pin_to_one_core()
    config = runs.read_config(args.run)
    act = policy_actor(args.run, config)
    spec = load_spec()
    t0 = time.perf_counter()
    tracks = [record_episode(act, e, config.env_kwargs(), args.seed).track for e in BACKEND_NAMES]
    simulate_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    full = [steps_of(act, e, config.env_kwargs(), args.seed, FULL_STEPS) for e in BACKEND_NAMES]
    simulate_full_s = time.perf_counter() - t0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, film_tracks, sim in (("policy", tracks, simulate_s), ("1,600 steps", full, simulate_full_s)):
            film = Film([FilmRow(args.run.name, film_tracks)], spec, title="benchmark")
            r = timed_film(film, Path(tmp))
            rows.append({"film": name, "steps": film.steps, "episode_steps": " ".join(str(t.steps) for t in film_tracks),
                         "simulate_s": sim, **r, "total_s": sim + r["mp4_s"] + r["gif_s"]})
    print(f"one core ({core}), {platform.processor() or platform.machine()}; {args.run.name}, seed {args.seed}")
    print("| film | steps per engine | simulate (s) | draw + MP4 (s) | GIF (s) | total (s) | MP4 (MB) | GIF (MB) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['film']} | {r['episode_steps']} | {r['simulate_s']:.1f} | {r['mp4_s']:.1f} | {r['gif_s']:.1f} | "
              f"{r['total_s']:.1f} | {r['mp4_mb']:.1f} | {r['gif_mb']:.1f} |")
    if args.out:
        print("wrote", write_csv(args.out / "video_speed.csv", rows, list(rows[0])))


if __name__ == "__main__":
    main()
