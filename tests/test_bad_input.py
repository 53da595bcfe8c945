"""Bad input and a bad machine get a one-line message, never a traceback (issue 25).

A ``--set`` too deep to parse or beyond the bounds of what anyone trains; a full or read-only
disk under eval, transfer, pack, report and video; a broken manifest.json or config.json; a
negative ``video --seed``; a pack that is interrupted or killed. The real CLI in a subprocess
each time, real engines, a real full disk (:mod:`tests.faults`).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import pytest

from biped_bench import agents
from tests.conftest import ROOT, run_cli

# A committed run with its policy (td3/sprint-small, a 128x128 net: replayed from policy.json).
RUN = ROOT / "results" / "time_to_walk" / "sprint-small" / "runs" / "mujoco-td3-sprint-small-s0"


def one_line_error(res, *needles: str) -> str:
    """The command's error: one line on stderr, no traceback, holding every needle."""
    text = res.stderr
    assert "Traceback" not in text, text
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, text
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


# -- 3. upper bounds of --set ------------------------------------------------------------------

@pytest.mark.parametrize("overrides, message", [
    ({"net_arch": [1_000_000_000]}, "this one has a layer 1,000,000,000 wide"),
    ({"net_arch": [64] * 60_000}, "this one has 60,000 layers"),
    ({"net_arch": [4096] * 4}, "this one has 50,331,648"),  # weights between layers, over 2**25
    ({"net_arch": [64, 4097]}, "each at most 4,096 wide"),
    ({"buffer_size": 10**12}, "--set buffer_size=1000000000000: expected an integer in [1, 10,000,000]"),
    ({"batch_size": 10**9}, "--set batch_size=1000000000: expected an integer in [1, 65,536]"),
    ({"gradient_steps": 10**9}, "expected an integer in [1, 10,000], or -1"),
    ({"n_steps": 5000}, "--set n_steps=5000: expected an integer in [1, 1,000]"),
])
def test_set_values_beyond_the_bounds_are_refused(overrides, message):
    with pytest.raises(agents.PresetError) as err:
        agents.resolve("td3", "fast", overrides)
    assert message in str(err.value), str(err.value)
    assert len(str(err.value)) < 1000  # a 60,000-item list is not echoed whole


def test_the_bounds_themselves_are_accepted():
    config = agents.resolve("td3", "fast", {"net_arch": [4096] * 3, "buffer_size": 10**7, "batch_size": 65_536,
                                            "gradient_steps": 10_000, "n_steps": 1000})
    assert config["net_arch"] == [4096] * 3 and config["buffer_size"] == 10**7
    assert agents.resolve("td3", "fast", {"net_arch": [64] * 16})["net_arch"] == [64] * 16
    assert agents.resolve("td3", "fast", {"gradient_steps": -1})["gradient_steps"] == -1
    # Every shipped preset is inside the bounds.
    for algo in agents.ALGORITHMS:
        for preset in agents.presets(algo):
            agents.resolve(algo, preset)


def test_train_refuses_a_huge_or_endless_net_before_any_work(tmp_path):
    out = tmp_path / "runs"
    res = run_cli("train", "--steps", "10", "--out", str(out), "--set", "net_arch=[1000000000]", "--no-progress")
    assert res.returncode == 2
    one_line_error(res, "--set net_arch=[1000000000]", "at most 16 layers", "4,096", "1,000,000,000 wide")
    # The most layers one argument can carry (128 KiB): refused, not trained until killed.
    deep = "net_arch=[" + ",".join(["64"] * 30_000) + "]"
    res = run_cli("train", "--steps", "10", "--out", str(out), "--set", deep, "--no-progress")
    assert res.returncode == 2
    line = one_line_error(res, "this one has 30,000 layers", "(120,000 characters, 30,000 items)")
    assert len(line) < 1000
    assert not out.exists()  # no run folder made


def test_sweep_and_bench_refuse_out_of_bounds_values_before_writing(tmp_path):
    res = run_cli("sweep", "--backends", "mujoco", "--seeds", "0", "--steps", "10", "--out", str(tmp_path / "sweep"),
                  "--set", "batch_size=1000000000")
    assert res.returncode == 2
    one_line_error(res, "--set batch_size=1000000000: expected an integer in [1, 65,536]")
    res = run_cli("bench", "--steps", "10", "--seeds", "0", "--backends", "mujoco", "--out", str(tmp_path / "bench"),
                  "--set", "buffer_size=1000000000000")
    assert res.returncode == 2  # an input error, before bench.json or a sweep: not "bench step 'sweep' failed"
    one_line_error(res, "--set buffer_size=1000000000000: expected an integer in [1, 10,000,000]")
    assert not (tmp_path / "sweep").exists() and not (tmp_path / "bench").exists()


def test_the_bounds_are_in_the_help():
    for command in ("train", "bench"):
        res = run_cli(command, "--help")
        text = " ".join(res.stdout.replace("│", " ").split())
        assert "Bounds: net_arch at most 16 layers of at most 4,096 units and 33,554,432 weights" in text, command
        assert "buffer_size <= 10,000,000; batch_size <= 65,536; gradient_steps <= 10,000" in text, command


# -- 1. a --set too deep to parse ------------------------------------------------------------

def test_a_deeply_nested_set_value_is_refused_with_a_message(tmp_path):
    deep = "[" * 50_000 + "]" * 50_000  # 100,000 characters: RecursionError in json.loads
    res = run_cli("train", "--steps", "10", "--out", str(tmp_path / "runs"), "--set", f"net_arch={deep}",
                  "--no-progress")
    assert res.returncode == 2
    one_line_error(res, "--set net_arch: JSON nested 50000 levels deep (at most 64)")
    assert not (tmp_path / "runs").exists()
    # Text that is not JSON is still taken as text, and NaN as a number for the field to refuse.
    assert agents.parse_overrides(["reward=shaped", "net_arch=[64, 64", "tau=NaN"])["reward"] == "shaped"
    assert agents.parse_overrides(["net_arch=[64, 64"])["net_arch"] == "[64, 64"
