"""Every run names its walker: config.json records it, every evaluation manifest too, and
``biped-bench eval`` says so (one yellow line on stderr) when a run was trained on another
walker than the one it is replayed on."""

from __future__ import annotations

import json
import shutil

from biped_bench.model.versions import WALKER_KEY, WALKER_VERSIONS, current_record, current_sha16
from biped_bench.store.runs import TrainConfig, create_run
from tests.committed import committed
from tests.conftest import run_cli

# A committed run made before walker v2 (2026-12-17 01:38 UTC) and before runs recorded their
# walker: it was trained on walker v1.
V1_RUN = committed("time-to-walk/sprint-small/runs") / "mujoco-td3-sprint-small-s0"


def test_a_new_run_records_its_walker(tmp_path):
    run = create_run(TrainConfig(total_steps=100), tmp_path, "r")
    config = json.loads((run / "config.json").read_text())
    assert config["walker"] == current_record()
    assert config["walker"]["urdf_sha256_16"] == current_sha16() == config["versions"][WALKER_KEY]
    assert config["walker"]["version"] == WALKER_VERSIONS[-1].number  # the walker this checkout ships


def test_eval_says_a_run_was_trained_on_walker_v1_and_a_fresh_one_says_nothing(tmp_path):
    old = shutil.copytree(V1_RUN, tmp_path / "old")
    config = json.loads((old / "config.json").read_text())
    assert WALKER_KEY not in config.get("versions", {}) and config["created_utc"] < WALKER_VERSIONS[1].since_utc
    res = run_cli("eval", str(old), "--episodes", "1", "--out", str(tmp_path / "eval-old"), timeout=300)
    assert res.returncode == 0, res.stderr + res.stdout
    notes = [line for line in res.stderr.splitlines() if "trained on walker v1" in line]
    assert len(notes) == 1 and notes[0].startswith("old was trained on walker v1 (2026-12-13"), res.stderr
    assert "it is replayed on walker v2" in notes[0]
    manifest = json.loads((tmp_path / "eval-old" / "manifest.json").read_text())
    assert manifest["walker"] == current_record()

    # The same policy, recorded as trained on this checkout's walker: no note.
    fresh = shutil.copytree(V1_RUN, tmp_path / "fresh")
    config.setdefault("versions", {})[WALKER_KEY] = current_sha16()
    (fresh / "config.json").write_text(json.dumps(config, indent=2))
    res = run_cli("eval", str(fresh), "--episodes", "1", "--out", str(tmp_path / "eval-fresh"), timeout=300)
    assert res.returncode == 0, res.stderr + res.stdout
    assert "trained on" not in res.stderr and "walker v" not in res.stderr, res.stderr
