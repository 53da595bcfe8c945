"""The engines group on other robots than the walker, through the real CLI in a subprocess:
``robots`` (the list, a broken folder), ``check --robot hopper``, ``conformance --robot hopper``."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HOPPER = ROOT / "biped_bench" / "model" / "hopper"


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """biped-bench ARGS in a fresh interpreter: its exit status, stdout and stderr."""
    return subprocess.run([sys.executable, "-m", "biped_bench.cli", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_robots_lists_hopper_and_walker2d_with_their_dof():
    done = cli("robots", "--json")
    assert done.returncode == 0, done.stderr
    rows = {r["robot"]: r for r in json.loads(done.stdout)["robots"]}
    assert rows["walker"]["dof"] == 6 and len(rows["walker"]["actuated_joints"]) == 4
    assert rows["hopper"]["dof"] == 6 and rows["hopper"]["contact_links"] == ["foot"]
    assert rows["walker2d"]["dof"] == 9 and len(rows["walker2d"]["actuated_joints"]) == 6
    assert rows["hopper"]["reference_env"] == "Hopper-v5" and rows["hopper"]["control_hz"] == pytest.approx(125)
    assert 10 < rows["hopper"]["mass_kg"] < 20  # Gymnasium's hopper: about 15.8 kg


def test_robots_folder_broken_exits_2_naming_file_and_field(tmp_path):
    folder = tmp_path / "bad"
    shutil.copytree(HOPPER, folder)
    toml = folder / "robot.toml"
    toml.write_text(toml.read_text().replace('contact_links = ["foot"]', 'contact_links = "foot"'))
    done = cli("robots", str(folder))
    assert done.returncode == 2
    message = " ".join(done.stderr.split())
    assert "robot.toml" in message and "contact_links" in message
    good = cli("robots", str(HOPPER))
    assert good.returncode == 0, good.stderr


def test_check_hopper_mujoco_matches_urdf_and_writes_the_robot(tmp_path):
    done = cli("check", "--robot", "hopper", "--backends", "mujoco", "--out", str(tmp_path / "c"), "--steps", "40")
    assert done.returncode == 0, done.stderr
    with open(tmp_path / "c" / "model.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["robot"] for r in rows} == {"hopper"}
    # Every loaded value as the URDF's, the unlimited pitch hinge's (-inf, inf) included.
    bad = [(r["quantity"], r["item"]) for r in rows if r["ok"] != "1"]
    assert not bad, bad
    dof = [r for r in rows if r["quantity"] == "n_dof"]
    assert dof and dof[0]["loaded"] == "6"
    shapes = [r for r in rows if r["quantity"] == "collision_shapes"]
    assert len(shapes) == 4 and all(r["ok"] == "1" for r in shapes)
    with open(tmp_path / "c" / "replay.csv") as f:
        replay = list(csv.DictReader(f))
    assert len(replay) == 40 and "contact_foot" in replay[0]
    assert float(replay[0]["t_s"]) == pytest.approx(0.008)  # 125 Hz: the robot's control rate


# The checks that every ready engine passes on the hopper (the others are reported, see the report).
MUST_PASS = ("mass matrix", "bias forces (gravity, Coriolis)", "foot contact sensors",
             "determinism and state replay", "gymnasium and SB3 env checkers", "bad inputs")


@pytest.mark.parametrize("engine", ["mujoco", "pybullet"])
def test_conformance_hopper(tmp_path, engine):
    done = cli("conformance", "--robot", "hopper", "--backend", engine, "--out", str(tmp_path / "cf"))
    assert done.returncode in (0, 1), done.stderr
    with open(tmp_path / "cf" / "conformance.csv") as f:
        rows = {r["check"]: r for r in csv.DictReader(f)}
    assert {r["robot"] for r in rows.values()} == {"hopper"}
    for name in MUST_PASS:
        assert rows[name]["passed"] == "1", (name, rows[name]["detail"])
    assert rows["rest height after a drop"]["unit"] == "skipped"
    # PyBullet has no rotor inertia: a known, measured difference against MuJoCo's, not a failure.
    assert "known difference" in rows["mass matrix"]["detail"]
    manifest = json.loads((tmp_path / "cf" / "manifest.json").read_text())
    assert manifest["robot"]["name"] == "hopper"
