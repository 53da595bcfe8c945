"""``biped-bench accuracy --robot NAME`` for a robot other than the walker: its contact-free tests only.

Run:
- **motion**: 1 s of small seeded torques (0.5 % of each joint's effort, check's robot_torques) with
  the robot 10 m up (its root sliders range +-1000 m: no URDF variant is needed) and every joint
  0.2 rad inside its limits (the reference has none),
  against ``M(q) qdd = S tau - h(q, qd) - D qd`` integrated by DOP853 at rtol 1e-10 (D: the URDF's
  joint damping, which the engines apply). M and h come from each engine itself, so the error is
  the integrator's: PyBullet and DART cannot express the armature and their M lacks it
  (``reference_vs_mujoco_rad`` says how far that moves the motion). The error is over every
  coordinate but the root's x and z (the pitch and the joints, rad); the root's z error in m.
  The control period is the robot's (Hopper, Walker2d: 8 ms), so a dt must divide it.
- **speed**: each setting's raw loop (``Backend.raw_loop``), 1 s episodes from check's robot
  start under 10 % torques, in alternating rounds on one core; the best round, and the median
  ratio to the engine's default solver at the robot's own dt (the column keeps its walker name).

Skipped, each with its reason in :data:`SKIPPED` (the command prints them, accuracy.md lists
them): the energy tests (the robot's joints are damped and limited), and the contact tests
(the drop, limit, slide and slope tests are built on the walker: its boom, its locked legs,
its sphere feet).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from biped_bench.backends.base import Backend, PhysicsConfig, PhysicsDivergedError
from biped_bench.experiments.engines.accuracy.measures import motion_row
from biped_bench.model.robots import Robot

ROBOT_DTS = (0.0005, 0.001, 0.002, 0.004)  # each divides Hopper's and Walker2d's 8 ms control step
ROBOT_QUICK_DTS = (0.002, 0.004)
AIR_HEIGHT_M = 10.0
MOTION_FRACTION = 0.005  # of each joint's effort: the joints swing a few hundredths of a rad
LIMIT_CLEARANCE_RAD = 0.2  # the motion's start this far inside every limit
SKIPPED = {
    "energy_gravity_off": "the robot's joints are damped (URDF <dynamics damping>) and limited: free swinging "
                          "loses energy to the damping and reaches the limits; the test needs an undamped, "
                          "unlimited variant, which exists for the walker only",
    "energy_gravity_on": "as energy_gravity_off (damped, limited joints)",
    "contact_drop": "a contact test (built on the walker's boom and locked legs)",
    "joint_limit": "a limit under full torque is a contact-like constraint (conformance --robot checks it)",
    "friction_slide": "a contact test (the walker's two sphere feet slide on its locked legs)",
    "friction_slope": "a contact test (as friction_slide)",
}


def robot_physics(robot: Robot, engine: str, dt_s: float, solver: str | None) -> PhysicsConfig:
    """The robot's physics in ``engine`` at ``dt_s`` (s), its control period kept; ValueError if
    ``dt_s`` does not divide it."""
    from biped_bench.experiments.engines.accuracy.grid import substeps_for

    base = PhysicsConfig.from_dict(robot.physics_for(engine))
    values = {"dt_s": dt_s, "substeps": substeps_for(dt_s, base.control_dt_s)}
    if solver is not None:
        values["solver"] = solver
    return PhysicsConfig.from_dict(robot.physics_for(engine, values))


def air_start(robot: Robot) -> np.ndarray:
    """The robot's initial pose 10 m up (nothing touches during 1 s), each limited joint at least
    LIMIT_CLEARANCE_RAD inside its range (its middle if the range is narrower): the reference has
    no limits, so the motion must reach none (Hopper's thigh starts on its limit)."""
    spec = robot.spec
    q = np.array(robot.init_q, float)
    q[1] += AIR_HEIGHT_M
    for i, j in enumerate(spec.dof_joints[3:], start=3):
        lo, hi = spec.joints[j].lower, spec.joints[j].upper
        if np.isfinite(lo) and np.isfinite(hi):
            pad = min(LIMIT_CLEARANCE_RAD, 0.5 * (hi - lo))
            q[i] = min(max(q[i], lo + pad), hi - pad)
    return q


def motion_torques(robot: Robot, control_dt_s: float) -> np.ndarray:
    """The motion test's torques (N m, (1 s of control steps, n actuated))."""
    from biped_bench.experiments.engines.check import robot_torques

    return robot_torques(robot.spec, int(round(1.0 / control_dt_s)), 1, control_dt_s, fraction=MOTION_FRACTION)


def reference_motion(dynamics: Backend, robot: Robot, q0: np.ndarray, torques: np.ndarray, control_dt_s: float,
                     rtol: float = 1e-10, atol: float = 1e-12) -> np.ndarray:
    """Positions (n, n_dof) at the end of each control step of ``M qdd = S tau - h - D qd``
    (M, h from ``dynamics``; D the joints' damping, N m s/rad), DOP853, the torque held per step."""
    from scipy.integrate import solve_ivp

    spec = robot.spec
    n = spec.n_dof
    act = [spec.dof_joints.index(j) for j in spec.actuated_joints]
    damping = np.array([spec.joints[j].damping for j in spec.dof_joints], float)
    force = np.zeros(n)

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        q, qd = y[:n], y[n:]
        return np.concatenate([qd, np.linalg.solve(dynamics.mass_matrix(q),
                                                    force - dynamics.bias_forces(q, qd) - damping * qd)])

    y = np.concatenate([q0, np.zeros(n)])
    out = np.empty((len(torques), n))
    for k, tau in enumerate(torques):
        force[act] = tau
        sol = solve_ivp(rhs, (0.0, control_dt_s), y, method="DOP853", rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"reference integration failed at control step {k}: {sol.message}")
        y = sol.y[:, -1]
        out[k] = y[:n]
    return out


def rollout(backend: Backend, q0: np.ndarray, torques: np.ndarray) -> tuple[np.ndarray, bool]:
    """Positions after each control step from rest at ``q0``, and whether the engine diverged."""
    backend.set_state(q0, np.zeros(len(q0)))
    qs = []
    try:
        for tau in torques:
            backend.step(tau)
            q = backend.read()[0]
            if not np.all(np.isfinite(q)):
                return np.array(qs), True
            qs.append(np.array(q))
    except PhysicsDivergedError:
        return np.array(qs), True
    return np.array(qs), False


def references(robot: Robot, engines: Sequence[str]) -> tuple[dict[str, np.ndarray], dict]:
    """Each engine's own reference motion (at the robot's physics), and the reference's checks:
    how far each moves from MuJoCo's (the armature the engine lacks) and MuJoCo's at rtol 1e-8."""
    from biped_bench.backends import make_backend

    physics = PhysicsConfig.from_dict(robot.physics_for("mujoco"))
    q0, torques = air_start(robot), motion_torques(robot, physics.control_dt_s)
    refs, loose = {}, None
    for engine in dict.fromkeys(("mujoco", *engines)):
        if engine == "gymnasium":  # Gymnasium's model is MuJoCo's of the same XML: MuJoCo's reference
            continue
        dyn = make_backend(engine, robot.spec, PhysicsConfig.from_dict(robot.physics_for(engine)))
        try:
            refs[engine] = reference_motion(dyn, robot, q0, torques, physics.control_dt_s)
            if engine == "mujoco":
                loose = reference_motion(dyn, robot, q0, torques, physics.control_dt_s, rtol=1e-8, atol=1e-10)
        finally:
            dyn.close()
    refs["gymnasium"] = refs["mujoco"]
    info = {"reference_engine": "each engine's own M and h", "reference_rtol": 1e-10,
            "reference_vs_mujoco_rad": {e: float(np.abs(r - refs["mujoco"])[:, 2:].max()) for e, r in refs.items()},
            "reference_change_rtol_1e-8_rad": float(np.abs(loose - refs["mujoco"])[:, 2:].max()),
            "motion_range_rad": [float(v) for v in np.ptp(refs["mujoco"][:, 2:], axis=0)],
            "motion_limit_margin_rad": limit_margin(robot, refs["mujoco"])}
    return refs, info


def limit_margin(robot: Robot, q: np.ndarray) -> float:
    """The smallest distance (rad) of any limited joint in ``q`` (n, n_dof) from its limits."""
    spec, margin = robot.spec, float("inf")
    for i, j in enumerate(spec.dof_joints):
        lo, hi = spec.joints[j].lower, spec.joints[j].upper
        if np.isfinite(lo) and np.isfinite(hi) and spec.joints[j].type != "prismatic":
            margin = min(margin, float((q[:, i] - lo).min()), float((hi - q[:, i]).min()))
    return margin


def measure_motion(robot: Robot, engine: str, solver: str, dt_s: float, ref_q: np.ndarray) -> dict:
    """The motion test's row at one (engine, solver, dt): RMS and max error (rad), z error (m)."""
    from biped_bench.backends import make_backend

    physics = robot_physics(robot, engine, dt_s, solver)
    backend = make_backend(engine, robot.spec, physics)
    try:
        q, diverged = rollout(backend, air_start(robot), motion_torques(robot, physics.control_dt_s))
    finally:
        backend.close()
    return motion_row(q, ref_q, diverged)


def measure_speed(robot: Robot, settings: Sequence[tuple[str, str, float]], n_steps: int = 100,
                  rounds: int = 5) -> dict[tuple[str, str, float], dict]:
    """Control steps per second of each (engine, solver, dt)'s raw loop on the robot, in rounds
    that time every setting once (order alternating); the best round, and the median time ratio
    to the engine's default solver at the robot's own dt (NaN where that was not measured)."""
    from biped_bench.backends import backend_class, make_backend
    from biped_bench.experiments.engines.check import robot_start, robot_torques

    loops = {}
    for engine, solver, dt_s in settings:
        physics = robot_physics(robot, engine, dt_s, solver)
        backend = make_backend(engine, robot.spec, physics)
        per_episode = int(round(1.0 / physics.control_dt_s))  # 1 s episodes: swinging, falling, contacts
        loops[(engine, solver, dt_s)] = (backend, backend.raw_loop(), per_episode,
                                         robot_torques(robot.spec, per_episode, 0, physics.control_dt_s))
    start, zeros = robot_start(robot), np.zeros(robot.spec.n_dof)

    def run(key) -> float:
        backend, step, per_episode, torques = loops[key]
        t0 = time.process_time()
        for k in range(n_steps):
            if k % per_episode == 0:
                backend.set_state(start, zeros)
            step(torques[k % per_episode])
        return time.process_time() - t0

    keys, diverged = list(loops), {}
    times: dict = {k: [] for k in keys}
    for r in range(rounds + 1):  # the first round warms up
        for k in (keys if r % 2 == 0 else keys[::-1]):
            try:
                t = run(k) if k not in diverged else None
            except PhysicsDivergedError as exc:
                diverged[k], t = str(exc).splitlines()[0][:200], None
            if t is not None and r > 0:
                times[k].append(t)
    for backend, *_ in loops.values():
        backend.close()
    own_dt = PhysicsConfig.from_dict(robot.physics_for("mujoco")).dt_s
    rows = {}
    for k in keys:
        if k in diverged or not times[k]:
            rows[k] = {"test": "speed", "diverged": True, "note": f"diverged: {diverged.get(k, '')}"}
            continue
        base = (k[0], backend_class(k[0]).DEFAULT_SOLVER, own_dt)
        ratio = float(np.median(np.array(times[k]) / np.array(times[base]))) if times.get(base) else float("nan")
        rows[k] = {"test": "speed", "diverged": False, "steps_per_s": n_steps / min(times[k]),
                   "time_ratio_to_default_1ms": ratio,
                   "note": f"{n_steps} steps x {rounds} rounds; ratio to the default solver at {own_dt * 1000:g} ms"}
    return rows


def settings_of(robot: Robot, engines: Sequence[str], dts: Sequence[float], solvers: dict[str, list[str]]
                ) -> tuple[list[tuple[str, str, float]], list[str]]:
    """The (engine, solver, dt) settings the robot runs, and a note per one left out: an engine
    that refuses the setting (the gymnasium engine runs Gymnasium's own physics only)."""
    from biped_bench.backends import make_backend

    kept, notes = [], []
    for e in engines:
        for s in solvers.get(e, []):
            for dt in dts:
                try:
                    make_backend(e, robot.spec, robot_physics(robot, e, dt, s)).close()
                    kept.append((e, s, dt))
                except ValueError as exc:
                    notes.append(f"{e} {s} dt {dt * 1000:g} ms left out: {str(exc).splitlines()[0]}")
    return kept, notes


def run_robot_accuracy(robot: Robot, engines: Sequence[str], dts: Sequence[float], solvers: dict[str, list[str]],
                       speed_steps: int = 100, speed_rounds: int = 5,
                       progress: Callable[[str, int, int], None] | None = None) -> tuple[list[dict], dict]:
    """The robot's contact-free tests at every (engine, solver, dt) it runs: rows (with a
    ``robot`` column) and the summary (the reference's checks, ``skipped``, ``notes``)."""
    say = progress or (lambda what, done, total: None)
    settings, notes = settings_of(robot, engines, dts, solvers)
    total = len(settings) + 2
    say("references (DOP853, rtol 1e-10, each engine's M and h)", 0, total)
    refs, info = references(robot, sorted({e for e, _, _ in settings}))
    rows = []
    for done, (engine, solver, dt_s) in enumerate(settings, start=1):
        say(f"{robot.name} {engine} {solver} dt {dt_s * 1000:g} ms", done, total)
        rows.append({"robot": robot.name, "engine": engine, "solver": solver, "dt_s": dt_s,
                     "substeps": robot_physics(robot, engine, dt_s, solver).substeps,
                     **measure_motion(robot, engine, solver, dt_s, refs[engine])})
    say("speed (raw loop, one core, alternating rounds)", len(settings) + 1, total)
    for (engine, solver, dt_s), r in measure_speed(robot, settings, speed_steps, speed_rounds).items():
        rows.append({"robot": robot.name, "engine": engine, "solver": solver, "dt_s": dt_s,
                     "substeps": robot_physics(robot, engine, dt_s, solver).substeps, **r})
    say("done", total, total)
    return rows, {**info, "skipped": dict(SKIPPED), "notes": notes}


def robot_markdown(robot: Robot, rows: Sequence[dict], summary: dict, command: str) -> str:
    """accuracy.md for another robot: the contact-free tests per setting, then what was skipped and why."""
    from biped_bench.experiments.engines.accuracy.markdown import fmt

    index = {(r["engine"], r["solver"], r["dt_s"], r["test"]): r for r in rows}
    keys = list(dict.fromkeys((r["engine"], r["solver"], r["dt_s"]) for r in rows))
    lines = [f"# Physics accuracy: {robot.name} (contact-free tests only)", "",
             f"Made by `{command}`. Reference: DOP853 at rtol 1e-10 from each engine's own M and h, with the "
             f"joints' damping; MuJoCo's moves by {summary['reference_change_rtol_1e-8_rad']:.1e} rad at rtol 1e-8; "
             f"the motion stays {summary['motion_limit_margin_rad']:.2f} rad from every limit.", "",
             "| engine | solver | dt (ms) | motion RMS (rad) | motion max (rad) | root z max (m) | steps/s |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for e, s, dt in keys:
        m, sp = index.get((e, s, dt, "motion")), index.get((e, s, dt, "speed"))
        lines.append(f"| {e} | {s} | {dt * 1000:g} | {fmt(m, 'rms_error_rad')} | {fmt(m, 'max_error_rad')} | "
                     f"{fmt(m, 'max_slide_z_error_m')} | {fmt(sp, 'steps_per_s', ',.0f')} |")
    lines += ["", "Each engine's reference against MuJoCo's (rad; PyBullet and DART lack the armature): "
              + ", ".join(f"{e} {v:.2e}" for e, v in summary["reference_vs_mujoco_rad"].items()), "",
              "Skipped:", *(f"- {t}: {why}" for t, why in summary["skipped"].items()),
              *(["", "Left out:", *(f"- {n}" for n in summary["notes"])] if summary["notes"] else []), ""]
    return "\n".join(lines)
