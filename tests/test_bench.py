"""``biped-bench bench``: the whole pipeline, end to end, on a tiny scale."""

from __future__ import annotations

import json

import pytest

from tests.conftest import run_cli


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
    timings = json.loads((out / "bench.json").read_text())["timings_s"]
    assert set(timings) == {"sweep", "curves", "speed", "transfer", "gait", "report"}
    # Run again: the runs are skipped and every finished step is kept.
    before = (out / "transfer" / "transfer.csv").read_bytes()
    again = run_cli(*args, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "already finished" in again.stderr
    assert (out / "transfer" / "transfer.csv").read_bytes() == before


def test_bench_preset_is_checked_before_anything_runs(tmp_path):
    res = run_cli("bench", "--full", "--preset", "nope", "--out", str(tmp_path / "b"))
    assert res.returncode == 2 and "unknown preset 'nope'" in res.stderr and "paper-jax" in res.stderr
    assert not (tmp_path / "b").exists()
