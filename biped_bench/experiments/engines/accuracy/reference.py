"""The contact-free reference: the equations of motion integrated by scipy's DOP853, the torques
it and the engines are given, and how far its motion stays from the joint limits."""

from __future__ import annotations

import numpy as np

from biped_bench.backends.base import Backend
from biped_bench.experiments.engines.accuracy.grid import CONTROL_DT_S, MOTION_STEPS, MOTION_TORQUE_SCALE_NM
from biped_bench.experiments.engines.torques import open_loop_torques
from biped_bench.model.spec import WalkerSpec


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
    its knee bias, which folds airborne knees onto their limit, the knees' phase moved 0.5 rad)
    plus seeded noise (0.3 of the sines' amplitude), sized to the
    legs' small inertia in the air: they swing a few tenths of a radian and hit no limit."""
    return open_loop_torques(n_steps, seed, scale_nm, hip=1.0, knee=1.0, knee_bias=0.0, knee_phase_rad=0.5,
                             noise=0.3, clip=None)


def limit_margin(spec: WalkerSpec, q: np.ndarray) -> float:
    """The smallest distance (rad) of any leg angle in ``q`` (n, 6) from its limits."""
    return float(min((q[:, 2:] - spec.lower_limits).min(), (spec.upper_limits - q[:, 2:]).min()))
