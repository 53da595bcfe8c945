"""The seven accuracy tests of one (engine, solver, dt): contact-free motion, energy drift with
gravity off and on, a drop, a joint limit under full torque, a slide and a slope. Each returns
one row (a dict of ACCURACY_COLUMNS' values: its test's, ``test`` and ``diverged``)."""

from __future__ import annotations

import math

import numpy as np

from biped_bench.backends.base import Backend, PhysicsConfig
from biped_bench.experiments.engines.accuracy.grid import (
    CONTROL_DT_S, DROP_HEIGHT_M, DROP_S, ENERGY_QD0, ENERGY_STEPS, FRICTION, LIMIT_S, LIMIT_START_INSIDE_RAD,
    LOCK_POSE, MOTION_Q0, SETTLED_M, SLIDE_S, SLIDE_V0_MPS, SLOPE_S, make, physics_config, rollout)
from biped_bench.experiments.engines.accuracy.variants import Kinematics, Variants
from biped_bench.model.spec import WalkerSpec


def measure_motion(engine: str, solver: str, dt_s: float, variants: Variants, ref_q: np.ndarray,
                   torques: np.ndarray) -> dict:
    """Contact-free motion against the reference: RMS and max leg-angle error (rad)."""
    backend = make(engine, variants.airborne, physics_config(dt_s, solver))
    try:
        q, _, diverged = rollout(backend, MOTION_Q0, np.zeros(6), torques)
    finally:
        backend.close()
    return motion_row(q, ref_q, diverged)


def motion_row(q: np.ndarray, ref_q: np.ndarray, diverged: bool) -> dict:
    """The motion test's row from a rollout's coordinates ``q`` (slides x, z first, then the
    angles) against the reference's: RMS and max angle error (rad), the z slide's max error (m);
    only ``diverged`` for a rollout that blew up or ended early."""
    row: dict = {"test": "motion", "diverged": diverged}
    if diverged or len(q) < len(ref_q):
        return row
    err = q[:, 2:] - ref_q[:, 2:]
    row.update(rms_error_rad=float(np.sqrt(np.mean(err ** 2))), max_error_rad=float(np.abs(err).max()),
               max_slide_z_error_m=float(np.abs(q[:, 1] - ref_q[:, 1]).max()))
    return row


class EnergyMeter:
    """Total mechanical energy (J) of a state of a spec: ``qd' M(q) qd / 2`` with ``M`` from a
    MuJoCo model of the same spec (equal in every engine to 1e-9), plus gravity's potential."""

    def __init__(self, spec: WalkerSpec) -> None:
        self.kin = Kinematics(spec)
        self._model = make("mujoco", spec, PhysicsConfig())

    def kinetic_J(self, q: np.ndarray, qd: np.ndarray) -> float:
        return float(0.5 * qd @ self._model.mass_matrix(q) @ qd)

    def total_J(self, q: np.ndarray, qd: np.ndarray, gravity_mps2: float) -> float:
        return self.kinetic_J(q, qd) + (self.kin.potential_J(q, gravity_mps2) if gravity_mps2 else 0.0)

    def close(self) -> None:
        self._model.close()


def predicted_energy_drift_J(spec: WalkerSpec, solver: str, dt_s: float, duration_s: float,
                             gravity_mps2: float) -> float:
    """What the integrator's order predicts for the energy after ``duration_s`` of free fall (J):
    a first-order symplectic step lets the COM lag by g t dt / 2, so ``-m g^2 T dt / 2``; RK4 is
    exact for a parabola (0)."""
    if solver == "rk4":
        return 0.0
    return -spec.robot_mass_kg * gravity_mps2 ** 2 * duration_s * dt_s / 2.0


def measure_energy(engine: str, solver: str, dt_s: float, variants: Variants, meter: EnergyMeter,
                   gravity: bool) -> dict:
    """10 s of zero-torque swinging: energy drift (relative and J), with gravity off or on."""
    g = 9.81 if gravity else 0.0
    extra = {} if gravity else {"gravity_mps2": 0.0, "allow_upward_gravity": True}
    backend = make(engine, variants.free, physics_config(dt_s, solver, **extra))
    q0 = MOTION_Q0
    try:
        q, qd, diverged = rollout(backend, q0, ENERGY_QD0, np.zeros((ENERGY_STEPS, 4)))
    finally:
        backend.close()
    row: dict = {"test": "energy_gravity_on" if gravity else "energy_gravity_off", "diverged": diverged}
    if diverged:
        return row
    e0 = meter.total_J(q0, ENERGY_QD0, g)
    energies = np.array([meter.total_J(a, b, g) for a, b in zip(q, qd)])
    kinetic = max(meter.kinetic_J(q0, ENERGY_QD0), *(meter.kinetic_J(a, b) for a, b in zip(q, qd)))
    duration = ENERGY_STEPS * CONTROL_DT_S
    row.update(energy_drift_J=float(energies[-1] - e0), energy_scale_J=float(kinetic),
               energy_drift_rel=float(np.abs(energies - e0).max() / kinetic),
               energy_pred_J=predicted_energy_drift_J(variants.free, solver, dt_s, duration, g) if gravity else 0.0)
    return row


def drop_start(spec: WalkerSpec, height_m: float = DROP_HEIGHT_M) -> np.ndarray:
    """The locked pose (:data:`LOCK_POSE`) with its feet ``height_m`` above the ground."""
    q = np.array([0.0, 0.0, *LOCK_POSE])
    q[1] += height_m - float(Kinematics(spec).foot_clearance_m(q).min())
    return q


def measure_drop(engine: str, solver: str, dt_s: float, variants: Variants) -> dict:
    """The locked walker dropped 5 cm onto its sphere feet (read every physics step): penetration
    at rest, rebound and settling time. Locked, because a walker with free knees collapses and
    its shanks, which do not collide, sink through the floor (issue 14, item 5)."""
    spec = variants.locked
    kin = Kinematics(spec)
    n = int(round(DROP_S / dt_s))
    backend = make(engine, spec, physics_config(dt_s, solver, substeps=1))
    q0 = drop_start(spec)
    try:
        q, _, diverged = rollout(backend, q0, np.zeros(6), (np.zeros(4) for _ in range(n)))
    finally:
        backend.close()
    row: dict = {"test": "contact_drop", "diverged": diverged}
    if diverged:
        return row
    clearance = np.array([kin.foot_clearance_m(x).min() for x in q])
    waist = q[:, 1] + spec.waist_origin_m[1]
    tail = int(round(0.25 / dt_s))
    touched = np.flatnonzero(clearance <= 0.0)
    if len(touched) == 0:
        row["note"] = "never touched the ground"
        return row
    first = touched[0]
    final = float(np.median(waist[-tail:]))
    away = np.flatnonzero(np.abs(waist[first:] - final) > SETTLED_M)
    row.update(penetration_m=float(-np.mean(clearance[-tail:])),
               rebound_m=float(max(0.0, clearance[first:].max())),
               settling_s=float((away[-1] + 1) * dt_s) if len(away) else 0.0,
               note=f"dropped {DROP_HEIGHT_M:g} m; rest waist height {final:.5f} m")
    return row


def measure_limit(engine: str, solver: str, dt_s: float, variants: Variants) -> dict:
    """Every leg joint pushed at full effort into a limit, in the air: worst and held excursion (rad)."""
    spec = variants.airborne
    lower, upper = spec.lower_limits, spec.upper_limits
    effort = np.array([spec.joints[j].effort for j in spec.leg_joints])
    # Right hip to its upper limit, left hip to its lower one (the legs part), knees folded to theirs.
    towards_upper = np.array([True, False, True, True])
    start = np.where(towards_upper, upper - LIMIT_START_INSIDE_RAD, lower + LIMIT_START_INSIDE_RAD)
    tau = np.where(towards_upper, effort, -effort)
    n = int(round(LIMIT_S / dt_s))
    backend = make(engine, spec, physics_config(dt_s, solver, substeps=1))
    try:
        q, _, diverged = rollout(backend, np.concatenate([[0.0, 0.0], start]), np.zeros(6),
                                  (tau for _ in range(n)))
    finally:
        backend.close()
    row: dict = {"test": "joint_limit", "diverged": diverged}
    if diverged:
        return row
    past = np.where(towards_upper, q[:, 2:] - upper, lower - q[:, 2:])  # > 0: beyond the limit
    hold = past[-int(round(0.5 / dt_s)):]
    row.update(limit_violation_max_rad=float(max(0.0, past.max())),
               limit_violation_hold_rad=float(max(0.0, hold.mean(axis=0).max())),
               note=f"{effort.max():g} N m")
    return row


def friction_masses(spec: WalkerSpec) -> tuple[float, float]:
    """(m_x, m_z) (kg): the mass the forward slider moves, and the mass whose weight the ground carries."""
    return float(sum(spec.links[n].mass_kg for n in spec.moving_links)), spec.robot_mass_kg


def stopping_distance_m(spec: WalkerSpec, v0_mps: float, mu: float, g: float = 9.81) -> float:
    """Analytic distance (m) the locked walker slides from ``v0_mps``: v0^2 m_x / (2 mu g m_z)."""
    m_x, m_z = friction_masses(spec)
    return v0_mps ** 2 * m_x / (2.0 * mu * g * m_z)


def slip_threshold_tan(spec: WalkerSpec, mu: float) -> float:
    """tan of the slope angle above which the locked walker slides: mu m_z / m_x."""
    m_x, m_z = friction_masses(spec)
    return mu * m_z / m_x


def slip_accel_mps2(spec: WalkerSpec, angle_rad: float, mu: float, g: float = 9.81) -> float:
    """Analytic down-slope acceleration (m/s^2) of the locked walker (0 where it sticks)."""
    m_x, m_z = friction_masses(spec)
    return max(0.0, g * (math.sin(angle_rad) - mu * math.cos(angle_rad) * m_z / m_x))


def tilt_gravity(backend: Backend, angle_rad: float, g: float = 9.81) -> None:
    """Tilt the engine's gravity by ``angle_rad`` about -y, so that it pulls along +x and -z:
    the flat ground becomes a slope descending towards +x (``Backend.set_gravity_vector``;
    NotImplementedError for an engine that offers none)."""
    backend.set_gravity_vector((g * math.sin(angle_rad), 0.0, -g * math.cos(angle_rad)))


def locked_start(spec: WalkerSpec) -> np.ndarray:
    """The locked pose standing with its feet just touching the ground."""
    q = np.array([0.0, 0.0, *LOCK_POSE])
    q[1] -= float(Kinematics(spec).foot_clearance_m(q).min())
    return q


def measure_slide(engine: str, solver: str, dt_s: float, variants: Variants) -> dict:
    """Stopping distance of the locked walker sliding from 2 m/s, against v0^2 m_x / (2 mu g m_z)."""
    spec = variants.locked
    n = int(round(SLIDE_S / dt_s))
    backend = make(engine, spec, physics_config(dt_s, solver, substeps=1, friction=FRICTION))
    q0 = locked_start(spec)
    qd0 = np.zeros(6)
    qd0[0] = SLIDE_V0_MPS
    try:
        q, qd, diverged = rollout(backend, q0, qd0, (np.zeros(4) for _ in range(n)))
    finally:
        backend.close()
    row: dict = {"test": "friction_slide", "diverged": diverged}
    if diverged:
        return row
    ref = stopping_distance_m(spec, SLIDE_V0_MPS, FRICTION)
    kin = Kinematics(spec)
    dist = kin.foot_x_m(q[-1]) - kin.foot_x_m(q0)  # the feet: the legs flex within their 2 mrad
    row.update(stop_distance_m=dist, stop_distance_ref_m=ref, stop_distance_error_rel=(dist - ref) / ref,
               note=f"mu {FRICTION:g}, v0 {SLIDE_V0_MPS:g} m/s, final speed {abs(qd[-1, 0]):.2g} m/s")
    return row


def _slope_run(engine: str, solver: str, dt_s: float, spec: WalkerSpec, angle: float) -> tuple[np.ndarray, bool]:
    n = int(round(SLOPE_S / dt_s))
    backend = make(engine, spec, physics_config(dt_s, solver, substeps=1, friction=FRICTION))
    try:
        tilt_gravity(backend, angle)
        q, _, diverged = rollout(backend, locked_start(spec), np.zeros(6), (np.zeros(4) for _ in range(n)))
    finally:
        backend.close()
    return q, diverged


def measure_slope(engine: str, solver: str, dt_s: float, variants: Variants) -> dict:
    """Stick below the slope threshold (creep over 1 s, m) and slip above it (acceleration, m/s^2)."""
    spec = variants.locked
    threshold = slip_threshold_tan(spec, FRICTION)
    below, above = math.atan(0.8 * threshold), math.atan(1.25 * threshold)
    try:
        q_below, div_below = _slope_run(engine, solver, dt_s, spec, below)
        q_above, div_above = _slope_run(engine, solver, dt_s, spec, above)
    except NotImplementedError as exc:  # an engine tilt_gravity does not know: no slope, said so
        return {"test": "friction_slope", "diverged": False, "note": str(exc)}
    row: dict = {"test": "friction_slope", "diverged": div_below or div_above}
    if row["diverged"]:
        return row
    kin = Kinematics(spec)
    t = np.arange(1, len(q_above) + 1) * dt_s
    fit = t >= 0.2  # past the first settling into the ground
    accel = 2.0 * np.polyfit(t[fit], [kin.foot_x_m(x) for x in q_above[fit]], 2)[0]
    # The feet's drift over the last half second: past the first settling into the ground,
    # where a body that sticks does not move at all.
    creep = abs(kin.foot_x_m(q_below[-1]) - kin.foot_x_m(q_below[-int(round(0.5 / dt_s))]))
    row.update(creep_below_m=float(creep), slip_accel_mps2=float(accel),
               slip_accel_ref_mps2=slip_accel_mps2(spec, above, FRICTION),
               note=f"threshold tan {threshold:.5f} (mu {FRICTION:g}); below at 0.8x, above at 1.25x")
    return row
