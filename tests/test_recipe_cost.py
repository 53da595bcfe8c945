"""benchmarks/recipe_cost.py's summary against a robust walk, and the exact interval of a share."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from biped_bench.analysis.stats import share_ci

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "recipe_cost.py"


def _script():
    spec = importlib.util.spec_from_file_location("recipe_cost", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_share_interval_is_clopper_pearson_and_never_collapses() -> None:
    # All n succeed: the exact lower end is (alpha / 2) ** (1 / n), not 1.
    share, low, high = share_ci(10, 10)
    assert (share, high) == (1.0, 1.0) and low == pytest.approx(0.025 ** 0.1, abs=1e-9)
    share, low, high = share_ci(0, 5)
    assert (share, low) == (0.0, 0.0) and high == pytest.approx(1 - 0.025 ** 0.2, abs=1e-9)
    share, low, high = share_ci(9, 10)
    assert share == 0.9 and low == pytest.approx(0.5550, abs=1e-4) and high == pytest.approx(0.9975, abs=1e-4)
    for bad in ((11, 10), (-1, 10), (0, 0)):
        with pytest.raises(ValueError):
            share_ci(*bad)


def test_robust_summary_counts_only_runs_that_stopped_at_a_robust_walk() -> None:
    def run(core_min: float, steps: int, robust: bool) -> dict:
        return {"core_min": core_min, "train_steps": steps, "budget_steps": 300_000, "robust": robust}

    rows = [run(2.0, 40_000, True), run(4.0, 60_000, True), run(9.0, 250_000, True), run(12.0, 300_000, False)]
    got = _script().robust_summary(rows)
    assert got["robust_runs"] == 3 and got["robust_share"] == 0.75
    assert got["median_core_min_to_robust"] == 4.0 and got["median_steps_to_robust"] == 60_000
    assert got["core_min_all_runs"] == 27.0 and got["budget_steps"] == 300_000
    assert got["robust_share_low"] < 0.75 < got["robust_share_high"] < 1.0
    none = _script().robust_summary([run(12.0, 300_000, False)])
    assert none["robust_runs"] == 0 and none["median_core_min_to_robust"] == ""
