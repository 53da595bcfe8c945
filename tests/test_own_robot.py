"""Bring your own robot: a folder with a URDF and a robot.toml, or a package's entry point.

A small planar "pogo" robot (a torso on the planar root and one actuated leg, both capsules) is
written here, as a user would, and run through the real CLI: ``robots``, ``check``,
``conformance`` and a short ``train``. The same folder is then registered by a package's
``biped_bench.robots`` entry point and found by name. Broken files name the file and the field.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest

from tests.conftest import run_cli

URDF = """<?xml version="1.0"?>
<robot name="pogo">
  <link name="world"/>
  <link name="slide_x"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <link name="slide_z"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="x" type="prismatic"><parent link="world"/><child link="slide_x"/><origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/><limit lower="-100" upper="100" effort="0" velocity="100"/></joint>
  <joint name="z" type="prismatic"><parent link="slide_x"/><child link="slide_z"/><origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-100" upper="100" effort="0" velocity="100"/></joint>
  <link name="body">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="2.0"/><inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.002"/></inertial>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><capsule radius="0.05" length="0.3"/></geometry></collision>
  </link>
  <joint name="pitch" type="continuous"><parent link="slide_z"/><child link="body"/><origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/><limit effort="0" velocity="100"/></joint>
  <link name="leg">
    <inertial><origin xyz="0 0 -0.25" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.001"/></inertial>
    <collision><origin xyz="0 0 -0.25" rpy="0 0 0"/><geometry><capsule radius="0.04" length="0.4"/></geometry></collision>
  </link>
  <joint name="hip" type="revolute"><parent link="body"/><child link="leg"/><origin xyz="0 0 -0.2" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/><limit lower="-1.0" upper="1.0" effort="20" velocity="100"/></joint>
</robot>
"""

TOML = """name = "pogo"
description = "a torso and one leg on a planar root: the test suite's own robot"
urdf = "pogo.urdf"
task = "locomotion"
root_link = "body"
dof_joints = ["x", "z", "pitch", "hip"]
actuated_joints = ["hip"]
contact_links = ["leg"]
init_q = [0.0, 0.7, 0.0, 0.0]
max_episode_steps = 200

[physics]
dt_s = 0.002
substeps = 4

[task_kwargs]
forward_reward_weight = 1.0
ctrl_cost_weight = 1e-3
healthy_reward = 1.0
terminate_when_unhealthy = true
healthy_z_range = [0.3, "inf"]
healthy_angle_range = [-0.5, 0.5]
reset_noise_scale = 5e-3
exclude_current_positions_from_observation = true
"""


def make_robot(folder: Path, toml: str = TOML, urdf: str = URDF) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "robot.toml").write_text(toml)
    (folder / "pogo.urdf").write_text(urdf)
    return folder


def test_robots_lists_the_folder_and_names_what_is_wrong(tmp_path: Path) -> None:
    robot = make_robot(tmp_path / "pogo")
    done = run_cli("robots", str(robot))
    assert done.returncode == 0, done.stderr
    assert "pogo" in done.stdout
    broken = make_robot(tmp_path / "broken", toml=TOML.replace('contact_links = ["leg"]', 'contact_links = ["foot"]'))
    done = run_cli("robots", str(broken))
    assert done.returncode == 2
    assert "robot.toml: contact_links: 'foot' not among the links of pogo.urdf" in done.stderr.replace("\n", "")
    bad_urdf = make_robot(tmp_path / "bad-urdf", urdf=URDF.replace('<mass value="2.0"/>', '<mass value="heavy"/>'))
    done = run_cli("robots", str(bad_urdf))
    assert done.returncode == 2 and "pogo.urdf: link 'body': value='heavy' is not a number" in done.stderr.replace("\n", "")


def test_check_conformance_and_train_run_on_a_robot_of_ones_own(tmp_path: Path) -> None:
    robot = make_robot(tmp_path / "pogo")
    done = run_cli("check", "--robot", str(robot), "--backends", "mujoco,pybullet", "--out", str(tmp_path / "check"),
                   "--steps", "40")
    assert done.returncode == 0, done.stdout + done.stderr
    with open(tmp_path / "check" / "model.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(r["ok"] == "1" for r in rows) and {r["robot"] for r in rows} == {"pogo"}
    done = run_cli("conformance", "--robot", str(robot), "--backend", "pybullet", "--out", str(tmp_path / "cf"))
    with open(tmp_path / "cf" / "conformance.csv") as f:
        checks = {r["check"]: r for r in csv.DictReader(f)}
    for name in ("loaded masses, inertias, COMs", "degrees of freedom and joint limits", "mass matrix",
                 "bias forces (gravity, Coriolis)", "contact-free motion, 1 s", "foot contact sensors",
                 "determinism and state replay", "gymnasium and SB3 env checkers", "bad inputs"):
        assert checks[name]["passed"] == "1", checks[name]
    # A freely pitching body parts between any two engines' first-order integrators at a 2 ms step:
    # the tolerance is twice the reference engines' own spread, which is far above 1e-6 here.
    assert 1e-5 < float(checks["contact-free motion, 1 s"]["tolerance"]) < 0.05
    assert float(checks["joint limits under full torque"]["measured"]) < 0.2  # rad past a limit, reported
    assert done.returncode in (0, 1), done.stderr
    done = run_cli("train", "--robot", str(robot), "--backend", "mujoco", "--algo", "td3", "--preset", "fast",
                   "--steps", "300", "--set", "learning_starts=100", "--eval-every", "200", "--eval-episodes", "2",
                   "--out", str(tmp_path / "runs"), "--no-progress", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    (run,) = (tmp_path / "runs").iterdir()
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["robot"] == "pogo"  # relative to where it was typed: no absolute path
    assert config["robot"]["name"] == "pogo" and config["robot"]["provider"] == "folder"
    assert config["env"] == {"robot": "pogo"}
    with open(run / "progress.csv") as f:
        progress = list(csv.DictReader(f))
    assert int(progress[-1]["timesteps"]) >= 300
    # The run carries its robot, byte for byte: shared, it replays with the original folder gone.
    for name in ("robot.toml", "pogo.urdf"):
        assert (run / "robot" / name).read_bytes() == (robot / name).read_bytes()
    robot.rename(tmp_path / "pogo-moved")
    done = run_cli("pack", str(tmp_path / "runs"), "--out", str(tmp_path / "shared"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    shared = tmp_path / "shared" / run.name  # packed: what a user downloads
    assert (shared / "robot" / "pogo.urdf").is_file() and not (shared / "model.zip").exists()
    done = run_cli("eval", str(shared), "--backend", "pybullet", "--episodes", "2", "--out", str(tmp_path / "ev"),
                   cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    with open(tmp_path / "ev" / "eval.csv") as f:
        assert len(list(csv.DictReader(f))) == 2
    manifest = json.loads((tmp_path / "ev" / "manifest.json").read_text())
    assert manifest["env"]["robot"] == "pogo" and manifest["robot"] == config["robot"]  # the files' hashes
    # A run whose robot is neither installed nor carried, or carried as a link, is refused by name.
    (shared / "robot").rename(tmp_path / "robot-away")
    done = run_cli("eval", str(shared), "--episodes", "1", "--out", str(tmp_path / "ev2"), cwd=tmp_path)
    assert done.returncode == 2 and "holds no copy of it" in " ".join(done.stderr.split()), done.stderr
    (shared / "robot").symlink_to(tmp_path / "robot-away", target_is_directory=True)
    done = run_cli("eval", str(shared), "--episodes", "1", "--out", str(tmp_path / "ev3"), cwd=tmp_path)
    assert done.returncode == 2 and "not a link" in done.stderr, done.stderr
    assert not (tmp_path / "ev2").exists() and not (tmp_path / "ev3").exists()


def test_a_package_registers_a_robot_by_entry_point(tmp_path: Path) -> None:
    site = tmp_path / "site"
    module = site / "pogo_robots"
    make_robot(module / "pogo")
    (module / "__init__.py").write_text("from pathlib import Path\nFOLDER = Path(__file__).parent / 'pogo'\n")
    info = site / "pogo_robots-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: pogo-robots\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[biped_bench.robots]\npogo = pogo_robots:FOLDER\n")
    (info / "RECORD").write_text("")
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    done = run_cli("robots", "--json", env=env)
    assert done.returncode == 0, done.stderr
    listed = {r["robot"]: r for r in json.loads(done.stdout)["robots"]}
    assert {"walker", "hopper", "walker2d", "pogo"} <= set(listed)
    assert listed["pogo"]["dof"] == 4 and listed["hopper"]["dof"] == 6 and listed["walker2d"]["dof"] == 9


def test_the_env_takes_a_folder_robot(tmp_path: Path) -> None:
    import gymnasium as gym
    import numpy as np

    import biped_bench  # noqa: F401

    robot = make_robot(tmp_path / "pogo")
    env = gym.make("BipedBench-v0", robot=str(robot), backend="mujoco", max_episode_steps=200)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3 + 4,) and env.action_space.shape == (1,)
    for _ in range(5):
        x_before = env.unwrapped.task.x
        obs, reward, terminated, truncated, info = env.step(np.array([0.3], np.float32))
        parts = info["reward_forward"] + info["reward_survive"] + info["reward_ctrl"]
        assert reward == pytest.approx(parts, abs=1e-12)  # the reward is the sum of its terms
        assert info["x_velocity"] == pytest.approx((info["x_position"] - x_before) / 0.008, rel=1e-12)  # dx/dt
        assert info["reward_ctrl"] == pytest.approx(-1e-3 * 0.3 ** 2, rel=1e-6)
    with pytest.raises(ValueError, match="urdf_path is the walker's"):
        gym.make("BipedBench-v0", robot=str(robot), urdf_path="x.urdf")
