"""The engines group's experiments called from Python, as a notebook calls them: ``run(...)``
returns a Result (rows, files, summary) and writes what the command writes; bad input is an
InputError before anything is written."""

from __future__ import annotations

import csv
import json
import os

import pytest

from biped_bench.experiments.engines import check as chk
from biped_bench.experiments.engines import conformance as cf
from biped_bench.experiments.engines import listing
from biped_bench.experiments.engines import speed as sp
from biped_bench.experiments.result import InputError


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_check_run_returns_what_it_wrote(tmp_path):
    out = tmp_path / "check"
    called = []
    result = chk.run(["mujoco", "dart"], out, steps=20, video=False, command="biped-bench check --steps 20",
                     ready=lambda: called.append("ready"))
    assert called == ["ready"]
    assert [f.name for f in result.files] == ["model.csv", "replay.csv", "divergence.csv", "replay.png"]
    model = read(out / "model.csv")
    assert len(model) == len(result.rows) and {r["engine"] for r in result.rows} == {"mujoco", "dart"}
    assert result.summary["bad"] == [] and result.summary["steps"] == 20
    assert len(result.summary["divergence"]) == 20 and {r["pair"] for r in result.summary["divergence"]} == {"mujoco-dart"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "biped-bench check --steps 20" and len(manifest["files"]) == 4
    # The tables beside it: one line per engine and quantity (no differences), one per pair.
    assert chk.model_table(result.rows).row_count == 2 * 7
    assert chk.divergence_table(result.summary["divergence"], 20).row_count == 1
    with pytest.raises(InputError, match="already holds a finished result"):
        chk.run(["mujoco"], out, steps=5, video=False)


def test_speed_run_measures_each_engine_and_dt(tmp_path):
    cpus = os.sched_getaffinity(0)
    result = sp.run(["mujoco"], tmp_path / "speed", steps=10, rounds=1, dt="0.001,0.002", train_steps=0)
    # Measured on one core, and the caller's CPUs given back: a bench or a notebook that called it
    # was left pinned to one core (the placement tests after an in-process bench then failed).
    assert result.summary["cpu_core"] in cpus and os.sched_getaffinity(0) == cpus
    assert [(r["engine"], r["dt_s"]) for r in result.rows] == [("mujoco", 0.001), ("mujoco", 0.002)]
    assert all(r["raw_steps_per_s"] > 0 and r["env_steps_per_s"] > 0 for r in result.rows)
    assert [f.name for f in result.files] == ["speed.csv", "speed.png"]
    assert len(read(tmp_path / "speed" / "speed.csv")) == 2 and sp.table(result).row_count == 2
    for bad, needle in (("abc", "could not convert"), ("0.5", "whole number")):
        with pytest.raises(InputError, match=needle):
            sp.run(["mujoco"], tmp_path / bad, steps=10, rounds=1, dt=bad, train_steps=0)
    assert not (tmp_path / "abc").exists()


def test_conformance_checks_are_one_table_and_bad_input_is_refused_first(tmp_path):
    assert len(cf.CHECKS) == 12 and list(cf.CHECKS)[:3] == ["loaded masses, inertias, COMs",
                                                            "degrees of freedom and joint limits", "mass matrix"]
    with pytest.raises(InputError, match="valid backends are pybullet, mujoco, dart"):
        cf.run("bullet", tmp_path / "a")
    with pytest.raises(InputError, match="friction"):
        cf.run("mujoco", tmp_path / "b", physics=["friction=-1"])
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_crashing_check_is_a_failed_row_named_by_the_table(monkeypatch):
    def broken(bench):
        raise RuntimeError("no such thing")

    monkeypatch.setattr(cf, "CHECKS", {"only this": broken})
    (result,) = cf.run_conformance("mujoco")
    assert result.check == "only this" and not result.passed
    assert "raised RuntimeError: no such thing" in result.detail


def test_listing_names_every_reference_engine():
    result = listing.run()
    rows = {r["engine"]: r for r in result.rows}
    assert all(rows[e]["role"] == "reference" and rows[e]["loads"] for e in ("pybullet", "mujoco", "dart"))
    assert result.summary["broken_reference"] == [] and listing.table(result).row_count == len(rows)
