"""bench --robot, curves, robustness, gait and report on runs of another robot (Hopper): one tiny real
bench made once for the module (2 runs: mujoco and pybullet, seed 0, 300 steps each), then the
real CLI in subprocesses on its runs."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from biped_bench.experiments.training import bench as bn

STEPS = 300


def cli(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    """``biped-bench ARGS`` in a subprocess (results under ``cwd``), its output captured."""
    env = {**os.environ, "BIPED_BENCH_OUT": str(cwd / "out")}
    return subprocess.run([sys.executable, "-m", "biped_bench.cli", *args], cwd=cwd, env=env, text=True,
                          capture_output=True, timeout=timeout)


def rows_of(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(line for line in f if not line.startswith("#"))]


@pytest.fixture(scope="module")
def hopper_bench(tmp_path_factory) -> Path:
    """A real bench of Hopper through bench's Python API (``bench --robot hopper --quick`` with
    tiny steps, one seed, a short speed measurement and one transfer episode): its folder
    (runs/, curves/, speed/, transfer/, report.md; no gait/)."""
    root = tmp_path_factory.mktemp("hopper-bench")
    # learning_starts past the budget: no gradient step to compile; the runs act by their initial actor.
    plan = dataclasses.replace(bn.plan_of(True, "mujoco,pybullet", "0", STEPS, None, ["learning_starts=1000"], "hopper"),
                               speed_args=("--steps", "100", "--rounds", "3", "--train-steps", "0"),
                               transfer_episodes=1)
    saved = os.environ.get("BIPED_BENCH_OUT")
    os.environ["BIPED_BENCH_OUT"] = str(root / "out")  # the evaluation cache too
    try:
        # One worker: no process pool forked from this pytest process, which holds JAX's threads (a fork
        # with live threads can deadlock the child: it hung one CI run here).
        result = bn.bench(plan, root / "bench", workers=1, echo=lambda text: None)
    finally:
        if saved is None:
            os.environ.pop("BIPED_BENCH_OUT")
        else:
            os.environ["BIPED_BENCH_OUT"] = saved
    assert set(result["timings_s"]) == {"sweep", "curves", "speed", "transfer", "report"}
    return root / "bench"


def test_bench_robot_option_is_checked_first(tmp_path):
    done = cli("bench", "--robot", "no-such-robot", "--out", str(tmp_path / "b"), cwd=tmp_path)
    assert done.returncode == 2 and "unknown robot 'no-such-robot'" in done.stderr
    assert not (tmp_path / "b").exists()


def test_robot_plans_are_rl_zoos_td3_without_gait():
    quick, full = bn.plan_of(True, robot="hopper"), bn.plan_of(False, robot="walker2d")
    assert (quick.algo, quick.preset, quick.seeds, quick.robot) == ("td3", "zoo-sprint", "0-1", "hopper")
    assert (full.algo, full.preset, full.steps, full.robot) == ("td3", "zoo", 1_000_000, "walker2d")
    assert not quick.stop_on_success and not full.stop_on_success  # standing still is "healthy"
    steps = dict(bn.steps_of(quick, Path("/tmp/b"), 1))
    assert list(steps) == ["sweep", "curves", "speed", "transfer", "report"]
    assert steps["sweep"][-2:] == ["--robot", "hopper"] and "--stop-on-success" not in steps["sweep"]
    assert "--robot" in steps["speed"]
    transfer = steps["transfer"][steps["transfer"].index("--backends") + 1].split(",")
    assert transfer[:3] == ["pybullet", "mujoco", "dart"] and "gymnasium" in transfer  # Hopper-v5 is installed
    # The walker's plan is as it was: gait included, the three engines, no robot.
    walker = bn.plan_of(True)
    assert [n for n, _ in bn.steps_of(walker, Path("/tmp/b"), 1)][-2:] == ["gait", "report"]
    assert bn.transfer_engines(walker) == ["pybullet", "mujoco", "dart"] and bn.skipped_steps(walker) == {}
    with pytest.raises(ValueError, match="unknown robot"):
        bn.plan_of(True, robot="no-such-robot")


def test_bench_of_hopper_writes_every_step_but_gait(hopper_bench):
    record = json.loads((hopper_bench / "bench.json").read_text())
    assert record["robot"] == "hopper" and "gait" in record["skipped"]
    assert record["sessions"][-1]["ended"] == "finished"
    assert not (hopper_bench / "gait").exists()
    configs = [json.loads(p.read_text()) for p in sorted((hopper_bench / "runs").glob("*/config.json"))]
    assert [(c["train"]["backend"], c["train"]["robot"], c["train"]["preset"]) for c in configs] == [
        ("mujoco", "hopper", "zoo-sprint"), ("pybullet", "hopper", "zoo-sprint")]
    speed = rows_of(hopper_bench / "speed" / "speed.csv")
    assert {(r["robot"], r["engine"], float(r["dt_s"])) for r in speed} == {("hopper", "mujoco", 0.002),
                                                                           ("hopper", "pybullet", 0.002)}
    assert all(float(r["env_steps_per_s"]) > 0 for r in speed)
    matrix = rows_of(hopper_bench / "transfer" / "transfer_matrix.csv")
    assert {r["eval_backend"] for r in matrix} == {"mujoco", "pybullet", "drake", "gymnasium"}
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in matrix)
    report = (hopper_bench / "report.md").read_text()
    assert "Robot: hopper" in report and "skipped by the bench" in report and "hopper, td3/zoo-sprint" in report
    assert "seeds that succeeded (hopper: an evaluation that stayed healthy" in report


def test_curves_of_hopper_runs_a_line_per_engine(hopper_bench, tmp_path):
    done = cli("curves", str(hopper_bench / "runs"), "--out", str(tmp_path / "curves"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    printed = " ".join(done.stdout.split())
    assert "hopper: success = all episodes healthy to the time limit" in printed and "robust" not in printed
    assert (tmp_path / "curves" / "curves.png").stat().st_size > 10_000
    curves = rows_of(tmp_path / "curves" / "curves.csv")
    assert {r["backend"] for r in curves} == {"mujoco", "pybullet"} and {r["metric"] for r in curves} == {"return"}
    final = {r["backend"]: r for r in rows_of(tmp_path / "curves" / "final.csv")}
    seeds = {r["group"].split()[0]: r for r in rows_of(tmp_path / "curves" / "final_seeds.csv")}
    for engine in ("mujoco", "pybullet"):  # one seed: the IQM is that seed's final return
        assert float(final[engine]["final_iqm"]) == pytest.approx(float(seeds[engine]["final_return"]))
    from biped_bench.experiments.comparison.curves import group_runs, load_runs, wording
    from biped_bench.store.runs import find_runs

    words = wording(group_runs(load_runs(find_runs([hopper_bench / "runs"]))))
    assert words.steps == "environment steps (125 Hz control steps)" and "healthy" in words.metrics["success_rate"]


def test_robustness_friction_on_hopper_runs(hopper_bench, tmp_path):
    run = hopper_bench / "runs" / "mujoco-td3-zoo-sprint-s0"
    done = cli("robustness", str(run), "--param", "friction=0.5:1.0:2", "--backends", "mujoco,pybullet",
               "--episodes", "1", "--workers", "2", "--no-progress", "--out", str(tmp_path / "rb"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = rows_of(tmp_path / "rb" / "robustness.csv")
    seeds = [r for r in rows if r["kind"] == "seed"]
    # 1 run x 2 engines x 2 values, every row the hopper run's
    assert len(seeds) == 4 and {float(r["value"]) for r in seeds} == {0.5, 1.0}
    assert {r["run"] for r in seeds} == {run.name} and {r["eval_backend"] for r in seeds} == {"mujoco", "pybullet"}
    assert all(float(r["fell"]) in (0.0, 1.0) and float(r["success_rate"]) == 1.0 - float(r["fell"]) for r in seeds)
    # friction changes the episode: the two values' distances differ for some run and engine
    dist = {(r["run"], r["eval_backend"], float(r["value"])): float(r["distance_m"]) for r in seeds}
    assert any(dist[(run, e, 0.5)] != dist[(run, e, 1.0)] for run, e, _ in dist)


def test_robustness_refuses_the_walkers_body_part_scales(hopper_bench, tmp_path):
    done = cli("robustness", str(hopper_bench / "runs"), "--param", "waist_mass_scale=0.5:1.5:2", "--backends",
               "mujoco", "--out", str(tmp_path / "rb"), cwd=tmp_path)
    assert done.returncode == 2
    assert "waist_mass_scale" in done.stderr and "hopper" in done.stderr and "mass_scale" in done.stderr
    assert not (tmp_path / "rb" / "robustness.csv").exists()


def test_gait_refuses_a_hopper_run(hopper_bench, tmp_path):
    run = hopper_bench / "runs" / "mujoco-td3-zoo-sprint-s0"
    done = cli("gait", str(run), "--out", str(tmp_path / "gait"), cwd=tmp_path)
    assert done.returncode == 2
    assert "walker's analysis" in done.stderr and "hopper" in done.stderr
    assert not (tmp_path / "gait").exists()
