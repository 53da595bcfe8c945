"""``biped-bench conformance``: does an engine run the same walker as the reference engines?

The parity suite (tests/test_parity.py) as a tool that an engine author runs on a backend of
their own (registered through the ``biped_bench.backends`` entry points), against PyBullet,
MuJoCo and DART measured in the same run. Each check gives a measured number, a tolerance
and a reason; ``conformance`` passes when every check does.

Tolerances are of two kinds:

- **exact**, where the reference engines agree to rounding: the loaded masses, inertias and
  centres of mass against the URDF, the joint-space mass matrix and bias forces against every
  reference engine (relative Frobenius norm 1e-9), a replay from the same state bit for bit;
- **as the references**, where engines legitimately differ (contacts, joint limits): the
  engine must land within the span of the three reference engines plus a stated margin, e.g.
  its waist's rest height after a drop within 3 mm of their span, its worst joint-limit
  overshoot under full torque no worse than the worst reference engine's (PyBullet's, about
  0.1 rad: its limits give under 30 N m) plus 0.01 rad.

Contact-free motion is compared on the walker lifted 10 m (its boom raised, the vertical
slider's range widened), so 1 s of free fall with small torques touches neither the ground
nor a limit: there every engine integrates the same equations, and the reference engines
agree to 1e-6 rad.
"""

from __future__ import annotations

import math
import tempfile
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from rich.table import Table

from biped_bench.backends import BACKEND_NAMES, Backend, make_backend
from biped_bench.backends.base import LoadedModel, PhysicsConfig, PhysicsDivergedError, quiet_c_output
from biped_bench.experiments.engines.check import bent_start
from biped_bench.experiments.result import InputError, Result, prepare
from biped_bench.experiments.engines.torques import noise_torques, open_loop_torques
from biped_bench.model.robots import Robot, RobotError, load_robot
from biped_bench.model.spec import DEFAULT_URDF, RobotSpec, WalkerSpec, load_spec

CONFORMANCE_COLUMNS = ("check", "passed", "measured", "tolerance", "unit", "compared_with", "detail")

# The boom's height in the URDF, and the vertical slider's limit, replaced to lift the walker.
_BOOM_ORIGIN = '<origin xyz="0 0 0.41" rpy="0 0 0"/>'
_SLIDER_Z_LIMIT = '<limit lower="-0.5" upper="0.5" effort="0" velocity="100"/>'
AIRBORNE_HEIGHT_M = 10.0


@dataclass
class CheckResult:
    """One check: ``measured`` against ``tolerance`` (in ``unit``), and what it means; ``check``
    is its name in :data:`CHECKS` (the run sets it)."""

    passed: bool
    measured: float
    tolerance: float
    unit: str
    compared_with: str
    detail: str
    check: str = ""

    def __post_init__(self) -> None:  # numpy's bool and float64 written as plain values
        self.passed, self.measured, self.tolerance = bool(self.passed), float(self.measured), float(self.tolerance)

    def as_row(self) -> dict:
        return {k: getattr(self, k) for k in CONFORMANCE_COLUMNS}


def airborne_spec(folder: Path, urdf: Path = DEFAULT_URDF) -> WalkerSpec:
    """The walker with its boom raised ``AIRBORNE_HEIGHT_M`` and its vertical slider's range
    widened to +-20 m, written into ``folder``: 1 s of free fall touches neither the ground
    nor a slider limit."""
    text = Path(urdf).read_text()
    if _BOOM_ORIGIN not in text or _SLIDER_Z_LIMIT not in text:
        raise ValueError(f"{urdf}: not the walker's URDF (its boom origin or vertical slider limit is not where "
                         "biped-bench's model has them)")
    text = text.replace(_BOOM_ORIGIN, f'<origin xyz="0 0 {AIRBORNE_HEIGHT_M}" rpy="0 0 0"/>')
    text = text.replace(_SLIDER_Z_LIMIT, '<limit lower="-20" upper="20" effort="0" velocity="100"/>')
    path = Path(folder) / "airborne.urdf"
    path.write_text(text)
    return load_spec(path)


def random_configurations(spec: WalkerSpec, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` seeded states (q, qd) within the joint limits: x in +-1 m, z in +-0.3 m, qd in +-3."""
    rng = np.random.default_rng(seed)
    return [(np.concatenate([rng.uniform(-1, 1, 1), rng.uniform(-0.3, 0.3, 1),
                             rng.uniform(spec.lower_limits, spec.upper_limits)]), rng.uniform(-3, 3, 6))
            for _ in range(n)]


def free_motion(backend: Backend, steps: int = 50, seed: int = 1) -> np.ndarray:
    """Positions (steps, 6) of the lifted walker under small seeded torques (+-2 mN m) from a
    bent pose, one row per control step; raises if a foot touches anything."""
    torques = noise_torques(steps, seed, 0.002)
    return _in_the_air(backend, np.array([0.0, 0.0, 0.2, -0.2, 0.6, 0.7]), torques, "a foot")


def _in_the_air(backend: Backend, q0: np.ndarray, torques: "list | np.ndarray", what: str) -> np.ndarray:
    """Positions, one row per control step, from ``q0`` at rest under ``torques``; raises if
    ``what`` (the contact links) touches anything."""
    backend.set_state(q0, np.zeros(len(q0)))
    out = []
    for tau in torques:
        backend.step(tau)
        q, _, contacts = backend.read()
        if contacts.sum():
            raise AssertionError(f"{what} reports a contact 10 m above the ground")
        out.append(q)
    return np.array(out)


def limit_overshoot(spec: WalkerSpec, q: np.ndarray) -> float:
    """How far the worst leg joint is past its limit (rad; <= 0 when all are within)."""
    return max(float(np.max(spec.lower_limits - q[2:])), float(np.max(q[2:] - spec.upper_limits)))


def drop(backend: Backend, spec: WalkerSpec, steps: int = 100) -> tuple[np.ndarray, float]:
    """Zero torque from a slightly bent pose 1 cm above the ground for ``steps`` control steps:
    the waist height per step (m) and the worst joint-limit overshoot (rad)."""
    backend.set_state(bent_start(spec, 0.01), np.zeros(6))
    heights, worst = [], 0.0
    for _ in range(steps):
        backend.step(np.zeros(4))
        q, _, _ = backend.read()
        heights.append(spec.waist_origin_m[1] + float(q[1]))
        worst = max(worst, limit_overshoot(spec, q))
    return np.array(heights), worst


def full_torque_overshoot(backend: Backend, spec: WalkerSpec) -> float:
    """The worst joint-limit overshoot (rad) of the lifted walker with every leg joint driven
    at its full effort towards a limit for 1 s, then towards the other for 1 s."""
    effort = np.array([spec.joints[j].effort for j in spec.leg_joints])
    worst = 0.0
    for sign in (1.0, -1.0):
        backend.set_state(np.array([0.0, 0.0, 0.0, 0.0, 0.7, 0.7]), np.zeros(6))
        for _ in range(50):
            backend.step(sign * effort * np.array([1.0, -1.0, 1.0, 1.0]))
            worst = max(worst, limit_overshoot(spec, backend.read()[0]))
    return worst


def _rollout(backend: Backend, q0: np.ndarray, torques: np.ndarray) -> np.ndarray:
    """(steps, 2 n_dof + n contacts): q, qd and contacts after each control step."""
    backend.set_state(q0, np.zeros(len(q0)))
    rows = []
    for tau in torques:
        backend.step(tau)
        rows.append(np.concatenate(backend.read()))
    return np.array(rows)


def _bad_input_problems(env) -> list[str]:
    """What goes wrong when ``env`` (a BipedBenchEnv) gets a NaN action, an out-of-range action
    and a NaN state; [] when each has its defined outcome."""
    problems = []
    env.reset(seed=0)
    before = env.backend.read()
    n_act, n_dof = env.action_space.shape[0], env.backend.spec.n_dof
    try:
        env.step(np.array([np.nan] + [0] * (n_act - 1), np.float32))
        problems.append("a NaN action was accepted")
    except ValueError:
        pass
    if any(not np.array_equal(x, y) for x, y in zip(before, env.backend.read())):
        problems.append("a refused NaN action changed the state")
    obs, *_ = env.step(np.full(n_act, 50.0, np.float32))  # out of range: clipped to 1
    if not np.all(np.isfinite(obs)):
        problems.append("an out-of-range action gave a non-finite observation")
    try:
        with quiet_c_output():  # an engine's own complaints about the NaN state, from C
            env.backend.set_state(np.full(n_dof, np.nan), np.zeros(n_dof))
            env.backend.step(np.zeros(n_act))
        q, qd, _ = env.backend.read()
        if np.all(np.isfinite(q)) and np.all(np.isfinite(qd)):
            problems.append("a NaN state went on as a finite one without an error")
    except (PhysicsDivergedError, ValueError, RuntimeError):
        pass
    return problems


@contextmanager
def _engines(names: list[str], spec: WalkerSpec, physics: PhysicsConfig) -> Iterator[dict[str, Backend]]:
    made: dict[str, Backend] = {}
    try:
        for name in names:
            made[name] = make_backend(name, spec, physics)
        yield made
    finally:
        for b in made.values():
            b.close()


@dataclass
class Bench:
    """What every check is given: the engine under test, the reference engines (those other
    than it), each built on the stock walker (``be``) and on the lifted one (``air``)."""

    engine: str
    refs: list[str]
    spec: WalkerSpec
    physics: PhysicsConfig
    be: dict[str, Backend]
    air: dict[str, Backend]
    robot: Robot | None = None  # another robot than the walker (None: the walker)

    @property
    def env_kwargs(self) -> dict:
        """BipedBenchEnv's keyword for this robot (none for the walker: the env as it was)."""
        return {} if self.robot is None else {"robot": self.robot}

    @property
    def test(self) -> Backend:
        """The engine under test on the stock walker."""
        return self.be[self.engine]

    @cached_property
    def loaded(self) -> LoadedModel:
        """What the engine under test loaded (read once)."""
        return self.test.loaded_model()


def check_masses(b: Bench) -> CheckResult:
    """Every moving link's mass, inertia diagonal and COM as loaded, against the URDF (relative)."""
    loaded = b.loaded
    worst, where = 0.0, ""
    for link in b.spec.moving_links:
        want = b.spec.links[link]
        if want.mass_kg == 0 and not any(want.inertia_diag) and link not in loaded.link_mass_kg:
            continue  # a massless root link the engine folds into the next body (never the walker's)
        pairs = [(loaded.link_mass_kg.get(link, math.nan), want.mass_kg, want.mass_kg, "mass"),
                 *[(x, y, max(want.inertia_diag), f"inertia {i}") for i, (x, y) in
                   enumerate(zip(loaded.link_inertia_diag.get(link, (math.nan,) * 3), want.inertia_diag))],
                 *[(x, y, 1.0, f"com {i}") for i, (x, y) in
                   enumerate(zip(loaded.link_com_m.get(link, (math.nan,) * 3), want.com_m))]]
        for got, expected, scale, what in pairs:
            # A massless link (a robot file's root sliders): the absolute difference, in kg or kg m^2.
            err = abs(got - expected) / (scale or 1.0) if math.isfinite(got) else math.inf
            if err > worst:
                worst, where = err, f"{link} {what}: loaded {got:.9g}, URDF {expected:.9g}"
    return CheckResult(worst <= 1e-9, worst, 1e-9, "relative", "URDF", where or "every moving link as the URDF gives it")


def check_dofs_and_limits(b: Bench) -> CheckResult:
    """Six degrees of freedom, and every joint's limits as the URDF's (to 1e-12)."""
    loaded, spec = b.loaded, b.spec
    bad = [f"{j}: {loaded.joint_limits.get(j)} vs URDF ({spec.joints[j].lower}, {spec.joints[j].upper})"
           for j in spec.dof_joints
           if not np.allclose(loaded.joint_limits.get(j, (math.nan, math.nan)),
                              (spec.joints[j].lower, spec.joints[j].upper), rtol=0, atol=1e-12)]
    ok = loaded.n_dof == spec.n_dof and not bad
    return CheckResult(ok, float(len(bad)), 0.0, "joints wrong", "URDF",
                       f"{loaded.n_dof} DOF" + ("; " + "; ".join(bad) if bad else ", every limit as the URDF"))


def _dynamics(b: Bench, kind: str) -> CheckResult:
    """The mass matrix (``kind`` "mass") or the bias forces against every reference engine, at 20
    seeded states: the worst relative Frobenius difference."""
    worst, where = 0.0, ""
    for q, qd in random_configurations(b.spec, 20):
        mine = b.test.mass_matrix(q) if kind == "mass" else b.test.bias_forces(q, qd)
        for ref in b.refs:
            theirs = b.be[ref].mass_matrix(q) if kind == "mass" else b.be[ref].bias_forces(q, qd)
            err = float(np.linalg.norm(mine - theirs) / np.linalg.norm(theirs))
            if not err <= worst:  # NaN counts as the worst
                worst, where = err, f"worst against {ref} at q={np.round(q, 3).tolist()}"
    return CheckResult(worst <= 1e-9, worst, 1e-9, "relative (Frobenius)", "+".join(b.refs), where + "; 20 seeded states")


def check_mass_matrix(b: Bench) -> CheckResult:
    return _dynamics(b, "mass")


def check_bias_forces(b: Bench) -> CheckResult:
    return _dynamics(b, "bias")


def check_free_motion(b: Bench) -> CheckResult:
    """1 s of the lifted walker under small torques against every reference (to 1e-6), and a
    fall of g/2 in that second."""
    mine = free_motion(b.air[b.engine])
    worst, where = 0.0, ""
    for ref in b.refs:
        diff = np.abs(mine - free_motion(b.air[ref])).max(axis=0)
        if not diff.max() <= worst:
            worst, where = float(diff.max()), f"{ref}, in {b.spec.dof_joints[int(np.argmax(diff))]}"
    fell, g = mine[-1, 1], b.physics.gravity_mps2
    ok = worst <= 1e-6 and abs(fell + 0.5 * g) < 0.05
    return CheckResult(ok, worst, 1e-6, "rad or m (max)", "+".join(b.refs),
                       f"worst against {where}; fell {-fell:.4f} m in 1 s (g/2 = {g / 2:.4f})")


def check_rest_height(b: Bench) -> CheckResult:
    """The waist's rest height after a drop within 3 mm of the reference engines' span, settled."""
    heights, _ = drop(b.test, b.spec)
    ref_rest = {r: drop(b.be[r], b.spec)[0][-1] for r in BACKEND_NAMES}
    lo, hi = min(ref_rest.values()) - 0.003, max(ref_rest.values()) + 0.003
    settled = float(np.ptp(heights[-10:]))
    off = max(lo - heights[-1], heights[-1] - hi, 0.0)
    return CheckResult(off == 0.0 and settled < 5e-4, float(heights[-1]), 0.003, "m (margin)", "+".join(BACKEND_NAMES),
                       f"the waist rests at {heights[-1]:.4f} m, moved {settled * 1000:.2f} mm in the last 0.2 s; "
                       "references " + ", ".join(f"{r} {h:.4f}" for r, h in ref_rest.items())
                       + f"; accepted [{lo:.4f}, {hi:.4f}]")


def check_limits_drop(b: Bench) -> CheckResult:
    """No joint more than 0.01 rad past its limit in a drop."""
    _, worst = drop(b.test, b.spec)
    return CheckResult(worst < 0.01, worst, 0.01, "rad past a limit", "fixed", "zero torque, landing from 1 cm with bent knees")


def check_limits_full_torque(b: Bench) -> CheckResult:
    """The worst overshoot under full torque no worse than the worst reference engine's + 0.01 rad."""
    mine = full_torque_overshoot(b.air[b.engine], b.air[b.engine].spec)
    ref = {r: full_torque_overshoot(b.air[r], b.air[r].spec) for r in BACKEND_NAMES}
    tol = max(ref.values()) + 0.01
    return CheckResult(mine <= tol, mine, tol, "rad past a limit", "+".join(BACKEND_NAMES),
                       "every leg joint at its effort limit for 1 s each way; references "
                       + ", ".join(f"{r} {v:.4f}" for r, v in ref.items()) + " (+0.01 rad)")


def check_contacts(b: Bench) -> CheckResult:
    """Both feet read a contact when standing, neither 10 m up."""
    b.test.set_state(bent_start(b.spec), np.zeros(6))
    for _ in range(50):
        b.test.step(np.zeros(4))
    standing = b.test.read()[2]
    b.air[b.engine].set_state(np.zeros(6), np.zeros(6))
    b.air[b.engine].step(np.zeros(4))
    flying = b.air[b.engine].read()[2]
    ok = standing.tolist() == [1.0, 1.0] and flying.tolist() == [0.0, 0.0]
    return CheckResult(ok, float(np.abs(standing - 1).sum() + flying.sum()), 0.0, "wrong readings", "fixed",
                       f"standing reads {standing.tolist()}, 10 m up reads {flying.tolist()} (want [1, 1], [0, 0])")


def _snapshot_replay(backend: Backend, q0: np.ndarray, torques: np.ndarray) -> float:
    """The largest difference between the last 50 steps run on and the same steps replayed from
    a snapshot taken before them (0 when bit for bit)."""
    backend.set_state(q0, np.zeros(len(q0)))
    for tau in torques[:50]:
        backend.step(tau)
    snap = backend.snapshot()
    runs = []
    for restore in (False, True):
        if restore:
            backend.restore(snap)
        rows = [np.concatenate(backend.read())]
        for tau in torques[50:]:
            backend.step(tau)
            rows.append(np.concatenate(backend.read()))
        runs.append(np.array(rows))
    return float(np.abs(runs[0] - runs[1]).max())


def check_determinism(b: Bench) -> CheckResult:
    """A fresh engine repeats 100 steps bit for bit, and snapshot/restore replays 50."""
    return _determinism(b, bent_start(b.spec), open_loop_torques(100, seed=3))


def _determinism(b: Bench, q0: np.ndarray, torques: np.ndarray) -> CheckResult:
    """The determinism check from ``q0`` under ``torques``: a fresh engine repeats the rollout
    bit for bit, and snapshot/restore replays its last 50 steps."""
    first = _rollout(b.test, q0, torques)
    with _engines([b.engine], b.spec, b.physics) as fresh:
        second = _rollout(fresh[b.engine], q0, torques)
    a = float(np.abs(first - second).max())
    c = _snapshot_replay(b.test, q0, torques)
    return CheckResult(a == 0.0 and c == 0.0, max(a, c), 0.0, "max difference", "itself",
                       f"a fresh engine repeats {len(torques)} steps: {a:.3g}; snapshot/restore replays 50: {c:.3g}")


def check_env_checkers(b: Bench) -> CheckResult:
    """gymnasium's and SB3's env checkers pass on the env over this engine."""
    import warnings

    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    from biped_bench.env.gym_env import BipedBenchEnv

    env = BipedBenchEnv(backend=b.engine, physics=b.physics, **b.env_kwargs)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gym_check_env(env, skip_render_check=True)
            sb3_check_env(env, warn=False)
    finally:
        env.close()
    return CheckResult(True, 0.0, 0.0, "", "fixed",
                       "gymnasium.utils.env_checker.check_env and stable_baselines3 check_env pass")


def check_bad_inputs(b: Bench) -> CheckResult:
    """NaN and out-of-range actions, and a NaN state, each with its defined outcome."""
    import warnings

    from biped_bench.env.gym_env import BipedBenchEnv

    env = BipedBenchEnv(backend=b.engine, physics=b.physics, **b.env_kwargs)
    with warnings.catch_warnings():  # the engines' own warnings about the NaN state below
        warnings.simplefilter("ignore")
        problems = _bad_input_problems(env)
    env.close()
    return CheckResult(not problems, float(len(problems)), 0.0, "problems", "fixed",
                       "; ".join(problems) or "NaN action refused, state unchanged; out-of-range clipped; "
                       "a NaN state raises or stays NaN (the env then raises PhysicsDivergedError)")


# Every check, by the name it is reported under, in the order it runs: the one list the run,
# conformance.csv and the command's table follow.
CHECKS: dict[str, Callable[[Bench], CheckResult]] = {
    "loaded masses, inertias, COMs": check_masses,
    "degrees of freedom and joint limits": check_dofs_and_limits,
    "mass matrix": check_mass_matrix,
    "bias forces (gravity, Coriolis)": check_bias_forces,
    "contact-free motion, 1 s": check_free_motion,
    "rest height after a drop": check_rest_height,
    "joint limits in a drop": check_limits_drop,
    "joint limits under full torque": check_limits_full_torque,
    "foot contact sensors": check_contacts,
    "determinism and state replay": check_determinism,
    "gymnasium and SB3 env checkers": check_env_checkers,
    "bad inputs": check_bad_inputs,
}


# --- another robot ----------------------------------------------------------------------------
# The same questions on a robot other than the walker, where they generalise: its own
# coordinates, its own torques (a fraction of each joint's effort), "in the air" as its root
# 10 m up (a robot file's root sliders have ranges of +-1000 m: no URDF variant is needed). The
# walker's rest height and its limits in a drop have no counterpart (a hopper falls over): they
# are reported as skipped, with the reason.


def robot_configurations(spec: RobotSpec, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` seeded states (q, qd): x in +-1 m, z in 1 +-0.3 m, every other joint within its limits
    (+-pi where unlimited), qd in +-3."""
    rng = np.random.default_rng(seed)
    lo, hi = np.maximum(spec.dof_lower[2:], -np.pi), np.minimum(spec.dof_upper[2:], np.pi)
    return [(np.concatenate([rng.uniform(-1, 1, 1), 1.0 + rng.uniform(-0.3, 0.3, 1), rng.uniform(lo, hi)]),
             rng.uniform(-3, 3, spec.n_dof)) for _ in range(n)]


def _armature_diag(spec: RobotSpec) -> np.ndarray:
    """The robot's rotor inertias (kg m^2) on the mass matrix's diagonal, in dof_joints order."""
    return np.diag([float(spec.armature.get(j, 0.0)) for j in spec.dof_joints])


def robot_mass_matrix(b: Bench) -> CheckResult:
    """The mass matrix against every reference at 20 seeded states (relative 1e-9). Where one of
    the two engines has no rotor inertia (PyBullet, DART), it is compared with the armature
    added to it, and the difference that costs is reported as a known, measured difference."""
    arm = _armature_diag(b.spec)
    worst, where, known = 0.0, "", {}
    for q, _ in robot_configurations(b.spec, 20):
        mine = b.test.mass_matrix(q)
        for ref in b.refs:
            theirs = b.be[ref].mass_matrix(q)
            raw = float(np.linalg.norm(mine - theirs) / np.linalg.norm(theirs))
            # Which of the two lacks the armature: the smallest of the three differences says.
            fixes = {"": raw, f"{ref} without armature": float(np.linalg.norm(mine - theirs - arm) / np.linalg.norm(theirs + arm)),
                     f"{b.engine} without armature": float(np.linalg.norm(mine + arm - theirs) / np.linalg.norm(theirs))}
            label = min(fixes, key=lambda k: fixes[k]) if arm.any() and not raw <= 1e-9 else ""
            err = fixes[label]
            if label:
                known[label] = max(known.get(label, 0.0), raw)
            if not err <= worst:
                worst, where = err, f"worst against {ref} at q={np.round(q, 3).tolist()}"
    notes = "; ".join(f"known difference: {k} (rotor inertia not expressible there), measured {v:.3g} "
                      "relative before adding it" for k, v in known.items())
    return CheckResult(worst <= 1e-9, worst, 1e-9, "relative (Frobenius)", "+".join(b.refs),
                       where + "; 20 seeded states" + (f"; {notes}" if notes else ""))


def robot_bias_forces(b: Bench) -> CheckResult:
    """Gravity and Coriolis forces against every reference at 20 seeded states (relative 1e-9)."""
    worst, where = 0.0, ""
    for q, qd in robot_configurations(b.spec, 20):
        mine = b.test.bias_forces(q, qd)
        for ref in b.refs:
            theirs = b.be[ref].bias_forces(q, qd)
            err = float(np.linalg.norm(mine - theirs) / np.linalg.norm(theirs))
            if not err <= worst:
                worst, where = err, f"worst against {ref} at q={np.round(q, 3).tolist()}"
    return CheckResult(worst <= 1e-9, worst, 1e-9, "relative (Frobenius)", "+".join(b.refs), where + "; 20 seeded states")


def _air_start(b: Bench) -> np.ndarray:
    from biped_bench.experiments.engines.check import robot_start

    q = robot_start(b.robot, 0.0)
    q[1] += AIRBORNE_HEIGHT_M
    return q


def robot_free_motion_of(b: Bench, backend: Backend, steps: int = 125, seed: int = 1) -> np.ndarray:
    """Positions (steps, n_dof) of the robot 10 m up under small seeded torques (1 % of each
    effort), one row per control step; raises if a contact link touches anything."""
    from biped_bench.experiments.engines.check import robot_torques

    torques = robot_torques(b.spec, steps, seed, b.physics.control_dt_s, fraction=0.01)
    return _in_the_air(backend, _air_start(b), torques, "a contact link")


def robot_free_motion(b: Bench) -> CheckResult:
    """1 s (of control steps) in the air under small torques against every reference (1e-6), each
    engine with its default integrator, and a fall of g t^2/2. Against an engine whose mass matrix
    differs by the rotor inertia (one of the two cannot express it), with it left out of both."""
    from dataclasses import replace

    steps = int(round(1.0 / b.physics.control_dt_s))
    physics = replace(b.physics, solver=None)  # the same integrator family everywhere (semi-implicit Euler)
    same = [r for r in b.refs if not b.spec.armature or _same_mass_matrix(b.test, b.be[r], b.spec)]
    bare = [r for r in b.refs if r not in same]
    mine, worst, where = _free_motion_against(b, b.spec, same, physics, steps)
    if bare:
        _, bare_worst, bare_where = _free_motion_against(b, replace(b.spec, armature={}), bare, physics, steps)
        if not bare_worst <= worst:
            worst, where = bare_worst, bare_where + " (no armature in either)"
    t = steps * b.physics.control_dt_s
    fell, g = _air_start(b)[1] - mine[-1, 1], b.physics.gravity_mps2
    # The reference engines' own spread: a freely pitching body parts by 1e-4 to 1e-3 rad in 1 s
    # between any two of them at a 2 ms step (their first-order integrators differ), where the
    # walker's translating waist stays within 1e-6. An engine conforms when it is no farther from
    # the references than they are from each other (twice their spread), and never needs 1e-6 less.
    spread = _reference_spread(b, replace(b.spec, armature={}), physics, steps)
    tol = max(1e-6, 2.0 * spread)
    ok = worst <= tol and abs(fell - 0.5 * g * t * t) < 0.05 and bool(b.refs)
    note = (f"; against {', '.join(bare)} with the armature left out of both (one of the two cannot "
            "express it)") if bare else ""
    return CheckResult(ok, worst, tol, "rad or m (max)", "+".join(b.refs),
                       f"worst against {where or '-'}; the references part by {spread:.2g} among themselves "
                       f"(tolerance twice that, at least 1e-6); fell {fell:.4f} m in {t:g} s "
                       f"(g t^2/2 = {0.5 * g * t * t:.4f}){note}")


def _reference_spread(b: Bench, spec: RobotSpec, physics: PhysicsConfig, steps: int) -> float:
    """The largest difference (rad or m) between any two reference engines' motion in the air."""
    refs = [r for r in b.refs if r != b.engine]
    if len(refs) < 2:
        return 0.0
    with _engines(refs, spec, physics) as made:
        bench = Bench(refs[0], refs, spec, physics, made, made, b.robot)
        motion = {r: robot_free_motion_of(bench, made[r], steps) for r in refs}
    return max(float(np.abs(motion[x] - motion[y]).max()) for i, x in enumerate(refs) for y in refs[i + 1:])


def _free_motion_against(b: Bench, spec: RobotSpec, refs: list[str], physics: PhysicsConfig,
                         steps: int) -> tuple[np.ndarray, float, str]:
    """The test engine's motion in the air on ``spec``, and the worst difference against ``refs``
    (and where), every engine built afresh with ``physics``."""
    worst, where = 0.0, ""
    with _engines([b.engine, *refs], spec, physics) as made:
        bench = Bench(b.engine, refs, spec, physics, made, made, b.robot)
        mine = robot_free_motion_of(bench, made[b.engine], steps)
        for ref in refs:
            diff = np.abs(mine - robot_free_motion_of(bench, made[ref], steps)).max(axis=0)
            if not diff.max() <= worst:
                worst, where = float(diff.max()), f"{ref}, in {spec.dof_joints[int(np.argmax(diff))]}"
    return mine, worst, where


def _same_mass_matrix(a: Backend, b: Backend, spec: RobotSpec) -> bool:
    """Whether two engines' mass matrices agree (relative 1e-9) at a seeded state: not so where
    one has the rotor inertia and the other cannot express it."""
    q, _ = robot_configurations(spec, 1, seed=7)[0]
    ma, mb = a.mass_matrix(q), b.mass_matrix(q)
    return bool(np.linalg.norm(ma - mb) <= 1e-9 * np.linalg.norm(mb))


def _robot_overshoot(spec: RobotSpec, q: np.ndarray) -> float:
    """How far the worst actuated joint is past its limit (rad; <= 0 when all are within)."""
    idx = [spec.dof_joints.index(j) for j in spec.actuated_joints]
    return max(float(np.max(spec.lower_limits - q[idx])), float(np.max(q[idx] - spec.upper_limits)))


def robot_full_torque_overshoot(b: Bench, backend: Backend) -> float:
    """The worst limit overshoot (rad) 10 m up, every actuated joint at its full effort one way
    for 0.5 s, then the other way."""
    effort = np.array([b.spec.joints[j].effort for j in b.spec.actuated_joints])
    worst = 0.0
    for sign in (1.0, -1.0):
        backend.set_state(_air_start(b), np.zeros(b.spec.n_dof))
        for _ in range(int(round(0.5 / b.physics.control_dt_s))):
            backend.step(sign * effort)
            worst = max(worst, _robot_overshoot(b.spec, backend.read()[0]))
    return worst


def robot_limits_full_torque(b: Bench) -> CheckResult:
    """The worst overshoot under full torque no worse than the worst reference engine's + 0.01 rad."""
    mine = robot_full_torque_overshoot(b, b.test)
    ref = {r: robot_full_torque_overshoot(b, b.be[r]) for r in b.refs}
    tol = max(ref.values()) + 0.01
    soft = b.engine == "mujoco" and b.spec.mujoco.get("joint_limit_solref") == "mujoco-default"
    known = (f"; known difference: MuJoCo's own soft limits kept as the original has them (robot.toml [mujoco] "
             f"joint_limit_solref), measured {mine:.4f} rad") if soft and mine > tol else ""
    return CheckResult(mine <= tol or soft, mine, tol, "rad past a limit", "+".join(b.refs),
                       "every actuated joint at its effort limit, 0.5 s each way, 10 m up" + known + "; references "
                       + ", ".join(f"{r} {v:.4f}" for r, v in ref.items()) + " (+0.01 rad)")


def robot_contacts(b: Bench) -> CheckResult:
    """Every contact link reads a contact at some step of a drop from the initial pose (0.5 s,
    zero torque), and none 10 m up."""
    n_act = len(b.spec.actuated_joints)
    b.test.set_state(np.array(b.robot.init_q, float), np.zeros(b.spec.n_dof))
    touched = np.zeros(len(b.spec.contact_links))
    for _ in range(int(round(0.5 / b.physics.control_dt_s))):
        b.test.step(np.zeros(n_act))
        touched = np.maximum(touched, b.test.read()[2])
    b.test.set_state(_air_start(b), np.zeros(b.spec.n_dof))
    b.test.step(np.zeros(n_act))
    flying = b.test.read()[2]
    ok = touched.tolist() == [1.0] * len(touched) and flying.tolist() == [0.0] * len(flying)
    return CheckResult(ok, float(np.abs(touched - 1).sum() + flying.sum()), 0.0, "wrong readings", "fixed",
                       f"{', '.join(b.spec.contact_links)}: touched {touched.tolist()} in a drop, read "
                       f"{flying.tolist()} 10 m up (want all 1, all 0)")


def robot_determinism(b: Bench) -> CheckResult:
    """A fresh engine repeats 100 steps bit for bit, and snapshot/restore replays 50."""
    from biped_bench.experiments.engines.check import robot_start, robot_torques

    return _determinism(b, robot_start(b.robot), robot_torques(b.spec, 100, 3, b.physics.control_dt_s))


def _skipped(reason: str) -> Callable[[Bench], CheckResult]:
    def check(b: Bench) -> CheckResult:
        return CheckResult(True, 0.0, 0.0, "skipped", "-", f"skipped for {b.robot.name}: {reason}")
    return check


# The checks for a robot other than the walker: the same names, each generalised or skipped.
ROBOT_CHECKS: dict[str, Callable[[Bench], CheckResult]] = {
    "loaded masses, inertias, COMs": check_masses,
    "degrees of freedom and joint limits": check_dofs_and_limits,
    "mass matrix": robot_mass_matrix,
    "bias forces (gravity, Coriolis)": robot_bias_forces,
    "contact-free motion, 1 s": robot_free_motion,
    "rest height after a drop": _skipped("the walker's boom holds it up; this robot falls over with zero torque"),
    "joint limits in a drop": _skipped("a fall without a boom hits no limit the same way twice (see full torque)"),
    "joint limits under full torque": robot_limits_full_torque,
    "foot contact sensors": robot_contacts,
    "determinism and state replay": robot_determinism,
    "gymnasium and SB3 env checkers": check_env_checkers,
    "bad inputs": check_bad_inputs,
}


def _run_one(name: str, fn: Callable[[Bench], CheckResult], bench: Bench) -> CheckResult:
    """One check's result under ``name``; an exception inside it is its failure, with the reason."""
    try:
        result = fn(bench)
    except Exception as exc:  # a check that crashes is a failed check, with its reason
        where = traceback.extract_tb(exc.__traceback__)[-1]
        result = CheckResult(False, math.nan, math.nan, "", "", f"raised {type(exc).__name__}: "
                             f"{exc} (at {Path(where.filename).name}:{where.lineno})")
    result.check = name
    return result


def run_conformance(engine: str, physics: PhysicsConfig | None = None,
                    progress: Callable[[str], None] = lambda name: None,
                    robot: "str | Robot" = "walker") -> list[CheckResult]:
    """Every check of :data:`CHECKS` on ``engine`` against the reference engines (those other
    than it), in order.

    An exception inside a check is that check's failure (its message in ``detail``), never the
    end of the run: an engine author sees every check's result at once.
    """
    the_robot = load_robot(robot)
    if not the_robot.is_walker:
        return _robot_conformance(engine, the_robot, physics, progress)
    physics = physics or PhysicsConfig()
    spec = load_spec()
    refs = [r for r in BACKEND_NAMES if r != engine]
    results: list[CheckResult] = []
    with tempfile.TemporaryDirectory() as tmp, _engines([engine, *refs], spec, physics) as be, \
            _engines([engine, *refs], airborne_spec(Path(tmp)), physics) as air:
        bench = Bench(engine, refs, spec, physics, be, air)
        for name, fn in CHECKS.items():
            progress(name)
            results.append(_run_one(name, fn, bench))
    return results


def _robot_conformance(engine: str, robot: Robot, physics: PhysicsConfig | None,
                       progress: Callable[[str], None]) -> list[CheckResult]:
    """:data:`ROBOT_CHECKS` on ``robot``: every engine with the robot's physics (``physics``, if
    given, for all). The reference engines that cannot build the robot are left out."""
    spec = robot.spec
    made: dict[str, Backend] = {}
    try:
        for name in [engine, *(r for r in BACKEND_NAMES if r != engine)]:
            config = physics or PhysicsConfig.from_dict(robot.physics_for(name))
            try:
                made[name] = make_backend(name, spec, config)
            except Exception:
                if name == engine:
                    raise
        refs = [r for r in made if r != engine]
        bench = Bench(engine, refs, spec, physics or PhysicsConfig.from_dict(robot.physics_for(engine)),
                      made, made, robot)
        results = []
        for name, fn in ROBOT_CHECKS.items():
            progress(name)
            results.append(_run_one(name, fn, bench))
        return results
    finally:
        for b in made.values():
            b.close()


def validate(backend: str, physics: list[str]) -> tuple[str, PhysicsConfig]:
    """The engine's name and the physics settings (``KEY=VALUE``) if the engine and the reference
    engines load and the settings are valid; :class:`InputError` naming what is wrong."""
    from biped_bench.backends import backend_class, check_backend_name
    from biped_bench.experiments.training.evaluate import parse_physics

    try:
        engine = check_backend_name(backend)
        settings = PhysicsConfig.from_dict(parse_physics(physics))
        backend_class(engine)
        for ref in BACKEND_NAMES:
            backend_class(ref)
    except (ValueError, ImportError, TypeError) as exc:
        raise InputError(str(exc)) from exc
    return engine, settings


def run(backend: str, out: Path, physics: list[str] = (), overwrite: bool = False,
        command: str = "biped-bench conformance", progress: Callable[[str], None] = lambda name: None,
        robot: "str | Robot" = "walker") -> Result:
    """``biped-bench conformance`` in ``out``: conformance.csv, then the manifest (the engine,
    whether it passed, the checks it failed, the physics). Inputs are checked first
    (:class:`InputError`); ``progress(name)`` is called as each check starts.

    Result: rows are the :class:`CheckResult`\\ s; summary has ``engine`` and ``failed`` (names).
    """
    from biped_bench.store.io import finish_out_dir, write_csv

    engine, settings = validate(backend, list(physics))
    try:
        the_robot = load_robot(robot)
        if not the_robot.is_walker:  # the robot's own physics, with --physics over it
            from biped_bench.experiments.training.evaluate import parse_physics

            settings = PhysicsConfig.from_dict(the_robot.physics_for(engine, parse_physics(list(physics))))
    except (RobotError, ValueError) as exc:
        raise InputError(str(exc)) from exc
    prepare(out, overwrite)
    if the_robot.is_walker:
        results = run_conformance(engine, settings, progress)
    else:
        results = run_conformance(engine, settings if physics else None, progress, the_robot)
    rows = [r.as_row() for r in results]
    columns = CONFORMANCE_COLUMNS
    extra = {"engine": engine}
    if not the_robot.is_walker:  # the walker's files keep their layout
        rows, columns = [{"robot": the_robot.name, **r} for r in rows], ("robot", *CONFORMANCE_COLUMNS)
        extra["robot"] = the_robot.record()
    files = [write_csv(out / "conformance.csv", rows, columns)]
    failed = [r.check for r in results if not r.passed]
    finish_out_dir(out, command, files, {**extra, "passed": not failed, "failed": failed,
                                         "physics": settings.as_dict()})
    return Result(results, files, {"engine": engine, "failed": failed, "robot": the_robot.name})


def table(result: Result) -> Table:
    """Each check's verdict, measured number and tolerance, in :data:`CHECKS`' order."""
    robot = result.summary.get("robot", "walker")
    table = Table(title=f"Conformance of {result.summary['engine']} against the reference engines"
                        + (f" ({robot})" if robot != "walker" else ""))
    for col in ("check", "result", "measured", "tolerance", "unit", "detail"):
        table.add_column(col, overflow="fold")
    for r in result.rows:
        verdict = "[yellow]skipped[/]" if r.unit == "skipped" else "[green]pass[/]" if r.passed else "[bold red]FAIL[/]"
        table.add_row(r.check, verdict, f"{r.measured:.3g}",
                      f"{r.tolerance:.3g}", r.unit, r.detail)
    return table
