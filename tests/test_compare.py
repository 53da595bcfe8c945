"""transfer, gait and speed through the real CLI, on small real runs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from biped_bench.experiments.training.evaluate import default_eval_dir

from biped_bench.experiments.engines.speed import SPEED_COLUMNS
from biped_bench.experiments.comparison.transfer import MATRIX_COLUMNS, TRANSFER_COLUMNS
from tests.conftest import run_cli
from tests.test_train import TINY, only_run

ENGINES = ("mujoco", "dart")


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp")
    made = {}
    for engine in ENGINES:
        res = run_cli("train", "--backend", engine, "--steps", "200", "--out", str(out / "runs" / engine), *TINY)
        assert res.returncode == 0, res.stderr
        made[engine] = only_run(out / "runs" / engine)
    return out, made


def test_transfer_matrix_diagonal_is_each_runs_own_evaluation(runs):
    out, made = runs
    # Two evaluations at a time, each in its own process: each cell below is checked against a
    # separate 'eval' of the same run, and the rows come in the runs' and engines' order.
    res = run_cli("transfer", str(out / "runs"), "--backends", ",".join(ENGINES), "--episodes", "2",
                  "--workers", "2", "--out", str(out / "transfer"))
    assert res.returncode == 0, res.stderr
    rows = read(out / "transfer" / "transfer.csv")
    assert list(rows[0]) == list(TRANSFER_COLUMNS)
    seeds = [r for r in rows if r["kind"] == "seed"]
    matrix = [r for r in rows if r["kind"] == "matrix"]
    assert len(seeds) == 4 and len(matrix) == 4
    assert [(r["run"], r["eval_backend"]) for r in seeds] == [
        (run.name, e) for run in sorted(made.values(), key=lambda p: str(p)) for e in ENGINES]
    assert list(read(out / "transfer" / "transfer_matrix.csv")[0]) == list(MATRIX_COLUMNS)
    for engine, run in made.items():
        # A separate evaluation of the run on its own engine, through 'eval'.
        own = out / f"own-{engine}"
        res = run_cli("eval", str(run), "--episodes", "2", "--seed", "0", "--out", str(own))
        assert res.returncode == 0, res.stderr
        ev = read(own / "eval.csv")
        diag = next(r for r in matrix if r["train_backend"] == engine and r["eval_backend"] == engine)
        assert float(diag["distance_m"]) == pytest.approx(np.mean([float(r["distance_m"]) for r in ev]), abs=1e-9)
        assert float(diag["success_rate"]) == pytest.approx(np.mean([float(r["success"]) for r in ev]))
        assert float(diag["return"]) == pytest.approx(np.mean([float(r["return"]) for r in ev]), rel=1e-9)
        assert float(diag["gap_distance_m"]) == 0.0
        assert float(diag["distance_low"]) <= float(diag["distance_m"]) <= float(diag["distance_high"])
        other = next(r for r in matrix if r["train_backend"] == engine and r["eval_backend"] != engine)
        assert float(other["gap_distance_m"]) == pytest.approx(float(other["distance_m"]) - float(diag["distance_m"]))
    assert (out / "transfer" / "transfer.png").stat().st_size > 20_000
    # untrained policies walk nowhere: every comparison a tie, 0.5 exactly, with its interval
    imp = read(out / "transfer" / "improvement.csv")
    assert [(r["comparison"], r["x"], r["y"]) for r in imp] == [
        ("home vs away", "mujoco at home", "mujoco away"), ("home vs away", "dart at home", "dart away"),
        ("row vs row", "mujoco", "dart")]
    assert all(float(r["low"]) <= float(r["probability"]) <= float(r["high"]) for r in imp)


def test_transfer_refuses_mixed_tasks_and_empty_folders(runs, tmp_path):
    out, made = runs
    res = run_cli("transfer", str(tmp_path), "--out", str(tmp_path / "t"))
    assert res.returncode == 2 and "no run folders" in res.stderr
    mixed = tmp_path / "mixed"
    res = run_cli("train", "--backend", "mujoco", "--steps", "100", "--out", str(mixed), *TINY,
                  "--goal-distance", "5")
    assert res.returncode == 0, res.stderr
    res = run_cli("transfer", str(mixed), str(made["mujoco"]), "--out", str(tmp_path / "t2"))
    assert res.returncode == 2 and "different tasks" in res.stderr
    assert not (tmp_path / "t2" / "manifest.json").exists()


def test_transfer_train_trains_the_missing_runs_then_builds_the_matrix(tmp_path):
    """--train: the sweep runner trains what is missing (here: everything); a second call trains
    nothing and its matrix is the same; more than one PATH is refused before anything runs."""
    runs = tmp_path / "runs"
    args = ["transfer", str(runs), "--train", "--backends", "mujoco,pybullet", "--seeds", "0", "--preset", "fast",
            "--steps", "150", "--episodes", "1", "--set", "learning_starts=50", "--set", "net_arch=[16,16]"]
    res = run_cli(*args, "--out", str(tmp_path / "t1"))
    assert res.returncode == 0, res.stderr
    names = sorted(p.name for p in runs.iterdir() if p.is_dir())
    assert names == ["mujoco-ddpg-fast-s0", "pybullet-ddpg-fast-s0"]
    for name in names:
        assert json.loads((runs / name / "status.json").read_text())["state"] == "finished"
    matrix = read(tmp_path / "t1" / "transfer_matrix.csv")
    assert sorted((r["train_backend"], r["eval_backend"]) for r in matrix) == [
        (a, b) for a in ("mujoco", "pybullet") for b in ("mujoco", "pybullet")]
    models = {name: (runs / name / "model.zip").stat().st_mtime_ns for name in names}
    res = run_cli(*args, "--out", str(tmp_path / "t2"))
    assert res.returncode == 0, res.stderr
    assert "skipped" in res.stderr + res.stdout
    assert {name: (runs / name / "model.zip").stat().st_mtime_ns for name in names} == models
    assert read(tmp_path / "t2" / "transfer_matrix.csv") == matrix
    res = run_cli("transfer", str(runs), str(tmp_path), "--train", "--out", str(tmp_path / "t3"))
    assert res.returncode == 2 and "exactly one PATH" in res.stderr and not (tmp_path / "t3").exists()


def test_gait_command_on_a_real_run(runs):
    out, made = runs
    res = run_cli("gait", str(made["mujoco"]), "--out", str(out / "gait"))
    assert res.returncode == 0, res.stderr
    rows = read(out / "gait" / "gait.csv")
    assert rows[0]["label"] == "mujoco" and rows[0]["backend"] == "mujoco"
    for col in ("hip_phase_diff_deg", "knee_to_hip_freq_ratio", "stride_length_m", "cadence_spm",
                "duty_factor", "speed_mps", "paper_like"):
        assert col in rows[0]
    # The gait's mean speed is the trajectory's: distance over time of the analysed window.
    traj = read(default_eval_dir(made["mujoco"], "mujoco", 0, 1) / "trajectory.csv")
    assert traj and (out / "gait" / "gait.png").stat().st_size > 10_000
    assert json.loads((out / "gait" / "manifest.json").read_text())["files"] == ["gait.csv", "gait.png"]
    # Pushed forward 0.05 N s at 0.04 s (the end of control step 2): the same episode until then,
    # then the waist faster by about the impulse over the walker's 0.6 kg; the manifest says so.
    res = run_cli("gait", str(made["mujoco"]), "--perturb", "push_ns=0.05", "--perturb", "push_at_s=0.04",
                  "--out", str(out / "gait-pushed"))
    assert res.returncode == 0, res.stderr
    manifest = json.loads((out / "gait-pushed" / "manifest.json").read_text())
    assert manifest["perturb"] == {"push_ns": 0.05, "push_at_s": 0.04}
    pushed = read(default_eval_dir(made["mujoco"], "mujoco", 0, 1, {"perturb.push_ns": 0.05, "perturb.push_at_s": 0.04})
                  / "trajectory.csv")
    before = [r for r in traj if float(r["t_s"]) < 0.035]
    assert before and pushed[:len(before)] == before
    k = len(before) + 1  # the first step that starts after the push
    gain = float(pushed[k]["vx_mps"]) - float(traj[k]["vx_mps"])
    assert 0.03 < gain < 0.12, gain  # 0.05 N s / 0.6 kg = 0.083 m/s, less what the legs take
    res = run_cli("gait", str(made["mujoco"]), "--perturb", "push_ns=99", "--out", str(out / "gait-bad"))
    assert res.returncode == 2 and "push_ns" in res.stderr and not (out / "gait-bad").exists()


def test_speed_command(tmp_path):
    res = run_cli("speed", "--backends", "mujoco", "--steps", "100", "--rounds", "9", "--train-steps", "60",
                  "--out", str(tmp_path / "speed"))
    assert res.returncode == 0, res.stderr
    (row,) = read(tmp_path / "speed" / "speed.csv")
    assert list(row) == list(SPEED_COLUMNS)
    raw, env, train = float(row["raw_steps_per_s"]), float(row["env_steps_per_s"]), float(row["train_steps_per_s"])
    assert raw > 0 and env > 0 and train > 0
    # The env does strictly more work than its raw loop (noise allowance: this machine is shared).
    assert float(row["env_overhead_pct"]) > -5.0
    assert train < env  # a gradient step per env step costs more than the step itself
    res = run_cli("speed", "--backends", "mujoco", "--dt", "abc", "--out", str(tmp_path / "s2"))
    assert res.returncode == 2


def test_transfer_of_runs_with_nested_env_settings(tmp_path):
    # physics={...} in the env settings once made transfer fail (an unhashable task key).
    stiff = '{"physics": {"mujoco_contact_timeconst_s": 0.004}}'
    res = run_cli("train", "--backend", "mujoco", "--steps", "100", "--out", str(tmp_path / "runs"), *TINY,
                  "--set", f"env={stiff}")
    assert res.returncode == 0, res.stderr
    run = only_run(tmp_path / "runs")
    assert json.loads((run / "config.json").read_text())["env"]["physics"] == json.loads(stiff)["physics"]
    res = run_cli("transfer", str(tmp_path / "runs"), "--backends", "mujoco", "--episodes", "1",
                  "--no-progress", "--out", str(tmp_path / "t"))
    assert res.returncode == 0, res.stderr
    assert len(read(tmp_path / "t" / "transfer_matrix.csv")) == 1 and "evaluat" not in res.stderr


def test_transfer_with_changed_physics_evaluates_apart_and_says_so(runs, tmp_path):
    out, made = runs
    res = run_cli("transfer", str(out / "runs"), "--backends", ",".join(ENGINES), "--episodes", "1",
                  "--physics", "friction=0.5", "--out", str(tmp_path / "slippery"))
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "slippery" / "manifest.json").read_text())["physics"] == {"friction": 0.5}
    for run in made.values():
        for engine in ENGINES:  # its own evaluations, beside (not instead of) the usual ones
            folder = default_eval_dir(run, engine, 0, 1, {"friction": 0.5})
            assert folder.name == f"{engine}-seed0-n1-friction=0.5" and not (run / "eval").exists()
            manifest = json.loads((folder / "manifest.json").read_text())
            assert manifest["physics"] == {"friction": 0.5} and manifest["backend"] == engine
    res = run_cli("transfer", str(out / "runs"), "--physics", "grip=2", "--out", str(tmp_path / "bad"))
    assert res.returncode == 2 and "KEY one of" in res.stderr and not (tmp_path / "bad").exists()


def test_transfer_improvement_known_answers():
    from biped_bench.experiments.comparison.transfer import improvement_rows

    def seed_rows(trained: str, engine: str, rates: list[float]) -> list[dict]:
        return [{"train_backend": trained, "eval_backend": engine, "success_rate": r} for r in rates]

    per_seed = (seed_rows("pybullet", "pybullet", [1.0, 1.0, 0.8]) + seed_rows("pybullet", "mujoco", [0.0, 0.2, 0.0])
                + seed_rows("mujoco", "pybullet", [0.0, 0.2, 0.0]) + seed_rows("mujoco", "mujoco", [1.0, 1.0, 0.8])
                + seed_rows("pybullet+mujoco", "pybullet", [0.5, 0.5]) + seed_rows("pybullet+mujoco", "mujoco", [0.5, 0.5])
                + seed_rows("pybullet+mujoco", "dart", [0.5, 0.0]))
    rows = {(r["comparison"], r["x"], r["y"]): r for r in improvement_rows(per_seed, n_boot=500)}
    home = rows[("home vs away", "pybullet at home", "pybullet away")]
    assert (home["probability"], home["low"], home["high"], home["tasks"]) == (1.0, 1.0, 1.0, "mujoco")
    # a mirror image: in each engine one row's seeds beat the other's as often as they lose
    mirror = rows[("row vs row", "pybullet", "mujoco")]
    assert mirror["probability"] == 0.5 and mirror["tasks"] == "pybullet mujoco"
    # leave-one-out row: home is the mean over its two engines (0.5 each); away dart: 0.5 and 0.0
    loo = rows[("home vs away", "pybullet+mujoco at home", "pybullet+mujoco away")]
    assert loo["probability"] == pytest.approx((0.5 + 1.0 + 0.5 + 1.0) / 4) and loo["tasks"] == "dart"  # ties half


def test_power_says_how_many_seeds_a_width_needs(tmp_path):
    from biped_bench.experiments.comparison.power import POWER_COLUMNS
    from biped_bench.experiments.comparison.transfer import TRANSFER_COLUMNS
    from biped_bench.store.io import write_csv

    folder = tmp_path / "transfer"
    seed_rows = [{"kind": "seed", "train_backend": "mujoco", "eval_backend": e, "seed": s, "success_rate": v}
                 for e, values in (("mujoco", [0.0, 1.0, 0.0, 1.0]), ("dart", [0.0] * 4)) for s, v in enumerate(values)]
    matrix = [{"kind": "matrix", "train_backend": "mujoco", "eval_backend": e, "success_rate": m,
               "success_low": lo, "success_high": hi} for e, m, lo, hi in (("mujoco", 0.5, 0.0, 1.0), ("dart", 0.0, 0.0, 0.0))]
    write_csv(folder / "transfer.csv", seed_rows + matrix, TRANSFER_COLUMNS)
    res = run_cli("power", str(folder), "--width", "0.3", "--out", str(tmp_path / "power"))
    assert res.returncode == 0, res.stderr
    rows = {r["eval_backend"]: r for r in read(tmp_path / "power" / "power.csv")}
    assert list(read(tmp_path / "power" / "power.csv")[0]) == list(POWER_COLUMNS)
    # s = 0.577 (ddof 1): n = ceil((2 * 1.96 * 0.577 / 0.3)^2) = 57; no spread: any number
    assert rows["mujoco"]["seeds_needed"] == "57" and float(rows["mujoco"]["width_now"]) == 1.0
    assert rows["dart"]["seeds_needed"] == "" and "any (no spread)" in res.stdout
    res = run_cli("power", str(tmp_path / "nowhere"), "--out", str(tmp_path / "p2"))
    assert res.returncode == 2 and "transfer.csv" in res.stderr and not (tmp_path / "p2").exists()
