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
from tests.committed import committed
from tests.conftest import run_cli
from tests.faults import needs_mount_namespace, run_on_small_fs

# A committed run with its policy (td3/sprint-small, a 128x128 net: replayed from policy.json).
RUN = committed("time-to-walk/sprint-small/runs", "mujoco-td3-sprint-small-s0")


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


# -- 1. a full or read-only disk: one line naming the file, nothing finished changed ------------

SPEED = committed("speed/engines")  # a small finished result (manifest.json, speed.csv, speed.png)


def disk_args(command: str, mount: Path) -> list[str]:
    """``command``'s arguments with every output on the small file system at ``mount``."""
    return {
        "eval": ["eval", str(RUN), "--backend", "mujoco", "--episodes", "1", "--out", str(mount / "new")],
        "transfer": ["transfer", str(RUN), "--backends", "mujoco", "--episodes", "1", "--workers", "1",
                     "--no-progress", "--out", str(mount / "new")],
        "pack": ["pack", str(RUN), "--out", str(mount / "new")],
        "report": ["report", str(SPEED), "--out", str(mount / "earlier-report")],
        "video": ["video", str(RUN), "--backends", "mujoco", "--max-steps", "5", "--no-gif", "--no-progress",
                  "--out", str(mount / "new")],
    }[command]


@pytest.fixture(scope="module")
def earlier_report(tmp_path_factory) -> Path:
    """A report of SPEED made earlier: a derived view, to be replaced whole or not at all."""
    earlier = tmp_path_factory.mktemp("report") / "earlier-report"
    assert run_cli("report", str(SPEED), "--out", str(earlier)).returncode == 0
    return earlier


@needs_mount_namespace
@pytest.mark.parametrize("read_only", [False, True], ids=["full", "read-only"])
@pytest.mark.parametrize("command", ["eval", "transfer", "pack", "report", "video"])
def test_a_full_or_read_only_disk_is_one_line_naming_the_file(tmp_path, earlier_report, command, read_only):
    from tests.test_train import tree_digest

    # On the disk before: a finished result, and a report made earlier.
    earlier = earlier_report
    mount, left = tmp_path / "disk", tmp_path / "left"
    res = run_on_small_fs(disk_args(command, mount), mount, copy_in=[SPEED, earlier], fill=not read_only,
                          read_only=read_only, copy_out=left)
    assert res.returncode == 1, res.stdout + res.stderr
    why = "read-only file system (EROFS)" if read_only else "no space left on the device (ENOSPC)"
    line = one_line_error(res, f"cannot write {mount}/", why, "run the command again")
    if command == "pack":
        assert "pack's part-copy .new.packing-" in line and f"is removed and {mount / 'new'} was not made" in line
        assert not [p.name for p in left.iterdir() if p.name.startswith(".new")] and not (left / "new").exists()
    elif command != "report":
        assert "reads as unfinished" in line
        assert not (left / "new" / "manifest.json").exists()  # unfinished, as a half-written folder must read
    # What was finished before is byte for byte what it was.
    assert tree_digest(left / SPEED.name) == tree_digest(SPEED)
    assert tree_digest(left / "earlier-report") == tree_digest(earlier)


# -- 1. broken manifest.json and config.json; video --seed ----------------------------------------

@pytest.mark.parametrize("manifest, problem", [
    ("{bad", "not valid JSON"),
    ('{"files": [1, "speed.csv"]}', '"files" is to be a list of file names (strings), not 1'),
    ('{"files": "speed.csv"}', '"files" is to be a list of file names (strings), not "speed.csv"'),
    ("[1]", "not a results manifest"),
    ("[" * 100 + "]" * 100, "JSON nested 100 levels deep"),
])
def test_pack_names_a_broken_manifest(tmp_path, manifest, problem):
    src = tmp_path / "results"
    shutil.copytree(SPEED, src / "speed")
    (src / "speed" / "manifest.json").write_text(manifest)
    res = run_cli("pack", str(src), "--out", str(tmp_path / "packed"))
    assert res.returncode == 2
    one_line_error(res, f"{src / 'speed' / 'manifest.json'}: {problem}")
    assert [p.name for p in tmp_path.iterdir() if p.name != "default-out"] == ["results"]  # no copy, no part-copy


def test_report_names_a_config_json_whose_train_is_a_list(tmp_path):
    src = tmp_path / "results"
    good = committed("time-to-walk/runs", "dart-td3-sprint-s0")
    shutil.copytree(good, src / "bad-run")
    shutil.copytree(good, src / "good-run")
    config = json.loads((src / "bad-run" / "config.json").read_text())
    (src / "bad-run" / "config.json").write_text(json.dumps({**config, "train": [1, 2]}))
    res = run_cli("report", str(src), "--out", str(tmp_path / "pages"))
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    said = f"{src / 'bad-run' / 'config.json'}: 'train' is a list, not a JSON object"
    assert f"warning: run bad-run is unreadable, listed as such: {said}" in res.stderr
    md = (tmp_path / "pages" / "report.md").read_text()
    assert f"(unreadable: {said})" in md
    assert "| good-run | dart | td3 | sprint |" in md  # the other run is shown as ever


def test_video_refuses_a_seed_outside_0_to_2_31(tmp_path):
    out = tmp_path / "film"
    res = run_cli("video", str(RUN), "--seed", "-1", "--backends", "mujoco", "--out", str(out))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "Invalid value for '--seed'" in res.stderr
    res = run_cli("video", str(RUN), "--seed", str(2**31), "--backends", "mujoco", "--out", str(out))
    assert res.returncode == 2 and "Invalid value for '--seed'" in res.stderr
    # The last episode's seed counts too.
    res = run_cli("video", str(RUN), "--seed", str(2**31 - 1), "--episodes", "2", "--backends", "mujoco",
                  "--out", str(out))
    assert res.returncode == 2
    one_line_error(res, "--seed 2147483647 with --episodes 2", "must lie in [0, 2147483647]")
    assert not out.exists()


# -- 2. an interrupted or killed pack ---------------------------------------------------------

@pytest.mark.parametrize("sig", ["TERM", "INT"])
def test_an_interrupted_pack_removes_its_part_copy_and_exits_130(tmp_path, sig):
    from biped_bench.experiments.publishing.pack import SIGNAL_AFTER_FIRST_FILE_ENV
    from tests.test_train import tree_digest

    before = tree_digest(RUN)
    res = run_cli("pack", str(RUN), "--out", str(tmp_path / "packed"), env={SIGNAL_AFTER_FIRST_FILE_ENV: sig})
    assert res.returncode == 130, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    assert f"interrupted: pack stopped; its part-copy is removed and {tmp_path / 'packed'} was not made" in res.stderr
    assert [p.name for p in tmp_path.iterdir() if p.name != "default-out"] == []  # no copy, no .packed.packing-PID
    assert tree_digest(RUN) == before


def test_the_part_copy_of_a_killed_pack_is_removed_by_the_next_pack(tmp_path):
    from biped_bench.experiments.publishing.pack import SIGNAL_AFTER_FIRST_FILE_ENV

    out = tmp_path / "packed"
    res = run_cli("pack", str(RUN), "--out", str(out), env={SIGNAL_AFTER_FIRST_FILE_ENV: "KILL"})
    assert res.returncode == -signal.SIGKILL
    (left,) = [p for p in tmp_path.iterdir() if p.name.startswith(".packed.packing-")]
    assert len(list(left.rglob("*.*"))) == 1  # killed after its first file: no handler ran
    # A part-copy of a pack still running (this test's own process stands in for it) is left alone.
    running = tmp_path / f".other.packing-{os.getpid()}"
    running.mkdir()
    res = run_cli("pack", str(RUN), "--out", str(out))
    assert res.returncode == 0, res.stderr
    pid = left.name.rsplit("-", 1)[1]
    assert f"note: removed {left}: the part-copy of a pack that was killed (process {pid} is gone)" in res.stderr
    assert f"note: left {running}: the part-copy of a pack still running (process {os.getpid()})" in res.stderr
    assert not left.exists() and running.is_dir()
    assert json.loads((out / "pack.json").read_text())["runs_packed"] == ["."]
    assert (out / "policy.npz").read_bytes() == (RUN / "policy.npz").read_bytes()
