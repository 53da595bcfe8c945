"""``biped-bench check`` through the real command line."""

from __future__ import annotations

import csv
import json

from biped_bench.experiments.engines.check import DIVERGENCE_COLUMNS, MODEL_COLUMNS, REPLAY_COLUMNS
from tests.conftest import run_cli


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_check_writes_model_and_replay(tmp_path):
    out = tmp_path / "check"
    res = run_cli("check", "--out", str(out), "--steps", "40")
    assert res.returncode == 0, res.stderr + res.stdout
    model = read(out / "model.csv")
    assert list(model[0]) == list(MODEL_COLUMNS)
    assert {r["engine"] for r in model} == {"pybullet", "mujoco", "dart"}
    assert all(r["ok"] == "1" for r in model), [r for r in model if r["ok"] != "1"]
    masses = [r for r in model if r["quantity"] == "mass_kg" and r["item"] == "waist"]
    assert [float(r["loaded"]) for r in masses] == [0.36416] * 3
    replay = read(out / "replay.csv")
    assert list(replay[0]) == list(REPLAY_COLUMNS) and len(replay) == 3 * 40
    div = read(out / "divergence.csv")
    assert list(div[0]) == list(DIVERGENCE_COLUMNS) and len(div) == 3 * 40
    # The first step starts 5 mm above the ground: no contact yet, so the engines agree closely.
    first = [r for r in div if float(r["t_s"]) == 0.02]
    assert len(first) == 3 and all(float(r["max_joint_rad"]) < 1e-6 for r in first), first
    # Divergence is the absolute difference of the replayed trajectories.
    z = {(r["engine"], r["t_s"]): float(r["z_m"]) for r in replay}
    row = next(r for r in div if r["pair"] == "pybullet-mujoco" and r["t_s"] == "0.8")
    assert abs(float(row["dz_m"]) - abs(z[("pybullet", "0.8")] - z[("mujoco", "0.8")])) < 1e-9
    assert (out / "replay.png").stat().st_size > 20_000
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["files"]) == ["divergence.csv", "model.csv", "replay.csv", "replay.gif", "replay.mp4",
                                         "replay.png"]
    # The replay as a film: the start, every step and a second's hold at the end, at 50 frames/s.
    import av

    with av.open(str(out / "replay.mp4")) as container:
        stream = container.streams.video[0]
        assert stream.average_rate == 50 and sum(1 for _ in container.decode(video=0)) == 1 + 40 + 50
    assert "Cross-engine replay" in res.stdout

    # A finished check is never overwritten.
    before = (out / "model.csv").read_bytes()
    again = run_cli("check", "--out", str(out), "--steps", "5")
    assert again.returncode == 2 and "already holds a finished result" in again.stderr
    assert (out / "model.csv").read_bytes() == before


def test_check_unknown_backend_lists_valid_ones(tmp_path):
    res = run_cli("check", "--backends", "gazebo", "--out", str(tmp_path / "x"))
    assert res.returncode == 2
    assert "unknown backend 'gazebo'" in res.stderr and "pybullet, mujoco, dart" in res.stderr
    assert not (tmp_path / "x").exists()


def test_help_explains():
    res = run_cli("--help")
    assert res.returncode == 0 and "physics engine" in res.stdout and "check" in res.stdout
