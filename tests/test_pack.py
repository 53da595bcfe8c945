"""``biped-bench pack``: a results folder copied as data only, from which a sweep goes on and a
transfer matrix is rebuilt without the policies. Real training, real evaluations, the real CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tests.conftest import run_cli
from tests.test_sweep import TINY, by_name, curve, read
from tests.test_train import tree_digest

SWEEP = ["sweep", "--backends", "mujoco", "--seeds", "0-2", "--steps", "200", "--workers", "2", *TINY]
PER_SEED = ("kind", "train_backend", "eval_backend", "seed", "run", "episodes", "success_rate", "distance_m", "return")


def transfer_rows(folder: Path) -> list[dict[str, str]]:
    return [{k: r[k] for k in PER_SEED} for r in read(folder / "transfer.csv") if r["kind"] == "seed"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A sweep of three 200-step MuJoCo runs, seed 2's then marked interrupted (stopped half-way,
    its checkpoints there), and the transfer of seeds 0 and 1 to MuJoCo and DART, whose
    evaluations went into the evaluation cache (BIPED_BENCH_OUT's eval/), not the runs."""
    root = tmp_path_factory.mktemp("pack")
    src, cache = root / "bench", root / "default-out"
    env = {"BIPED_BENCH_OUT": str(cache)}
    res = run_cli(*SWEEP, "--out", str(src / "runs"), env=env)
    assert res.returncode == 0, res.stderr + res.stdout
    runs = {s: src / "runs" / f"mujoco-ddpg-fast-s{s}" for s in range(3)}
    status = json.loads((runs[2] / "status.json").read_text())
    (runs[2] / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))
    res = run_cli("transfer", str(runs[0]), str(runs[1]), "--backends", "mujoco,dart", "--episodes", "2",
                  "--out", str(src / "transfer"), env=env)
    assert res.returncode == 0, res.stderr + res.stdout
    assert not (runs[0] / "eval").exists()  # the evaluations are in the cache
    return root, src, runs, env


def test_pack_copies_data_only_with_the_cached_evaluations_and_the_chosen_policies(trained):
    root, src, runs, env = trained
    before = tree_digest(src)
    packed = root / "packed"
    res = run_cli("pack", str(src), "--out", str(packed), "--policies", "0", env=env)
    assert res.returncode == 0, res.stderr + res.stdout
    assert "left out 1 unfinished runs" in res.stdout and "mujoco-ddpg-fast-s2 (interrupted)" in res.stdout
    assert tree_digest(src) == before  # the source is only read
    files = [p.relative_to(packed) for p in packed.rglob("*") if p.is_file()]
    assert not [f for f in files if f.suffix in (".zip", ".pkl", ".log") or "checkpoints" in f.parts
                or f.name.startswith(".") or f.name == "trajectory.csv"]
    p0, p1 = packed / "runs" / "mujoco-ddpg-fast-s0", packed / "runs" / "mujoco-ddpg-fast-s1"
    assert (p0 / "policy.npz").read_bytes() == (runs[0] / "policy.npz").read_bytes()
    assert not (p1 / "policy.npz").exists() and not (p1 / "policy.json").exists()
    assert not (packed / "runs" / "mujoco-ddpg-fast-s2").exists()
    for name in ("config.json", "status.json", "progress.csv"):
        assert (p1 / name).read_bytes() == (runs[1] / name).read_bytes()
    # Every evaluation transfer made is in its run's eval/ now, byte for byte the cached eval.csv.
    for run, copy in ((runs[0], p0), (runs[1], p1)):
        cached = sorted(Path(env["BIPED_BENCH_OUT"], "eval").glob(f"{run.name}-*/*-seed0-n2"))
        assert [c.name for c in cached] == ["dart-seed0-n2", "mujoco-seed0-n2"]
        for c in cached:
            assert (copy / "eval" / c.name / "eval.csv").read_bytes() == (c / "eval.csv").read_bytes()
    # Each manifest lists exactly the files it has; the trajectories it left out are named.
    for manifest in packed.rglob("manifest.json"):
        m = json.loads(manifest.read_text())
        assert all((manifest.parent / f).is_file() for f in m.get("files", [])), manifest
    ev = json.loads((p1 / "eval" / "dart-seed0-n2" / "manifest.json").read_text())
    assert ev["left_out_by_pack"] == ["trajectory.csv"] and ev["run"] == "../.."
    record = json.loads((packed / "pack.json").read_text())
    assert record["runs_left_out"] == {"runs/mujoco-ddpg-fast-s2": "interrupted"}
    assert record["policies_left_out"] == ["runs/mujoco-ddpg-fast-s1"]
    assert len(record["evaluations_added"]) == 4 and record["files_left_out"]["checkpoints/ folders"] == 2
    text = (packed / "pack.json").read_text()
    assert '"/' not in text and not [w for w in record["command"].split() if w.startswith("/")]  # no absolute path

    # The transfer matrix is rebuilt from the copy alone: same rows, no policy for seed 1, and
    # nothing evaluated (an empty evaluation cache stays empty).
    fresh = {"BIPED_BENCH_OUT": str(root / "fresh-out")}
    res = run_cli("transfer", str(p0), str(p1), "--backends", "mujoco,dart", "--episodes", "2",
                  "--out", str(root / "transfer-again"), env=fresh)
    assert res.returncode == 0, res.stderr + res.stdout
    assert transfer_rows(root / "transfer-again") == transfer_rows(src / "transfer")
    assert not (root / "fresh-out" / "eval").exists()

    # The same sweep in a copy of the pack skips the finished runs and trains the one left out
    # anew, which repeats the original's curve from its seed.
    again = root / "again"
    shutil.copytree(packed, again)
    kept = tree_digest(again / "runs" / "mujoco-ddpg-fast-s0")
    res = run_cli(*SWEEP, "--out", str(again / "runs"), env=fresh)
    assert res.returncode == 0, res.stderr + res.stdout
    rows = by_name(again / "runs")
    assert [rows[f"mujoco-ddpg-fast-s{s}"]["status"] for s in range(3)] == ["skipped", "skipped", "finished"]
    assert tree_digest(again / "runs" / "mujoco-ddpg-fast-s0") == kept
    assert curve(again / "runs" / "mujoco-ddpg-fast-s2") == curve(runs[2])


def test_pack_refuses_what_it_cannot_do_cleanly_before_writing(trained, tmp_path):
    root, src, _, env = trained
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    res = run_cli("pack", str(src), "--out", str(existing), env=env)
    assert res.returncode == 1 and "never over one" in res.stderr
    assert [p.name for p in existing.iterdir()] == ["keep.txt"]
    for args, message in ((["--policies", "some"], "--policies is 'all', 'none' or seeds"),
                          ([], "not a folder")):
        target = tmp_path / "new"
        source = src if args else tmp_path / "missing"
        res = run_cli("pack", str(source), "--out", str(target), *args, env=env)
        assert res.returncode == 2 and message in res.stderr, res.stderr
        assert not target.exists()
    res = run_cli("pack", str(src), "--out", str(src / "inside"), env=env)
    assert res.returncode == 2 and "must not hold one another" in res.stderr
    assert not (src / "inside").exists() and not list(tmp_path.glob(".*packing*"))


def test_pack_without_train_rows_keeps_the_evaluation_rows_byte_for_byte_and_the_same_curves(trained):
    """--no-train-rows: each finished run's progress.csv keeps its header and its eval and robust
    rows, byte for byte and in order, and curves of the copy equal curves of the source."""
    root, src, runs, env = trained
    packed = root / "packed-thin"
    res = run_cli("pack", str(src), "--out", str(packed), "--policies", "none", "--no-train-rows", env=env)
    assert res.returncode == 0, res.stderr + res.stdout
    total = 0
    for s in (0, 1):
        lines = (runs[s] / "progress.csv").read_text().splitlines(keepends=True)
        kept = [line for line in lines if not line.startswith("train,")]
        assert (packed / "runs" / runs[s].name / "progress.csv").read_text() == "".join(kept)
        assert kept[0].startswith("kind,") and len(kept) > 1 and len(kept) < len(lines)
        total += len(lines) - len(kept)
    record = json.loads((packed / "pack.json").read_text())
    assert record["train_rows_left_out"] == total and f"{total:,}" in res.stdout
    for folder, name in ((src / "runs", "from-source"), (packed / "runs", "from-copy")):
        res = run_cli("curves", str(folder / "mujoco-ddpg-fast-s0"), str(folder / "mujoco-ddpg-fast-s1"),
                      "--out", str(root / name), "--n-boot", "50", env=env)
        assert res.returncode == 0, res.stderr + res.stdout
    for table in ("curves.csv", "final.csv"):
        assert read(root / "from-source" / table) == read(root / "from-copy" / table)
