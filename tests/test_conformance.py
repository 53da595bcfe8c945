"""Engines as plugins, and the conformance kit that checks one against the reference engines.

A toy package (tests/plugins/toy_engines) is installed into a folder of its own, as a wheel
lays itself out (module and .dist-info); the real CLI runs with that folder on its path, as it
would after ``pip install``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

from biped_bench.backends import (BACKEND_NAMES, UnknownBackendError, backend_class, engine_names, parse_backends,
                                  parse_engine_set, registry)
from biped_bench.backends.mujoco_backend import MujocoBackend
from biped_bench.experiments.engines.conformance import CHECKS, run_conformance
from tests.conftest import ROOT, run_cli
from tests.test_train import TINY

TOY = ROOT / "tests" / "plugins" / "toy_engines"


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory) -> dict[str, str]:
    """The toy engines package installed into a folder of its own, as a wheel installs it (its
    module and a ``.dist-info`` with the entry points of its pyproject.toml); the environment
    that puts that folder on the path, as a site-packages would. Written here rather than by pip:
    building it offline would need the venv's setuptools to build wheels by itself, which older
    ones (as a fresh Python 3.11 venv has) cannot without the ``wheel`` package."""
    target = tmp_path_factory.mktemp("site")
    project = tomllib.loads((TOY / "pyproject.toml").read_text())["project"]
    shutil.copytree(TOY / "biped_bench_toy", target / "biped_bench_toy")
    info = target / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    groups = project["entry-points"]
    (info / "entry_points.txt").write_text("".join(
        f"[{group}]\n" + "".join(f"{name} = {value}\n" for name, value in eps.items()) + "\n"
        for group, eps in groups.items()))
    (info / "RECORD").write_text("")
    return {"PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}


def read_rows(path: Path) -> dict[str, dict]:
    with open(path) as f:
        return {r["check"]: r for r in csv.DictReader(f)}


def test_the_built_in_engines_are_registered_as_entry_points_like_a_plugin():
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["biped_bench.backends"]
    assert declared == {name: e.target for name, e in registry().items() if e.builtin}
    installed = {ep.name: ep.value for dist in metadata.distributions() for ep in dist.entry_points
                 if ep.group == "biped_bench.backends" and dist.name.replace("_", "-") == "biped-bench"}
    assert installed == declared  # what pip installed is what pyproject.toml says
    assert list(engine_names())[:4] == ["pybullet", "mujoco", "dart", "drake"]
    assert backend_class("mujoco") is MujocoBackend
    # 'all' is the three reference engines; a plugin or Drake is added by name.
    assert parse_backends("all") == list(BACKEND_NAMES) == ["pybullet", "mujoco", "dart"]
    assert parse_backends("all,drake") == ["pybullet", "mujoco", "dart", "drake"]
    assert parse_backends("dart, mujoco,dart") == ["dart", "mujoco"]
    assert parse_engine_set("dart+pybullet") == "pybullet+dart"
    with pytest.raises(UnknownBackendError, match="unknown backend 'bullet': valid backends are pybullet, mujoco, "
                                                 "dart, drake"):
        parse_backends("all,bullet")


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_every_reference_engine_passes_conformance(engine):
    results = run_conformance(engine)
    failed = [(r.check, r.measured, r.tolerance, r.detail) for r in results if not r.passed]
    assert not failed
    by = {r.check: r for r in results}
    assert len(results) == 12 and [r.check for r in results] == list(CHECKS)  # every check, in the table's order
    # The numbers are what the checks say they are.
    assert by["mass matrix"].measured < 1e-12 and by["mass matrix"].tolerance == 1e-9
    assert by["contact-free motion, 1 s"].measured < 1e-9
    assert by["determinism and state replay"].measured == 0.0
    assert 0.12 < by["rest height after a drop"].measured < 0.17  # the waist of the walker fallen on its knees (m)


def test_drake_passes_conformance():
    pytest.importorskip("pydrake")
    results = run_conformance("drake")
    assert not [(r.check, r.measured, r.tolerance, r.detail) for r in results if not r.passed]
    by = {r.check: r for r in results}
    assert by["joint limits under full torque"].measured < 1e-3  # SAP holds the limits


def test_a_plugin_package_adds_engines_without_touching_biped_bench(plugin_path):
    res = run_cli("engines", env=plugin_path)
    assert res.returncode == 0, res.stderr
    rows = {line.split("│")[1].strip(): line for line in res.stdout.splitlines() if line.count("│") >= 5}
    for name in ("mujoco-copy", "heavy-waist", "swapped-hips"):
        assert "plugin" in rows[name] and "biped-bench-toy-engines" in rows[name] and "ok" in rows[name], rows[name]
    assert "fails to load" in rows["no-such-module"] and "biped_bench_toy.missing" in rows["no-such-module"]
    assert "reference" in rows["mujoco"] and "biped-bench-toy" not in rows["mujoco"]  # the built-in kept
    assert "'mujoco' from package 'biped-bench-toy-engines' left out" in res.stderr
    # Without the package: none of them.
    plain = run_cli("engines")
    assert plain.returncode == 0 and "mujoco-copy" not in plain.stdout


def test_a_plugin_engine_trains_and_is_recorded_by_name(plugin_path, tmp_path):
    res = run_cli("train", "--backend", "mujoco-copy", "--steps", "100", "--out", str(tmp_path), *TINY,
                  "--no-progress", env=plugin_path)
    assert res.returncode == 0, res.stderr
    (run,) = [p for p in tmp_path.iterdir() if (p / "config.json").exists()]
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["backend"] == "mujoco-copy"
    assert config["versions"]["biped-bench-toy-engines"] == "0.1.0"  # the package that provided it
    # On a machine without the plugin the engine is unknown, and says so.
    bad = run_cli("train", "--backend", "mujoco-copy", "--steps", "100", "--out", str(tmp_path / "x"), *TINY)
    assert bad.returncode == 2 and "unknown backend 'mujoco-copy'" in bad.stderr
    assert not (tmp_path / "x").exists()


def test_conformance_passes_a_faithful_plugin_and_names_what_is_wrong_with_broken_ones(plugin_path, tmp_path):
    good = run_cli("conformance", "--backend", "mujoco-copy", "--out", str(tmp_path / "good"), env=plugin_path)
    assert good.returncode == 0, good.stdout + good.stderr
    rows = read_rows(tmp_path / "good" / "conformance.csv")
    assert len(rows) == 12 and all(r["passed"] == "1" for r in rows.values())
    manifest = json.loads((tmp_path / "good" / "manifest.json").read_text())
    assert manifest["engine"] == "mujoco-copy" and manifest["passed"] is True

    heavy = run_cli("conformance", "--backend", "heavy-waist", "--out", str(tmp_path / "heavy"), env=plugin_path)
    assert heavy.returncode == 1
    rows = read_rows(tmp_path / "heavy" / "conformance.csv")
    failed = {k for k, r in rows.items() if r["passed"] == "0"}
    assert {"loaded masses, inertias, COMs", "mass matrix", "bias forces (gravity, Coriolis)"} <= failed
    assert float(rows["loaded masses, inertias, COMs"]["measured"]) == pytest.approx(0.1)  # 10 % heavier
    assert "waist" in rows["loaded masses, inertias, COMs"]["detail"]
    assert "heavy-waist fails" in heavy.stderr and "mass matrix" in heavy.stderr

    swapped = run_cli("conformance", "--backend", "swapped-hips", "--out", str(tmp_path / "swapped"), env=plugin_path)
    assert swapped.returncode == 1
    rows = read_rows(tmp_path / "swapped" / "conformance.csv")
    failed = {k for k, r in rows.items() if r["passed"] == "0"}
    # The model is right; what it does with the torques is not.
    assert "contact-free motion, 1 s" in failed and "mass matrix" not in failed
    assert float(rows["contact-free motion, 1 s"]["measured"]) > 1e-3


def test_conformance_refuses_bad_input_before_writing(plugin_path, tmp_path):
    res = run_cli("conformance", "--backend", "bullet", "--out", str(tmp_path / "a"))
    assert res.returncode == 2 and "valid backends are pybullet, mujoco, dart" in res.stderr
    res = run_cli("conformance", "--backend", "no-such-module", "--out", str(tmp_path / "b"), env=plugin_path)
    assert res.returncode == 2 and "biped_bench_toy.missing" in res.stderr and "registered by" in res.stderr
    res = run_cli("conformance", "--backend", "mujoco", "--physics", "friction=-1", "--out", str(tmp_path / "c"))
    assert res.returncode == 2 and "friction" in res.stderr
    assert not any((tmp_path / d).exists() for d in "abc")
