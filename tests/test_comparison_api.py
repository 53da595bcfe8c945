"""The comparison experiments as a notebook calls them: run(...) -> Result (rows, files, summary),
InputError for bad input, the same files the commands write."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from biped_bench.experiments.comparison import power, recipes, transfer
from biped_bench.experiments.comparison.common import InputError
from tests.committed import committed


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_power_run_known_answer(tmp_path):
    from biped_bench.store.io import write_csv

    folder = tmp_path / "transfer"
    seeds = [{"kind": "seed", "train_backend": "mujoco", "eval_backend": "mujoco", "seed": s, "success_rate": v}
             for s, v in enumerate([0.0, 1.0, 0.0, 1.0])]
    matrix = [{"kind": "matrix", "train_backend": "mujoco", "eval_backend": "mujoco", "success_rate": 0.5,
               "success_low": 0.0, "success_high": 1.0}]
    write_csv(folder / "transfer.csv", seeds + matrix, transfer.TRANSFER_COLUMNS)
    result = power.run(folder, 0.3, out=tmp_path / "p", command="biped-bench power")
    # s = 0.577 (ddof 1): n = ceil((2 * 1.96 * 0.577 / 0.3)^2) = 57
    assert [r["seeds_needed"] for r in result.rows] == [57]
    assert result.files == [tmp_path / "p" / "power.csv"] and read(result.files[0])[0]["seeds_needed"] == "57"
    assert json.loads((tmp_path / "p" / "manifest.json").read_text())["command"] == "biped-bench power"
    with pytest.raises(InputError, match="transfer.csv"):
        power.run(tmp_path / "nowhere", 0.3, out=tmp_path / "p2")
    assert not (tmp_path / "p2").exists()


def test_recipes_run_on_a_committed_matrix(tmp_path):
    folder = committed("time-to-walk/sprint-small/transfer")
    cells = read(folder / "transfer_matrix.csv")
    result = recipes.run({"small": [folder]}, ["pybullet", "mujoco", "dart"], out=tmp_path / "r")
    assert len(result.rows) == len(cells) == 9
    (summary,) = result.summary["summary"]
    success = {(c["train_backend"], c["eval_backend"]): float(c["success_rate"]) for c in cells}
    home = [v for (t, e), v in success.items() if t == e]
    assert summary["worst_success"] == min(success.values()) and summary["mean_home"] == pytest.approx(np.mean(home))
    assert [f.name for f in result.files] == ["recipes.csv", "recipes_summary.csv", "recipes.png"]
    # The command's texts work too; a bad one and a finished out are InputErrors, nothing written.
    with pytest.raises(InputError, match="expected NAME=TRANSFER_FOLDER"):
        recipes.run(["small"], ["pybullet"], out=tmp_path / "r2")
    with pytest.raises(InputError, match="already holds a finished result"):
        recipes.run([f"small={folder}"], ["pybullet"], out=tmp_path / "r")
    assert not (tmp_path / "r2").exists()


def test_transfer_run_reads_the_runs_own_evaluations_and_notes_the_walker(tmp_path, monkeypatch):
    monkeypatch.setenv("BIPED_BENCH_OUT", str(tmp_path / "out"))  # a new evaluation (this walker's): here
    src = committed("time-to-walk/sprint-small/runs") / "pybullet-td3-sprint-small-s0"
    run = shutil.copytree(src, tmp_path / "runs" / src.name)
    notes: list[str] = []
    result = transfer.run([run], ["pybullet"], 10, 0, out=tmp_path / "t", note=notes.append, workers=1)
    from biped_bench.experiments.training.evaluate import evaluation_dir

    episodes = read(evaluation_dir(run, "pybullet", 10, 0) / "eval.csv")  # the one it read (cached now)
    (cell,) = result.summary["matrix"]
    (seed_row,) = [r for r in result.rows if r["kind"] == "seed"]
    assert cell["success_rate"] == pytest.approx(np.mean([float(r["success"]) for r in episodes]))
    assert seed_row["success_rate"] == cell["success_rate"] and seed_row["episodes"] == 10
    assert cell["gap_success"] == 0.0  # the diagonal: its own row
    assert len(notes) == 1 and notes[0].startswith(f"{src.name} was trained on walker v1")
    assert [f.name for f in result.files] == ["transfer.csv", "transfer_matrix.csv", "improvement.csv", "transfer.png"]
    with pytest.raises(InputError, match="episodes"):
        transfer.run([run], ["pybullet"], 0, 0, out=tmp_path / "t0")
