"""``biped-bench speed --robot``: the env against the raw loop on Hopper and Walker2d, through the
real CLI in a subprocess (small counts: the output's meaning is tested, not the timings)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from biped_bench.experiments.engines.speed import robot_physics
from biped_bench.model.robots import load_robot

ROOT = Path(__file__).resolve().parents[1]


def cli(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    """biped-bench ARGS in a fresh interpreter: its exit status, stdout and stderr."""
    return subprocess.run([sys.executable, "-m", "biped_bench.cli", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def read_csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def test_speed_hopper_writes_hopper_rows_at_its_own_physics(tmp_path):
    out = tmp_path / "s"
    done = cli("speed", "--robot", "hopper", "--backends", "mujoco,pybullet", "--steps", "30", "--rounds", "2",
               "--train-steps", "0", "--out", str(out))
    assert done.returncode == 0, done.stderr
    rows = read_csv(out / "speed.csv")
    assert [(r["robot"], r["engine"]) for r in rows] == [("hopper", "mujoco"), ("hopper", "pybullet")]
    for r in rows:
        # Hopper-v5's 2 ms physics step (not the walker's 1 ms), both loops measured.
        assert float(r["dt_s"]) == pytest.approx(0.002)
        assert float(r["raw_steps_per_s"]) > 0 and float(r["env_steps_per_s"]) > 0
        assert int(r["n_steps"]) == 30 and int(r["rounds"]) == 2
        # The overhead is the env's time over the raw loop's, minus one: above -100 % by definition.
        assert float(r["env_overhead_pct"]) > -100.0
    manifest = json.loads((out / "manifest.json").read_text())
    assert "hopper" in json.dumps(manifest)
    assert "hopper" in done.stdout and "mujoco" in done.stdout


def test_speed_walker2d_dt_keeps_the_control_period(tmp_path):
    out = tmp_path / "w"
    done = cli("speed", "--robot", "walker2d", "--backends", "mujoco", "--dt", "0.001,0.002", "--steps", "20",
               "--rounds", "1", "--train-steps", "0", "--out", str(out))
    assert done.returncode == 0, done.stderr
    rows = read_csv(out / "speed.csv")
    assert [float(r["dt_s"]) for r in rows] == [0.001, 0.002]
    assert {r["robot"] for r in rows} == {"walker2d"}
    walker2d = load_robot("walker2d")
    assert robot_physics(walker2d, "mujoco", 0.001).substeps == 8  # 8 ms control: 125 Hz kept
    assert robot_physics(walker2d, "mujoco", 0.001).control_dt_s == pytest.approx(0.008)


def test_speed_robot_bad_inputs_exit_2(tmp_path):
    unknown = cli("speed", "--robot", "no-such-robot", "--backends", "mujoco", "--out", str(tmp_path / "a"))
    assert unknown.returncode == 2
    assert "no-such-robot" in " ".join(unknown.stderr.split())
    # 3 ms does not divide the hopper's 8 ms control step.
    bad_dt = cli("speed", "--robot", "hopper", "--backends", "mujoco", "--dt", "0.003", "--steps", "10",
                 "--rounds", "1", "--train-steps", "0", "--out", str(tmp_path / "b"))
    assert bad_dt.returncode == 2
    assert "whole number" in " ".join(bad_dt.stderr.split())


def test_speed_walker_keeps_its_layout(tmp_path):
    out = tmp_path / "k"
    done = cli("speed", "--backends", "mujoco", "--steps", "10", "--rounds", "1", "--train-steps", "0",
               "--out", str(out))
    assert done.returncode == 0, done.stderr
    with open(out / "speed.csv") as f:
        header = f.readline().strip().split(",")
    assert header[0] == "engine" and "robot" not in header
    rows = read_csv(out / "speed.csv")
    assert float(rows[0]["dt_s"]) == pytest.approx(0.001)


def test_accuracy_hopper_runs_the_contact_free_tests_and_says_what_it_skips(tmp_path):
    out = tmp_path / "a"
    done = cli("accuracy", "--robot", "hopper", "--backends", "mujoco,gymnasium", "--solvers", "rk4,euler",
               "--dt", "0.002,0.004", "--speed-steps", "20", "--speed-rounds", "1", "--no-progress",
               "--out", str(out), timeout=300)
    assert done.returncode == 0, done.stderr
    rows = read_csv(out / "accuracy.csv")
    assert {r["robot"] for r in rows} == {"hopper"} and {r["test"] for r in rows} == {"motion", "speed"}
    motion = {(r["engine"], r["solver"], float(r["dt_s"])): r for r in rows if r["test"] == "motion"}
    # RK4 at 2 ms follows the DOP853 reference (M, h and the joints' damping) to round-off level.
    assert float(motion[("mujoco", "rk4", 0.002)]["rms_error_rad"]) < 1e-8
    assert float(motion[("gymnasium", "rk4", 0.002)]["rms_error_rad"]) < 1e-8
    # Semi-implicit Euler's falling root lags by g t dt / 2 after 1 s (9.81 mm at 2 ms, twice at 4 ms).
    for dt in (0.002, 0.004):
        z = float(motion[("mujoco", "euler", dt)]["max_slide_z_error_m"])
        assert z == pytest.approx(9.81 * 1.0 * dt / 2, rel=0.05)
    # The gymnasium engine runs Gymnasium's own 2 ms only: 4 ms is left out, and said so.
    assert ("gymnasium", "rk4", 0.004) not in motion
    stderr = " ".join(done.stderr.split())
    assert "gymnasium rk4 dt 4 ms left out" in stderr
    for test in ("energy_gravity_off", "contact_drop", "friction_slide", "friction_slope", "joint_limit"):
        assert f"skipped {test}:" in stderr
    assert all(float(r["steps_per_s"]) > 0 for r in rows if r["test"] == "speed")
    assert "Skipped:" in (out / "accuracy.md").read_text()


def test_accuracy_robot_dt_must_divide_its_control_step(tmp_path):
    done = cli("accuracy", "--robot", "walker2d", "--backends", "mujoco", "--dt", "0.005", "--no-progress",
               "--out", str(tmp_path / "b"))
    assert done.returncode == 2
    assert "walker2d" in done.stderr
