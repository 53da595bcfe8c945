"""``biped-bench video`` through the real command line, on two committed reference policies."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import av
import gymnasium as gym
import numpy as np

from biped_bench.store import runs
from biped_bench.agents.policy import sha256_file
from biped_bench.backends import BACKEND_NAMES
from biped_bench.experiments.training.evaluate import policy_actor, run_episodes
from biped_bench.store.io import read_csv
from biped_bench.experiments.publishing.video import EVENT_COLUMNS
from tests.committed import committed
from tests.conftest import run_cli

REFERENCE = committed("reference/runs")
RUNS = [REFERENCE / "mujoco-ddpg-paper-s0", REFERENCE / "pybullet-ddpg-paper-s0"]
STEPS = 40


def eval_trajectory(run: Path, engine: str, seed: int) -> list[dict]:
    """The same episode through the evaluation code, cut at STEPS."""
    config = runs.read_config(run)
    env = gym.make("BipedBench-v0", backend=engine, max_episode_steps=STEPS, **config.env_kwargs())
    try:
        (episode,) = run_episodes(policy_actor(run), env, 1, seed, record=True)
    finally:
        env.close()
    return episode.trajectory


def test_video_films_the_evaluated_episodes_and_marks_where_the_engines_part(tmp_path):
    out = tmp_path / "video"
    res = run_cli("video", *map(str, RUNS), "--seed", "3", "--max-steps", str(STEPS), "--out", str(out))
    assert res.returncode == 0, res.stderr + res.stdout
    events = read_csv(out / "events.csv", EVENT_COLUMNS)
    for row, run in enumerate(RUNS):
        trajectories = {e: eval_trajectory(run, e, 3) for e in BACKEND_NAMES}
        mine = [ev for ev in events if int(ev["row"]) == row]
        for engine, traj in trajectories.items():
            (end,) = [ev for ev in mine if ev["engine"] == engine]
            # What the film shows is what evaluation computes: the same steps and distance.
            assert int(end["step"]) == len(traj)
            assert end["event"] == ("cut" if len(traj) == STEPS else "fell")
            assert abs(float(end["distance_m"]) - traj[-1]["x_m"]) < 1e-9
        # The parting step: the first step where two engines' waists are more than 5 cm apart.
        waist = {e: np.array([[r["x_m"], r["z_m"]] for r in t]) for e, t in trajectories.items()}
        n = min(len(w) for w in waist.values())
        far = [k + 1 for k in range(n) if max(np.hypot(*(waist[a][k] - waist[b][k]))
                                               for a in waist for b in waist) > 0.05]
        parted = [ev for ev in mine if ev["event"] == "parted"]
        assert [int(ev["step"]) for ev in parted] == far[:1]
    with av.open(str(out / "video-seed3.mp4")) as container:
        stream = container.streams.video[0]
        frames = sum(1 for _ in container.decode(video=0))
        assert (stream.width, stream.height) == (3 * 360 + 4 * 6, json.loads((out / "manifest.json").read_text())
                                                 ["films"][0]["size"][1])
    assert frames == STEPS + 1 + 50  # the start, every step, one second's hold
    assert 10_000 < (out / "video-seed3.gif").stat().st_size < 5_000_000
    manifest = json.loads((out / "manifest.json").read_text())
    assert not any(Path(r).is_absolute() for r in manifest["runs"])
    assert [(out / r).resolve() for r in manifest["runs"]] == [r.resolve() for r in RUNS]
    assert manifest["policy_sha256"] == [sha256_file(r / runs.POLICY_NPZ) for r in RUNS]
    assert sorted(manifest["files"]) == ["events.csv", "video-seed3.gif", "video-seed3.mp4"]
    assert manifest["command"].startswith("biped-bench video ")
    assert not re.search(r'[\s"]/', (out / "manifest.json").read_text())  # no absolute path in it

    # A finished video is never overwritten; bad input is refused before anything is written.
    before = (out / "video-seed3.mp4").read_bytes()
    again = run_cli("video", str(RUNS[0]), "--max-steps", "5", "--out", str(out))
    assert again.returncode == 2 and "already holds a finished result" in again.stderr
    assert (out / "video-seed3.mp4").read_bytes() == before
    bad = run_cli("video", str(RUNS[0]), "--backends", "bullet", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "valid backends are pybullet, mujoco, dart" in bad.stderr
    assert not (tmp_path / "bad").exists()

    # The report shows the film: the GIF embedded in the one-file page, the MP4 linked.
    page = run_cli("report", str(tmp_path), "--embed", "--out", str(tmp_path / "rep-embed"))
    assert page.returncode == 0, page.stderr
    html = (tmp_path / "rep-embed" / "report.html").read_text()
    gif = base64.b64encode((out / "video-seed3.gif").read_bytes()).decode("ascii")
    assert f"data:image/gif;base64,{gif}" in html and "Film (MP4, not embedded): video/video-seed3.mp4" in html
    linked = run_cli("report", str(tmp_path), "--out", str(tmp_path / "rep-link"))
    assert linked.returncode == 0, linked.stderr
    assert '<video controls preload="metadata" src="../video/video-seed3.mp4">' in (
        tmp_path / "rep-link" / "report.html").read_text()
    assert "![video/video-seed3.gif](../video/video-seed3.gif)" in (tmp_path / "rep-link" / "report.md").read_text()
