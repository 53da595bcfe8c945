"""The accuracy grid's settings: test constants, the physics steps and solver options to run, and
the engine plumbing every test shares (a PhysicsConfig per setting, a backend, a rollout)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from biped_bench.backends.base import Backend, PhysicsConfig, PhysicsDivergedError
from biped_bench.model.spec import WalkerSpec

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


def physics_config(dt_s: float, solver: str | None, substeps: int | None = None, **kw) -> PhysicsConfig:
    return PhysicsConfig(dt_s=dt_s, substeps=substeps or substeps_for(dt_s), solver=solver, **kw)


def make(engine: str, spec: WalkerSpec, physics: PhysicsConfig) -> Backend:
    from biped_bench.backends import make_backend

    return make_backend(engine, spec, physics)


def rollout(backend: Backend, q0: np.ndarray, qd0: np.ndarray, torques: Iterable[np.ndarray]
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
