"""Drake runs Gymnasium's Hopper and Walker2d: the state round trip, the mass matrix of
Gymnasium's own MuJoCo model (rotor inertia included), a contact-free free fall at -g,
the foot's ground contact, the pair frictions and the self-collision filter."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pydrake")
mujoco = pytest.importorskip("mujoco")

import gymnasium as gym  # noqa: E402

from biped_bench.backends import make_backend  # noqa: E402
from biped_bench.backends.base import PhysicsConfig  # noqa: E402
from biped_bench.model.robots import load_robot  # noqa: E402

REFERENCE = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5"}


@pytest.fixture(scope="module", params=sorted(REFERENCE))
def robot_backend(request):
    """(robot, its Drake backend with the robot's default physics), one build per robot."""
    robot = load_robot(request.param)
    backend = make_backend("drake", robot.spec, PhysicsConfig(**robot.physics_for("drake")))
    yield robot, backend
    backend.close()


def test_it_builds_and_the_state_round_trips(robot_backend):
    robot, backend = robot_backend
    spec = robot.spec
    assert backend.loaded_model().n_dof == spec.n_dof
    rng = np.random.default_rng(1)
    q = np.array(robot.init_q) + rng.uniform(-0.1, 0.1, spec.n_dof)
    qd = rng.uniform(-1.0, 1.0, spec.n_dof)
    backend.set_state(q, qd)
    q_read, qd_read, contacts = backend.read()
    assert q_read.shape == qd_read.shape == (spec.n_dof,)
    assert contacts.shape == (len(spec.contact_links),)
    np.testing.assert_array_equal(q_read, q)
    np.testing.assert_array_equal(qd_read, qd)


def test_the_mass_matrix_is_gymnasiums_armature_included(robot_backend):
    robot, backend = robot_backend
    model = gym.make(REFERENCE[robot.name]).unwrapped.model
    data = mujoco.MjData(model)
    assert model.nv == robot.spec.n_dof
    assert model.dof_armature.max() > 0  # the comparison covers the rotor inertia
    rng = np.random.default_rng(0)
    for _ in range(3):
        # Gymnasium's qpos: rootx, rootz, rooty, then the joints in spec.dof_joints' order.
        q = rng.uniform(-1.0, 1.0, robot.spec.n_dof)
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        expected = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, expected)
        got = backend.mass_matrix(q)
        # Without the rotor inertia the diagonal would be short by the armature (Hopper's 1 kg m^2,
        # Walker2d's 0.01 against entries of 10-30): far outside the tolerance.
        assert np.abs(got - expected).max() <= 1e-6 * np.abs(expected).max()


def test_a_contact_free_fall_accelerates_the_root_at_minus_g(robot_backend):
    robot, backend = robot_backend
    spec, physics = robot.spec, backend.physics
    q = np.array(robot.init_q, dtype=float)
    q[1] = 3.0  # 3 m up: the feet are far from the ground for a control step
    # Joints inside their ranges (not on a limit), so that nothing but gravity acts.
    for k, joint in enumerate(spec.dof_joints[3:], start=3):
        q[k] = 0.5 * (max(spec.joints[joint].lower, -0.6) + min(spec.joints[joint].upper, 0.6)) - 0.1
    backend.set_state(q, np.zeros(spec.n_dof))
    backend.step(np.zeros(len(spec.actuated_joints)))
    q1, qd1, contacts = backend.read()
    n, dt, g = physics.substeps, physics.dt_s, physics.gravity_mps2
    assert qd1[1] / (n * dt) == pytest.approx(-g, rel=1e-9)
    # Every other coordinate keeps its zero velocity: no joint moves, no damping acts.
    np.testing.assert_allclose(np.delete(qd1, 1), 0.0, atol=1e-9)
    # Drake's discrete step is semi-implicit Euler: z falls g dt^2 n (n + 1) / 2.
    assert q1[1] - q[1] == pytest.approx(-g * dt * dt * n * (n + 1) / 2, rel=1e-9)
    assert not contacts.any()


def test_the_foot_touches_the_ground_after_falling_from_the_reset_pose(robot_backend):
    robot, backend = robot_backend
    spec, physics = robot.spec, backend.physics
    backend.set_state(np.array(robot.init_q, dtype=float), np.zeros(spec.n_dof))
    assert not backend.read()[2].any()  # the feet start 0.04 m above the ground
    for _ in range(round(0.5 / physics.control_dt_s)):
        backend.step(np.zeros(len(spec.actuated_joints)))
    q, _, contacts = backend.read()
    np.testing.assert_array_equal(contacts, np.ones(len(spec.contact_links)))  # every foot on the ground
    assert q[1] < robot.init_q[1] - 0.03  # it came down onto the ground, not just rocked in the air


def test_each_links_pair_friction_with_the_ground_is_the_specs(robot_backend):
    robot, backend = robot_backend
    inspector = backend._query_port.Eval(backend.context).inspector()

    def friction(gid) -> float:
        return inspector.GetProximityProperties(gid).GetProperty("material", "coulomb_friction").dynamic_friction()

    ground = friction(backend._ground_geometry)
    plant = backend.plant
    for link in robot.spec.colliding_links:
        for gid in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(link)):
            a = friction(gid)
            # Drake's combination of two geometries' coefficients.
            assert 2 * a * ground / (a + ground) == pytest.approx(robot.spec.friction_of(link, 1.0), rel=1e-12)


def test_links_collide_with_each_other_only_where_the_spec_says(robot_backend):
    robot, backend = robot_backend
    plant = backend.plant
    inspector = backend._query_port.Eval(backend.context).inspector()
    (thigh,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("thigh"))
    (foot,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("foot"))
    (leg,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("leg"))
    assert inspector.CollisionFiltered(thigh, leg)  # parent and child never collide
    assert inspector.CollisionFiltered(thigh, foot) is not robot.spec.self_collision
    assert robot.spec.self_collision is (robot.name == "hopper")
