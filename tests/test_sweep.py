"""``biped-bench sweep``: real CLI in subprocesses, real engines, real SB3, local and Ray executors."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from biped_bench.experiments.training.sweep import RunSpec, expand_grid, parse_seeds, run_one
from biped_bench.experiments.training.train import KILL_AFTER_CHECKPOINT_ENV
from tests.committed import committed
from tests.conftest import ROOT, assert_gap_free

TINY_SET = ["--set", "learning_starts=50", "--set", "net_arch=[16,16]", "--set", "batch_size=32"]
TINY = ["--presets", "fast", *TINY_SET, "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100"]
GRID = ["--backends", "mujoco,pybullet", "--seeds", "0-1", "--steps", "200", "--workers", "2", *TINY]
GRID_NAMES = [f"{b}-ddpg-fast-s{s}" for s in (0, 1) for b in ("mujoco", "pybullet")]  # seed-major


def sweep_argv() -> list[str]:
    """The sweep command line: ``biped-bench sweep``."""
    return ["-m", "biped_bench.cli", "sweep"]


def sweep_cmd(*args: str) -> list[str]:
    return [sys.executable, *sweep_argv(), *args]


def run_sweep(*args: str, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(sweep_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def by_name(out: Path) -> dict[str, dict[str, str]]:
    return {r["name"]: r for r in read(out / "sweep.csv")}


def tree_state(folder: Path) -> dict[str, tuple[str, int]]:
    """Relative path -> (sha256, mtime in ns) of every file under ``folder``."""
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def curve(run: Path) -> list[dict[str, str]]:
    """progress.csv without its wall-clock column: what a seeded run must reproduce."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in read(run / "progress.csv")]


def status(run: Path) -> dict:
    return json.loads((run / "status.json").read_text())


# -- fast: parsing and the grid ------------------------------------------------------------

def test_parse_seeds():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("3") == [3]
    assert parse_seeds(" 0-2, 7,1 ") == [0, 1, 2, 7]
    for bad in ("", "4-1", "x", "1.5", "-3", "0-", ","):
        with pytest.raises(ValueError, match="seeds look like 0-4"):
            parse_seeds(bad)


def test_seeds_and_grid_are_bounded():
    """0-9999 for 0-9 would train 10,000 runs until killed: refused, saying the bound."""
    assert len(parse_seeds("0-999")) == 1000
    for bad in ("0-9999", "0-99999999999", ",".join(map(str, range(1001)))):
        with pytest.raises(ValueError, match="at most 1,000"):
            parse_seeds(bad)
    with pytest.raises(ValueError, match=r"the grid is 1,002 runs \(3 engines x 1 algorithms x 1 presets x 334 seeds\): at most 1,000"):
        expand_grid(["mujoco", "dart", "pybullet"], ["ddpg"], ["fast"], range(334))


def test_expand_grid_names_are_deterministic():
    specs = expand_grid(["mujoco", "dart"], ["ddpg", "td3"], ["fast"], [0, 3])
    assert len(specs) == 8 and specs[0] == RunSpec("mujoco", "ddpg", "fast", 0)
    assert specs[0].name == "mujoco-ddpg-fast-s0" and specs[-1].name == "dart-td3-fast-s3"
    # Seed-major: every engine and algorithm of seed 0 before any of seed 3.
    assert [s.name for s in specs[:4]] == ["mujoco-ddpg-fast-s0", "mujoco-td3-fast-s0", "dart-ddpg-fast-s0", "dart-td3-fast-s0"]
    assert [s.name for s in specs] == [s.name for s in expand_grid(["mujoco", "dart"], ["ddpg", "td3"], ["fast"], [0, 3])]
    with pytest.raises(ValueError, match="valid presets are"):
        expand_grid(["mujoco"], ["ddpg"], ["turbo"], [0])


def test_existing_folder_of_another_run_is_not_touched(tmp_path):
    """A folder with this grid point's name but another configuration: failed, nothing started."""
    from biped_bench.store.runs import TrainConfig, create_run

    spec = RunSpec("mujoco", "ddpg", "fast", 0)
    run = create_run(TrainConfig(backend="mujoco", preset="fast", seed=0, total_steps=999), tmp_path, spec.name)
    before = tree_state(run)
    t0 = time.perf_counter()
    row = run_one(spec, tmp_path, 200, ["learning_starts=50"], retries=2)
    assert row["status"] == "failed" and row["attempts"] == 0 and time.perf_counter() - t0 < 2
    assert "total_steps 999 (sweep: 200)" in row["error"] and "learning_starts" in row["error"]
    assert tree_state(run) == before


@pytest.mark.parametrize("done, stopped, expected", [(150, True, "skipped"), (250, True, "failed"),
                                                     (150, False, "failed")])
def test_finished_run_that_stopped_on_success_within_both_budgets_is_skipped(tmp_path, done, stopped, expected):
    """A run that stopped at its first walk before either step budget counts as the grid
    point's finished run whatever its budget said; one that used more steps than the sweep
    allows, or did not stop on success, does not."""
    from biped_bench.store.runs import TrainConfig, create_run
    from biped_bench.store.io import write_json

    spec = RunSpec("mujoco", "ddpg", "fast", 0)
    run = create_run(TrainConfig(backend="mujoco", preset="fast", seed=0, total_steps=999), tmp_path, spec.name)
    write_json(run / "status.json", {"state": "finished", "timesteps": done, "stopped_on_success": stopped})
    before = tree_state(run)
    row = run_one(spec, tmp_path, 200, retries=0)
    assert row["status"] == expected and row["attempts"] == 0, row
    if expected == "failed":
        assert "total_steps 999 (sweep: 200)" in row["error"]
    assert tree_state(run) == before


COMMITTED = committed("time-to-walk/sprint-small/runs")  # 15 finished runs, with policies
# The grid the committed runs were swept with (their config.json's; only these fields are compared).
COMMITTED_GRID = ["--backends", "pybullet", "--algos", "td3", "--presets", "sprint-small", "--steps", "50000"]


def test_refused_grid_writes_nothing(tmp_path):
    """A grid point whose folder holds a finished run of another step budget: the sweep is
    refused (exit 2) before anything starts, and sweep.csv keeps its 15 rows (it was cut to one
    row calling that finished run failed, exit 1)."""
    out = tmp_path / "runs"
    shutil.copytree(COMMITTED, out)
    before = tree_state(out)
    res = run_sweep(*COMMITTED_GRID[:-1], "1000", "--seeds", "0", "--out", str(out), timeout=120)
    assert res.returncode == 2, res.stderr + res.stdout
    assert "pybullet-td3-sprint-small-s0 holds a different run: total_steps 50000 (sweep: 1000)" in res.stderr
    assert "nothing was started or written" in res.stderr
    assert tree_state(out) == before  # sweep.csv and every run untouched, no lock left
    assert len(read(out / "sweep.csv")) == 15


def test_unreadable_sweep_csv_is_refused_not_rewritten(tmp_path):
    """A sweep.csv that cannot be read (a row cut short) would be lost by rewriting it: refused."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.csv").write_text("name,backend,algo\nmujoco-ddpg-fast-s0,mujoco\n")
    before = tree_state(out)
    res = run_sweep("--backends", "mujoco", "--seeds", "0", "--steps", "100", "--out", str(out), *TINY, timeout=120)
    assert res.returncode == 2, res.stderr
    assert "row 2 has the wrong number of fields" in res.stderr and "move it away" in res.stderr, res.stderr
    assert tree_state(out) == before


def test_second_sweep_with_other_seeds_keeps_every_row(tmp_path):
    """A sweep of seed 0 into a folder whose sweep.csv lists 15 runs, then one of seed 1: every
    earlier row stays (in its place), the swept runs' rows are this sweep's."""
    out = tmp_path / "runs"
    shutil.copytree(COMMITTED, out)
    committed = read(COMMITTED / "sweep.csv")
    for seed in ("0", "1"):
        res = run_sweep(*COMMITTED_GRID, "--seeds", seed, "--out", str(out), timeout=120)
        assert res.returncode == 0, res.stderr + res.stdout
    rows = read(out / "sweep.csv")
    assert [r["name"] for r in rows] == [r["name"] for r in committed]
    for r, was in zip(rows, committed):
        if r["name"] in ("pybullet-td3-sprint-small-s0", "pybullet-td3-sprint-small-s1"):
            assert (r["status"], r["attempts"], r["timesteps"]) == ("skipped", "0", was["timesteps"]), r
        else:
            assert r == was
    # A grid point new to the folder is added after them (a finished run copied in, as if
    # trained by hand with the same configuration).
    shutil.copytree(COMMITTED / "pybullet-td3-sprint-small-s2", out / "pybullet-td3-sprint-small-s7")
    config = json.loads((out / "pybullet-td3-sprint-small-s7" / "config.json").read_text())
    config["train"]["seed"] = 7
    (out / "pybullet-td3-sprint-small-s7" / "config.json").write_text(json.dumps(config))
    res = run_sweep(*COMMITTED_GRID, "--seeds", "7", "--out", str(out), timeout=120)
    assert res.returncode == 0, res.stderr + res.stdout
    rows = read(out / "sweep.csv")
    assert [r["name"] for r in rows] == [r["name"] for r in committed] + ["pybullet-td3-sprint-small-s7"]
    assert rows[-1]["status"] == "skipped"


# -- slow: real sweeps ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory) -> Path:
    """2 engines x 2 seeds x 200 steps with the local executor and 2 workers."""
    out = tmp_path_factory.mktemp("local")
    res = run_sweep(*GRID, "--out", str(out))
    assert res.returncode == 0, res.stderr + res.stdout
    return out


@pytest.mark.slow
def test_local_sweep_finishes_every_run_and_a_second_sweep_does_nothing(local_sweep):
    out = local_sweep
    rows = by_name(out)
    assert list(rows) == GRID_NAMES  # grid order
    for name, r in rows.items():
        run = out / name
        assert r["status"] == "finished" and r["attempts"] == "1" and r["error"] == "", r
        assert int(r["timesteps"]) == 200 and r["final_return"] != "" and r["log"] == f"{run.name}/sweep.log"
        assert status(run)["state"] == "finished" and status(run)["timesteps"] == 200
        assert (run / "model.zip").stat().st_size > 1000
        config = json.loads((run / "config.json").read_text())["train"]
        assert (config["backend"], config["seed"], config["total_steps"]) == (r["backend"], int(r["seed"]), 200)
        assert config["overrides"] == {"learning_starts": 50, "net_arch": [16, 16], "batch_size": 32}
        assert "finished: 200 steps" in (run / "sweep.log").read_text()
        assert_gap_free(read(run / "progress.csv"), 200)
    # The same command again finds every run finished: nothing started, nothing touched.
    # (No timing: on a busy machine even doing nothing is slow; that no train process ran shows
    # in the untouched folders, whose sweep.log a train would have appended to.)
    before = {name: tree_state(out / name) for name in GRID_NAMES}
    res = run_sweep(*GRID, "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert {r["status"] for r in by_name(out).values()} == {"skipped"}
    assert all(r["attempts"] == "0" and r["timesteps"] == "200" for r in by_name(out).values())
    assert {name: tree_state(out / name) for name in GRID_NAMES} == before


def _unshare_works() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True).returncode == 0


@pytest.mark.slow
def test_ray_sweep_gives_the_same_runs_as_the_local_one(local_sweep, tmp_path):
    pytest.importorskip("ray")
    if not _unshare_works():
        pytest.skip("needs 'unshare -n' (a private network namespace) so that Ray binds to loopback only")
    out = tmp_path / "ray"
    # Ray in a network namespace that has only loopback: no socket can reach any other address.
    cmd = ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh",
           *sweep_cmd(*GRID, "--executor", "ray", "--out", str(out))]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900,
                         env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    assert res.returncode == 0, res.stderr[-3000:] + res.stdout[-3000:]
    rows = by_name(out)
    assert list(rows) == GRID_NAMES and {r["status"] for r in rows.values()} == {"finished"}
    for name in GRID_NAMES:
        assert set(tree_state(out / name)) == set(tree_state(local_sweep / name)), name
        assert status(out / name)["timesteps"] == 200
        assert status(out / name)["niceness"] == 0  # not Ray's 15, which starves runs on a busy machine
        # Seeded runs: the same learning curve whichever executor ran them.
        assert curve(out / name) == curve(local_sweep / name), name


def _train_pids(run_name: str) -> list[int]:
    """Processes training ``run_name``: a sweep's worker or ``biped-bench train`` (from /proc:
    psutil is not needed)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        # A sweep's training worker (its spec file is named by the run), or 'biped-bench train'.
        trains = b"biped_bench.experiments.training.worker" in argv or (b"biped_bench.cli" in argv and b"train" in argv)
        if trains and any(run_name.encode() in a for a in argv):
            pids.append(int(proc.name))
    return pids


@pytest.mark.slow
def test_killed_training_process_is_resumed_and_finishes(tmp_path):
    out, steps, name = tmp_path / "sweep", 1000, "mujoco-ddpg-fast-s3"
    run = out / name
    # The failpoint SIGKILLs the training process (not the sweep) after its checkpoint of 200
    # steps, wherever the machine's load puts that; the sweep's retry resumes it.
    res = run_sweep("--backends", "mujoco", "--seeds", "3", "--steps", str(steps), "--retries", "2",
                    "--out", str(out), *TINY, env={KILL_AFTER_CHECKPOINT_ENV: "200"}, timeout=420)
    stdout, stderr = res.stdout, res.stderr
    assert res.returncode == 0, stderr + stdout
    row = by_name(out)[name]
    assert row["status"] == "finished" and row["attempts"] == "2", row
    st = status(run)
    assert st["state"] == "finished" and st["timesteps"] == steps
    assert_gap_free(read(run / "progress.csv"), steps)
    log = (run / "sweep.log").read_text()
    assert "== exit code -9" in log and "attempt 2 of 3" in log and f"train --resume {name}" in log
    # It went on from its checkpoint (not from scratch): its later checkpoints count one resume.
    ckpt = json.loads((run / "checkpoints" / "latest.json").read_text())["checkpoint"]
    assert json.loads((run / "checkpoints" / ckpt / "state.json").read_text())["resumes"] == 1


@pytest.mark.slow
def test_background_sweep_stops_cleanly_on_sigterm(tmp_path):
    """Started in the background (SIGINT ignored, as a shell's `&` leaves it) and sent SIGINT,
    then SIGTERM: the SIGINT is ignored (the sweep says SIGTERM stopped it), the sweep stops
    its run (marked interrupted, resumable), writes sweep.csv and exits 130, also when more
    SIGTERMs come while it stops and after it said "interrupted" (the failpoint sends them at
    those points: one there, meeting the default handler, once gave -15 on a loaded machine)."""
    from biped_bench.experiments.training.sweep import SIGNAL_AGAIN_ENV

    out, name = tmp_path / "sweep", "mujoco-ddpg-fast-s4"
    proc = subprocess.Popen(sweep_cmd("--backends", "mujoco", "--seeds", "4", "--steps", "100000", "--out", str(out), *TINY),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, SIGNAL_AGAIN_ENV: "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        deadline = time.time() + 300  # a bound on waiting for the run's first checkpoint, not a timing check
        while time.time() < deadline and not (out / name / "checkpoints" / "latest.json").exists():
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)  # ignored, as in the background: the stop below says SIGTERM (15)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr + stdout
    assert "interrupted (signal 15)" in stderr and "signal 2" not in stderr, stderr
    assert by_name(out)[name]["status"] == "interrupted"
    assert status(out / name)["state"] == "interrupted"
    deadline = time.time() + 30
    while _train_pids(name) and time.time() < deadline:
        time.sleep(0.2)
    assert not _train_pids(name)


def test_sweep_stopped_before_it_began_exits_130_having_made_nothing(tmp_path):
    """A stop signal while the sweep still checks its input (the failpoint sends it at the
    first check): exit 130, nothing made, not a death by signal."""
    from biped_bench.experiments.training.sweep import SIGNAL_AT_START_ENV

    res = run_sweep("--backends", "mujoco", "--seeds", "0", "--steps", "100", "--out", str(tmp_path / "out"), *TINY,
                    env={SIGNAL_AT_START_ENV: "1"}, timeout=120)
    assert res.returncode == 130, res.stderr
    assert "interrupted (signal 15) before the sweep began: nothing was started or written" in res.stderr
    assert not (tmp_path / "out").exists()


CRASHING_PYBULLET = '''\
"""Test double: the real pybullet, whose stepSimulation raises mid-run in the run named by $CRASH_RUN."""
import os
import sys

_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]
del sys.modules["pybullet"]
import pybullet as _real  # the installed one

sys.modules["pybullet"] = _real
if any(os.environ["CRASH_RUN"] in arg for arg in sys.argv):
    _step, _calls = _real.stepSimulation, [0]

    def _crashing_step(*args, **kwargs):
        _calls[0] += 1
        if _calls[0] > 80:  # a few dozen control steps in: inside SB3's training loop
            raise RuntimeError("simulated engine crash")
        return _step(*args, **kwargs)

    _real.stepSimulation = _crashing_step
'''


@pytest.mark.slow
def test_failed_runs_are_recorded_and_the_others_finish(tmp_path):
    from biped_bench import agents
    from biped_bench.store.runs import TrainConfig, create_run

    out = tmp_path / "sweep"
    # pybullet-s1: the engine raises inside training (exit code 1, error in status.json): retried once.
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "pybullet.py").write_text(CRASHING_PYBULLET)
    # mujoco-s1: a run folder whose checkpoint is corrupt (exit code 2): not retried.
    run = create_run(TrainConfig(backend="mujoco", preset="fast", seed=1, total_steps=200,
                                 overrides=agents.parse_overrides(TINY_SET[1::2])), out, "mujoco-ddpg-fast-s1")
    (run / "checkpoints" / "step000000100").mkdir(parents=True)
    (run / "checkpoints" / "step000000100" / "model.zip").write_bytes(b"not a zip file")
    (run / "checkpoints" / "step000000100" / "state.json").write_text('{"timesteps": 100}')
    (run / "checkpoints" / "latest.json").write_text('{"checkpoint": "step000000100", "timesteps": 100}')
    res = run_sweep(*GRID, "--retries", "1", "--out", str(out),
                    env={"PYTHONPATH": f"{shim}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
                         "CRASH_RUN": "pybullet-ddpg-fast-s1"})
    assert res.returncode == 1, res.stderr + res.stdout
    assert "2 run(s) failed" in res.stderr
    rows = by_name(out)
    assert list(rows) == GRID_NAMES
    for name in ("mujoco-ddpg-fast-s0", "pybullet-ddpg-fast-s0"):
        assert rows[name]["status"] == "finished" and status(out / name)["state"] == "finished", rows[name]
    crashed = rows["pybullet-ddpg-fast-s1"]
    assert crashed["status"] == "failed" and crashed["attempts"] == "2", crashed
    assert "RuntimeError: simulated engine crash" in crashed["error"] and "exit code 1" in crashed["error"]
    assert status(out / "pybullet-ddpg-fast-s1")["state"] == "failed"
    corrupt = rows["mujoco-ddpg-fast-s1"]
    assert corrupt["status"] == "failed" and corrupt["attempts"] == "1", corrupt
    # Its checkpoint's model.zip is not what this machine wrote: refused before it is opened.
    assert "is a pickle" in corrupt["error"] and "--trust" in corrupt["error"] and "exit code 2" in corrupt["error"]


@pytest.mark.parametrize("args, message", [
    (["--backends", "mujoco,ode"], "pybullet, mujoco, dart"),
    (["--algos", "ddpg,ppo"], "ddpg, td3, sac"),
    (["--presets", "turbo"], "valid presets are paper, paper-jax, fast"),
    (["--seeds", "5-2"], "seeds look like 0-4"),
    (["--seeds", "one"], "seeds look like 0-4"),
    (["--seeds", "0-9999"], "are 10,000 seeds: at most 1,000"),
    (["--set", "batchsize=3"], "unknown preset field 'batchsize'"),
    (["--executor", "slurm"], "valid executors are local, ray"),
])
def test_bad_input_exits_2_and_creates_nothing(tmp_path, args, message):
    res = run_sweep(*args, "--out", str(tmp_path / "out"), timeout=60)
    assert res.returncode == 2, res.stderr
    assert "error:" in res.stderr and message in res.stderr, res.stderr
    assert not (tmp_path / "out").exists()
