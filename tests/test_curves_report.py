"""``biped-bench curves`` and ``biped-bench report``: statistics on known numbers, bad input,
and one end-to-end pass over real (tiny) training runs."""

from __future__ import annotations

import csv
import json
import struct
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from biped_bench.analysis.stats import bootstrap_ci, iqm
from biped_bench.experiments.comparison import curves as cv
from biped_bench.experiments.engines.check import DIVERGENCE_COLUMNS, MODEL_COLUMNS
from biped_bench.experiments.comparison.curves import CURVES_COLUMNS, FINAL_COLUMNS, FINAL_SEEDS_COLUMNS, curves_command
from biped_bench.cli.publishing import report_command
from biped_bench.experiments.publishing.report import report
from biped_bench.store.runs import PROGRESS_COLUMNS, TrainConfig
from biped_bench.store.io import finish_out_dir, write_csv, write_json
from tests.conftest import run_cli

N_BOOT = 500

# -- helpers ------------------------------------------------------------------------------


def make_run(root: Path, backend: str, seed: int, evals: list[tuple[float, float, float, float, float]], *,
             algo: str = "ddpg", preset: str = "paper", reward: str = "original", total_steps: int = 4000,
             state: str = "finished", stopped_on_success: bool = False) -> Path:
    """A synthetic run folder; evals are (timesteps, wall_s, return, distance_m, success_rate)."""
    run = root / f"{backend}-{algo}-{preset}-s{seed}"
    run.mkdir(parents=True)
    train = asdict(TrainConfig(backend=backend, algo=algo, preset=preset, seed=seed, total_steps=total_steps))
    write_json(run / "config.json", {
        "train": train, "preset": {"batch_size": 64, "reward": reward},
        "env": {"reward": reward, "goal_distance_m": 10.0},
        "versions": {"python": "3.11.7", "stable-baselines3": "2.9.2", "torch": "2.13.0+cpu",
                     "pybullet": "3.2.7", "mujoco": "4.0.1", "dartpy": "6.20.0"},
        "command": f"biped-bench train --backend {backend} --seed {seed}"})
    write_json(run / "status.json", {"state": state, "timesteps": int(evals[-1][0]) if evals else 0,
                                     "stopped_on_success": stopped_on_success})
    rows = []
    for k, (steps, wall, ret, dist, succ) in enumerate(evals):
        # A training episode before every evaluation: curves must read only the eval rows.
        rows.append({"kind": "train", "timesteps": steps - 10, "episode": k + 1, "wall_s": wall - 0.1,
                     "return": -999.0, "length": 10, "distance_m": 99.0, "speed_mps": 0.1, "fell": True,
                     "success_rate": 1.0, "eval_episodes": ""})
        rows.append({"kind": "eval", "timesteps": steps, "episode": k + 1, "wall_s": wall, "return": ret,
                     "length": 100, "distance_m": dist, "speed_mps": 0.2, "fell": 0.0, "success_rate": succ,
                     "eval_episodes": 5})
    write_csv(run / "progress.csv", rows, PROGRESS_COLUMNS)
    return run


STEPS = (1000, 2000, 3000, 4000)
# Per engine and seed: returns at STEPS, success rates at STEPS. Final returns are known:
# mujoco 10, 40, 20, 100 -> sorted 10 20 40 100 -> IQM (20 + 40) / 2 = 30;
# dart -5, 1, 3, 7 -> IQM (1 + 3) / 2 = 2.
DATA = {
    "mujoco": {0: ([-100, -50, 0, 10], [0, 0, 1.0, 1.0]),
               1: ([-90, -20, 30, 40], [0, 1.0, 0.6, 1.0]),
               2: ([-80, -60, -10, 20], [0, 0, 0.2, 0.6]),
               3: ([-70, -40, 50, 100], [0, 0, 0.8, 1.0])},
    "dart": {0: ([-100, -90, -10, -5], [0, 0, 0, 0]),
             1: ([-100, -80, -20, 1], [0, 0, 0, 0]),
             2: ([-100, -70, -30, 3], [0, 0, 0, 0.4]),
             3: ([-100, -60, -40, 7], [0, 0, 0, 0])},
}
FIRST_WALK = {("mujoco", 0): 3000, ("mujoco", 1): 2000, ("mujoco", 3): 4000}


def wall(seed: int, steps: float) -> float:
    return steps / 100 + 0.5 * seed  # seconds; each seed at its own speed


def synthetic_runs(root: Path) -> Path:
    for engine, seeds in DATA.items():
        for seed, (rets, succ) in seeds.items():
            evals = [(s, wall(seed, s), r, r / 10 + 10, p) for s, r, p in zip(STEPS, rets, succ)]
            make_run(root, engine, seed, evals)
    return root


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _app(command, name: str) -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        """a root, so that the command is a sub-command as in biped-bench"""

    app.command(name)(command)
    return app


def _registered(name: str) -> bool:
    from biped_bench import cli

    return any(c.name == name for c in cli.app.registered_commands)


def invoke(name: str, *args: str, in_process: bool = False) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``biped-bench NAME ARGS``: the real command line once the
    lead has registered the command, else the command function in a small typer app."""
    if _registered(name) and not in_process:
        res = run_cli(name, *args)
        return res.returncode, res.stdout, res.stderr
    command = {"curves": curves_command, "report": report_command}[name]
    res = CliRunner().invoke(_app(command, name), [name, *args])
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise res.exception
    return res.exit_code, res.stdout, res.stderr


# -- curves: statistics on known numbers ---------------------------------------------------


def test_final_iqm_interval_and_first_walk(tmp_path):
    runs = synthetic_runs(tmp_path / "runs")
    out = tmp_path / "curves"
    code, stdout, stderr = invoke("curves", str(runs), "--out", str(out), "--n-boot", str(N_BOOT))
    assert code == 0, stdout + stderr
    final = {r["group"]: r for r in read(out / "final.csv")}
    assert list(read(out / "final.csv")[0]) == list(FINAL_COLUMNS)
    assert list(final) == ["mujoco ddpg/paper", "dart ddpg/paper"]  # engines in their fixed order
    for group, want in (("mujoco ddpg/paper", 30.0), ("dart ddpg/paper", 2.0)):
        f = final[group]
        assert f["n_seeds"] == "4" and f["metric"] == "return"
        assert float(f["final_iqm"]) == pytest.approx(want)
        assert float(f["final_iqm_low"]) <= want <= float(f["final_iqm_high"])
        # The interval is the percentile bootstrap over the 4 seeds with the given seed.
        engine = group.split()[0]
        finals = [DATA[engine][s][0][-1] for s in range(4)]
        _, low, high = bootstrap_ci(finals, iqm, n_boot=N_BOOT, seed=0)
        assert (float(f["final_iqm_low"]), float(f["final_iqm_high"])) == pytest.approx((low, high))
        assert float(f["final_mean"]) == pytest.approx(np.mean(finals))
        # distance_m = return / 10 + 10, so the mean final distance follows from the returns.
        assert float(f["final_distance_m_mean"]) == pytest.approx(np.mean(finals) / 10 + 10)
    m, d = final["mujoco ddpg/paper"], final["dart ddpg/paper"]
    assert float(m["final_success_rate_mean"]) == pytest.approx((1.0 + 1.0 + 0.6 + 1.0) / 4)
    assert m["walked"] == "3/4" and m["n_walked"] == "3"
    # Over all 4 seeds, the one that never walked the slowest: median of 2000, 3000, 4000, never.
    assert float(m["median_first_walk_steps"]) == 3500.0
    assert float(m["median_first_walk_wall_s"]) == pytest.approx((wall(0, 3000) + wall(3, 4000)) / 2)
    assert d["walked"] == "0/4" and d["median_first_walk_steps"] == "" and d["median_first_walk_wall_s"] == ""

    seeds = read(out / "final_seeds.csv")
    assert list(seeds[0]) == list(FINAL_SEEDS_COLUMNS) and len(seeds) == 8
    for s in seeds:
        engine, seed = s["group"].split()[0], int(s["seed"])
        assert float(s["final_return"]) == DATA[engine][seed][0][-1]
        assert Path(s["run"]).name == f"{engine}-ddpg-paper-s{seed}"
        walk = FIRST_WALK.get((engine, seed))
        if walk is None:
            assert s["first_walk_steps"] == "" and s["first_walk_wall_s"] == ""
        else:
            assert float(s["first_walk_steps"]) == walk
            assert float(s["first_walk_wall_s"]) == pytest.approx(wall(seed, walk))
    assert "mujoco ddpg/paper" in stdout and "3/4" in stdout  # the printed table

    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["files"]) == ["curves.csv", "curves.png", "final.csv", "final_seeds.csv", "improvement.csv",
                                         "profiles.png"]
    # every MuJoCo seed ends above every DART one; 3 of 4 MuJoCo seeds walked, no DART one did
    imp = {r["score"]: r for r in read(out / "improvement.csv")}
    assert all((r["group_x"], r["group_y"]) == ("mujoco ddpg/paper", "dart ddpg/paper") for r in imp.values())
    assert float(imp["return"]["probability"]) == 1.0
    assert float(imp["first_walk_steps"]["probability"]) == pytest.approx((3 * 4 + 0.5 * 4) / 16)  # ties half
    low, high = float(imp["first_walk_steps"]["low"]), float(imp["first_walk_steps"]["high"])
    assert low < 0.875 < high <= 1.0
    assert "P(mujoco ddpg/paper beats dart ddpg/paper on return) = 1.00" in stdout
    assert manifest["command"].startswith("biped-bench curves") and len(manifest["runs"]) == 8

    # Same inputs and seed: the same bytes.
    out2 = tmp_path / "curves2"
    code, stdout, stderr = invoke("curves", str(runs), "--out", str(out2), "--n-boot", str(N_BOOT))
    assert code == 0, stdout + stderr
    for name in ("curves.csv", "final.csv", "final_seeds.csv", "improvement.csv"):
        assert (out / name).read_bytes() == (out2 / name).read_bytes(), name


def test_curves_csv_mean_is_mean_over_seeds(tmp_path):
    runs = synthetic_runs(tmp_path / "runs")
    out = tmp_path / "curves"
    res = cv.curves([runs], out, metric="return", n_boot=N_BOOT)
    assert len(res["groups"]) == 2
    rows = read(out / "curves.csv")
    assert list(rows[0]) == list(CURVES_COLUMNS)
    steps = [r for r in rows if r["group"] == "mujoco ddpg/paper" and r["axis"] == "steps"]
    # All seeds were evaluated at exactly STEPS, so those are the grid.
    assert [float(r["x"]) for r in steps] == list(STEPS)
    for k, s in enumerate(STEPS):
        r = steps[k]
        want = np.mean([DATA["mujoco"][seed][0][k] for seed in range(4)])
        assert float(r["mean"]) == pytest.approx(want)
        assert float(r["low"]) <= want <= float(r["high"]) and r["n_seeds"] == "4"
    assert float(steps[1]["high"]) > float(steps[1]["low"])  # the seeds differ there: a band
    # Wall-clock axis (s): only the range every seed covers, from the slowest seed's first
    # evaluation to the fastest seed's last one.
    wall_rows = [r for r in rows if r["group"] == "mujoco ddpg/paper" and r["axis"] == "wall_s"]
    xs = [float(r["x"]) for r in wall_rows]
    assert xs[0] == pytest.approx(wall(3, 1000)) and xs[-1] == pytest.approx(wall(0, 4000))
    assert all(b > a for a, b in zip(xs, xs[1:]))
    # At seed 3's first evaluation every other seed is interpolated linearly.
    t = wall(3, 1000)
    want = np.mean([np.interp(t, [wall(s, x) for x in STEPS], DATA["mujoco"][s][0]) for s in range(4)])
    assert float(wall_rows[0]["mean"]) == pytest.approx(want)


def test_stopped_on_success_holds_last_evaluation(tmp_path):
    root = tmp_path / "runs"
    make_run(root, "mujoco", 0, [(1000, 10, -50, 5, 0), (2000, 20, 80, 10, 1.0)], stopped_on_success=True)
    make_run(root, "mujoco", 1, [(1000, 11, -60, 4, 0), (2000, 21, -20, 6, 0), (3000, 31, 0, 8, 0),
                                 (4000, 41, 40, 9, 0)])
    cv.curves([root], tmp_path / "c", n_boot=N_BOOT)
    rows = [r for r in read(tmp_path / "c" / "curves.csv") if r["axis"] == "steps"]
    assert float(rows[-1]["x"]) == 4000  # the curve spans the whole budget, not seed 0's stop
    assert float(rows[-1]["mean"]) == pytest.approx((80 + 40) / 2)
    assert float(rows[2]["x"]) == 3000 and float(rows[2]["mean"]) == pytest.approx((80 + 0) / 2)


def test_distance_metric_and_engine_line_styles(tmp_path):
    root = tmp_path / "runs"
    for preset in ("paper", "fast"):
        for seed in (0, 1):
            make_run(root, "mujoco", seed, [(s, wall(seed, s), s / 100, s / 400 + seed, 0) for s in STEPS],
                     preset=preset)
    make_run(root, "pybullet", 0, [(s, wall(0, s), s / 200, s / 500, 0) for s in STEPS])
    out = tmp_path / "c"
    res = cv.curves([root], out, metric="distance_m", n_boot=N_BOOT, allow_mixed=True)
    assert list(res["groups"]) == ["pybullet ddpg/paper", "mujoco ddpg/fast", "mujoco ddpg/paper"]
    final = {r["group"]: r for r in read(out / "final.csv")}
    assert float(final["mujoco ddpg/fast"]["final_iqm"]) == pytest.approx(np.mean([10, 11]))
    assert (out / "curves.png").stat().st_size > 20_000


# -- curves: bad input -------------------------------------------------------------------


def _no_eval(root: Path) -> None:
    run = make_run(root, "mujoco", 0, [(1000, 10, -50, 5, 0)])
    rows = [r for r in read(run / "progress.csv") if r["kind"] == "train"]
    write_csv(run / "progress.csv", rows, PROGRESS_COLUMNS)


def _ragged(root: Path) -> None:
    run = make_run(root, "mujoco", 0, [(1000, 10, -50, 5, 0)])
    with open(run / "progress.csv", "a") as fh:
        fh.write("eval,2000,3\n")


def _missing_column(root: Path) -> None:
    run = make_run(root, "mujoco", 0, [(1000, 10, -50, 5, 0)])
    rows = read(run / "progress.csv")
    write_csv(run / "progress.csv", rows, [c for c in PROGRESS_COLUMNS if c != "success_rate"])


def _mixed(root: Path) -> None:
    make_run(root, "mujoco", 0, [(1000, 10, -50, 5, 0)], reward="original")
    make_run(root / "other", "mujoco", 1, [(1000, 10, -50, 5, 0)], reward="shaped")


def _same_seed_twice(root: Path) -> None:
    make_run(root / "a", "mujoco", 0, [(1000, 10, -50, 5, 0)])
    make_run(root / "b", "mujoco", 0, [(1000, 10, -40, 5, 0)])


@pytest.mark.parametrize("make, message", [
    (lambda root: root.mkdir(), "no run folders in"),
    (_mixed, "different tasks"),
    (_no_eval, "has no evaluation yet"),
    (_ragged, "progress.csv: row 4 has the wrong number of fields"),
    (_missing_column, "progress.csv: missing columns ['success_rate']"),
    (_same_seed_twice, "more than once"),
], ids=["empty", "mixed-tasks", "no-eval", "ragged-csv", "missing-column", "same-seed-twice"])
def test_curves_bad_input(tmp_path, make, message):
    root = tmp_path / "runs"
    make(root)
    out = tmp_path / "curves"
    code, stdout, stderr = invoke("curves", str(root), "--out", str(out))
    assert code == 2, stdout + stderr
    assert message in stderr, stderr
    assert "no manifest.json was written" in stderr
    assert not (out / "manifest.json").exists()


def test_mixed_tasks_allowed_when_asked(tmp_path):
    _mixed(tmp_path / "runs")
    code, stdout, stderr = invoke("curves", str(tmp_path / "runs"), "--out", str(tmp_path / "c"), "--allow-mixed",
                                  "--n-boot", "50")
    assert code == 0, stdout + stderr
    # Each task is a group of its own, named by what differs (the reward, in env and preset).
    final = {r["group"]: r["n_seeds"] for r in read(tmp_path / "c" / "final.csv")}
    assert final == {'mujoco ddpg/paper [reward="original"]': "1", 'mujoco ddpg/paper [reward="shaped"]': "1"}


def test_one_engine_with_two_physics_settings_makes_two_labelled_groups(tmp_path):
    soft = make_run(tmp_path / "runs" / "soft", "mujoco", 0, [(1000, 10, -50, 5, 0), (2000, 20, 50, 8, 0.4)])
    make_run(tmp_path / "runs" / "soft", "mujoco", 1, [(1000, 10, -40, 5, 0), (2000, 20, 60, 9, 0.6)])
    stiff = make_run(tmp_path / "runs" / "stiff", "mujoco", 0, [(1000, 10, 10, 6, 0.2), (2000, 20, 90, 10, 1)])
    config = json.loads((stiff / "config.json").read_text())
    config["env"]["physics"] = {"mujoco_contact_timeconst_s": 0.002}
    (stiff / "config.json").write_text(json.dumps(config))
    res = cv.curves([tmp_path / "runs"], tmp_path / "c", metric="success_rate", n_boot=N_BOOT, allow_mixed=True)
    assert list(res["groups"]) == ["mujoco ddpg/paper [mujoco_contact_timeconst_s=default]",
                                   "mujoco ddpg/paper [mujoco_contact_timeconst_s=0.002]"]
    final = {r["group"]: r for r in read(tmp_path / "c" / "final.csv")}
    assert final["mujoco ddpg/paper [mujoco_contact_timeconst_s=default]"]["n_seeds"] == "2"
    assert float(final["mujoco ddpg/paper [mujoco_contact_timeconst_s=0.002]"]["final_success_rate_mean"]) == 1
    assert soft.name == stiff.name  # same engine, preset and seed: only the setting tells them apart


def test_curves_unknown_metric_and_missing_path(tmp_path):
    synthetic_runs(tmp_path / "runs")
    code, _, stderr = invoke("curves", str(tmp_path / "runs"), "--out", str(tmp_path / "c"), "--metric", "speed")
    assert code == 2 and "unknown metric 'speed'" in stderr and "distance_m" in stderr
    code, _, stderr = invoke("curves", str(tmp_path / "nowhere"), "--out", str(tmp_path / "c"))
    assert code == 2 and "nowhere: no such file or folder" in stderr
    assert not (tmp_path / "c").exists()  # bad input touches no output
    # transfer finds the missing runs only after making --out ready: it removes the empty folder.
    res = run_cli("transfer", str(tmp_path / "nowhere"), "--out", str(tmp_path / "t"))
    assert res.returncode == 2 and "nowhere: no such file or folder (nothing written to" in res.stderr
    assert not (tmp_path / "t").exists()
    (tmp_path / "kept").mkdir()  # a folder that was there before is left as it was
    res = run_cli("transfer", str(tmp_path / "nowhere"), "--out", str(tmp_path / "kept"))
    assert res.returncode == 2 and (tmp_path / "kept").is_dir()


def test_curves_never_overwrites_and_fails_without_manifest(tmp_path, monkeypatch):
    runs = synthetic_runs(tmp_path / "runs")
    out = tmp_path / "c"
    assert invoke("curves", str(runs), "--out", str(out), "--n-boot", "50")[0] == 0
    before = (out / "final.csv").read_bytes()
    code, _, stderr = invoke("curves", str(runs), "--out", str(out), "--n-boot", "60")
    assert code == 2 and "already holds a finished result" in stderr
    assert (out / "final.csv").read_bytes() == before
    # Bad input is found before --out is touched: the earlier result stays finished.
    (tmp_path / "empty").mkdir()
    code, _, stderr = invoke("curves", str(tmp_path / "empty"), "--out", str(out), "--overwrite")
    assert code == 2 and "no run folders in" in stderr and "still holds its earlier finished result" in stderr
    assert (out / "manifest.json").exists() and (out / "final.csv").read_bytes() == before

    # A failure after the output folder was prepared leaves it without a manifest.
    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(cv, "plot_curves", broken)
    code, _, stderr = invoke("curves", str(runs), "--out", str(out), "--overwrite", in_process=True)
    assert code == 1 and "disk full" in stderr and "no manifest.json was written" in stderr
    assert not (out / "manifest.json").exists()
    monkeypatch.undo()
    code, _, stderr = invoke("curves", str(runs), "--out", str(out), "--overwrite", "--n-boot", "50")
    assert code == 0 and (out / "manifest.json").exists(), stderr


def test_seeds_without_a_common_moment_get_steps_bands_and_their_own_wall_clock_lines(tmp_path):
    """Seed 1's first evaluation comes after seed 0's last (a busy machine, or two machines): no
    moment has both, so the wall-clock axis has no mean (no wall rows, each seed drawn on its own)
    while the steps axis still averages them."""
    runs = tmp_path / "runs"
    make_run(runs, "mujoco", 0, [(s, s / 1000, -s / 100, 1.0, 0.0) for s in STEPS])   # 1-4 s
    make_run(runs, "mujoco", 1, [(s, 10 + s / 1000, -s / 50, 1.0, 0.0) for s in STEPS])  # 11-14 s
    out = tmp_path / "c"
    code, stdout, stderr = invoke("curves", str(runs), "--out", str(out), "--n-boot", "50")
    assert code == 0, stdout + stderr
    rows = read(out / "curves.csv")
    assert {r["axis"] for r in rows} == {"steps"}
    at = {float(r["x"]): float(r["mean"]) for r in rows}
    assert at[4000.0] == pytest.approx((-40 - 80) / 2)  # the mean over both seeds at each step
    assert (out / "curves.png").stat().st_size > 20_000


# -- end to end on real runs ---------------------------------------------------------------


def test_curves_and_report_on_real_tiny_runs(tmp_path):
    runs = tmp_path / "results" / "runs"
    for seed in (0, 1):
        res = run_cli("train", "--backend", "mujoco", "--steps", "300", "--seed", str(seed), "--out", str(runs),
                      "--preset", "fast", "--set", "learning_starts=50", "--set", "net_arch=[16,16]",
                      "--set", "batch_size=32", "--eval-every", "100", "--eval-episodes", "1",
                      "--checkpoint-every", "100", "--no-progress", timeout=300)
        assert res.returncode == 0, res.stderr + res.stdout
    out = tmp_path / "results" / "curves"
    code, stdout, stderr = invoke("curves", str(runs), "--out", str(out), "--n-boot", "200")
    assert code == 0, stdout + stderr
    seeds = read(out / "final_seeds.csv")
    assert sorted(int(s["seed"]) for s in seeds) == [0, 1]
    for s in seeds:
        evals = [r for r in read(out / s["run"] / "progress.csv") if r["kind"] == "eval"]  # relative to final_seeds.csv
        assert float(s["final_return"]) == pytest.approx(float(evals[-1]["return"]))
        assert int(s["final_steps"]) == int(float(evals[-1]["timesteps"])) and s["run_state"] == "finished"
    final = read(out / "final.csv")
    assert len(final) == 1 and final[0]["group"] == "mujoco ddpg/fast" and final[0]["n_seeds"] == "2"
    assert (out / "curves.png").stat().st_size > 20_000

    code, stdout, stderr = invoke("report", str(tmp_path / "results"), "--out", str(tmp_path / "results"))
    assert code == 0, stdout + stderr
    md = (tmp_path / "results" / "report.md").read_text()
    versions = json.loads(next(runs.iterdir()).joinpath("config.json").read_text())["versions"]
    assert "mujoco ddpg/fast" in md and f"All 2 runs: Python {versions['python']}, SB3 {versions['stable-baselines3']}, " \
        f"torch {versions['torch']}" in md
    assert "runs/mujoco-ddpg-fast-s0" in md and "learning_starts=50" in md


# -- report -------------------------------------------------------------------------------


def tiny_png() -> bytes:
    """A valid 1x1 white PNG, written by hand (no plotting needed)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00\xff\xff\xff")) + chunk(b"IEND", b""))


def fake_check(out: Path) -> None:
    out.mkdir(parents=True)
    model = [{"engine": e, "quantity": "mass_kg", "item": "waist", "urdf": 0.36416, "loaded": 0.36416,
              "rel_diff": 0.0, "ok": 1} for e in ("pybullet", "mujoco", "dart")]
    model.append({"engine": "dart", "quantity": "limits", "item": "hipR", "urdf": "[-1, 1]", "loaded": "[-1, 2]",
                  "rel_diff": 1.0, "ok": 0})
    div = []
    for pair, dz in (("pybullet-mujoco", (0.001, 0.004, 0.002)), ("mujoco-dart", (0.0, 0.0005, 0.03))):
        for k, z in enumerate(dz):
            row = {"t_s": 0.25 * (k + 1), "pair": pair, "dz_m": z, "dx_m": z / 2, "max_joint_rad": 10 * z}
            row.update({c: 0.0 for c in DIVERGENCE_COLUMNS if c.startswith("d_") and c not in row})
            div.append(row)
    files = [write_csv(out / "model.csv", model, MODEL_COLUMNS), write_csv(out / "divergence.csv", div,
                                                                           DIVERGENCE_COLUMNS)]
    (out / "replay.png").write_bytes(tiny_png())
    finish_out_dir(out, "biped-bench check --out results/check --steps 3", files + [out / "replay.png"])


def fake_transfer(out: Path) -> None:
    from biped_bench.experiments.comparison.transfer import MATRIX_COLUMNS

    out.mkdir(parents=True)
    row = {c: "" for c in MATRIX_COLUMNS}
    row.update(train_backend="mujoco", eval_backend="dart", n_seeds=4, episodes=40, success_rate=0.5,
               success_low=0.2, success_high=0.8, distance_m=7.25, distance_low=5.0, distance_high=9.5,
               **{"return": 100.0}, return_low=80.0, return_high=120.0)  # no gap: not evaluated at home
    files = [write_csv(out / "transfer_matrix.csv", [row], MATRIX_COLUMNS)]
    finish_out_dir(out, "biped-bench transfer results/runs --out results/transfer", files)


def test_report_sections_and_self_contained_html(tmp_path):
    results = tmp_path / "results"
    runs = synthetic_runs(results / "runs")
    cv.curves([runs], results / "curves", n_boot=N_BOOT, command="biped-bench curves results/runs")
    fake_check(results / "check")
    fake_transfer(results / "transfer")
    (results / "half").mkdir()
    (results / "half" / "speed.csv").write_text("engine\nmujoco\n")  # unfinished: no manifest
    evaluation = results / "evals" / "mujoco-seed0-n1"  # a result of no section of its own
    evaluation.mkdir(parents=True)
    finish_out_dir(evaluation, "biped-bench eval runs/x --episodes 1",
                   [write_csv(evaluation / "eval.csv", [{"episode": 0}], ["episode"])])
    res = report(results, embed=True)  # the default links the figures: tests/test_report_safety.py
    assert res["sections"]["check"] == 1 and res["sections"]["curves"] == 1 and res["sections"]["speed"] == 0
    assert res["sections"]["transfer"] == 1
    md = (results / "report.md").read_text()
    for text in ("## Model check and cross-engine replay (check)", "## Learning curves and final performance (curves)",
                 "## Runs: configurations and versions", "biped-bench check --out results/check --steps 3",
                 "biped-bench curves results/runs", "![", "curves/curves.png", "check/replay.png"):
        assert text in md, text
    assert "| mujoco | dart | 4 | 40 | 50% [20%, 80%] | 7.25 [5, 9.5] | 100 [80, 120] | - | - |" in md
    for kind in ("speed", "gait"):
        assert f"not in this folder: no finished {kind} result" in md
        assert f"({kind}): not in this folder" in md
    # The check summary: one value differs; the largest divergence per pair.
    assert "| dart | 2 | 1 | 1.0e+00 | 1 DIFFER |" in md and "| mujoco | 1 | 0 | 0.0e+00 | match |" in md
    assert "| pybullet-mujoco | 0.75 | 4.00e-03 | 4.00e-03 | 2.00e-03 | 4.00e-02 | 4.00e-02 |" in md
    assert "| mujoco-dart | 0.75 | 5.00e-04 | 3.00e-02 |" in md
    # The curves table: the mujoco IQM of 30 and its walks; the runs table with versions.
    assert "| mujoco ddpg/paper | 4 | 30 [" in md and "3/4" in md
    # Rates as whole percentages, their intervals at the same precision: the mean final success
    # rate (mujoco 1, 1, 0.6, 1 -> 90 %; dart 0, 0, 0.4, 0 -> 10 %) and each seed's.
    assert " | 90% | 3/4 |" in md and " | 10% | 0/4 |" in md
    assert "| mujoco ddpg/paper | 2 | 20 | 12 | 60% |" in md and "| dart ddpg/paper | 2 | 3 | 10.3 | 40% |" in md
    assert "All 8 runs: Python 3.11.7, SB3 2.9.2, torch 2.13.0+cpu, gymnasium ?, pybullet 3.2.7" in md
    assert "runs/dart-ddpg-paper-s3" in md and "| 2.9.2 |" not in md
    assert "Unfinished results (no manifest.json), not shown: half" in md
    assert "| evals/mujoco-seed0-n1 | biped-bench eval runs/x --episodes 1 | eval.csv |" in md

    page = (results / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == 3  # curves, profiles, transfer
    assert 'src="http' not in page and "<link" not in page and "<script" not in page and "url(" not in page
    assert "not in this folder" in page and "4.00e-03" in page
    # A derived view: a second report overwrites the first. Runs that disagree on a version get
    # the versions as columns, one row per run.
    config = json.loads((runs / "dart-ddpg-paper-s3" / "config.json").read_text())
    config["versions"]["torch"] = "2.14.0+cpu"
    (runs / "dart-ddpg-paper-s3" / "config.json").write_text(json.dumps(config))
    assert report(results)["md"] == results / "report.md"
    md = (results / "report.md").read_text()
    assert "All 8 runs" not in md and md.count("| 2.9.2 | 2.13.0+cpu |") == 7 and "| 2.9.2 | 2.14.0+cpu |" in md


def test_report_bad_folders(tmp_path):
    with pytest.raises(ValueError, match="no such folder"):
        report(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="nothing to report"):
        report(tmp_path / "empty")
    code, _, stderr = invoke("report", str(tmp_path / "empty"))
    assert code == 2 and "nothing to report" in stderr
    assert not (tmp_path / "empty" / "report.md").exists()


def test_report_into_another_folder_links_images(tmp_path):
    fake_check(tmp_path / "results" / "check")
    res = report(tmp_path / "results", tmp_path / "pages")
    md = res["md"].read_text()
    assert "](../results/check/replay.png)" in md and "Runs: not in this folder" in md
    assert not (tmp_path / "results" / "report.md").exists()


def test_a_saved_figure_is_the_same_picture_without_its_alpha_channel(tmp_path):
    # save_figure drops the alpha channel of an opaque figure (about 10 % fewer bytes): not a pixel may change.
    import io

    import matplotlib.figure
    from PIL import Image

    from biped_bench.store.io import save_figure

    fig = matplotlib.figure.Figure(figsize=(3, 2))
    ax = fig.subplots()
    ax.plot([0, 1, 2], [0, 1, 0.5], color="tab:orange")
    ax.fill_between([0, 1, 2], [0, 0.5, 0], [0.5, 1, 1], alpha=0.2)
    raw = io.BytesIO()
    fig.savefig(raw, format="png", dpi=120, bbox_inches="tight")
    saved = Image.open(save_figure(fig, tmp_path / "f.png"))
    assert saved.mode == "RGB"
    assert np.array_equal(np.asarray(saved), np.asarray(Image.open(raw).convert("RGB")))
    assert (tmp_path / "f.png").stat().st_size < len(raw.getvalue())
