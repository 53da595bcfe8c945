"""Run folders anyone can share and trust: one writer, live from dead, resumes that lose
nothing, bad input refused before anything is written, no absolute path in any file.

Real engines, real SB3, the real CLI in subprocesses."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from biped_bench.store import runs
from tests.conftest import ROOT, assert_gap_free, run_cli, train_and_kill

TINY = ["--preset", "fast", "--set", "learning_starts=50", "--set", "net_arch=[16,16]", "--set", "batch_size=32",
        "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100", "--no-progress"]


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def start_train(*args: str, cwd: Path = ROOT) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "biped_bench.cli", "train", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONHASHSEED": "0"})


def wait_for(condition, proc: subprocess.Popen | None = None, timeout: float = 240) -> None:
    deadline = time.time() + timeout
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended early ({proc.returncode}): {proc.stderr.read()}")
        assert time.time() < deadline, "timed out"
        time.sleep(0.2)


def checkpoint_steps(run: Path) -> int:
    try:
        return json.loads((run / "checkpoints" / "latest.json").read_text())["timesteps"]
    except (OSError, ValueError, KeyError):
        return 0


def kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)


def test_second_resume_is_refused_while_the_first_trains_and_a_killed_run_reads_dead(tmp_path):
    first = start_train("--backend", "mujoco", "--steps", "100000", "--out", str(tmp_path), "--name", "r", *TINY)
    run = tmp_path / "r"
    try:
        wait_for(lambda: checkpoint_steps(run) >= 100, first)
        assert runs.run_state(run) == "running"
        holder = runs.lock_holder(run)
        assert holder["pid"] == first.pid and "train" in holder["command"]
        before = read(run / "progress.csv")
        second = run_cli("train", "--resume", str(run), "--no-progress")
        assert second.returncode == 2, second.stderr
        assert "being trained by another process" in second.stderr and f"pid {first.pid}" in second.stderr
        assert first.poll() is None  # the first goes on, untouched
        assert len(read(run / "progress.csv")) >= len(before)
    finally:
        kill(first)
    # Killed without a chance to say so: status.json still says running, but nobody holds it.
    assert runs.read_status(run)["state"] == "running"
    assert runs.run_state(run) == "dead"
    assert runs.lock_holder(run) is None


def test_interrupted_checkpoint_write_is_cleaned_and_resume_after_a_first_walk_finishes(tmp_path):
    # A goal 1 cm away is walked at once: the run first walks at its first evaluation.
    res = run_cli("train", "--backend", "pybullet", "--steps", "400", "--out", str(tmp_path), "--name", "r",
                  "--goal-distance", "0.01", *TINY)
    assert res.returncode == 0, res.stderr
    run = tmp_path / "r"
    status = runs.read_status(run)
    assert isinstance(status["first_walk_timesteps"], int) and status["first_walk_timesteps"] <= 400
    # Make it a run interrupted after its last checkpoint, with a checkpoint write cut short.
    ckpt = runs.latest_checkpoint(run)
    runs.set_status(run, "interrupted", timesteps=checkpoint_steps(run))
    for name in ("model.zip", "policy.json", "policy.npz"):
        (run / name).unlink()
    debris = run / "checkpoints" / ".tmp-step000000999"
    debris.mkdir()
    (debris / "model.zip").write_bytes(b"half a zip")
    (run / ".status.json.abc.tmp").write_text("{")
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 0, res.stderr + res.stdout  # was: ValueError: Unknown format code 'f' ... 'str'
    assert "first walked the goal" in res.stdout
    assert not debris.exists() and not (run / ".status.json.abc.tmp").exists()
    status = runs.read_status(run)
    assert status["state"] == "finished" and status["timesteps"] == 400 and ckpt.exists()
    walk = runs.first_walk(runs.read_progress(run))
    assert status["first_walk_timesteps"] == walk["timesteps"] and isinstance(status["first_walk_wall_s"], float)
    assert_gap_free(read(run / "progress.csv"), 400)


def test_a_killed_sprint_small_run_with_train_freq_8_resumes_gap_free(tmp_path):
    pytest.importorskip("sbx")
    args = ["--algo", "td3", "--preset", "sprint-small", "--set", "learning_starts=50",
            "--set", "net_arch=[16,16]", "--set", "batch_size=32"]
    total = 800
    args += ["--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100", "--no-progress"]
    train_and_kill(["--backend", "mujoco", "--steps", str(total), "--out", str(tmp_path), "--name", "r", *args],
                   tmp_path, after_steps=300)
    run = tmp_path / "r"
    # Checkpoints fall between rollouts of 8 steps, mostly inside an episode: the resumed run
    # records the episode it cut as a train row ending at the checkpoint.
    ckpt = checkpoint_steps(run)
    assert ckpt % 8 == 0
    before = [r for r in runs.read_progress(run, until_steps=ckpt) if r["kind"] == "train"]
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 0, res.stderr
    assert runs.read_status(run)["timesteps"] == total
    rows = read(run / "progress.csv")
    assert_gap_free(rows, total)
    train = [r for r in rows if r["kind"] == "train"]
    assert [r["timesteps"] for r in train[:len(before)]] == [str(r["timesteps"]) for r in before]
    if not before or before[-1]["timesteps"] < ckpt:
        cut = train[len(before)]
        assert int(cut["timesteps"]) == ckpt and int(cut["fell"]) == 0
        assert int(cut["length"]) == ckpt - (before[-1]["timesteps"] if before else 0)


def test_an_error_that_says_it_was_recorded_is_recorded_and_a_broken_progress_csv_changes_nothing(tmp_path):
    res = run_cli("train", "--backend", "mujoco", "--steps", "300", "--out", str(tmp_path), "--name", "r", *TINY)
    assert res.returncode == 0, res.stderr
    run = tmp_path / "r"
    runs.set_status(run, "interrupted", timesteps=checkpoint_steps(run))
    for name in ("model.zip", "policy.json", "policy.npz"):
        (run / name).unlink()
    # A NaN in progress.csv: the folder is refused as it is (exit 2), naming the file and line.
    good = (run / "progress.csv").read_text()
    lines = good.splitlines()
    fields = lines[1].split(",")
    fields[3] = "nan"
    (run / "progress.csv").write_text("\n".join([lines[0], ",".join(fields), *lines[2:]]) + "\n")
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 2 and "progress.csv, line 2: wall_s is nan" in res.stderr, res.stderr
    assert runs.read_status(run)["state"] == "interrupted"
    # A failure while training (here its checkpoints cannot be written): recorded, as it says.
    (run / "progress.csv").write_text(good)
    runs.set_status(run, "created", timesteps=0)
    subprocess.run(["rm", "-r", str(run / "checkpoints")], check=True)
    (run / "checkpoints").write_text("in the way")
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 1, res.stderr
    assert "recorded in" in res.stderr
    status = runs.read_status(run)
    assert status["state"] == "failed" and "FileExistsError" in status["error"]


BAD_SETTINGS = [
    ({"env": {"physics": {"friction": -1}}}, "friction=-1: out of range"),
    ({"env": {"physics": {"friction": float("nan")}}}, "finite numbers"),
    ({"env": {"physics": {"gravity_mps2": -9.81}}}, "allow_upward_gravity"),
    ({"env": {"physics": {"gravity_mps2": 1e308}}}, "gravity_mps2=1e+308: out of range"),
    ({"env": {"physics": {"stiffness": 3}}}, "unknown physics setting 'stiffness'"),
    ({"batch_size": "abc"}, "batch_size='abc': expected an integer"),
    ({"batch_size": 0}, "batch_size"),
]


@pytest.mark.parametrize("overrides,message", BAD_SETTINGS, ids=[m for _, m in BAD_SETTINGS])
def test_a_bad_setting_is_refused_before_a_run_folder_is_made(tmp_path, overrides, message):
    config = runs.TrainConfig(backend="mujoco", preset="fast", overrides=overrides)
    with pytest.raises(ValueError, match=None) as info:
        runs.create_run(config, tmp_path / "runs")
    assert message in str(info.value)
    assert not (tmp_path / "runs").exists()


def test_bad_values_exit_2_with_a_message_before_anything_is_written(tmp_path):
    out = tmp_path / "runs"
    for extra, message in ((["--set", 'env={"physics": {"friction": -1}}'], "friction=-1: out of range"),
                           (["--set", "batch_size=abc"], "batch_size='abc': expected an integer"),
                           (["--goal-distance", "nan"], "goal_distance_m")):
        res = run_cli("train", "--backend", "mujoco", "--out", str(out), *extra, "--no-progress")
        assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr, (extra, res.stderr)
    assert not out.exists()
    afile = tmp_path / "a-file"
    afile.write_text("x")
    for command, target, message in (("train", afile, "is not a folder"), ("check", Path("/"), "filesystem root")):
        res = run_cli(command, "--out", str(target))
        assert res.returncode == 2 and message in res.stderr, res.stderr
    assert afile.read_text() == "x"
    for argv in (["sweep", "--seeds", "0-100000000", "--out", str(out)],
                 ["transfer", str(tmp_path), "--train", "--seeds", "0-100000000", "--out", str(tmp_path / "t")]):
        res = run_cli(*argv, timeout=60)
        assert res.returncode == 2 and "at most 1,000 " in res.stderr, (argv, res.stderr)
    assert not out.exists() and not (tmp_path / "t").exists()


def test_a_config_naming_an_unknown_engine_and_nan_in_progress_are_refused(tmp_path):
    res = run_cli("train", "--backend", "dart", "--steps", "200", "--out", str(tmp_path / "runs"), "--name", "r", *TINY)
    assert res.returncode == 0, res.stderr
    run = tmp_path / "runs" / "r"
    clone = tmp_path / "runs" / "odd"
    subprocess.run(["cp", "-r", str(run), str(clone)], check=True)
    config = json.loads((clone / "config.json").read_text())
    config["train"]["backend"] = "ode"
    (clone / "config.json").write_text(json.dumps(config))
    res = run_cli("transfer", str(tmp_path / "runs"), "--episodes", "1", "--out", str(tmp_path / "t"))
    assert res.returncode == 2 and "unknown" in res.stderr and "ode" in res.stderr and "odd" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "t" / "manifest.json").exists()
    assert not (tmp_path / "t" / "transfer.csv").exists()
    # inf in a progress.csv: an error naming the file and the line, no finished curve of nan.
    lines = (run / "progress.csv").read_text().splitlines()
    fields = lines[3].split(",")
    fields[4] = "inf"
    lines[3] = ",".join(fields)
    (run / "progress.csv").write_text("\n".join(lines) + "\n")
    res = run_cli("curves", str(run), "--out", str(tmp_path / "c"))
    assert res.returncode == 2 and "progress.csv, line 4: return is inf" in res.stderr, res.stderr
    assert not (tmp_path / "c" / "manifest.json").exists()


def test_no_written_file_holds_an_absolute_path(tmp_path):
    """Train (through a sweep), evaluate, transfer, curves, gait and report, run from a working
    folder with absolute paths on the command line: no file anywhere names where they ran."""
    work = tmp_path / "work"
    work.mkdir()
    argv = ["sweep", "--backends", "pybullet", "--seeds", "0", "--steps", "200", "--out", str(work / "sweep"),
            "--presets", "fast", "--set", "learning_starts=50", "--set", "net_arch=[16,16]", "--set", "batch_size=32",
            "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100"]
    res = run_cli(*argv, cwd=work)
    assert res.returncode == 0, res.stderr
    run = work / "sweep" / "pybullet-ddpg-fast-s0"
    for args in (["eval", str(run), "--episodes", "1", "--out", str(work / "eval")],
                 ["transfer", str(work / "sweep"), "--episodes", "1", "--backends", "pybullet,mujoco",
                  "--out", str(work / "transfer")],
                 ["curves", str(work / "sweep"), "--out", str(work / "curves")],
                 ["gait", str(run), "--out", str(work / "gait")],
                 ["report", str(work)]):
        res = run_cli(*args, cwd=work)
        assert res.returncode == 0, (args, res.stderr)
    needles = [str(tmp_path).encode(), str(ROOT).encode(), os.path.realpath(tmp_path).encode()]
    default_out = Path(os.environ["BIPED_BENCH_OUT"])
    for folder in (work, default_out):
        for path in folder.rglob("*"):
            if path.is_file():
                data = path.read_bytes()
                assert not any(n in data for n in needles), f"{path} holds an absolute path"
    row = read(work / "sweep" / "sweep.csv")[0]
    assert row["log"] == "pybullet-ddpg-fast-s0/sweep.log" and (work / "sweep" / row["log"]).is_file()
    manifest = json.loads((work / "curves" / "manifest.json").read_text())
    assert [(work / "curves" / r).resolve() for r in manifest["runs"]] == [run.resolve()]


# -- a shared run is data: no pickle of another machine is opened --------------------------

@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("finished")
    res = run_cli("train", "--backend", "mujoco", "--steps", "300", "--seed", "4", "--out", str(out), "--name", "r",
                  *TINY)
    assert res.returncode == 0, res.stderr
    return out / "r"


def test_replaying_a_shared_run_never_opens_its_pickles(finished_run, tmp_path):
    from tests.payloads import malicious_model_zip

    shared = tmp_path / "r"
    subprocess.run(["cp", "-r", str(finished_run), str(shared)], check=True)
    marker = tmp_path / "payload-ran"
    malicious_model_zip(shared / "model.zip", marker)
    for argv in (["eval", str(shared), "--episodes", "1", "--out", str(tmp_path / "e")],
                 ["transfer", str(shared), "--episodes", "1", "--backends", "mujoco", "--out", str(tmp_path / "t")],
                 ["gait", str(shared), "--out", str(tmp_path / "g")]):
        res = run_cli(*argv)
        assert res.returncode == 0, (argv, res.stderr)
        assert not marker.exists(), f"{argv[0]} ran the pickle"
    # The same run without its exported policy (as older runs are): model.zip is refused...
    for name in ("policy.json", "policy.npz"):
        (shared / name).unlink()
    res = run_cli("eval", str(shared), "--episodes", "1", "--out", str(tmp_path / "e2"))
    assert res.returncode == 2 and "--trust" in res.stderr and "model.zip" in res.stderr, res.stderr
    assert not marker.exists() and not (tmp_path / "e2").exists()
    # ...unless asked: then it is opened (and here, being crafted, runs its payload).
    res = run_cli("eval", str(shared), "--episodes", "1", "--out", str(tmp_path / "e3"), "--trust")
    assert marker.exists()


def test_resuming_with_a_replay_buffer_this_machine_did_not_write_is_refused(finished_run, tmp_path):
    from tests.payloads import malicious_pickle

    shared = tmp_path / "r"
    subprocess.run(["cp", "-r", str(finished_run), str(shared)], check=True)
    runs.set_status(shared, "interrupted", timesteps=checkpoint_steps(shared))
    marker = tmp_path / "payload-ran"
    malicious_pickle(runs.latest_checkpoint(shared) / "replay_buffer.pkl", marker)
    res = run_cli("train", "--resume", str(shared), "--no-progress")
    assert res.returncode == 2 and "replay_buffer.pkl" in res.stderr and "--trust" in res.stderr, res.stderr
    assert not marker.exists()
    assert runs.read_status(shared)["state"] == "interrupted"


def test_the_exported_policy_acts_as_the_model_does(finished_run):
    import numpy as np

    from biped_bench.agents import algorithm_class
    from biped_bench.agents.policy import load_policy

    policy = load_policy(finished_run)
    model = algorithm_class("ddpg").load(finished_run / "model.zip", device="cpu")
    obs = np.random.default_rng(0).uniform(-2, 2, size=(200, 12)).astype(np.float32)
    for o in obs:
        assert np.array_equal(policy(o), model.predict(o, deterministic=True)[0])
    status = runs.read_status(finished_run)
    from biped_bench.agents.policy import sha256_file

    assert status["policy"]["sha256"] == sha256_file(finished_run / "policy.npz")


def test_a_second_sweep_into_the_same_folder_is_refused_and_each_run_trains_once(tmp_path):
    out = tmp_path / "sweep"
    argv = [sys.executable, "-m", "biped_bench.cli", "sweep", "--backends", "mujoco", "--seeds", "0-1",
            "--steps", "600", "--workers", "1", "--presets", "fast", "--set", "learning_starts=50",
            "--set", "net_arch=[16,16]", "--set", "batch_size=32", "--eval-every", "300", "--eval-episodes", "1",
            "--checkpoint-every", "300", "--out", str(out)]
    first = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: (out / "mujoco-ddpg-fast-s0" / "status.json").exists(), first)
        second = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert second.returncode == 2, second.stderr
        assert "being written by a sweep" in second.stderr and f"pid {first.pid}" in second.stderr
        _, stderr = first.communicate(timeout=600)
        assert first.returncode == 0, stderr
    finally:
        kill(first)
    rows = {r["name"]: r for r in read(out / "sweep.csv")}
    for seed in (0, 1):
        name = f"mujoco-ddpg-fast-s{seed}"
        assert rows[name]["status"] == "finished" and rows[name]["attempts"] == "1"
        log = (out / name / "sweep.log").read_text()
        assert log.count("== biped-bench sweep: attempt") == 1  # trained once, by the first sweep
    assert not (out / ".sweep.lock").exists()


def test_output_to_a_pipe_is_not_cut_at_80_columns_and_version_drift_is_said(finished_run, tmp_path):
    res = run_cli("transfer", "--help")
    assert res.returncode == 0 and max(map(len, res.stdout.splitlines())) > 100
    assert "Evaluate with a physics setting changed in every engine, e.g. --physics friction=0.6" in res.stdout
    shared = tmp_path / "r"
    subprocess.run(["cp", "-r", str(finished_run), str(shared)], check=True)
    config = json.loads((shared / "config.json").read_text())
    config["versions"]["mujoco"] = "0.0.1"
    (shared / "config.json").write_text(json.dumps(config))
    res = run_cli("eval", str(shared), "--episodes", "1", "--out", str(tmp_path / "e"))
    assert res.returncode == 0, res.stderr
    assert "mujoco 0.0.1 (now " in res.stderr
    wide = [line for line in res.stdout.splitlines() if "trained on mujoco, evaluated on mujoco" in line]
    assert wide and str(tmp_path / "e") in res.stdout  # the table's title and the path, whole


def test_cpu_description_names_the_model_and_widest_vector_isa_and_drift_sees_another_cpu():
    info = ("processor\t: 0\nmodel name\t: AMD EPYC 9R14\nflags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512bw\n\n"
            "processor\t: 1\nmodel name\t: AMD EPYC 9R14\nflags\t\t: fpu\n")
    assert runs.cpu_description(info) == "AMD EPYC 9R14, avx512f"
    assert runs.cpu_description("model name : Old Xeon\nflags : sse4_2 avx\n") == "Old Xeon, avx"
    now = runs.versions()
    assert now[runs.CPU_KEY] == runs.cpu_description()
    other = {**now, runs.CPU_KEY: "Some Other CPU, avx2"}
    assert runs.version_drift(other) == [f"cpu Some Other CPU, avx2 (now {now[runs.CPU_KEY]})"]
    assert runs.version_drift(now) == []
