"""The accuracy benchmark and the engines' solver options: real engines, analytic answers.

Tolerances are stated where they are asserted; each says where it comes from (semi-implicit
Euler's first-order error where the engines use it, a converged reference elsewhere).
"""

from __future__ import annotations

import csv
import tempfile
from pathlib import Path

import numpy as np
import pytest

from biped_bench.backends import BACKEND_NAMES, backend_class, make_backend
from biped_bench.backends.base import Backend, PhysicsConfig, check_solver
from biped_bench.experiments.engines import accuracy as acc
from biped_bench.experiments.engines.check import bent_start, open_loop_torques
from biped_bench.model.spec import load_spec
from tests.conftest import run_cli

G = 9.81


@pytest.fixture(scope="module")
def variants():
    with tempfile.TemporaryDirectory() as tmp:
        yield acc.Variants.build(Path(tmp))


@pytest.fixture(scope="module")
def reference(variants):
    """The contact-free reference (DOP853, rtol 1e-10) from MuJoCo's M and h."""
    dyn = make_backend("mujoco", variants.airborne, PhysicsConfig())
    torques = acc.motion_torques()
    q, qd = acc.reference_motion(dyn, acc.MOTION_Q0, np.zeros(6), torques)
    dyn.close()
    return torques, q, qd


def _gait(backend: Backend, n: int = 40) -> np.ndarray:
    """Positions and velocities after each of ``n`` gait-like control steps from check's bent start
    (contacts, falls, limits: everything the solvers touch)."""
    backend.set_state(bent_start(load_spec()), np.zeros(6))
    out = []
    for tau in open_loop_torques(n, 0):
        backend.step(tau)
        q, qd, c = backend.read()
        out.append(np.concatenate([q, qd, c]))
    return np.array(out)


# --- the solver option -------------------------------------------------------------------


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_each_engine_declares_its_solvers_and_none_is_its_default_bit_for_bit(engine):
    cls = backend_class(engine)
    assert cls.DEFAULT_SOLVER in cls.SOLVERS and len(cls.SOLVERS) >= 2
    assert all(isinstance(v, str) and v for v in cls.SOLVERS.values())
    assert check_solver(cls, None) == cls.DEFAULT_SOLVER
    default = make_backend(engine, physics=PhysicsConfig())
    named = make_backend(engine, physics=PhysicsConfig(solver=cls.DEFAULT_SOLVER))
    assert default.solver == named.solver == cls.DEFAULT_SOLVER
    a, b = _gait(default), _gait(named)
    default.close(), named.close()
    assert np.array_equal(a, b), "solver=None and the default's name must run the very same physics"
    assert a[:, 6:].any() and a[:, 12:].any(), "the gait must move and touch the ground"


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_an_unknown_solver_is_refused_naming_the_valid_ones_before_anything_is_built(engine):
    cls = backend_class(engine)
    with pytest.raises(ValueError) as info:
        make_backend(engine, physics=PhysicsConfig(solver="no-such-solver"))
    message = str(info.value)
    assert "no-such-solver" in message and engine in message
    assert all(name in message for name in cls.SOLVERS)
    with pytest.raises(ValueError, match="valid solvers"):
        check_solver(cls, "no-such-solver")


def test_a_backend_without_options_accepts_only_none():
    class Bare(Backend):  # the base class's defaults, nothing else
        name = "bare"

    assert Bare.SOLVERS == {} and check_solver(Bare, None) is None
    with pytest.raises(ValueError, match=r"bare: unknown solver 'x': valid solvers are none"):
        check_solver(Bare, "x")


def test_the_solver_is_a_physics_field_recorded_with_the_others():
    assert PhysicsConfig().solver is None and PhysicsConfig().as_dict()["solver"] is None
    assert PhysicsConfig.from_dict({"solver": "rk4"}).as_dict()["solver"] == "rk4"
    for bad in (3, "", "  ", True):
        with pytest.raises(ValueError, match="solver"):
            PhysicsConfig(solver=bad)


def test_mujoco_integrators_are_really_set_and_rk4_moves_otherwise_than_euler(variants):
    import mujoco

    expected = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT, "rk4": mujoco.mjtIntegrator.mjINT_RK4}
    assert set(expected) == set(backend_class("mujoco").SOLVERS)
    runs = {}
    for name, enum in expected.items():
        b = make_backend("mujoco", variants.airborne, PhysicsConfig(solver=name))
        assert b.model.opt.integrator == enum, name
        b.set_state(acc.MOTION_Q0, np.zeros(6))
        for tau in acc.motion_torques(10):
            b.step(tau)
        runs[name] = b.read()[0]
        b.close()
    assert make_backend("mujoco").model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER  # today's
    # 0.2 s in the air at 1 ms: euler's first-order error is ~1e-4 rad, rk4's ~1e-13.
    assert np.abs(runs["rk4"] - runs["euler"]).max() > 1e-6


def test_pybullet_solver_iterations_are_really_set():
    import pybullet as pb

    for solver, iterations in ((None, 50), ("iterations-50", 50), ("iterations-10", 10), ("iterations-200", 200)):
        b = make_backend("pybullet", physics=PhysicsConfig(solver=solver))
        params = pb.getPhysicsEngineParameters(physicsClientId=b._cid)
        assert params["numSolverIterations"] == iterations, solver
        b.close()
    ten, fifty = make_backend("pybullet", physics=PhysicsConfig(solver="iterations-10")), make_backend("pybullet")
    assert not np.array_equal(_gait(ten), _gait(fifty)), "10 iterations must change contacts and limits"
    ten.close(), fifty.close()


def test_dart_lcp_solvers_are_really_set():
    for solver, primary, secondary in ((None, "DantzigBoxedLcpSolver", "PgsBoxedLcpSolver"),
                                       ("dantzig", "DantzigBoxedLcpSolver", "PgsBoxedLcpSolver"),
                                       ("pgs", "PgsBoxedLcpSolver", "DantzigBoxedLcpSolver")):
        b = make_backend("dart", physics=PhysicsConfig(solver=solver))
        cs = b.world.getConstraintSolver()
        assert cs.getBoxedLcpSolver().getType() == primary, solver
        assert cs.getSecondaryBoxedLcpSolver().getType() == secondary, solver
        b.close()


# --- the reference -------------------------------------------------------------------------


def test_the_reference_is_the_same_whichever_engine_gives_m_and_h_and_it_converges(variants, reference):
    torques, q_ref, _ = reference
    for engine in ("pybullet", "dart"):
        dyn = make_backend(engine, variants.airborne, PhysicsConfig())
        q, _ = acc.reference_motion(dyn, acc.MOTION_Q0, np.zeros(6), torques)
        dyn.close()
        assert np.abs(q - q_ref).max() < 1e-10, engine  # M and h agree to 1e-9 relative (test_parity)
    dyn = make_backend("mujoco", variants.airborne, PhysicsConfig())
    loose, _ = acc.reference_motion(dyn, acc.MOTION_Q0, np.zeros(6), torques, rtol=1e-7, atol=1e-9)
    dyn.close()
    change = np.abs(loose - q_ref).max()
    assert change < 1e-8, change  # a thousandfold looser tolerance moves it by less than 1e-8 rad
    # And an integrator of another kind agrees: MuJoCo's RK4 at 1 ms (O(dt^4) ~ 1e-12 here).
    rk4 = make_backend("mujoco", variants.airborne, PhysicsConfig(solver="rk4"))
    q, _, diverged = acc.rollout(rk4, acc.MOTION_Q0, np.zeros(6), torques)
    rk4.close()
    assert not diverged and np.abs(q - q_ref).max() < 1e-10
    # The motion means something and touches no limit (then no constraint acts and the
    # reference, which has none, is the right answer).
    assert np.ptp(q_ref[:, 2:], axis=0).min() > 0.05
    assert acc.limit_margin(variants.airborne, q_ref) > 0.3
    assert q_ref[-1, 1] == pytest.approx(-0.5 * G, abs=0.01)  # it fell freely for 1 s


def test_the_potential_is_the_integral_of_the_engines_gravity_forces(variants):
    """dV/dq from the engine-free kinematics equals the engine's gravity forces h(q, 0)."""
    kin = acc.Kinematics(variants.ground)  # the stock height: at 600 m the differences lose digits
    dyn = make_backend("mujoco", variants.ground, PhysicsConfig())
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = np.concatenate([[0.0, 0.0], rng.uniform(-2, 2, 4)])
        step = 1e-6
        grad = np.array([(kin.potential_J(q + step * e, G) - kin.potential_J(q - step * e, G)) / (2 * step)
                         for e in np.eye(6)])
        np.testing.assert_allclose(grad, dyn.bias_forces(q, np.zeros(6)), rtol=1e-7, atol=1e-8)
    dyn.close()


# --- analytic cases in every engine --------------------------------------------------------


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_free_fall_follows_z0_minus_g_t2_over_2(engine):
    """The stock walker, zero torque, from the top of its vertical range: 0.28 s before a foot
    reaches the ground. Semi-implicit Euler lags the parabola by exactly g t dt / 2 (z_n =
    z0 - g dt^2 n (n + 1) / 2): the tolerance is that lag, and it shrinks with dt."""
    spec = load_spec()
    z0 = 0.4
    q0 = np.array([0.0, z0, 0.1, -0.1, 0.2, 0.3])
    for dt in (0.001, 0.00025):
        b = make_backend(engine, spec, PhysicsConfig.for_control_rate(50.0, dt))
        b.set_state(q0, np.zeros(6))
        for k in range(1, 15):
            b.step(np.zeros(4))
            q, _, contacts = b.read()
            t = 0.02 * k
            assert contacts.sum() == 0, "touched the ground"
            lag = G * t * dt / 2
            error = (z0 - G * t ** 2 / 2) - q[1]
            assert abs(error) <= lag * 1.001 + 1e-9, (dt, t, q[1])
            assert error == pytest.approx(lag, rel=1e-3), "not the semi-implicit Euler lag"  # every engine's step
            np.testing.assert_allclose(q[2:], q0[2:], atol=1e-9)  # in free fall the legs keep their pose
        b.close()
    rk4 = make_backend("mujoco", spec, PhysicsConfig(solver="rk4"))
    rk4.set_state(q0, np.zeros(6))
    for _ in range(14):
        rk4.step(np.zeros(4))
    assert rk4.read()[0][1] == pytest.approx(z0 - G * 0.28 ** 2 / 2, abs=1e-9)  # RK4 is exact for a parabola
    rk4.close()


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_energy_with_gravity_and_damping_off_drifts_at_first_order(engine, variants):
    """10 s of free swinging without gravity: the kinetic energy drifts by at most 1.2 % at 1 ms
    (semi-implicit Euler's bounded O(dt) error; 0.98 % measured), and about half that at 0.5 ms."""
    meter = acc.EnergyMeter(variants.free)
    solver = backend_class(engine).DEFAULT_SOLVER
    coarse = acc.measure_energy(engine, solver, 0.001, variants, meter, gravity=False)
    fine = acc.measure_energy(engine, solver, 0.0005, variants, meter, gravity=False)
    on = acc.measure_energy(engine, solver, 0.001, variants, meter, gravity=True)
    meter.close()
    assert not (coarse["diverged"] or fine["diverged"] or on["diverged"])
    assert 0 < coarse["energy_drift_rel"] < 0.012
    assert 1.7 < coarse["energy_drift_rel"] / fine["energy_drift_rel"] < 2.3  # first order
    # With gravity, in free fall: the drift is what the first order predicts, -m g^2 T dt / 2.
    assert on["energy_drift_J"] == pytest.approx(on["energy_pred_J"], rel=0.05)


def test_rk4_conserves_energy_to_its_order(variants):
    meter = acc.EnergyMeter(variants.free)
    r = acc.measure_energy("mujoco", "rk4", 0.001, variants, meter, gravity=False)
    meter.close()
    assert r["energy_drift_rel"] < 1e-8


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_stopping_distance_and_slope_threshold_match_the_analytic_answers(engine, variants):
    """The locked walker from 2 m/s on mu 0.5 stops after v0^2 m_x / (2 mu g m_z) = 0.4091 m:
    within 1 % at 1 ms in every engine (first-order errors of 0.2-0.4 % measured). On a slope at
    1.25 times the stick threshold it slides at the analytic acceleration within 1 %; at 0.8
    times it creeps less than a tenth as far as it slides above it."""
    spec = variants.locked
    assert acc.stopping_distance_m(spec, 2.0, 0.5) == pytest.approx(4 * 0.615121 / (2 * 0.5 * G * 0.613121), rel=1e-6)
    solver = backend_class(engine).DEFAULT_SOLVER
    slide = acc.measure_slide(engine, solver, 0.001, variants)
    assert not slide["diverged"]
    assert abs(slide["stop_distance_error_rel"]) < 0.01, slide
    slope = acc.measure_slope(engine, solver, 0.001, variants)
    assert slope["slip_accel_mps2"] == pytest.approx(slope["slip_accel_ref_mps2"], rel=0.01)
    slid = 0.5 * slope["slip_accel_ref_mps2"] * (1.0 ** 2 - 0.5 ** 2)  # the same half second, sliding
    assert slope["creep_below_m"] < 0.1 * slid, slope


def test_dt_must_divide_the_control_step():
    assert acc.substeps_for(0.00025) == 80 and acc.substeps_for(0.004) == 5
    for bad in ("0.008", "0.003", "-0.001", "abc", ""):
        with pytest.raises(ValueError):
            acc.parse_dts(bad)
    assert acc.parse_dts("0.001,0.002") == [0.001, 0.002]


# --- the command line ----------------------------------------------------------------------


def test_cli_writes_the_csv_rows_and_columns_and_figures(tmp_path):
    out = tmp_path / "acc"
    res = run_cli("accuracy", "--backends", "mujoco,dart", "--solvers", "default", "--dt", "0.004",
                  "--speed-rounds", "1", "--speed-steps", "10", "--no-progress", "--out", str(out))
    assert res.returncode == 0, res.stderr
    with (out / "accuracy.csv").open() as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        assert tuple(reader.fieldnames) == acc.ACCURACY_COLUMNS
    assert {(r["engine"], r["solver"], r["test"]) for r in rows} == \
        {(e, s, t) for e, s in (("mujoco", "euler"), ("dart", "dantzig")) for t in acc.TESTS}
    assert len(rows) == 2 * len(acc.TESTS)
    motion = {r["engine"]: float(r["rms_error_rad"]) for r in rows if r["test"] == "motion"}
    assert 1e-5 < motion["mujoco"] < 1e-2 and motion["mujoco"] == pytest.approx(motion["dart"], rel=1e-3)
    speed = [r for r in rows if r["test"] == "speed"]
    assert all(float(r["steps_per_s"]) > 0 for r in speed)
    for name in ("tradeoff.png", "energy.png", "contacts.png", "friction.png", "accuracy.md", "manifest.json"):
        assert (out / name).stat().st_size > 0, name
    assert "biped-bench accuracy" in (out / "accuracy.md").read_text()


@pytest.mark.parametrize("args,needle", [
    (("--dt", "0.008"), "does not divide the 20 ms"),
    (("--backends", "nosuch"), "valid backends are pybullet, mujoco, dart"),
    (("--backends", "mujoco", "--solvers", "pgs"), "valid solvers are"),
    (("--solvers", "nosuch"), "iterations-50"),
])
def test_cli_refuses_bad_input_with_exit_2_and_writes_nothing(tmp_path, args, needle):
    out = tmp_path / "never"
    res = run_cli("accuracy", *args, "--no-progress", "--out", str(out))
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert needle in " ".join(res.stderr.split()), res.stderr
    assert not out.exists()
