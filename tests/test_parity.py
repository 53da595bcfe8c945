"""The three engines run the same walker: same masses, same dynamics, same free motion.

Differences are allowed only where engines legitimately differ (contacts, joint limits),
and even there within stated bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from biped_bench.backends import BACKEND_NAMES, make_backend
from biped_bench.backends.base import PhysicsConfig
from biped_bench.experiments.engines.conformance import airborne_spec, drop, free_motion, random_configurations
from biped_bench.model.spec import load_spec
from tests.conftest import ENGINE_PAIRS


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_loaded_masses_equal_the_urdf(backends, engine):
    spec = load_spec()
    loaded = backends[engine].loaded_model()
    for link in spec.moving_links:
        assert loaded.link_mass_kg[link] == pytest.approx(spec.links[link].mass_kg, rel=1e-12), link
        np.testing.assert_allclose(loaded.link_inertia_diag[link], spec.links[link].inertia_diag,
                                   rtol=1e-9, err_msg=link)
        np.testing.assert_allclose(loaded.link_com_m[link], spec.links[link].com_m, atol=1e-12, err_msg=link)
    moving_total = sum(loaded.link_mass_kg[link] for link in spec.moving_links)
    assert moving_total == pytest.approx(0.615121, rel=1e-12)  # robot 0.613121 + slider + boom
    assert loaded.n_dof == 6
    for joint in spec.dof_joints:
        assert loaded.joint_limits[joint] == pytest.approx((spec.joints[joint].lower, spec.joints[joint].upper))


@pytest.mark.parametrize("a,b", ENGINE_PAIRS)
def test_mass_matrix_and_bias_forces_agree(backends, a, b):
    for q, qd in random_configurations(load_spec(), 20):
        ma, mb = backends[a].mass_matrix(q), backends[b].mass_matrix(q)
        assert np.linalg.norm(ma - mb) <= 1e-9 * np.linalg.norm(ma), (q, ma - mb)
        ga, gb = backends[a].bias_forces(q, qd), backends[b].bias_forces(q, qd)
        assert np.linalg.norm(ga - gb) <= 1e-9 * np.linalg.norm(ga), (q, qd, ga - gb)
    # And the mass matrix means what it should: the x slider carries the whole moving robot.
    m0 = backends[a].mass_matrix(np.zeros(6))
    spec = load_spec()
    assert m0[0, 0] == pytest.approx(spec.robot_mass_kg + spec.links["boom"].mass_kg + spec.links["slider"].mass_kg)
    assert m0[1, 1] == pytest.approx(spec.robot_mass_kg)  # the vertical slider carries the waist and legs
    g0 = backends[a].bias_forces(np.zeros(6), np.zeros(6))
    assert g0[1] == pytest.approx(9.81 * spec.robot_mass_kg)


@pytest.fixture(scope="module")
def airborne_backends(tmp_path_factory):
    """The walker with its boom raised 10 m and its vertical range widened: 1 s of free fall
    touches neither the ground nor a slider limit."""
    spec = airborne_spec(tmp_path_factory.mktemp("urdf"))
    assert spec.waist_origin_m[1] == 10.0
    made = {name: make_backend(name, spec, PhysicsConfig()) for name in BACKEND_NAMES}
    yield made
    for b in made.values():
        b.close()


def test_contact_free_motion_agrees_to_1e6_rad(airborne_backends):
    spec = load_spec()
    # conformance's: 1 s of small seeded torques from a bent pose; it raises on any contact.
    runs = {name: free_motion(backend) for name, backend in airborne_backends.items()}
    some = runs[BACKEND_NAMES[0]]
    margin = 0.05
    assert np.all(some[:, 2:] > spec.lower_limits + margin) and np.all(some[:, 2:] < spec.upper_limits - margin), \
        "the test motion must stay away from the joint limits"
    assert some[-1, 1] == pytest.approx(-0.5 * 9.81 * 1.0 ** 2, abs=0.05)  # it really fell for 1 s
    assert np.ptp(some[:, 2:], axis=0).min() > 0.01  # and the legs really moved
    for a, b in ENGINE_PAIRS:
        diff = np.abs(runs[a] - runs[b]).max()
        assert diff < 1e-6, f"{a} vs {b}: {diff:.3g}"


def test_drop_rest_height_agrees_within_3mm_and_limits_hold(backends):
    spec = load_spec()
    rest = {}
    for name, backend in backends.items():
        heights, worst = drop(backend, spec)
        assert worst < 0.01, f"{name}: a joint went {worst:.4f} rad past its limit"
        # At rest: the last 0.2 s moved less than 0.5 mm.
        assert np.ptp(heights[-10:]) < 5e-4, name
        rest[name] = heights[-1]
    for a, b in ENGINE_PAIRS:
        assert abs(rest[a] - rest[b]) < 0.003, f"{a} {rest[a]:.4f} m vs {b} {rest[b]:.4f} m"


def test_stiffer_mujoco_contacts_sink_less_and_rest_nearer_the_rigid_engines(backends):
    """mujoco_contact_timeconst_s sets MuJoCo's contact time constant; the rigid engines ignore it."""
    spec = load_spec()
    stiff = make_backend("mujoco", spec, PhysicsConfig(mujoco_contact_timeconst_s=0.002))
    try:
        assert np.allclose(stiff.model.geom_solref[:, 0], 0.002)
        assert np.allclose(backends["mujoco"].model.geom_solref[:, 0], 0.02)  # MuJoCo's default
        rest = {}
        for name, backend in (("soft", backends["mujoco"]), ("stiff", stiff), ("pybullet", backends["pybullet"])):
            heights, _ = drop(backend, spec)
            rest[name] = heights[-1]
        assert abs(rest["stiff"] - rest["pybullet"]) < abs(rest["soft"] - rest["pybullet"])
        assert rest["stiff"] > rest["soft"]  # sinks less into the floor
    finally:
        stiff.close()


def test_a_mujoco_contact_stiffer_than_two_steps_is_refused():
    with pytest.raises(ValueError, match="mujoco_contact_timeconst_s must be at least 2 physics steps"):
        PhysicsConfig(mujoco_contact_timeconst_s=0.001)
