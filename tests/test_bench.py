"""``biped-bench bench``: the whole pipeline, end to end, on a tiny scale."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT, run_cli
from tests.test_sweep import TINY_SET, _train_pids


def test_bench_runs_every_step_and_a_second_run_keeps_them(tmp_path):
    pytest.importorskip("sbx")  # the quick plan trains on SBX
    out = tmp_path / "bench"
    args = ("bench", "--quick", "--out", str(out), "--backends", "mujoco,dart", "--seeds", "0", "--steps", "150",
            "--set", "learning_starts=50", "--set", "net_arch=[16,16]", "--set", "batch_size=32")
    res = run_cli(*args, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    for step in ("curves", "speed", "transfer", "gait"):
        assert (out / step / "manifest.json").exists(), step
    assert sorted(p.name for p in (out / "runs").iterdir() if p.is_dir()) == ["dart-td3-sprint-small-s0",
                                                                              "mujoco-td3-sprint-small-s0"]
    report = (out / "report.md").read_text()
    for section in ("curves", "transfer", "speed", "gait"):
        assert section in report.lower()
    (first,) = json.loads((out / "bench.json").read_text())["sessions"]
    timings = first["timings_s"]
    assert set(timings) == {"sweep", "curves", "speed", "transfer", "gait", "report"}
    # Run again: the runs are skipped and every finished step is kept.
    before = (out / "transfer" / "transfer.csv").read_bytes()
    again = run_cli(*args, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "already finished" in again.stderr
    assert (out / "transfer" / "transfer.csv").read_bytes() == before
    # bench.json keeps both sessions; the total is their sum, and the report shows it.
    bench = json.loads((out / "bench.json").read_text())
    assert [s["ended"] for s in bench["sessions"]] == ["finished", "finished"]
    assert set(bench["sessions"][1]["timings_s"]) == {"sweep", "report"}  # the others were kept
    assert bench["total_s"] == pytest.approx(sum(s["wall_s"] for s in bench["sessions"]))
    assert bench["sessions"][0]["wall_s"] >= sum(timings.values())
    assert "Wall-clock (bench)" in (out / "report.md").read_text() and "over 2 sessions" in (out / "report.md").read_text()


def test_bench_preset_is_checked_before_anything_runs(tmp_path):
    res = run_cli("bench", "--full", "--preset", "nope", "--out", str(tmp_path / "b"))
    assert res.returncode == 2 and "unknown preset 'nope'" in res.stderr and "paper-jax" in res.stderr
    assert not (tmp_path / "b").exists()


@pytest.mark.slow
def test_background_bench_stops_its_training_on_sigterm(tmp_path):
    """Started in the background (SIGINT ignored) and sent SIGTERM mid-training: the bench stops
    its sweep and the sweep's run (marked interrupted, resumable; no training process left
    behind), records the session as interrupted and exits 130. A second bench on the same folder
    meanwhile is refused, naming the one that holds it."""
    out, name = tmp_path / "bench", "mujoco-ddpg-fast-s4"
    args = ("bench", "--full", "--preset", "fast", "--backends", "mujoco", "--seeds", "4", "--steps", "100000",
            "--out", str(out), *TINY_SET)
    proc = subprocess.Popen([sys.executable, "-m", "biped_bench.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    run = out / "runs" / name
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            try:
                state = json.loads((run / "status.json").read_text())
            except (OSError, ValueError):
                state = {}
            if state.get("state") == "running" and _train_pids(name):
                break
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.2)
        second = run_cli(*args, timeout=120)
        assert second.returncode == 1 and "written by a bench" in second.stderr, second.stderr[-2000:]
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-3000:] + stdout[-2000:]
    assert "interrupted" in stderr and "run the same command again" in stderr
    assert json.loads((run / "status.json").read_text())["state"] == "interrupted"
    assert not _train_pids(name)  # the sweep waited for its run to stop: nothing trains on alone
    bench = json.loads((out / "bench.json").read_text())
    (session,) = bench["sessions"]
    assert session["ended"] == "interrupted" and set(session["timings_s"]) == {"sweep"}
    assert 0 < session["timings_s"]["sweep"] <= session["wall_s"] == pytest.approx(bench["total_s"])
    assert not (out / ".bench.lock").exists()


def test_full_plan_is_the_papers_ddpg_on_jax_over_ten_seeds(tmp_path):
    from biped_bench.experiments.training.bench import PLANS, steps_of

    sweep = dict(steps_of(PLANS["full"], tmp_path, None))["sweep"]
    flags = dict(zip(sweep[1::2], sweep[2::2]))  # "sweep", then --flag value pairs (and a lone flag)
    assert (flags["--algos"], flags["--presets"], flags["--seeds"], flags["--steps"]) == ("ddpg", "paper-jax", "0-9", "250000")
    assert flags["--backends"] == "all" and "--stop-on-success" in sweep


def test_a_step_beats_while_it_runs_and_a_session_left_running_reads_as_killed(tmp_path):
    from biped_bench.experiments.training.bench import BENCH_JSON, beating, read_sessions
    from biped_bench.store.io import write_json

    beats = []
    t0 = time.perf_counter()
    with beating(lambda: beats.append(time.perf_counter()), every_s=0.5):
        time.sleep(2.2)  # a step at work
    elapsed = time.perf_counter() - t0
    n = len(beats)
    time.sleep(1.0)
    assert 3 <= n <= elapsed / 0.5 + 1 and len(beats) == n  # it beat meanwhile, and stopped with the block
    write_json(tmp_path / BENCH_JSON, {"total_s": 130.0, "sessions": [
        {"wall_s": 100.0, "ended": "running"}, {"wall_s": 30.0, "ended": "interrupted"}]})
    assert [s["ended"] for s in read_sessions(tmp_path)] == ["killed", "interrupted"]
    assert [s["wall_s"] for s in read_sessions(tmp_path)] == [100.0, 30.0]
