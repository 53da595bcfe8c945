"""MuJoCo's Hopper and Walker2d against Gymnasium's own models (Hopper-v5, Walker2d-v5).

The walker in MuJoCo is held bit for bit by tests/test_task.py; these tests hold the other
robots: they build, read the right lengths, touch the ground where Gymnasium's model does,
have Gymnasium's mass matrix, and follow Gymnasium's env step for step.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco
import numpy as np
import pytest

from biped_bench.backends import make_backend
from biped_bench.backends.base import PhysicsConfig
from biped_bench.model.gymnasium_urdf import gymnasium_xml
from biped_bench.model.robots import load_robot

ROBOTS = ("hopper", "walker2d")
_BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "gymnasium_equality.py"


def _equality_module():
    """benchmarks/gymnasium_equality.py (benchmarks is a folder of scripts, not a package)."""
    spec = importlib.util.spec_from_file_location("gymnasium_equality", _BENCH)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def _backend(name: str):
    robot = load_robot(name)
    return robot, make_backend("mujoco", robot.spec, PhysicsConfig.from_dict(robot.physics_for("mujoco")))


def _gym_model(name: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(gymnasium_xml(name)))
    return model, mujoco.MjData(model)


def _gym_touching(model: mujoco.MjModel, data: mujoco.MjData, links: tuple[str, ...]) -> list[float]:
    """1 for each link with a contact against Gymnasium's floor (after mj_forward)."""
    floor = model.geom("floor").id
    bodies = {int(model.geom_bodyid[g]) for c in data.contact[:data.ncon] for g in (c.geom1, c.geom2)
              if floor in (c.geom1, c.geom2) and g != floor}
    return [float(model.body(link).id in bodies) for link in links]


@pytest.mark.parametrize("name", ROBOTS)
def test_builds_and_reads_lengths(name: str) -> None:
    robot, backend = _backend(name)
    spec = robot.spec
    backend.set_state(np.array(robot.init_q), np.zeros(spec.n_dof))
    q, qd, contacts = backend.read()
    assert (len(q), len(qd), len(contacts)) == (spec.n_dof, spec.n_dof, len(spec.contact_links))
    np.testing.assert_array_equal(q, robot.init_q)
    assert backend.model.nu == len(spec.actuated_joints)
    # No massless bodies left: the root joints sit on the torso, as in Gymnasium's XML.
    assert [backend.model.body(i).name for i in range(backend.model.nbody)] == \
        ["world", *[b for b in spec.links if b not in ("world", "rootx_link", "rootz_link")]]
    backend.step(np.zeros(len(spec.actuated_joints)))
    assert np.all(np.isfinite(backend.read()[0]))


@pytest.mark.parametrize("name", ROBOTS)
def test_contacts_where_gymnasium_has_them(name: str) -> None:
    """At init_q the feet hang 4 cm above the ground (Gymnasium's model has no contact either);
    5 mm lower they touch it, in both; after a drop with no torque they stand on it."""
    robot, backend = _backend(name)
    spec = robot.spec
    gm, gd = _gym_model(name)
    for drop, expected in ((0.0, 0.0), (0.045, 1.0)):
        q = np.array(robot.init_q)
        q[1] -= drop  # rootz: the torso's height
        backend.set_state(q, np.zeros(spec.n_dof))
        gd.qpos[:] = q
        mujoco.mj_forward(gm, gd)
        assert backend.read()[2].tolist() == [expected] * len(spec.contact_links)
        assert _gym_touching(gm, gd, spec.contact_links) == [expected] * len(spec.contact_links)
    foot = backend.model.geom(f"{spec.contact_links[0]}_geom").id
    bottom = backend.data.geom_xpos[foot][2] - backend.model.geom_size[foot][0]
    assert bottom == pytest.approx(0.04 - 0.045, abs=1e-9)  # the capsule lies flat at q = 0
    backend.set_state(np.array(robot.init_q), np.zeros(spec.n_dof))
    for _ in range(60):  # 0.48 s: a 4 cm fall takes 0.09 s
        backend.step(np.zeros(len(spec.actuated_joints)))
    assert backend.read()[2].tolist() == [1.0] * len(spec.contact_links)


@pytest.mark.parametrize("name", ROBOTS)
def test_mass_matrix_is_gymnasiums(name: str) -> None:
    robot, backend = _backend(name)
    gm, gd = _gym_model(name)
    rng = np.random.default_rng(7)
    lo = np.where(np.isfinite(robot.spec.dof_lower), robot.spec.dof_lower, -np.pi)
    hi = np.where(np.isfinite(robot.spec.dof_upper), robot.spec.dof_upper, np.pi)
    for _ in range(3):
        q = rng.uniform(np.maximum(lo, -2.0), np.minimum(hi, 2.0))
        gd.qpos[:] = q
        mujoco.mj_forward(gm, gd)
        theirs = np.zeros((gm.nv, gm.nv))
        if hasattr(gd, "qM"):  # MuJoCo before 3.4 took the packed matrix itself
            mujoco.mj_fullM(gm, theirs, gd.qM)
        else:
            mujoco.mj_fullM(gm, gd, theirs)
        ours = backend.mass_matrix(q)
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)
        # The armature is in it: 1 kg m^2 on hopper's hinges, 0.01 on walker2d's.
        assert ours[3, 3] > robot.spec.armature["thigh_joint"]


@pytest.mark.parametrize("name", ROBOTS)
def test_steps_equal_gymnasium_env(name: str) -> None:
    """300 control steps of seeded random actions, reset at each of Gymnasium's terminations:
    qpos and qvel equal Gymnasium's env's within 1e-6 (measured: 1e-14 or less), the same contacts."""
    result = _equality_module().rollout(name, steps=300, seed=3)
    assert result["resets"] >= 1  # the comparison crossed falls and resets
    assert result["qpos"] < 1e-6
    assert result["qvel"] < 1e-6
    assert result["contact_list"] == 0
