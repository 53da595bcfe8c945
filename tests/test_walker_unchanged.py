"""The walker's committed results do not change with other robots in the house (issue 27).

A committed policy (results/transfer/sprint4, td3/sprint-small trained on DART, replayed from
policy.json) is evaluated again through the real CLI, as results/transfer/four-engines did:
the same 10 seeded episodes in PyBullet give the committed mean return and distance to the
10 digits transfer.csv keeps. (DART is left out: its FCL contacts depend on the process's
memory layout, see biped_bench/backends/dart_backend.py.)
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from tests.committed import committed
from tests.conftest import run_cli

RUN = committed("transfer/sprint4", "runs", "dart-td3-sprint-small-s0")
TRANSFER = committed("transfer/four-engines") / "transfer.csv"


def committed_cell(run: str, engine: str) -> dict[str, str]:
    with open(TRANSFER) as f:
        (row,) = [r for r in csv.DictReader(f) if r["kind"] == "seed" and r["run"] == run and r["eval_backend"] == engine]
    return row


def test_a_committed_walker_policy_replays_to_its_committed_numbers(tmp_path: Path) -> None:
    want = committed_cell(RUN.name, "pybullet")
    done = run_cli("eval", str(RUN), "--backend", "pybullet", "--episodes", want["episodes"], "--seed", "0",
                   "--out", str(tmp_path / "eval"))
    assert done.returncode == 0, done.stderr
    with open(tmp_path / "eval" / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    ret = sum(float(r["return"]) for r in rows) / len(rows)
    dist = sum(float(r["distance_m"]) for r in rows) / len(rows)
    assert ret == pytest.approx(float(want["return"]), rel=1e-9, abs=0)
    assert dist == pytest.approx(float(want["distance_m"]), rel=1e-9, abs=0)
    assert sum(r["success"] == "1" for r in rows) / len(rows) == float(want["success_rate"])
