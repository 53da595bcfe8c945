"""Gymnasium's Hopper and Walker2d in PyBullet and DART: the backends built from any RobotSpec.

Each test runs the real engines: the mass matrix and bias forces against MuJoCo's model of
Gymnasium's own XML (armature subtracted: neither engine has one), a contact-free fall, the foot
contacts, and the joint damping as the energy it takes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from biped_bench.backends import make_backend
from biped_bench.backends.base import Backend, PhysicsConfig
from biped_bench.model.robots import load_robot

ENGINES = ("pybullet", "dart")
ROBOTS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5"}
# A pose inside every joint's limits, high above the ground (rootz = 3 m).
HIGH_POSE = {"hopper": [0.0, 3.0, 0.1, -0.3, -0.4, 0.2],
             "walker2d": [0.0, 3.0, 0.1, -0.3, -0.4, 0.2, -0.5, -0.2, -0.1]}


def _backend(engine: str, robot_name: str, spec=None) -> Backend:
    robot = load_robot(robot_name)
    return make_backend(engine, spec or robot.spec, PhysicsConfig(**robot.physics_for(engine)))


def _gymnasium_model(robot_name: str):
    """MuJoCo's model compiled from Gymnasium's own XML, and its data."""
    gymnasium = pytest.importorskip("gymnasium")
    mujoco = pytest.importorskip("mujoco")
    model = gymnasium.make(ROBOTS[robot_name]).unwrapped.model
    return mujoco, model, mujoco.MjData(model)


def _random_poses(spec, n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` poses inside the joint limits (unlimited ones in [-1, 1] rad), the torso 1.25 m up."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(n):
        q = rng.uniform(np.maximum(spec.dof_lower, -1.0), np.minimum(spec.dof_upper, 1.0))
        q[1] = 1.25
        poses.append(q)
    return poses


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("robot_name", ROBOTS)
def test_the_robot_builds_and_its_state_round_trips(engine, robot_name):
    spec = load_robot(robot_name).spec
    backend = _backend(engine, robot_name)
    q = np.array(HIGH_POSE[robot_name])
    qd = np.linspace(-0.5, 0.7, spec.n_dof)
    backend.set_state(q, qd)
    q_read, qd_read, contacts = backend.read()
    assert q_read.shape == qd_read.shape == (spec.n_dof,)
    assert contacts.shape == (len(spec.contact_links),)
    np.testing.assert_allclose(q_read, q, atol=1e-12)
    np.testing.assert_allclose(qd_read, qd, atol=1e-12)
    backend.step(np.zeros(len(spec.actuated_joints)))  # one torque per actuated joint
    assert np.all(np.isfinite(backend.read()[0]))
    model = backend.loaded_model()
    assert model.n_dof == spec.n_dof
    assert any("armature" in note for note in model.notes)  # what the engine leaves out is said
    backend.close()


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("robot_name", ROBOTS)
def test_mass_matrix_and_bias_forces_equal_gymnasium_s_mujoco_model_less_its_armature(engine, robot_name):
    mujoco, model, data = _gymnasium_model(robot_name)
    spec = load_robot(robot_name).spec
    armature = np.diag([spec.armature.get(j, 0.0) for j in spec.dof_joints])
    np.testing.assert_array_equal(np.diag(armature), model.dof_armature)  # the same coordinates
    backend = _backend(engine, robot_name)
    rng = np.random.default_rng(1)
    for q in _random_poses(spec, 3):
        qd = rng.uniform(-1.0, 1.0, spec.n_dof)
        data.qpos[:], data.qvel[:] = q, qd
        mujoco.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        expected = full - armature
        got = backend.mass_matrix(q)
        assert np.abs(got - expected).max() <= 1e-6 * np.abs(expected).max()
        bias = backend.bias_forces(q, qd)
        assert np.abs(bias - data.qfrc_bias).max() <= 1e-6 * np.abs(data.qfrc_bias).max()
    backend.close()


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("robot_name", ROBOTS)
def test_a_robot_far_above_the_ground_falls_freely_and_rigidly(engine, robot_name):
    spec = load_robot(robot_name).spec
    backend = _backend(engine, robot_name)
    q0 = np.array(HIGH_POSE[robot_name])
    backend.set_state(q0, np.zeros(spec.n_dof))
    steps = 25
    for _ in range(steps):
        backend.step(np.zeros(len(spec.actuated_joints)))
    q, qd, contacts = backend.read()
    g, dt = backend.physics.gravity_mps2, backend.physics.dt_s
    t = steps * backend.physics.control_dt_s  # 0.2 s
    assert not contacts.any()
    # Uniform gravity on a body at rest moves no joint: it falls as one rigid body.
    np.testing.assert_allclose(np.delete(q, 1), np.delete(q0, 1), atol=1e-9)
    assert qd[1] == pytest.approx(-g * t, abs=1e-9)
    # Both engines integrate semi-implicit Euler: z_n = z_0 - g dt^2 n (n + 1) / 2 exactly,
    # g dt t / 2 (2 mm here) below the continuous fall z_0 - g t^2 / 2.
    assert q[1] == pytest.approx(q0[1] - g * t * (t + dt) / 2, abs=1e-9)
    assert abs(q[1] - (q0[1] - g * t * t / 2)) <= g * dt * t / 2 + 1e-9
    backend.close()


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("robot_name", ROBOTS)
def test_the_feet_touch_the_ground_after_falling_from_the_initial_pose(engine, robot_name):
    robot = load_robot(robot_name)
    spec = robot.spec
    backend = _backend(engine, robot_name)
    # The feet's capsules (radius 0.06 m) sit with their axis 0.1 m up: 4 cm above the ground.
    backend.set_state(np.array(robot.init_q), np.zeros(spec.n_dof))
    np.testing.assert_array_equal(backend.read()[2], np.zeros(len(spec.contact_links)))
    for _ in range(round(0.5 / backend.physics.control_dt_s)):
        backend.step(np.zeros(len(spec.actuated_joints)))
    q, _, contacts = backend.read()
    init_z = robot.init_q[1]
    np.testing.assert_array_equal(contacts, np.ones(len(spec.contact_links)))
    # Landed on the feet: the torso at least the 4 cm gap lower (DART's walker2d and both hoppers
    # stand still at 1.210 m; PyBullet's walker2d, unpowered, has begun to fold: 1.196 m).
    assert init_z - 0.1 < q[1] <= init_z - 0.035
    backend.close()


def _spin_energy(backend: Backend, spec, joint: str) -> tuple[float, float, float]:
    """Spin ``joint`` at 1 rad/s in zero gravity for 0.2 s: the kinetic energy (J) at the start and
    the end, and the energy the joint dampers took, the integral of sum c_j qd_j^2 over the time."""
    backend.set_gravity_vector((0.0, 0.0, 0.0))
    qd0 = np.zeros(spec.n_dof)
    qd0[spec.dof_joints.index(joint)] = 1.0
    backend.set_state(np.array(HIGH_POSE[spec.name]), qd0)
    states = [backend.read()[:2]]
    for _ in range(25):
        backend.step(np.zeros(len(spec.actuated_joints)))
        states.append(backend.read()[:2])
    damping = np.array([spec.joints[j].damping for j in spec.dof_joints])
    power = np.array([damping @ qd ** 2 for _, qd in states])
    dissipated = float(np.trapezoid(power, dx=backend.physics.control_dt_s))
    energy = [0.5 * qd @ backend.mass_matrix(q) @ qd for q, qd in (states[0], states[-1])]
    return energy[0], energy[1], dissipated


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("robot_name", ROBOTS)
def test_joint_damping_takes_the_energy_it_should(engine, robot_name):
    spec = load_robot(robot_name).spec
    start, end, dissipated = _spin_energy(_backend(engine, robot_name), spec, "foot_joint")
    assert dissipated > 0.1 * start  # the damping matters over 0.2 s
    assert start - end == pytest.approx(dissipated, rel=0.03)
    # The same robot without damping keeps its energy: what went was the dampers'.
    joints = {name: dataclasses.replace(j, damping=0.0) for name, j in spec.joints.items()}
    undamped = dataclasses.replace(spec, joints=joints)
    start, end, dissipated = _spin_energy(_backend(engine, robot_name, undamped), undamped, "foot_joint")
    assert dissipated == 0.0
    assert end == pytest.approx(start, rel=0.01)
