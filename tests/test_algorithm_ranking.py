"""benchmarks/algorithm_ranking.py: two transfer results, cell by cell, and whether the ranking
of the two algorithms changes with the engine."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "algorithm_ranking.py"
FIELDS = ("kind", "train_backend", "eval_backend", "seed", "return")


def _transfer(folder: Path, returns: dict[tuple[str, str], list[float]]) -> Path:
    folder.mkdir(parents=True)
    with open(folder / "transfer.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        for (trained, evaluated), values in returns.items():
            for seed, value in enumerate(values):
                writer.writerow({"kind": "seed", "train_backend": trained, "eval_backend": evaluated,
                                 "seed": seed, "return": value})
        writer.writerow({"kind": "matrix", "train_backend": "mujoco", "eval_backend": "mujoco", "seed": "",
                         "return": 1e9})  # not a seed row: left out
    return folder


def test_cells_rank_each_algorithm_where_its_seeds_all_win(tmp_path: Path) -> None:
    a = _transfer(tmp_path / "a", {("mujoco", "mujoco"): [900, 950, 1000, 1050, 1100],
                                   ("mujoco", "pybullet"): [10, 12, 14, 16, 18],
                                   ("pybullet", "pybullet"): [300, 100, 500, 200, 400]})
    b = _transfer(tmp_path / "b", {("mujoco", "mujoco"): [100, 120, 140, 160, 180],
                                   ("mujoco", "pybullet"): [400, 410, 420, 430, 440],
                                   ("pybullet", "pybullet"): [250, 150, 450, 350, 50],
                                   ("dart", "dart"): [1, 2, 3, 4, 5]})  # only in b: no cell
    done = subprocess.run([sys.executable, str(SCRIPT), str(a), str(b), "--names", "TD3,SAC", "--n-boot", "500",
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    with open(tmp_path / "out" / "ranking.csv", newline="") as f:
        rows = {(r["scope"], r["train_backend"], r["eval_backend"]): r for r in csv.DictReader(f)}
    home = rows[("cell", "mujoco", "mujoco")]
    assert float(home["probability"]) == 1.0 and home["ahead"] == "TD3"  # every TD3 seed beats every SAC seed
    assert float(home["return_a"]) == 1000.0 and float(home["return_b"]) == 140.0
    away = rows[("cell", "mujoco", "pybullet")]
    assert float(away["probability"]) == 0.0 and away["ahead"] == "SAC"
    mixed = rows[("cell", "pybullet", "pybullet")]
    assert float(mixed["probability"]) == 0.6 and mixed["ahead"] == "tie"  # 15 of 25 pairs
    assert float(mixed["low"]) < 0.5 < float(mixed["high"])
    assert ("cell", "dart", "dart") not in rows
    assert rows[("evaluated on", "all", "pybullet")]["n_a"] == "10"
    assert (tmp_path / "out" / "ranking.png").stat().st_size > 10_000
    assert "The ranking changes with the engine." in (tmp_path / "out" / "ranking.md").read_text()
