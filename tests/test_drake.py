"""The Drake backend runs the same walker as the reference engines: same model, same free
motion, contacts and limits within the reference engines' bounds, exact replay, env checkers,
every physics setting honoured or refused."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pydrake")

import gymnasium as gym  # noqa: E402
from gymnasium.utils.env_checker import check_env as gym_check_env  # noqa: E402
from stable_baselines3.common.env_checker import check_env as sb3_check_env  # noqa: E402

from biped_bench.backends import BACKEND_NAMES, make_backend  # noqa: E402
from biped_bench.backends.base import PhysicsConfig, PhysicsDivergedError, check_solver  # noqa: E402
from biped_bench.backends.drake_backend import DrakeBackend  # noqa: E402
from biped_bench.experiments.engines.conformance import airborne_spec as lift, drop, free_motion, random_configurations  # noqa: E402
from biped_bench.model.spec import load_spec  # noqa: E402
from tests.conftest import assert_replays_from_saved_state  # noqa: E402
from tests.test_env import rollout, walking_like_actions  # noqa: E402

SPEC = load_spec()
# The vertical slider's value that puts straight legs' feet exactly on the ground.
Z_STAND = SPEC.standing_height_m - SPEC.waist_origin_m[1]

Physics = PhysicsConfig


@pytest.fixture(scope="module")
def drake():
    made = make_backend("drake")
    yield made
    made.close()


@pytest.fixture(scope="module")
def mujoco():
    made = make_backend("mujoco")
    yield made
    made.close()


@pytest.fixture(scope="module")
def airborne_spec(tmp_path_factory):
    """The walker lifted 10 m (conformance's): 1.2 s of free fall touches neither the ground nor a slider limit."""
    return lift(tmp_path_factory.mktemp("urdf"))


def settle_straight(backend, steps: int = 50) -> np.ndarray:
    """Straight legs with the feet just touching, zero torque: each control step's penetration (m)."""
    q0 = np.zeros(6)
    q0[1] = Z_STAND
    backend.set_state(q0, np.zeros(6))
    depth = []
    for _ in range(steps):
        backend.step(np.zeros(4))
        depth.append(Z_STAND - backend.read()[0][1])
    return np.array(depth)


# -- the model as loaded ----------------------------------------------------------------------
def test_loaded_masses_inertias_and_coms_equal_the_urdf_and_mass_scale_doubles_them(drake):
    loaded = drake.loaded_model()
    assert loaded.engine == "drake" and loaded.version == "1.51.1" and loaded.n_dof == 6
    for link in SPEC.moving_links:
        assert loaded.link_mass_kg[link] == pytest.approx(SPEC.links[link].mass_kg, rel=1e-12), link
        np.testing.assert_allclose(loaded.link_inertia_diag[link], SPEC.links[link].inertia_diag, rtol=1e-9,
                                   err_msg=link)
        np.testing.assert_allclose(loaded.link_com_m[link], SPEC.links[link].com_m, atol=1e-12, err_msg=link)
    assert sum(loaded.link_mass_kg[link] for link in SPEC.moving_links) == pytest.approx(0.615121, rel=1e-12)
    for joint in SPEC.dof_joints:
        assert loaded.joint_limits[joint] == pytest.approx((SPEC.joints[joint].lower, SPEC.joints[joint].upper))
    # The foot, hip and knee spheres and the ground collide.
    assert sorted(loaded.contact_geometry) == sorted(["ground", *(f"{part}{side}_collision" for part in
                                                                  ("foot", "hip", "knee") for side in "RL")])
    assert loaded.contact_geometry["footR_collision"].startswith("sphere size=[0.01]")
    assert loaded.contact_geometry["kneeL_collision"].startswith("sphere size=[0.011]")
    assert loaded.contact_geometry["ground"].startswith("box size=[400.0, 400.0, 1.0]")
    # 'biped-bench check' finds every link's spheres in what Drake loaded, as in the other engines.
    from biped_bench.experiments.engines.check import compare_model

    rows = compare_model("drake", SPEC)
    spheres = [r for r in rows if r.quantity == "collision_spheres"]
    assert len(spheres) == len(SPEC.colliding_links) == 6 and all(r.ok for r in rows), [r for r in rows if not r.ok]
    heavy = make_backend("drake", physics=PhysicsConfig(mass_scale=2.0))
    try:
        doubled = heavy.loaded_model()
        for link in SPEC.moving_links:
            assert doubled.link_mass_kg[link] == pytest.approx(2 * SPEC.links[link].mass_kg, rel=1e-12), link
            np.testing.assert_allclose(doubled.link_inertia_diag[link], 2 * np.array(SPEC.links[link].inertia_diag),
                                       rtol=1e-9, err_msg=link)
            np.testing.assert_allclose(doubled.link_com_m[link], SPEC.links[link].com_m, atol=1e-12, err_msg=link)
        assert doubled.link_mass_kg["stump"] == pytest.approx(0.001)  # welded to the ground: not scaled
        q = random_configurations(SPEC, 1, seed=5)[0][0]
        np.testing.assert_allclose(heavy.mass_matrix(q), 2 * drake.mass_matrix(q), rtol=1e-12)
    finally:
        heavy.close()


def test_mass_matrix_and_bias_forces_equal_mujocos(drake, mujoco):
    for q, qd in random_configurations(SPEC, 20):
        md, mm = drake.mass_matrix(q), mujoco.mass_matrix(q)
        assert np.linalg.norm(md - mm) <= 1e-9 * np.linalg.norm(mm), (q, md - mm)
        gd, gm = drake.bias_forces(q, qd), mujoco.bias_forces(q, qd)
        assert np.linalg.norm(gd - gm) <= 1e-9 * np.linalg.norm(gm), (q, qd, gd - gm)
    m0 = drake.mass_matrix(np.zeros(6))
    assert m0[0, 0] == pytest.approx(SPEC.robot_mass_kg + SPEC.links["boom"].mass_kg + SPEC.links["slider"].mass_kg)
    assert m0[1, 1] == pytest.approx(SPEC.robot_mass_kg)  # the vertical slider carries the waist and legs
    # Gravity on the left-hand side, as in the other engines: +m g on the vertical slider.
    assert drake.bias_forces(np.zeros(6), np.zeros(6))[1] == pytest.approx(9.81 * SPEC.robot_mass_kg)


def test_gravity_is_the_configured_one_and_may_pull_up():
    for g in (20.0, -3.0):
        backend = make_backend("drake", physics=PhysicsConfig(gravity_mps2=g, allow_upward_gravity=g < 0))
        try:
            assert backend.bias_forces(np.zeros(6), np.zeros(6))[1] == pytest.approx(g * SPEC.robot_mass_kg)
        finally:
            backend.close()


# -- motion ---------------------------------------------------------------------------------
def test_contact_free_motion_equals_mujocos_to_1e6_rad(airborne_spec):
    runs = {}
    for name in ("drake", "mujoco"):
        backend = make_backend(name, airborne_spec, PhysicsConfig())
        try:
            runs[name] = free_motion(backend)  # tests/test_parity.py's motion; raises on a contact
        finally:
            backend.close()
    some = runs["drake"]
    assert np.all(some[:, 2:] > SPEC.lower_limits + 0.05) and np.all(some[:, 2:] < SPEC.upper_limits - 0.05)
    assert some[-1, 1] == pytest.approx(-0.5 * 9.81 * 1.0 ** 2, abs=0.05)  # it really fell for 1 s
    assert np.ptp(some[:, 2:], axis=0).min() > 0.01  # and the legs really moved
    diff = np.abs(runs["drake"] - runs["mujoco"]).max()
    assert diff < 1e-6, f"drake vs mujoco: {diff:.3g}"


def test_drop_rest_height_lies_within_the_reference_engines_and_limits_hold(drake):
    """tests/test_parity.py's drop: Drake rests within 1 mm of the reference engines' range and
    within 3 mm (their mutual bound) of each; no joint goes 0.01 rad past its limit."""
    rest = {}
    for name in (*BACKEND_NAMES, "drake"):
        backend = drake if name == "drake" else make_backend(name)
        try:
            heights, worst = drop(backend, SPEC)
            assert worst < 0.01, f"{name}: a joint went {worst:.4f} rad past its limit"
            assert np.ptp(heights[-10:]) < 5e-4, name  # at rest
            rest[name] = heights[-1]
        finally:
            if name != "drake":
                backend.close()
    others = [rest[name] for name in BACKEND_NAMES]
    assert min(others) - 0.001 <= rest["drake"] <= max(others) + 0.001, rest
    for name in BACKEND_NAMES:
        assert abs(rest["drake"] - rest[name]) < 0.003, rest


def full_torque_limit_excursion(backend, steps: int = 60) -> float:
    """30 N m (the URDF's effort limit) on every leg joint, in the air, its sign flipped every
    10 control steps so that each joint slams into both limits: the worst excursion past one (rad)."""
    q0 = np.array([0.0, 0.0, 0.0, 0.0, 0.7, 0.7])
    backend.set_state(q0, np.zeros(6))
    worst = 0.0
    for k in range(steps):
        s = 1.0 if (k // 10) % 2 == 0 else -1.0
        backend.step(np.array([30.0 * s, -30.0 * s, 30.0 * s, 30.0 * s]))
        q = backend.read()[0]
        worst = max(worst, float(np.max(SPEC.lower_limits - q[2:])), float(np.max(q[2:] - SPEC.upper_limits)))
        assert q[1] > -9.0  # still in the air: the limits alone stop the joints
    return worst


def test_joint_limits_hold_under_full_torque_with_sap(airborne_spec):
    backend = make_backend("drake", airborne_spec, Physics(solver="sap"))
    try:
        worst = full_torque_limit_excursion(backend)
    finally:
        backend.close()
    # Measured 2.0e-5 rad (the same with "lagged" and "similar": in the air only the SAP solver's
    # limit constraints act); MuJoCo 0.094, PyBullet 0.098, DART 2e-10 in the same run.
    assert worst < 1e-3, f"sap: {worst:.3g} rad past a limit"


def test_tamsi_lets_the_joints_through_their_limits_under_full_torque(airborne_spec):
    """TAMSI's joint limits are a penalty that 30 N m overpowers: why "sap" is the default."""
    backend = make_backend("drake", airborne_spec, Physics(solver="tamsi"))
    try:
        worst = full_torque_limit_excursion(backend)
    finally:
        backend.close()
    assert worst > 0.1, f"tamsi held the limits to {worst:.3g} rad"


# -- contacts -------------------------------------------------------------------------------
def test_contacts_are_per_foot_and_the_ground_has_its_configured_extent(drake):
    q = np.zeros(6)
    q[1] = Z_STAND - 1e-4
    drake.set_state(q, np.zeros(6))
    assert drake.read()[2].tolist() == [1.0, 1.0]  # from the geometry, right after set_state
    drake.step(np.zeros(4))
    assert drake.read()[2].tolist() == [1.0, 1.0]  # from Drake's contact results
    q[1], q[2] = Z_STAND + 0.01, 0.0  # lifted 1 cm ...
    q[3] = -0.6  # ... with the left leg swung forward: neither foot down
    drake.set_state(q, np.zeros(6))
    assert drake.read()[2].tolist() == [0.0, 0.0]
    q[1], q[3], q[5] = Z_STAND - 1e-4, 0.0, 0.6  # left knee bent: its foot off the ground
    drake.set_state(q, np.zeros(6))
    assert drake.read()[2].tolist() == [1.0, 0.0]
    drake.step(np.zeros(4))
    assert drake.read()[2].tolist() == [1.0, 0.0]
    # A ground of half extent 5 cm ends before the feet (at y = +-0.0775 m): they fall past it.
    narrow = make_backend("drake", physics=PhysicsConfig(ground_half_extent_m=0.05))
    try:
        depth = settle_straight(narrow, steps=10)
        assert narrow.read()[2].tolist() == [0.0, 0.0]
        assert depth[-1] > 0.1  # fell 10 cm below the standing height in 0.2 s
        assert narrow.loaded_model().contact_geometry["ground"].startswith("box size=[0.1, 0.1, 1.0]")
    finally:
        narrow.close()


def test_drakes_own_contact_holds_the_robot_up_on_its_feet(drake):
    depth = settle_straight(drake)
    # Measured 0.28 mm (SAP's near-rigid regularisation of Drake's 1e6 N/m): stiff, not rigid.
    assert 1e-5 < depth[-1] < 1e-3
    assert drake.read()[2].tolist() == [1.0, 1.0]


@pytest.mark.parametrize("tc", [0.02, 0.005])
def test_contact_timeconst_is_a_critically_damped_spring_of_m_over_tc2_per_foot(tc):
    """k = m / tc^2 under each foot: standing on two, the static penetration is g tc^2 / 2, and
    it is PyBullet's with the same setting (its rigid contact adds its own 0.01 mm)."""
    physics = PhysicsConfig(contact_timeconst_s=tc)
    depth = {}
    for name in ("drake", "pybullet"):
        backend = make_backend(name, physics=physics)
        try:
            depth[name] = settle_straight(backend)
        finally:
            backend.close()
    expected = 9.81 * tc ** 2 / 2  # 1.96 mm at 0.02 s, 0.12 mm at 0.005 s
    assert depth["drake"][-1] == pytest.approx(expected, rel=0.01)
    assert np.ptp(depth["drake"][-10:]) < 1e-3 * expected  # at rest
    # Released touching the ground at rest, a critically damped foot sinks without overshoot
    # (an undamped spring would swing to twice the static depth).
    assert depth["drake"].max() <= 1.01 * depth["drake"][-1]
    assert abs(depth["drake"][-1] - depth["pybullet"][-1]) < 2e-5


def test_contact_timeconst_is_refused_by_the_hunt_crossley_solvers():
    for solver in ("lagged", "similar", "tamsi"):
        with pytest.raises(ValueError, match=f"contact_timeconst_s needs solver 'sap' \\(got '{solver}'\\)"):
            make_backend("drake", physics=Physics(solver=solver, contact_timeconst_s=0.01))


def foot_slip(backend, steps: int = 5, v0: float = 1.0) -> float:
    """Straight legs on the ground, pushed forward at ``v0`` (m/s), zero torque: how far the right
    foot's sphere centre moves forward in ``steps`` control steps (m), from the planar kinematics
    of the URDF (a foot that sticks only rolls, one that slips slides)."""
    knee = SPEC.joints[SPEC.dof_joints[4]]
    foot = SPEC.foot_links[0]
    weld = next(j for j in SPEC.joints.values() if j.child == foot)
    thigh, shank = -knee.origin_m[2], -(weld.origin_m[2] + SPEC.links[foot].spheres[0][0][2])

    def foot_x(q: np.ndarray) -> float:
        return q[0] - thigh * np.sin(q[2]) - shank * np.sin(q[2] + q[4])

    q, qd = np.zeros(6), np.zeros(6)
    q[1], qd[0] = Z_STAND - 2.8e-4, v0  # on its feet at its rest penetration
    backend.set_state(q, qd)
    for _ in range(steps):
        backend.step(np.zeros(4))
    return foot_x(backend.read()[0]) - foot_x(q)


def test_friction_sets_how_far_a_pushed_walkers_feet_slip():
    slip = {}
    for mu in (0.0, 0.05, 0.3, 1.0):
        backend = make_backend("drake", physics=PhysicsConfig(friction=mu))
        try:
            slip[mu] = foot_slip(backend)
        finally:
            backend.close()
    # Measured 0.100, 0.0646, 0.0237, 0.0097 m: the more friction, the less slip.
    assert slip[0.0] == pytest.approx(0.1, abs=1e-3)  # frictionless: the foot keeps the push's 1 m/s
    assert slip[0.0] > slip[0.05] + 0.02 > slip[0.3] + 0.04 > slip[1.0] + 0.05
    # At mu = 0.05 every foot slides the whole time, and the four engines agree on how far (to 0.2 mm
    # when measured): the friction Drake applies is the configured one, 2ab/(a+b) accounted for.
    for name in BACKEND_NAMES:
        backend = make_backend(name, physics=PhysicsConfig(friction=0.05))
        try:
            assert foot_slip(backend) == pytest.approx(slip[0.05], abs=1e-3), name
        finally:
            backend.close()


# -- solvers --------------------------------------------------------------------------------
def test_solver_options_are_declared_and_unknown_ones_refused_before_building():
    assert DrakeBackend.DEFAULT_SOLVER == "sap" and DrakeBackend.DEFAULT_SOLVER in DrakeBackend.SOLVERS
    assert set(DrakeBackend.SOLVERS) == {"sap", "lagged", "similar", "tamsi"}
    assert all(isinstance(text, str) and text for text in DrakeBackend.SOLVERS.values())
    for bad in ("pgs", 3, ""):
        with pytest.raises(ValueError, match=r"drake: unknown solver .*valid solvers are sap, lagged, similar, tamsi"):
            check_solver(DrakeBackend, bad)
        with pytest.raises(ValueError, match="unknown solver|expected an option name"):  # 3 and "": PhysicsConfig's
            make_backend("drake", physics=Physics(solver=bad))
    assert check_solver(DrakeBackend, None) == "sap"  # None: the default
    backend = make_backend("drake", physics=Physics(solver="similar"))
    try:
        assert backend.solver == "similar" and backend.loaded_model().notes[0].startswith("solver: similar")
    finally:
        backend.close()


# -- replay, determinism, the env ------------------------------------------------------------
def test_snapshot_and_restore_replay_bit_for_bit(drake):
    rng = np.random.default_rng(3)
    torques = rng.uniform(-0.5, 0.5, (30, 4))
    q0 = np.array([0.0, Z_STAND + 0.005, 0.1, -0.1, 0.2, 0.3])
    drake.set_state(q0, np.zeros(6))
    at_reset = drake.snapshot()
    for tau in torques[:10]:
        drake.step(tau)
    saved = drake.snapshot()

    def run() -> list[np.ndarray]:
        out = []
        for tau in torques[10:]:
            drake.step(tau)
            out.append(np.concatenate(drake.read()))
        return out

    first = run()
    assert sum(row[-2:].sum() for row in first) > 0, "the replay must include contacts"
    drake.restore(saved)
    np.testing.assert_array_equal(np.array(run()), np.array(first))
    drake.restore(at_reset)  # a snapshot taken right after set_state keeps its contacts too
    q, qd, contacts = drake.read()
    np.testing.assert_array_equal(q, q0)
    assert contacts.tolist() == [0.0, 0.0]


def test_read_returns_fresh_copies(drake):
    drake.set_state(np.zeros(6), np.zeros(6))
    q, qd, c = drake.read()
    q[:] = 9.0
    qd[:] = 9.0
    c[:] = 9.0
    q2, qd2, c2 = drake.read()
    assert not q2.any() and not qd2.any() and not (c2 == 9.0).any()


def test_seeded_env_episode_repeats_bit_for_bit():
    actions = walking_like_actions(60)
    env1 = gym.make("BipedBench-v0", backend="drake")
    env2 = gym.make("BipedBench-v0", backend="drake")
    try:
        a, _ = rollout(env1, actions, seed=7)
        b, _ = rollout(env2, actions, seed=7)
        np.testing.assert_array_equal(a, b)
        assert len(a) > 10 and np.isfinite(a).all()
        c, _ = rollout(env1, actions, seed=8)
        assert not np.array_equal(a[0], c[0]), "different seeds must give different starts"
        assert_replays_from_saved_state(env1, actions[:40], seed=7, split=20)
    finally:
        env1.close()
        env2.close()


def test_gymnasium_and_sb3_check_env():
    env = gym.make("BipedBench-v0", backend="drake", disable_env_checker=True)
    try:
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True)
    finally:
        env.close()


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_action_is_refused_and_the_env_still_works(value):
    env = gym.make("BipedBench-v0", backend="drake")
    try:
        env.reset(seed=0)
        env.step(np.full(4, 0.1, np.float32))
        before = env.unwrapped.joint_state[0].copy()
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([0.1, value, 0.1, 0.1], np.float32))
        np.testing.assert_array_equal(env.unwrapped.joint_state[0], before)  # nothing happened
        obs, reward, *_ = env.step(np.full(4, 0.1, np.float32))
        assert np.isfinite(obs).all() and np.isfinite(reward)
    finally:
        env.close()


def test_a_non_finite_state_or_torque_raises_physics_diverged():
    env = gym.make("BipedBench-v0", backend="drake")
    try:
        env.reset(seed=0)
        q, qd = env.unwrapped.joint_state
        qd = qd.copy()
        qd[2] = np.nan
        env.unwrapped.backend.set_state(q, qd)
        with pytest.raises(PhysicsDivergedError, match="drake: non-finite state"):
            env.step(np.zeros(4, np.float32))
        backend = env.unwrapped.backend
        backend.set_state(q, np.zeros(6))  # a finite state again: the engine goes on
        backend.step(np.zeros(4))
        assert np.isfinite(np.concatenate(backend.read()[:2])).all()
        with pytest.raises(PhysicsDivergedError, match="drake: non-finite state"):
            backend.step(np.array([0.0, np.nan, 0.0, 0.0]))  # below the env, which refuses it
        for solver in DrakeBackend.SOLVERS:  # a finite state that blows up within the step
            exploding = make_backend("drake", physics=Physics(solver=solver))
            try:
                exploding.set_state(q, np.array([0.0, 0.0, 1e200, 0.0, 0.0, 0.0]))
                with pytest.raises(PhysicsDivergedError, match="drake: non-finite state"):
                    exploding.step(np.zeros(4))
            finally:
                exploding.close()
    finally:
        env.close()


def test_friction_against_the_analytic_answers_within_saps_regularised_friction(tmp_path):
    """The accuracy benchmark's friction tests on Drake (its slope through set_gravity_vector):
    SAP's friction is regularised (it lets a sticking contact creep), so the stop from 2 m/s on
    mu 0.5 runs long by 4.5 % at 1 ms (measured; the rigid engines are within 1 %), and the slide
    above the stick threshold is 1.3 % slower than the analytic acceleration. Below the threshold
    it stays put (1e-5 m measured)."""
    from biped_bench.experiments.engines import accuracy as acc

    variants = acc.Variants.build(tmp_path)
    slide = acc.measure_slide("drake", "sap", 0.001, variants)
    assert 0.0 < slide["stop_distance_error_rel"] < 0.06, slide
    slope = acc.measure_slope("drake", "sap", 0.001, variants)
    assert slope["slip_accel_mps2"] == pytest.approx(slope["slip_accel_ref_mps2"], rel=0.02)
    assert slope["creep_below_m"] < 1e-3, slope


def test_a_setting_that_fails_to_solve_is_a_diverged_speed_row_not_a_crash():
    """Drake's deprecated TAMSI fails to converge on the speed gait at 5 ms (a RuntimeError inside
    Drake): its raw loop raises PhysicsDivergedError, as its step does, and the accuracy
    benchmark's speed test records the setting as diverged and times the others."""
    from biped_bench.experiments.engines import accuracy as acc

    out = acc.measure_speed([("drake", "tamsi", 0.005), ("drake", "sap", 0.001)], {"drake": "sap"}, n_steps=60,
                            rounds=1)
    bad, good = out[("drake", "tamsi", 0.005)], out[("drake", "sap", 0.001)]
    assert bad["diverged"] and np.isnan(bad["steps_per_s"]) and "failed tamsi solve" in bad["note"]
    assert not good["diverged"] and good["steps_per_s"] > 0 and good["time_ratio_to_default_1ms"] == 1.0
    backend = make_backend("drake", physics=Physics(solver="tamsi", dt_s=0.005, substeps=4))
    with pytest.raises(PhysicsDivergedError, match="failed tamsi solve"):
        from biped_bench.experiments.engines.check import bent_start, open_loop_torques

        step = backend.raw_loop()
        for k, tau in enumerate(open_loop_torques(50, 0)):
            if k == 0:
                backend.set_state(bent_start(SPEC), np.zeros(6))
            step(tau)
