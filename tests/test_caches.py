"""Cached evaluations answer only for the very policy and task they were made with; ``eval`` and
``transfer`` refuse what they cannot do (a list of engines, an --out in a run folder, seeds and
counts out of bounds) before any work. Committed runs copied into tmp_path, real engines, the
real CLI in a subprocess."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from biped_bench.experiments.training.evaluate import parse_perturb, parse_physics
from tests.committed import committed
from tests.conftest import run_cli

COMMITTED = committed("time-to-walk/sprint-small/runs")
RUN = "pybullet-td3-sprint-small-s0"  # falls in its first PyBullet episode (seed 0) at 4.10 m
OTHER = "mujoco-td3-sprint-small-s0"  # walks it in PyBullet (10.01 m)


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def tree_state(folder: Path) -> dict[str, tuple[str, int]]:
    """Relative path -> (sha256, mtime in ns) of every file under ``folder``."""
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def help_text(command: str) -> str:
    """``biped-bench COMMAND --help`` as plain words: no box, no line breaks, lower case."""
    import re

    text = run_cli(command, "--help").stdout
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", text).split()).lower()


def copy_run(name: str, dest: Path) -> Path:
    shutil.copytree(COMMITTED / name, dest)
    return dest


def fresh_eval(run: Path, out: Path, *args: str) -> tuple[float, float]:
    """(success rate, mean distance in m) of a fresh ``eval RUN --episodes 1`` into ``out``."""
    res = run_cli("eval", str(run), "--episodes", "1", "--out", str(out), *args)
    assert res.returncode == 0, res.stderr
    rows = read(out / "eval.csv")
    return float(np.mean([float(r["success"]) for r in rows])), float(np.mean([float(r["distance_m"]) for r in rows]))


def transfer_cell(paths: list[Path], out: Path, env: dict | None = None) -> tuple[float, float]:
    """(success rate, distance) of the one PyBullet cell of ``transfer PATHS --episodes 1``."""
    res = run_cli("transfer", *map(str, paths), "--backends", "pybullet", "--episodes", "1", "--no-progress",
                  "--out", str(out), env=env)
    assert res.returncode == 0, res.stderr
    (cell,) = read(out / "transfer_matrix.csv")
    return float(cell["success_rate"]), float(cell["distance_m"])


def test_own_evaluation_of_another_policy_is_not_used(tmp_path):
    """A run's own eval/ made with its policy, then another policy.npz swapped in: transfer's
    cell is a fresh evaluation of the policy the run has now, not the recorded numbers (the
    cell read 0 % / 4.10 m for a policy that scores 100 % / 10.01 m)."""
    run = copy_run(RUN, tmp_path / "runs" / RUN)
    recorded = fresh_eval(run, tmp_path / "made")
    shutil.copytree(tmp_path / "made", run / "eval" / "pybullet-seed0-n1")  # as pack puts it there
    for name in ("policy.npz", "policy.json"):
        shutil.copy(COMMITTED / OTHER / name, run / name)
    now = fresh_eval(run, tmp_path / "now")
    assert recorded == pytest.approx((0.0, 4.10), abs=0.01) and now == pytest.approx((1.0, 10.01), abs=0.01)
    before = tree_state(run)
    assert transfer_cell([run], tmp_path / "t1") == pytest.approx(now, abs=1e-9)
    assert tree_state(run) == before  # the run's own eval/ was passed over, not rewritten
    # A manifest from before manifests recorded the policy's hash proves nothing either.
    manifest = run / "eval" / "pybullet-seed0-n1" / "manifest.json"
    m = json.loads(manifest.read_text())
    for field in ("policy_sha256", "walker_sha256", "env", "episodes", "seed"):
        m.pop(field)
    manifest.write_text(json.dumps(m))
    for name in ("policy.npz", "policy.json"):
        shutil.copy(COMMITTED / RUN / name, run / name)  # the policy the numbers were made with
    assert transfer_cell([run], tmp_path / "t2") == pytest.approx(recorded, abs=1e-9)  # evaluated again: the same


def test_own_evaluation_of_the_same_policy_is_used(tmp_path):
    """The run's own evaluation of its current policy answers, with nothing evaluated (the
    evaluation cache stays empty); one without a policy (left out by pack) answers too."""
    run = copy_run(RUN, tmp_path / "runs" / RUN)
    fresh_eval(run, tmp_path / "made")
    rows = read(tmp_path / "made" / "eval.csv")
    for r in rows:
        r["distance_m"] = "3.25"  # marked: only a read of this file gives 3.25 m
    shutil.copytree(tmp_path / "made", run / "eval" / "pybullet-seed0-n1")
    with open(run / "eval" / "pybullet-seed0-n1" / "eval.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cache = {"BIPED_BENCH_OUT": str(tmp_path / "cache")}
    assert transfer_cell([run], tmp_path / "t1", cache)[1] == pytest.approx(3.25)
    for name in ("policy.npz", "policy.json"):
        (run / name).unlink()
    assert transfer_cell([run], tmp_path / "t2", cache)[1] == pytest.approx(3.25)
    assert not (tmp_path / "cache" / "eval").exists()


def test_evaluation_cache_is_keyed_by_the_task(tmp_path):
    """A copy of a run (same name, same policy) whose config sets friction 0.05: its cell is a
    fresh evaluation on that ice, not the friction-1.0 evaluation cached for the original."""
    from biped_bench.experiments.training.evaluate import walker_sha256

    cache = {"BIPED_BENCH_OUT": str(tmp_path / "cache")}
    a = copy_run(RUN, tmp_path / "a" / RUN)
    b = copy_run(RUN, tmp_path / "b" / RUN)
    config = json.loads((b / "config.json").read_text())
    config["train"]["overrides"] = {"env": {"physics": {"friction": 0.05}}}
    (b / "config.json").write_text(json.dumps(config))
    normal = transfer_cell([a], tmp_path / "ta", cache)
    assert normal == pytest.approx(fresh_eval(a, tmp_path / "ea"), abs=1e-9)
    icy = fresh_eval(b, tmp_path / "eb")
    assert icy != pytest.approx(normal, abs=0.01)  # the friction matters to this policy
    assert transfer_cell([b], tmp_path / "tb", cache) == pytest.approx(icy, abs=1e-9)
    folders = sorted(p.name for p in (tmp_path / "cache" / "eval").iterdir())
    assert len(folders) == 2 and all(f.startswith(RUN) for f in folders)  # one per task
    for folder in (tmp_path / "cache" / "eval").glob("*/pybullet-seed0-n1"):
        m = json.loads((folder / "manifest.json").read_text())
        assert m["walker_sha256"] == walker_sha256() and (m["episodes"], m["seed"], m["backend"]) == (1, 0, "pybullet")


def test_evaluation_key_holds_everything_that_defines_the_numbers(tmp_path):
    from biped_bench.store import runs
    from biped_bench.experiments.training.evaluate import evaluation_key

    run = copy_run(RUN, tmp_path / RUN)
    key = evaluation_key(run, "mujoco", 2, 5, {"friction": 0.5, "perturb.push_ns": 0.2})
    assert key["walker_sha256"] == runs.versions()[runs.WALKER_KEY]
    assert key["policy_sha256"] == hashlib.sha256((run / "policy.npz").read_bytes()).hexdigest()
    assert key["env"] == {"goal_distance_m": 10.0, "reward": "shaped", "physics": {"friction": 0.5},
                          "perturb": {"push_ns": 0.2}}
    assert (key["backend"], key["episodes"], key["seed"]) == ("mujoco", 2, 5)


def test_a_cached_evaluation_of_another_key_is_refused(tmp_path):
    """A cache entry whose manifest records another task than its folder says is refused, not
    read nor rewritten."""
    cache = {"BIPED_BENCH_OUT": str(tmp_path / "cache")}
    run = copy_run(RUN, tmp_path / "runs" / RUN)
    transfer_cell([run], tmp_path / "t1", cache)
    (manifest,) = (tmp_path / "cache" / "eval").glob("*/pybullet-seed0-n1/manifest.json")
    m = json.loads(manifest.read_text())
    m["env"]["physics"] = {"friction": 0.05}
    manifest.write_text(json.dumps(m))
    before = tree_state(tmp_path / "cache")
    res = run_cli("transfer", str(run), "--backends", "pybullet", "--episodes", "1", "--no-progress",
                  "--out", str(tmp_path / "t2"), env=cache)
    assert res.returncode == 2, res.stderr
    assert "a cached evaluation of another policy or task" in res.stderr and "its env is" in res.stderr
    assert tree_state(tmp_path / "cache") == before and not (tmp_path / "t2" / "transfer.csv").exists()


def test_eval_refuses_a_list_of_engines(tmp_path):
    run = copy_run(RUN, tmp_path / RUN)
    res = run_cli("eval", str(run), "--backend", "pybullet,mujoco", "--episodes", "1")
    assert res.returncode == 2
    assert "eval evaluates on one engine" in res.stderr and "biped-bench transfer" in res.stderr, res.stderr
    assert not (tmp_path / "default-out").exists()
    assert "one engine to evaluate on" in help_text("eval")


@pytest.mark.parametrize("inside", ["", "eval/mine", "sub"])
def test_eval_out_in_a_run_folder_is_refused(tmp_path, inside):
    run = copy_run(RUN, tmp_path / RUN)
    before = tree_state(run)
    res = run_cli("eval", str(run), "--episodes", "1", "--out", str(run / inside) if inside else str(run))
    assert res.returncode == 2, res.stderr
    assert "a run folder: a run is never written by eval" in res.stderr.replace("\n", " "), res.stderr
    assert tree_state(run) == before and not (run / "sub").exists()


@pytest.mark.parametrize("command", ["eval", "transfer"])
@pytest.mark.parametrize("args, message", [
    (["--seed", "-1"], "Invalid value for '--seed': Input should be greater than or equal to 0"),
    (["--seed", str(2 ** 31)], "Invalid value for '--seed': Input should be less than or equal to 2147483647"),
    (["--episodes", "1000000000"], "Invalid value for '--episodes': Input should be less than or equal to 10000"),
    (["--episodes", str(10_001)], f"'--episodes': Input should be less than or equal to 10000"),
])
def test_seeds_and_episodes_out_of_bounds_are_refused_before_any_work(tmp_path, command, args, message):
    run = copy_run(RUN, tmp_path / RUN)
    res = run_cli(command, str(run), *args, "--out", str(tmp_path / "out"))
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and message in res.stderr, res.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "default-out").exists()


def test_seed_plus_episodes_must_fit(tmp_path):
    run = copy_run(RUN, tmp_path / RUN)
    res = run_cli("eval", str(run), "--seed", str(2 ** 31 - 1), "--episodes", "2", "--out", str(tmp_path / "out"))
    assert res.returncode == 2 and "seed + episodes - 1 at most 2,147,483,647" in res.stderr, res.stderr
    assert not (tmp_path / "out").exists()


def test_help_states_the_bounds():
    for command in ("eval", "transfer"):
        assert "at most 10,000" in help_text(command)


def test_deep_json_in_physics_and_perturb_is_refused_with_a_message(tmp_path):
    deep = "[" * 200_000 + "]" * 200_000
    with pytest.raises(ValueError, match=r"--physics friction: JSON nested 200000 levels deep \(at most 64\)"):
        parse_physics([f"friction={deep}"])
    with pytest.raises(ValueError, match=r"--perturb push_ns: JSON nested 200000 levels deep"):
        parse_perturb([f"push_ns={deep}"])
    with pytest.raises(ValueError, match="--physics friction: NaN is not a JSON number"):
        parse_physics(["friction=NaN"])
    assert parse_physics(["solver=rk4", "friction=0.5"]) == {"solver": "rk4", "friction": 0.5}
    run = copy_run(RUN, tmp_path / RUN)
    deep = "[" * 20_000 + "]" * 20_000  # a command line's argument holds at most 128 KiB
    for command in ("eval", "transfer"):
        res = run_cli(command, str(run), "--physics", f"friction={deep}", "--out", str(tmp_path / "out"))
        assert res.returncode == 2 and "--physics friction: JSON nested 20000 levels deep" in res.stderr, res.stderr
        assert "RecursionError" not in res.stderr and not (tmp_path / "out").exists()
