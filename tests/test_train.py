"""``biped-bench train`` and ``eval``: real engines, real SB3, the real CLI in a subprocess."""

from __future__ import annotations

import csv
import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from biped_bench.backends import BACKEND_NAMES
from biped_bench.experiments.training.evaluate import EVAL_COLUMNS, TRAJECTORY_COLUMNS, default_eval_dir
from biped_bench.experiments.training.train import PROGRESS_COLUMNS
from tests.committed import committed
from tests.conftest import ROOT, assert_gap_free, run_cli, train_and_kill

TINY = ["--preset", "fast", "--set", "learning_starts=50", "--set", "net_arch=[16,16]", "--set", "batch_size=32",
        "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100", "--no-progress"]


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def only_run(out: Path) -> Path:
    runs = [p for p in out.iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    return runs[0]


def tree_digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict[str, Path]:
    """A 300-step run on each engine."""
    out = tmp_path_factory.mktemp("runs")
    runs = {}
    for engine in BACKEND_NAMES:
        res = run_cli("train", "--backend", engine, "--steps", "300", "--seed", "1", "--out", str(out / engine), *TINY)
        assert res.returncode == 0, res.stderr + res.stdout
        runs[engine] = only_run(out / engine)
    return runs


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_short_training_writes_every_file(trained, engine):
    run = trained[engine]
    assert run.name.startswith(f"{engine}-ddpg-fast-s1-")
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["backend"] == engine and config["train"]["total_steps"] == 300
    assert config["preset"]["net_arch"] == [16, 16] and config["preset"]["batch_size"] == 32
    for dist in ("python", "pybullet", "mujoco", "dartpy", "stable-baselines3", "torch", "gymnasium"):
        assert config["versions"][dist] not in ("", "not installed"), dist
    rows = read(run / "progress.csv")
    assert list(rows[0]) == list(PROGRESS_COLUMNS)
    assert_gap_free(rows, 300)
    evals = [r for r in rows if r["kind"] == "eval"]
    assert len(evals) >= 2 and int(evals[-1]["timesteps"]) == 300  # periodic, and one at the end
    for r in rows:
        assert float(r["speed_mps"]) == pytest.approx(float(r["distance_m"]) / (float(r["length"]) * 0.02), rel=1e-6, abs=1e-9)
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished" and status["timesteps"] == 300
    assert (run / "model.zip").stat().st_size > 1000
    assert (run / "checkpoints" / "latest.json").exists()


def test_eval_writes_both_csvs_and_distance_matches_trajectory(trained):
    run = trained["mujoco"]
    res = run_cli("eval", str(run), "--episodes", "2", "--seed", "3")
    assert res.returncode == 0, res.stderr
    out = default_eval_dir(run, "mujoco", 3, 2)
    ev = read(out / "eval.csv")
    traj = read(out / "trajectory.csv")
    assert list(ev[0]) == list(EVAL_COLUMNS) and list(traj[0]) == list(TRAJECTORY_COLUMNS)
    assert [int(r["seed"]) for r in ev] == [3, 4]
    for r in ev:
        steps = [t for t in traj if t["episode"] == r["episode"]]
        assert len(steps) == int(r["steps"])
        # The walker starts at x = 0: the distance is the last waist x of the trajectory.
        assert float(r["distance_m"]) == pytest.approx(float(steps[-1]["x_m"]), abs=1e-9)
        assert float(r["mean_speed_mps"]) == pytest.approx(float(r["distance_m"]) / (len(steps) * 0.02), rel=1e-6)
        assert int(r["success"]) == int(int(r["fell"]) == 0 and float(r["distance_m"]) >= 10.0)
        assert float(steps[1]["t_s"]) - float(steps[0]["t_s"]) == pytest.approx(0.02)
        assert all(abs(float(t["tau_hipR_nm"])) <= 1.0 for t in steps)
    # Evaluating on another engine works the same way, and a finished evaluation is kept.
    res = run_cli("eval", str(run), "--backend", "dart", "--episodes", "1")
    assert res.returncode == 0, res.stderr
    assert read(default_eval_dir(run, "dart", 0, 1) / "eval.csv")[0]["backend"] == "dart"
    assert not (run / "eval").exists()  # the run folder is never written by eval
    before = tree_digest(out)
    again = run_cli("eval", str(run), "--episodes", "2", "--seed", "3")
    assert again.returncode == 2 and "already holds a finished result" in again.stderr
    assert tree_digest(out) == before


def test_eval_with_changed_physics_gets_its_own_folder_and_bad_physics_is_refused(trained):
    run = trained["mujoco"]
    res = run_cli("eval", str(run), "--episodes", "1", "--physics", "mujoco_contact_timeconst_s=0.004")
    assert res.returncode == 0, res.stderr
    stiff = default_eval_dir(run, "mujoco", 0, 1, {"mujoco_contact_timeconst_s": 0.004})
    assert json.loads((stiff / "manifest.json").read_text())["physics"] == {"mujoco_contact_timeconst_s": 0.004}
    res = run_cli("eval", str(run), "--episodes", "1")  # the run's own physics (MuJoCo's default contacts)
    assert res.returncode == 0, res.stderr
    soft = default_eval_dir(run, "mujoco", 0, 1)
    z = {name: [float(t["z_m"]) for t in read(folder / "trajectory.csv")] for name, folder in
         (("stiff", stiff), ("soft", soft))}
    assert z["stiff"][0] > z["soft"][0]  # the same policy and reset, standing higher on stiffer contacts
    before = tree_digest(run)
    for bad, message in ((["--physics", "stiffness=3"], "KEY one of dt_s"),
                         (["--physics", "mujoco_contact_timeconst_s=soft"], "not a number"),
                         (["--physics", "mujoco_contact_timeconst_s=0.0001"], "at least 2 physics steps")):
        res = run_cli("eval", str(run), "--episodes", "1", *bad)
        assert res.returncode == 2 and message in res.stderr, res.stderr
    assert tree_digest(run) == before  # nothing written


def test_a_run_trained_with_one_engines_solver_is_evaluated_on_another_with_that_engines_default(tmp_path):
    """Solver names are per engine: MuJoCo's rk4 means nothing to PyBullet, so a cross-engine
    evaluation runs PyBullet's default and says what it left out; asked for explicitly, the
    option is refused by the engine that lacks it, with its valid ones."""
    res = run_cli("train", "--backend", "mujoco", "--steps", "150", "--seed", "1", "--out", str(tmp_path), *TINY,
                  "--set", 'env={"physics": {"solver": "rk4"}}')
    assert res.returncode == 0, res.stderr
    run = only_run(tmp_path)
    res = run_cli("eval", str(run), "--backend", "pybullet", "--episodes", "1")
    assert res.returncode == 0, res.stderr
    manifest = json.loads((default_eval_dir(run, "pybullet", 0, 1) / "manifest.json").read_text())
    assert manifest["solver_left_out"] == "rk4" and manifest["trained_on"] == "mujoco"
    res = run_cli("eval", str(run), "--backend", "pybullet", "--episodes", "1", "--physics", "solver=rk4")
    assert res.returncode == 2 and "unknown solver 'rk4': valid solvers are iterations-50" in res.stderr, res.stderr
    res = run_cli("eval", str(run), "--episodes", "1", "--physics", "solver=implicit")  # a name, on its own engine
    assert res.returncode == 0, res.stderr
    folder = default_eval_dir(run, "mujoco", 0, 1, {"solver": "implicit"})
    assert folder.name == "mujoco-seed0-n1-solver=implicit"
    assert json.loads((folder / "manifest.json").read_text())["physics"] == {"solver": "implicit"}


def test_same_seed_twice_same_learning_curve(tmp_path):
    curves = []
    for k in range(2):
        res = run_cli("train", "--backend", "mujoco", "--steps", "400", "--seed", "5", "--out", str(tmp_path / str(k)), *TINY)
        assert res.returncode == 0, res.stderr
        rows = read(only_run(tmp_path / str(k)) / "progress.csv")
        curves.append([{c: r[c] for c in PROGRESS_COLUMNS if c != "wall_s"} for r in rows])
    assert curves[0] == curves[1]
    assert len([r for r in curves[0] if r["kind"] == "eval"]) >= 2


def test_killed_run_resumes_without_gap(tmp_path):
    out = tmp_path / "runs"
    train_and_kill(["--backend", "mujoco", "--steps", "1500", "--seed", "2", "--out", str(out), *TINY], out)
    run = only_run(out)
    assert json.loads((run / "status.json").read_text())["state"] == "running"  # killed: no chance to say more
    assert not (run / "model.zip").exists()
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 0, res.stderr + res.stdout
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished" and status["timesteps"] == 1500
    assert_gap_free(read(run / "progress.csv"), 1500)
    # A finished run is never touched again.
    before = tree_digest(run)
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 2 and "finished" in res.stderr
    assert tree_digest(run) == before


def test_sigint_marks_interrupted_and_resume_finishes(tmp_path):
    out = tmp_path / "runs"
    cmd = [sys.executable, "-m", "biped_bench.cli", "train", "--backend", "mujoco", "--steps", "100000",
           "--out", str(out), *TINY]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while time.time() < deadline and not (out.exists() and list(out.glob("*/checkpoints/latest.json"))):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "resume with: biped-bench train --resume" in stderr
    run = only_run(out)
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "interrupted"
    assert_gap_free(read(run / "progress.csv"), 100000)


def test_bad_algorithm_and_preset(tmp_path):
    res = run_cli("train", "--algo", "ppo", "--out", str(tmp_path))
    assert res.returncode == 2 and "unknown algorithm 'ppo'" in res.stderr and "ddpg, td3, sac" in res.stderr
    res = run_cli("train", "--preset", "turbo", "--out", str(tmp_path))
    assert res.returncode == 2 and "unknown preset 'turbo'" in res.stderr and "paper" in res.stderr
    res = run_cli("train", "--set", "batchsize=3", "--out", str(tmp_path))
    assert res.returncode == 2 and "unknown preset field 'batchsize'" in res.stderr
    res = run_cli("train", "--backend", "ode", "--out", str(tmp_path))
    assert res.returncode == 2 and "pybullet, mujoco, dart" in res.stderr
    assert list(tmp_path.iterdir()) == []  # nothing was created


def test_a_shared_finished_run_without_its_policy_says_so_and_writes_nothing(tmp_path):
    """results/ keeps some finished runs without their policies (their curves are the evidence):
    eval says the run is finished but its policy files are not there, rather than 'not finished'."""
    run = committed("time-to-walk/runs", "pybullet-td3-sprint-s0")
    assert json.loads((run / "status.json").read_text())["state"] == "finished" and not (run / "policy.npz").exists()
    res = run_cli("eval", str(run), "--episodes", "1", "--out", str(tmp_path / "e"))
    assert res.returncode == 2 and "finished, but its policy files" in res.stderr, res.stderr
    assert not (tmp_path / "e").exists()


def test_not_a_run(tmp_path):
    (tmp_path / "junk").mkdir()
    for args in (["train", "--resume", str(tmp_path / "junk")], ["eval", str(tmp_path / "junk")],
                 ["eval", str(tmp_path / "missing")]):
        res = run_cli(*args)
        assert res.returncode == 2 and ("not a run folder" in res.stderr or "no such run" in res.stderr), res.stderr
    assert list((tmp_path / "junk").iterdir()) == []


def test_corrupt_checkpoint_is_refused_and_nothing_changes(tmp_path):
    res = run_cli("train", "--backend", "mujoco", "--steps", "300", "--out", str(tmp_path), *TINY)
    assert res.returncode == 0
    run = only_run(tmp_path)
    # Make it an interrupted run whose latest checkpoint is garbage.
    status = json.loads((run / "status.json").read_text())
    status["state"] = "interrupted"
    (run / "status.json").write_text(json.dumps(status))
    (run / "model.zip").unlink()
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())["checkpoint"]
    (run / "checkpoints" / latest / "model.zip").write_bytes(b"not a zip file")
    before = tree_digest(run)
    # Not what this machine wrote: refused before it is opened...
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 2 and "is a pickle" in res.stderr and "--trust" in res.stderr and latest in res.stderr
    assert tree_digest(run) == before
    # ...and, trusted, found corrupt.
    res = run_cli("train", "--resume", str(run), "--no-progress", "--trust")
    assert res.returncode == 2 and "checkpoint is corrupt" in res.stderr and latest in res.stderr
    assert tree_digest(run) == before


def test_sbx_implementation_trains_resumes_and_evaluates(tmp_path):
    pytest.importorskip("sbx")
    res = run_cli("train", "--backend", "mujoco", "--preset", "paper-sbx", "--steps", "300", "--out", str(tmp_path),
                  "--set", "learning_starts=50", "--set", "net_arch=[16,16]", "--set", "batch_size=32",
                  "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100", "--no-progress")
    assert res.returncode == 0, res.stderr
    run = only_run(tmp_path)
    assert json.loads((run / "config.json").read_text())["preset"]["impl"] == "sbx"
    # Pretend it was interrupted after its last checkpoint: resume loads the SBX checkpoint.
    status = json.loads((run / "status.json").read_text())
    status["state"] = "interrupted"
    (run / "status.json").write_text(json.dumps(status))
    (run / "model.zip").unlink()
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 0, res.stderr
    assert json.loads((run / "status.json").read_text())["timesteps"] == 300
    assert_gap_free(read(run / "progress.csv"), 300)
    res = run_cli("eval", str(run), "--episodes", "1")
    assert res.returncode == 0, res.stderr
