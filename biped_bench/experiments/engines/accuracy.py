"""Which engine to believe: each engine's physics against analytic answers and a converged
reference, at each time step and solver option, and what each setting costs.

The control rate stays 50 Hz throughout: a physics step ``dt`` runs ``0.02 / dt`` substeps
per control step (a dt that does not divide 20 ms is refused). For each engine, each dt and
each of the engine's solver options (``PhysicsConfig.solver``, ``Backend.SOLVERS``):

- **motion** (contact-free): 1 s of a fixed torque sequence with the walker in the air,
  against a reference that no engine's integrator makes: ``M(q) qdd = S tau - h(q, qd)``
  integrated by scipy's DOP853 at rtol 1e-10, with ``M`` and ``h`` from a backend (they agree
  across engines to 1e-9, tests/test_parity.py) and the torque held over each control step as
  the engines hold it. "In the air": a variant of the URDF with the boom raised to 10 m and
  the vertical slider's range widened to +-20 m (as tests/test_parity.py does), since
  PhysicsConfig puts the ground at z = 0 and the stock slider range (+-0.5 m) would stop a
  fall within 0.3 s. The walker has no joint damping to include: the URDF has none, and every
  backend sets its engine's damping to zero (PyBullet's joint and link damping, DART's
  damping, Coulomb friction and springs; MuJoCo has none from a URDF). The error is the
  RMS and the max over the 50 control steps of the four leg angles' error (rad).
- **energy**: 10 s of free swinging, zero torque, no damping (see above). With gravity off
  the kinetic energy ``qd' M(q) qd / 2`` must stay constant: the relative drift is
  max |E(t) - E(0)| / E(0). With gravity on the walker is in free fall (the only motion with
  gravity that involves no contact and no limit: the boom cannot hold the waist up without a
  constraint that does work), and a first-order symplectic step (semi-implicit Euler, what
  PyBullet, DART and MuJoCo's euler/implicit integrators are) lets the falling COM lag by
  g t dt / 2, so the energy drifts linearly, by ``-m g^2 T dt / 2`` (m: the mass on the
  vertical slider), plus a bounded O(dt) oscillation from the swinging; RK4 is exact for the
  parabola, so its predicted drift is 0. Both are reported, measured and predicted. The
  URDF variant for these has the leg limits widened to +-1000 rad (the legs spin freely,
  through each other; no self-collision) and the vertical range to 1000 m down.
- **contacts**: read at every physics step (``substeps=1``; the same physics). A drop: the
  walker with its legs locked (see friction: with free knees it collapses, and its shanks,
  which do not collide, sink through the floor) from 5 cm above the ground; the penetration at
  rest (how far the lowest foot sphere's bottom is below z = 0, mean of the last 0.25 s of
  2 s; the spheres' centres and radii from the URDF), the rebound (the highest the walker's
  lowest foot point comes back above the ground after the first touch: 0 for the inelastic
  contacts every backend configures) and the settling time (from the first touch until the
  waist stays within 0.1 mm of its final height; near 2 s: it never settles). A limit: in the air, every leg joint pushed
  at its full URDF effort (30 N m) from 0.1 rad inside towards a limit for 1 s; the worst
  excursion past the limit (rad) and the mean excursion while held (the last 0.5 s).
- **friction**: the walker itself slides, not a separate body. The analytic cases need a
  rigid body on the ground; building one in every engine would mean a second model per
  backend, and the walker can be that body: a URDF variant locks its legs by limits 1 mrad
  either side of one pose (hips 0.1, knees 0.2 rad, both legs alike, so both feet touch at
  once), the boom keeps it from pitching, and it slides on its two sphere feet. The mass
  that moves along x is m_x (robot, slider and boom: 0.615121 kg) but the ground carries only
  the weight on the vertical slider, m_z = 0.613121 kg (the slider and the boom hang on the
  stump), so from v0 it stops after ``v0^2 m_x / (2 mu g m_z)`` (friction 0.5, v0 = 2 m/s:
  0.4099 m). A slope of angle a is gravity tilted by a over a flat ground (set on the engine
  after the backend is built, by the small per-engine helper :func:`tilt_gravity`, since
  PhysicsConfig has only a vertical gravity): the walker sticks while
  ``tan a < mu m_z / m_x`` (0.3% below mu) and above slides at
  ``g (sin a - mu cos a m_z / m_x)``. Measured: the feet's creep over the last 0.5 s of 1 s at
  0.8 times the threshold's tangent (0 when it sticks) and the acceleration at 1.25 times it
  (a parabola fitted to the feet's x after 0.2 s).
- **speed**: control steps per second of each setting's raw loop (``Backend.raw_loop``) on
  one core, on gait-like open-loop torques from a bent start (episodes of 1 s), in rounds that
  time every setting once in turn, alternating the order; the best round per setting, and
  each setting's median ratio to its engine's default at 1 ms within the same rounds (this
  machine is shared and noisy: read the ratios).
"""

from __future__ import annotations

import math
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from biped_bench.backends.base import Backend, PhysicsConfig, PhysicsDivergedError
from biped_bench.model.spec import DEFAULT_URDF, WalkerSpec, load_spec

CONTROL_DT_S = 0.02  # 50 Hz, held at every physics step
FULL_DTS = (0.00025, 0.0005, 0.001, 0.002, 0.004, 0.005, 0.01)  # each divides 20 ms (8 ms does not)
QUICK_DTS = (0.002, 0.004)
TESTS = ("motion", "energy_gravity_off", "energy_gravity_on", "contact_drop", "joint_limit",
         "friction_slide", "friction_slope", "speed")

ACCURACY_COLUMNS = (
    "engine", "solver", "dt_s", "substeps", "test", "diverged",
    # motion
    "rms_error_rad", "max_error_rad", "max_slide_z_error_m",
    # energy
    "energy_drift_rel", "energy_drift_J", "energy_pred_J", "energy_scale_J",
    # contacts
    "penetration_m", "rebound_m", "settling_s", "limit_violation_max_rad", "limit_violation_hold_rad",
    # friction
    "stop_distance_m", "stop_distance_ref_m", "stop_distance_error_rel", "creep_below_m",
    "slip_accel_mps2", "slip_accel_ref_mps2",
    # speed
    "steps_per_s", "time_ratio_to_default_1ms",
    "note",
)

# Test settings (the docstring says why each).
MOTION_Q0 = np.array([0.0, 0.0, 0.2, -0.2, 0.6, 0.7])
MOTION_STEPS = 50  # 1 s
MOTION_TORQUE_SCALE_NM = 0.003  # N m: the legs swing a few tenths of a radian, no limit
ENERGY_QD0 = np.array([0.0, 0.0, 3.0, -2.0, -4.0, 5.0])  # rad/s on the legs
ENERGY_STEPS = 500  # 10 s
FREE_WAIST_Z_M = 600.0  # 10 s of free fall is 490 m: the ground (z = 0) stays out of reach
SETTLED_M = 1e-4  # the waist within 0.1 mm of its final height: settled
DROP_HEIGHT_M = 0.05
DROP_S = 2.0
LIMIT_S = 1.0
LIMIT_START_INSIDE_RAD = 0.1
FRICTION = 0.5
SLIDE_V0_MPS = 2.0
SLIDE_S = 1.5
SLOPE_S = 1.0
LOCK_POSE = (0.1, 0.1, 0.2, 0.2)  # hipR, hipL, kneeR, kneeL (rad)
LOCK_HALF_WIDTH_RAD = 1e-3


def substeps_for(dt_s: float, control_dt_s: float = CONTROL_DT_S) -> int:
    """Physics steps per 50 Hz control step; ValueError if ``dt_s`` does not divide 20 ms."""
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt {dt_s!r}: expected a positive number of seconds")
    n = control_dt_s / dt_s
    if abs(n - round(n)) > 1e-6 * n or round(n) < 1:
        raise ValueError(f"dt {dt_s:g} s does not divide the 20 ms control step ({n:g} physics steps): "
                         "choose one that does, e.g. 0.00025, 0.0005, 0.001, 0.002, 0.004")
    return int(round(n))


def parse_dts(text: str) -> list[float]:
    """A comma-separated list of physics steps (s), each dividing 20 ms; ValueError otherwise."""
    dts = []
    for part in str(text).split(","):
        if not part.strip():
            continue
        try:
            value = float(part)
        except ValueError:
            raise ValueError(f"dt {part.strip()!r}: not a number of seconds") from None
        substeps_for(value)
        PhysicsConfig(dt_s=value, substeps=substeps_for(value))  # in PhysicsConfig's range too
        dts.append(value)
    if not dts:
        raise ValueError("no dt given: e.g. --dt 0.001,0.002")
    return dts


def solver_grid(engines: Sequence[str], which: str) -> dict[str, list[str]]:
    """The solver options to run per engine: ``default`` (the default only), ``all`` (every option),
    or a comma-separated list of option names (each kept for the engines that have it; a name
    no chosen engine has is refused, listing the valid ones)."""
    from biped_bench.backends import backend_class

    classes = {e: backend_class(e) for e in engines}
    key = str(which).strip().lower()
    if key == "default":
        return {e: [c.DEFAULT_SOLVER] for e, c in classes.items()}
    if key == "all":
        return {e: list(c.SOLVERS) or [c.DEFAULT_SOLVER] for e, c in classes.items()}
    names = [p.strip() for p in str(which).split(",") if p.strip()]
    for name in names:
        if not any(name in c.SOLVERS for c in classes.values()):
            valid = "; ".join(f"{e}: {', '.join(c.SOLVERS) or 'none'}" for e, c in classes.items())
            raise ValueError(f"unknown solver {name!r}: valid solvers are 'default', 'all' or ({valid})")
    return {e: [n for n in names if n in c.SOLVERS] for e, c in classes.items()
            if any(n in c.SOLVERS for n in names)}


# --- walker variants ---------------------------------------------------------------------


def variant_urdf(folder: Path, name: str, spec: WalkerSpec, *, waist_z_m: float | None = None,
                 limits: dict[str, tuple[float, float]] | None = None) -> WalkerSpec:
    """The walker's URDF with the boom raised (``waist_z_m``: the waist origin's height at
    q = 0) and joint limits replaced (``limits``: joint -> (lower, upper)), written to
    ``folder/name.urdf`` and read back as a spec."""
    tree = ET.parse(spec.urdf_path)
    joints = {j.get("name"): j for j in tree.getroot().iter("joint")}
    slide_z = spec.dof_joints[1]
    if waist_z_m is not None:
        origin = joints[slide_z].find("origin")
        x, y, _ = (float(v) for v in origin.get("xyz").split())
        origin.set("xyz", f"{x:g} {y:g} {waist_z_m!r}")
    for joint, (lo, hi) in (limits or {}).items():
        limit = joints[joint].find("limit")
        limit.set("lower", repr(float(lo)))
        limit.set("upper", repr(float(hi)))
    path = Path(folder) / f"{name}.urdf"
    tree.write(path)
    return load_spec(path)


@dataclass
class Variants:
    """The walker variants the tests use (see the module docstring)."""

    ground: WalkerSpec  # the stock walker
    airborne: WalkerSpec  # boom at 10 m, vertical range +-20 m
    free: WalkerSpec  # boom at 600 m, legs unlimited (+-1000 rad), 1000 m to fall
    locked: WalkerSpec  # on the ground, legs locked by limits around LOCK_POSE

    @classmethod
    def build(cls, folder: Path, spec: WalkerSpec | None = None) -> "Variants":
        spec = spec or load_spec(DEFAULT_URDF)
        slide_z, legs = spec.dof_joints[1], spec.leg_joints
        airborne = variant_urdf(folder, "airborne", spec, waist_z_m=10.0, limits={slide_z: (-20.0, 20.0)})
        free = variant_urdf(folder, "free", spec, waist_z_m=FREE_WAIST_Z_M,
                            limits={slide_z: (-1000.0, 20.0), **{j: (-1000.0, 1000.0) for j in legs}})
        locked = variant_urdf(folder, "locked", spec, limits={
            j: (a - LOCK_HALF_WIDTH_RAD, a + LOCK_HALF_WIDTH_RAD) for j, a in zip(legs, LOCK_POSE)})
        return cls(spec, airborne, free, locked)


class Kinematics:
    """Planar forward kinematics of a spec: link COMs and foot spheres in the world (m), and
    the potential energy; engine-free (the renderer's :class:`WalkerDrawing` chain)."""

    def __init__(self, spec: WalkerSpec) -> None:
        from biped_bench.render.frame import WalkerDrawing

        self.spec = spec
        self._drawing = WalkerDrawing(spec)
        self._links = [(name, spec.links[name]) for name in spec.moving_links]
        # The slider and boom move along x only: their weight is the stump's, not the walker's.
        self._weighed = set(spec.subtree(spec.waist_link))

    def _world(self, pose: tuple[float, float, float], local: tuple[float, float, float]) -> tuple[float, float]:
        x, z, p = pose
        c, s = math.cos(p), math.sin(p)
        return x + local[0] * c + local[2] * s, z - local[0] * s + local[2] * c

    def potential_J(self, q: np.ndarray, gravity_mps2: float) -> float:
        """Gravity's potential energy (J) of the links the vertical slider carries, zero at z = 0."""
        poses = self._drawing.link_poses(q)
        return float(sum(link.mass_kg * gravity_mps2 * self._world(poses[name], link.com_m)[1]
                         for name, link in self._links if name in self._weighed))

    def foot_clearance_m(self, q: np.ndarray) -> np.ndarray:
        """Height (m) of each foot sphere's lowest point above z = 0 (negative: in the ground)."""
        poses = self._drawing.link_poses(q)
        out = []
        for foot in self.spec.foot_links:
            out.append(min(self._world(poses[foot], centre)[1] - radius
                           for centre, radius in self.spec.links[foot].spheres))
        return np.array(out)

    def foot_x_m(self, q: np.ndarray) -> float:
        """Mean world x (m) of the foot spheres' centres: where the walker touches the ground."""
        poses = self._drawing.link_poses(q)
        return float(np.mean([self._world(poses[foot], centre)[0] for foot in self.spec.foot_links
                              for centre, _ in self.spec.links[foot].spheres]))


# --- the reference ---------------------------------------------------------------------


def reference_motion(dynamics: Backend, q0: np.ndarray, qd0: np.ndarray, torques: np.ndarray,
                     control_dt_s: float = CONTROL_DT_S, rtol: float = 1e-10,
                     atol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (n, 6) at the end of each control step of the equations of
    motion ``M(q) qdd = S tau - h(q, qd)``, integrated by DOP853 with the torque (N m, (n, 4))
    held over each control step. ``M`` and ``h`` come from ``dynamics`` (which it leaves in
    another state); no contact, limit or damping acts (the motion must have none)."""
    from scipy.integrate import solve_ivp

    force = np.zeros(6)

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        q, qd = y[:6], y[6:]
        m = dynamics.mass_matrix(q)
        h = dynamics.bias_forces(q, qd)
        return np.concatenate([qd, np.linalg.solve(m, force - h)])

    y = np.concatenate([q0, qd0]).astype(float)
    out = np.empty((len(torques), 12))
    for k, tau in enumerate(torques):
        force[2:] = tau
        sol = solve_ivp(rhs, (0.0, control_dt_s), y, method="DOP853", rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"reference integration failed at control step {k}: {sol.message}")
        y = sol.y[:, -1]
        out[k] = y
    return out[:, :6], out[:, 6:]


def motion_torques(n_steps: int = MOTION_STEPS, seed: int = 0,
                   scale_nm: float = MOTION_TORQUE_SCALE_NM) -> np.ndarray:
    """The contact-free test's torques (N m, (n, 4)), one value per control step: zero-mean
    sines (hips in antiphase at 1.2 Hz, knees at 2.4 Hz, as check's gait sequence but without
    its knee bias, which folds airborne knees onto their limit) plus seeded noise, sized to the
    legs' small inertia in the air: they swing a few tenths of a radian and hit no limit."""
    t = np.arange(n_steps) * CONTROL_DT_S
    rng = np.random.default_rng(seed)
    hip = np.sin(2 * np.pi * 1.2 * t)
    knee = np.sin(2 * np.pi * 2.4 * t + 0.5)
    base = np.stack([hip, -hip, knee, -knee], axis=1)
    return scale_nm * (base + 0.3 * rng.standard_normal(base.shape))


# --- the engine runs --------------------------------------------------------------------


def _physics(dt_s: float, solver: str | None, substeps: int | None = None, **kw) -> PhysicsConfig:
    return PhysicsConfig(dt_s=dt_s, substeps=substeps or substeps_for(dt_s), solver=solver, **kw)


def _make(engine: str, spec: WalkerSpec, physics: PhysicsConfig) -> Backend:
    from biped_bench.backends import make_backend

    return make_backend(engine, spec, physics)


def _rollout(backend: Backend, q0: np.ndarray, qd0: np.ndarray, torques: Iterable[np.ndarray]
             ) -> tuple[np.ndarray, np.ndarray, bool]:
    """Set the state, step the torques; positions and velocities after each step, and whether
    the engine diverged (the arrays then stop there)."""
    backend.set_state(np.asarray(q0, float), np.asarray(qd0, float))
    qs, qds = [], []
    try:
        for tau in torques:
            backend.step(tau)
            q, qd, _ = backend.read()
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
                return np.array(qs), np.array(qds), True
            qs.append(q)
            qds.append(qd)
    except PhysicsDivergedError:
        return np.array(qs).reshape(-1, 6), np.array(qds).reshape(-1, 6), True
    return np.array(qs), np.array(qds), False


def measure_motion(engine: str, solver: str, dt_s: float, variants: Variants, ref_q: np.ndarray,
                   torques: np.ndarray) -> dict:
    """Contact-free motion against the reference: RMS and max leg-angle error (rad)."""
    backend = _make(engine, variants.airborne, _physics(dt_s, solver))
    try:
        q, _, diverged = _rollout(backend, MOTION_Q0, np.zeros(6), torques)
    finally:
        backend.close()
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
        self._model = _make("mujoco", spec, PhysicsConfig())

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
    backend = _make(engine, variants.free, _physics(dt_s, solver, **extra))
    q0 = MOTION_Q0
    try:
        q, qd, diverged = _rollout(backend, q0, ENERGY_QD0, np.zeros((ENERGY_STEPS, 4)))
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
    backend = _make(engine, spec, _physics(dt_s, solver, substeps=1))
    q0 = drop_start(spec)
    try:
        q, _, diverged = _rollout(backend, q0, np.zeros(6), (np.zeros(4) for _ in range(n)))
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
    backend = _make(engine, spec, _physics(dt_s, solver, substeps=1))
    try:
        q, _, diverged = _rollout(backend, np.concatenate([[0.0, 0.0], start]), np.zeros(6),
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
    backend = _make(engine, spec, _physics(dt_s, solver, substeps=1, friction=FRICTION))
    q0 = locked_start(spec)
    qd0 = np.zeros(6)
    qd0[0] = SLIDE_V0_MPS
    try:
        q, qd, diverged = _rollout(backend, q0, qd0, (np.zeros(4) for _ in range(n)))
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
    backend = _make(engine, spec, _physics(dt_s, solver, substeps=1, friction=FRICTION))
    try:
        tilt_gravity(backend, angle)
        q, _, diverged = _rollout(backend, locked_start(spec), np.zeros(6), (np.zeros(4) for _ in range(n)))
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


# --- speed -------------------------------------------------------------------------------


def measure_speed(settings: Sequence[tuple[str, str, float]], default_solvers: dict[str, str],
                  n_steps: int = 100, rounds: int = 5,
                  progress: Callable[[int, int], None] | None = None) -> dict[tuple[str, str, float], dict]:
    """Control steps per second of each (engine, solver, dt)'s raw loop, on one core, in rounds
    that time every setting once (order alternating); best round, and the median ratio of each
    setting's time to its engine's default at 1 ms in the same round (where that is measured)."""
    from biped_bench.experiments.engines.check import bent_start, open_loop_torques

    spec = load_spec()
    start = bent_start(spec)
    gait = open_loop_torques(n_steps, 0)
    loops = {}
    for engine, solver, dt_s in settings:
        backend = _make(engine, spec, _physics(dt_s, solver))
        loops[(engine, solver, dt_s)] = (backend, backend.raw_loop())

    def run(key) -> float:
        backend, step = loops[key]
        t0 = time.process_time()
        for k in range(n_steps):
            if k % 50 == 0:  # 1 s episodes from the bent start: stepping, falling, contacts
                backend.set_state(start, np.zeros(6))
            step(gait[k % 50])
        return time.process_time() - t0

    keys = list(loops)
    times: dict = {k: [] for k in keys}
    diverged: dict = {}  # a setting whose gait blows up (Drake's TAMSI at 5 ms): no speed, said so

    def timed(k) -> None:
        try:
            times[k].append(run(k))
        except PhysicsDivergedError as exc:
            diverged[k] = str(exc).splitlines()[0][:200]

    for k in keys:
        timed(k)  # warm-up (and the first check that it runs)
        times[k].clear()
    for r in range(rounds):
        for k in (keys if r % 2 == 0 else keys[::-1]):
            if k not in diverged:
                timed(k)
        if progress:
            progress(r + 1, rounds)
    for backend, _ in loops.values():
        backend.close()
    out = {}
    for k in keys:
        if k in diverged:
            out[k] = {"test": "speed", "diverged": True, "steps_per_s": float("nan"),
                      "time_ratio_to_default_1ms": float("nan"), "note": f"diverged: {diverged[k]}"}
            continue
        engine = k[0]
        base = (engine, default_solvers.get(engine), 0.001)
        ratio = (float(np.median(np.array(times[k]) / np.array(times[base]))) if base in times and base not in diverged
                 else float("nan"))
        out[k] = {"test": "speed", "diverged": False, "steps_per_s": n_steps / min(times[k]),
                  "time_ratio_to_default_1ms": ratio, "note": f"{n_steps} steps x {rounds} rounds"}
    return out


# --- the whole grid ----------------------------------------------------------------------


def run_accuracy(engines: Sequence[str], dts: Sequence[float], solvers: dict[str, list[str]],
                 speed_steps: int = 100, speed_rounds: int = 5,
                 progress: Callable[[str, int, int], None] | None = None) -> tuple[list[dict], dict]:
    """Every test at every (engine, solver, dt); rows of ACCURACY_COLUMNS, and the reference's
    own checks (its spread across engines and tolerances)."""
    from biped_bench.backends import backend_class

    settings = [(e, s, dt) for e in engines for s in solvers.get(e, []) for dt in dts]
    total = len(settings) + 2
    done = 0
    with tempfile.TemporaryDirectory(prefix="biped-accuracy-") as tmp:
        variants = Variants.build(Path(tmp))
        torques = motion_torques()
        if progress:
            progress("reference (DOP853, rtol 1e-10)", done, total)
        dyn = _make("mujoco", variants.airborne, PhysicsConfig())
        ref_q, _ = reference_motion(dyn, MOTION_Q0, np.zeros(6), torques)
        loose_q, _ = reference_motion(dyn, MOTION_Q0, np.zeros(6), torques, rtol=1e-8, atol=1e-10)
        dyn.close()
        others = {}
        for other in ("pybullet", "dart"):
            if other in engines:  # the same reference from another engine's M and h
                d = _make(other, variants.airborne, PhysicsConfig())
                others[other] = float(np.abs(reference_motion(d, MOTION_Q0, np.zeros(6), torques)[0] - ref_q).max())
                d.close()
        reference_info = {"reference_engine": "mujoco", "reference_rtol": 1e-10,
                          "reference_from_other_engines_max_diff_rad": others,
                          "reference_change_rtol_1e-8_rad": float(np.abs(loose_q - ref_q)[:, 2:].max()),
                          "motion_leg_range_rad": [float(v) for v in np.ptp(ref_q[:, 2:], axis=0)],
                          "motion_limit_margin_rad": limit_margin(variants.airborne, ref_q)}
        done += 1
        meter = EnergyMeter(variants.free)
        rows = []
        for engine, solver, dt_s in settings:
            if progress:
                progress(f"{engine} {solver} dt {dt_s * 1000:g} ms", done, total)
            base = {"engine": engine, "solver": solver, "dt_s": dt_s, "substeps": substeps_for(dt_s)}
            for measure in (lambda: measure_motion(engine, solver, dt_s, variants, ref_q, torques),
                            lambda: measure_energy(engine, solver, dt_s, variants, meter, gravity=False),
                            lambda: measure_energy(engine, solver, dt_s, variants, meter, gravity=True),
                            lambda: measure_drop(engine, solver, dt_s, variants),
                            lambda: measure_limit(engine, solver, dt_s, variants),
                            lambda: measure_slide(engine, solver, dt_s, variants),
                            lambda: measure_slope(engine, solver, dt_s, variants)):
                rows.append({**base, **measure()})
            done += 1
        meter.close()
    if progress:
        progress("speed (raw loop, one core, alternating rounds)", done, total)
    defaults = {e: backend_class(e).DEFAULT_SOLVER for e in engines}
    speeds = measure_speed(settings, defaults, speed_steps, speed_rounds)
    for (engine, solver, dt_s), r in speeds.items():
        rows.append({"engine": engine, "solver": solver, "dt_s": dt_s, "substeps": substeps_for(dt_s), **r})
    if progress:
        progress("done", total, total)
    return rows, reference_info


def limit_margin(spec: WalkerSpec, q: np.ndarray) -> float:
    """The smallest distance (rad) of any leg angle in ``q`` (n, 6) from its limits."""
    return float(min((q[:, 2:] - spec.lower_limits).min(), (spec.upper_limits - q[:, 2:]).min()))


# --- figures and the summary ---------------------------------------------------------------

LINESTYLES = ("-", "--", ":", "-.")
SOLVER_MARKERS = ("o", "s", "^", "D")
DT_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
FLOOR = 1e-15  # the trade-off's log axis: an error of 0 is drawn here


def _series(rows: Sequence[dict], test: str) -> dict[tuple[str, str], list[dict]]:
    """Rows of one test grouped by (engine, solver), each group sorted by dt."""
    out: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if r["test"] == test:
            out.setdefault((r["engine"], r["solver"]), []).append(r)
    return {k: sorted(v, key=lambda r: r["dt_s"]) for k, v in out.items()}


def _style(rows: Sequence[dict]) -> dict[tuple[str, str], dict]:
    """Colour per engine, line style and marker per solver option (in the engine's order)."""
    from biped_bench.analysis.style import engine_color

    styles, seen = {}, {}
    for r in rows:
        key = (r["engine"], r["solver"])
        if key in styles:
            continue
        i = seen.setdefault(r["engine"], 0)
        seen[r["engine"]] = i + 1
        styles[key] = {"color": engine_color(r["engine"]), "linestyle": LINESTYLES[i % len(LINESTYLES)],
                       "marker": SOLVER_MARKERS[i % len(SOLVER_MARKERS)],
                       "label": f"{r['engine']} {r['solver'] or 'default'}"}  # None: an engine with no options
    return styles


def _value(r: dict, key: str) -> float:
    v = r.get(key, "")
    return float("nan") if v in ("", None) else float(v)


def plot_tradeoff(rows: Sequence[dict], out_png: Path) -> Path:
    """Error of contact-free motion against control steps per second, log-log: a line per engine
    and solver option through its time steps, each dt its own marker (Erez, Tassa & Todorov 2015).
    Left every setting; right a close-up of the first-order integrators, which crowd together."""
    import matplotlib.figure
    from matplotlib.lines import Line2D

    from biped_bench.analysis.style import apply_style
    from biped_bench.store.io import save_figure

    apply_style()
    motion, speed = _series(rows, "motion"), _series(rows, "speed")
    styles = _style(rows)
    dts = sorted({r["dt_s"] for r in rows})
    dt_marker = {dt: DT_MARKERS[i % len(DT_MARKERS)] for i, dt in enumerate(dts)}
    curves = {}
    for key, mrows in motion.items():
        rate = {r["dt_s"]: _value(r, "steps_per_s") for r in speed.get(key, [])}
        pts = [(rate.get(r["dt_s"], float("nan")), max(_value(r, "rms_error_rad"), FLOOR), r["dt_s"]) for r in mrows]
        pts = [p for p in pts if np.isfinite(p[0]) and np.isfinite(p[1])]
        if pts:
            curves[key] = pts
    fig = matplotlib.figure.Figure(figsize=(16, 6.4))
    full, zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.0]})
    first_order = [y for key, pts in curves.items() if key[1] != "rk4" for _, y, _ in pts]
    for ax in (full, zoom):
        for key, pts in curves.items():
            if ax is zoom and key[1] == "rk4":
                continue
            st = styles[key]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], color=st["color"], linestyle=st["linestyle"],
                    linewidth=1.5, alpha=0.9)
            for x, y, dt in pts:
                ax.plot(x, y, marker=dt_marker[dt], color=st["color"], markersize=7, markeredgecolor="black",
                        markeredgewidth=0.5, linestyle="none")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("control steps per second (50 Hz control, raw engine loop, one core; log)")
    full.set_ylabel("RMS leg-angle error against the reference (rad; log)")
    full.set_title("Speed against accuracy: 1 s of contact-free motion")
    zoom.set_title("Close-up: the first-order integrators")
    if first_order:
        zoom.set_ylim(min(first_order) / 1.4, max(first_order) * 1.4)
    full.text(0.99, 0.62, "Lower right is better: accurate and fast.\nBelow about 1e-12 rad (RK4) the reference's own\n"
              "error and round-off are what is left.", transform=full.transAxes, fontsize=8.5, color="#444444",
              ha="right", va="bottom")
    zoom.text(0.01, 0.99, "PyBullet, DART, Drake and MuJoCo's euler and implicitfast step the same\nsemi-implicit Euler: "
              "at one dt their errors agree; they differ in cost.", transform=zoom.transAxes, fontsize=8.5,
              color="#444444", va="top")
    lines = [Line2D([], [], color=st["color"], linestyle=st["linestyle"], linewidth=1.8, label=st["label"])
             for st in styles.values()]
    marks = [Line2D([], [], marker=dt_marker[dt], color="#555555", markeredgecolor="black", linestyle="none",
                    markersize=7, label=f"dt {dt * 1000:g} ms") for dt in dts]
    # One legend per axes (a second one added to an axes is cut off by the tight bounding box).
    zoom.legend(handles=lines, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="engine, solver", title_fontsize=9)
    full.legend(handles=marks, loc="upper left", bbox_to_anchor=(0.0, 0.8), title="physics step", title_fontsize=9)
    fig.tight_layout()
    return save_figure(fig, out_png)


def _per_dt_panel(ax, rows: Sequence[dict], test: str, key: str, styles: dict, *, log: bool = True,
                  absolute: bool = False, scale: float = 1.0, floor: float | None = None) -> None:
    """One quantity against dt, a line per engine and solver. On a log axis a value at or below
    ``floor`` (0 included) is drawn on the floor line, which is marked as such."""
    low = floor
    for skey, srows in _series(rows, test).items():
        xs = [r["dt_s"] * 1000 for r in srows]
        ys = [_value(r, key) * scale for r in srows]
        if absolute:
            ys = [abs(y) for y in ys]
        if log and floor is not None:
            ys = [max(y, floor) if np.isfinite(y) else y for y in ys]
        st = styles[skey]
        ax.plot(xs, ys, color=st["color"], linestyle=st["linestyle"], marker=st["marker"], markersize=5,
                label=st["label"], alpha=0.9)
    ax.set_xscale("log")
    if log:
        ax.set_yscale("log")
        if low is not None:
            ax.axhline(low, color="#999999", linewidth=0.8, linestyle=(0, (2, 2)), zorder=0)
            ax.text(0.99, low, f"{low:g} or less (0 included)", transform=ax.get_yaxis_transform(),
                    ha="right", va="bottom", fontsize=7.5, color="#777777")
            ax.set_ylim(bottom=low / 4)
    ax.set_xlabel("physics step dt (ms; log)")


def _dt_ticks(ax, rows: Sequence[dict]) -> None:
    from matplotlib.ticker import FixedLocator, NullLocator

    dts = sorted({r["dt_s"] * 1000 for r in rows})
    ax.xaxis.set_major_locator(FixedLocator(dts))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticklabels([f"{d:g}" for d in dts])


def plot_energy(rows: Sequence[dict], out_png: Path) -> Path:
    """Energy drift over 10 s: relative, gravity off; measured against predicted, gravity on."""
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style
    from biped_bench.store.io import save_figure

    apply_style()
    styles = _style(rows)
    fig = matplotlib.figure.Figure(figsize=(13, 5.2))
    a, b = fig.subplots(1, 2)
    _per_dt_panel(a, rows, "energy_gravity_off", "energy_drift_rel", styles, floor=1e-15)
    a.set_ylabel("max |E(t) - E(0)| / E(0) over 10 s (log)")
    a.set_title("Gravity off: kinetic energy should stay constant")
    _per_dt_panel(b, rows, "energy_gravity_on", "energy_drift_J", styles, absolute=True, floor=1e-13)
    pred = _series(rows, "energy_gravity_on")
    one = next((v for k, v in pred.items() if k[1] != "rk4"), None)
    if one:
        b.plot([r["dt_s"] * 1000 for r in one], [abs(_value(r, "energy_pred_J")) for r in one], color="black",
               linewidth=6, alpha=0.15, label="predicted, first order: m g^2 T dt / 2", zorder=0)
    b.set_ylabel("|E(10 s) - E(0)| in free fall (J; log)")
    b.set_title("Gravity on (free fall, 2,948 J of kinetic energy at 10 s)")
    for ax in (a, b):
        _dt_ticks(ax, rows)
    b.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.text(0.5, -0.04, "Zero torque, no damping, legs swinging from 3-5 rad/s. PyBullet, DART, Drake and MuJoCo's euler and "
             "implicitfast step the same semi-implicit Euler: their lines lie on one another.\nRK4 (MuJoCo) is exact "
             "for the parabola: what is left is its O(dt^4) error and round-off.", ha="center", fontsize=9,
             color="#444444")
    fig.tight_layout()
    return save_figure(fig, out_png)


def plot_contacts(rows: Sequence[dict], out_png: Path) -> Path:
    """Drop (penetration, rebound, settling) and the joint limit under full torque, against dt."""
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style
    from biped_bench.store.io import save_figure

    apply_style()
    styles = _style(rows)
    fig = matplotlib.figure.Figure(figsize=(13, 9))
    axes = fig.subplots(2, 2).ravel()
    _per_dt_panel(axes[0], rows, "contact_drop", "penetration_m", styles, scale=1000, log=False)
    axes[0].set_yscale("symlog", linthresh=1e-4)
    axes[0].set_ylabel("penetration at rest (mm; symmetric log, linear below 1e-4)")
    axes[0].set_title("Drop from 5 cm: how far the feet sink at rest")
    _per_dt_panel(axes[1], rows, "contact_drop", "rebound_m", styles, scale=1000, floor=1e-6)
    axes[1].set_ylabel("rebound after the first touch (mm; log)")
    axes[1].set_title("Drop: rebound (0 for inelastic contacts)")
    _per_dt_panel(axes[2], rows, "contact_drop", "settling_s", styles, log=False)
    axes[2].set_ylabel("settling time (s; 2 s: never)")
    axes[2].set_title("Drop: time until the waist stays within 0.1 mm")
    _per_dt_panel(axes[3], rows, "joint_limit", "limit_violation_max_rad", styles, floor=1e-12)
    axes[3].set_ylabel("worst excursion past the limit (rad; log)")
    axes[3].set_title("Joint limit under 30 N m: worst excursion")
    for ax in axes:
        _dt_ticks(ax, rows)
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.text(0.5, -0.01, "Read at every physics step; the drop is the walker with locked legs onto its sphere feet "
             "(negative penetration: resting above the ground). The held excursion (last 0.5 s) is in accuracy.csv.",
             ha="center", fontsize=9, color="#444444")
    fig.tight_layout()
    return save_figure(fig, out_png)


def plot_friction(rows: Sequence[dict], out_png: Path) -> Path:
    """Stopping distance against v0^2 m_x / (2 mu g m_z); creep below and slip above the slope threshold."""
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style
    from biped_bench.store.io import save_figure

    apply_style()
    styles = _style(rows)
    fig = matplotlib.figure.Figure(figsize=(16, 5.2))
    a, b, c = fig.subplots(1, 3)
    _per_dt_panel(a, rows, "friction_slide", "stop_distance_error_rel", styles, absolute=True, scale=100, floor=1e-4)
    a.set_ylabel("|stopping distance error| (% of analytic; log)")
    ref = next((r for r in rows if r["test"] == "friction_slide" and r.get("stop_distance_ref_m") not in ("", None)), None)
    a.set_title(f"Sliding from 2 m/s, mu 0.5 (analytic {float(ref['stop_distance_ref_m']):.4f} m)" if ref
                else "Sliding from 2 m/s, mu 0.5")
    _per_dt_panel(b, rows, "friction_slope", "creep_below_m", styles, scale=1000, floor=1e-9)
    b.set_ylabel("feet's creep in 0.5 s (mm; log)")
    b.set_title("Slope at 0.8x the stick threshold: should stick")
    for skey, srows in _series(rows, "friction_slope").items():
        xs = [r["dt_s"] * 1000 for r in srows]
        ys = [_value(r, "slip_accel_mps2") / _value(r, "slip_accel_ref_mps2") for r in srows]
        st = styles[skey]
        c.plot(xs, ys, color=st["color"], linestyle=st["linestyle"], marker=st["marker"], markersize=5,
               label=st["label"], alpha=0.9)
    c.axhline(1.0, color="black", linewidth=0.8)
    c.set_xscale("log")
    c.set_xlabel("physics step dt (ms; log)")
    c.set_ylabel("measured / analytic acceleration")
    c.set_title("Slope at 1.25x the threshold: should slide")
    for ax in (a, b, c):
        _dt_ticks(ax, rows)
    c.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.text(0.5, -0.02, "The walker with its legs locked (limits 1 mrad either side of one pose), sliding on its "
             "two sphere feet; a slope is gravity tilted over flat ground.", ha="center", fontsize=9, color="#444444")
    fig.tight_layout()
    return save_figure(fig, out_png)


def summary_markdown(rows: Sequence[dict], reference: dict, command: str) -> str:
    """accuracy.md: the grid's headline numbers per engine and solver at each dt."""
    def fmt(r: dict | None, key: str, spec: str = ".2e", scale: float = 1.0) -> str:
        if r is None or r.get("diverged"):
            return "diverged" if r is not None else "-"
        v = r.get(key, "")
        return "-" if v in ("", None) else format(float(v) * scale, spec)

    index = {(r["engine"], r["solver"], r["dt_s"], r["test"]): r for r in rows}
    order = list(dict.fromkeys((r["engine"], r["solver"]) for r in rows))  # engines and options as run
    keys = sorted({(r["engine"], r["solver"], r["dt_s"]) for r in rows}, key=lambda k: (order.index(k[:2]), k[2]))
    lines = [
        "# Physics accuracy", "",
        f"Made by `{command}` (every figure and number here; accuracy.csv has every column).", "",
        f"The contact-free reference: DOP853 at rtol {reference['reference_rtol']:g}, M and h from "
        f"{reference['reference_engine']}; it moves by {reference['reference_change_rtol_1e-8_rad']:.1e} rad "
        f"at rtol 1e-8. The legs swing {', '.join(f'{v:.2f}' for v in reference['motion_leg_range_rad'])} rad "
        f"and stay {reference['motion_limit_margin_rad']:.2f} rad from every limit.", "",
        "| engine | solver | dt (ms) | motion RMS (rad) | energy drift, g off (rel.) | "
        "energy drift, g on (J; predicted) | penetration (mm) | rebound (mm) | settling (s) | "
        "limit excursion (rad) | stop dist. error | "
        "creep below (mm) | steps/s | time vs default 1 ms |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for e, s, dt in keys:
        g = lambda t: index.get((e, s, dt, t))  # noqa: E731
        on = g("energy_gravity_on")
        on_text = "-" if on is None or on.get("diverged") else \
            f"{float(on['energy_drift_J']):+.3g} ({float(on['energy_pred_J']):+.3g})"
        drop, slide, slope = g("contact_drop"), g("friction_slide"), g("friction_slope")
        lines.append(
            f"| {e} | {s} | {dt * 1000:g} | {fmt(g('motion'), 'rms_error_rad')} | "
            f"{fmt(g('energy_gravity_off'), 'energy_drift_rel')} | {on_text} | "
            f"{fmt(drop, 'penetration_m', '.3g', 1000)} | {fmt(drop, 'rebound_m', '.3g', 1000)} | "
            f"{fmt(drop, 'settling_s', '.3g')} | {fmt(g('joint_limit'), 'limit_violation_max_rad', '.2g')} | "
            f"{fmt(slide, 'stop_distance_error_rel', '+.2%')} | {fmt(slope, 'creep_below_m', '.3g', 1000)} | "
            f"{fmt(g('speed'), 'steps_per_s', ',.0f')} | {fmt(g('speed'), 'time_ratio_to_default_1ms', '.2f')} |")
    lines += ["", "Figures: tradeoff.png (error against speed), energy.png, contacts.png, friction.png.", ""]
    return "\n".join(lines)
