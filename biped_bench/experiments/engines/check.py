"""``biped-bench check``: what each engine loaded, and how far the engines drift apart.

Two parts:
1. Model: every engine's loaded masses, COMs, inertias, joint limits, DOF count and contact
   geometry beside the URDF's values, differences flagged.
2. Replay: from the same slightly bent start, the same open-loop torque sequence in every
   engine; the divergence of waist height and of each joint angle between every pair of
   engines over time.

Another robot (``--robot hopper``, ``walker2d``, a folder): the same two parts on its own
coordinates (the root's x and z, then every other joint), its own collision shapes (spheres
and capsules) and control rate, with torques of 10 % of each joint's effort; the files gain
a ``robot`` column (the walker's keep their layout) and the film is left out (it draws the
walker).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.table import Table

from biped_bench.backends import LoadedModel, make_backend
from biped_bench.env.gym_env import LEG_LABELS
from biped_bench.experiments.result import Result, prepare
from biped_bench.experiments.engines.torques import open_loop_torques
from biped_bench.model.robots import Robot, RobotError, load_robot
from biped_bench.model.spec import RobotSpec, WalkerSpec, load_spec

MODEL_COLUMNS = ("engine", "quantity", "item", "urdf", "loaded", "rel_diff", "ok")
REPLAY_COLUMNS = ("t_s", "engine", "z_m", "x_m", *(f"q_{n}_rad" for n in LEG_LABELS),
                  "contact_footR", "contact_footL")
DIVERGENCE_COLUMNS = ("t_s", "pair", "dz_m", "dx_m", *(f"d_{n}_rad" for n in LEG_LABELS), "max_joint_rad")
# Engine pairs get colours of their own (engines keep theirs in every figure).
PAIR_COLORS = ("#CC79A7", "#000000", "#56B4E9")
PAIR_STYLES = ("-", "--", ":")
REL_TOL = 1e-9  # loaded values must equal the URDF's to this relative tolerance


def bent_start(spec: WalkerSpec, lift_m: float = 0.005) -> np.ndarray:
    """A slightly bent pose with the feet ``lift_m`` (m) above the ground (straight legs on their
    knee limit are a knife edge from which the engines go different ways)."""
    return np.array([0.0, spec.standing_height_m - spec.waist_origin_m[1] + lift_m, 0.05, -0.05, 0.1, 0.12])


@dataclass
class ModelRow:
    engine: str
    quantity: str
    item: str
    urdf: object
    loaded: object
    rel_diff: float
    ok: bool

    def as_dict(self) -> dict:
        return self.__dict__.copy()


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    scale = max(np.abs(a).max(initial=0.0), 1e-300)
    return float(np.abs(a - b).max(initial=0.0) / scale)


def compare_model(engine: str, spec: RobotSpec | None = None, physics=None) -> list[ModelRow]:
    """One row per (quantity, link or joint): the URDF's value beside what ``engine`` loaded
    (built with ``physics``, a PhysicsConfig; None: the default)."""
    spec = spec or load_spec()
    if not isinstance(spec, WalkerSpec):
        return _compare_robot_model(engine, spec, physics)
    loaded = _loaded(engine, spec, physics)
    rows: list[ModelRow] = []

    def add(quantity: str, item: str, want, got) -> None:
        if got is None:
            rows.append(ModelRow(engine, quantity, item, want, "missing", float("inf"), False))
            return
        diff = _rel(want, got)
        rows.append(ModelRow(engine, quantity, item, _show(want), _show(got), diff, diff <= REL_TOL))

    for link in spec.moving_links:
        ls = spec.links[link]
        add("mass_kg", link, ls.mass_kg, loaded.link_mass_kg.get(link))
        add("com_m", link, ls.com_m, loaded.link_com_m.get(link))
        add("inertia_diag_kgm2", link, ls.inertia_diag, loaded.link_inertia_diag.get(link))
    add("total_moving_mass_kg", "robot", sum(spec.links[n].mass_kg for n in spec.moving_links),
        sum(loaded.link_mass_kg.get(n, 0.0) for n in spec.moving_links))
    for joint in spec.dof_joints:
        js = spec.joints[joint]
        add("limits", joint, (js.lower, js.upper), loaded.joint_limits.get(joint))
    add("n_dof", "robot", 6, loaded.n_dof)
    for name, desc in loaded.contact_geometry.items():
        rows.append(ModelRow(engine, "contact_geometry", name, "", desc, 0.0, True))
    for link in spec.colliding_links:
        # Each engine lists its shapes as "<kind> size=... pos=... on <link>"; the URDF's spheres
        # of this link must all be there, with their radii.
        spheres = spec.links[link].spheres
        found = [d for d in loaded.contact_geometry.values() if d.endswith(f"on {link}")]
        ok = len(found) == len(spheres) and all("sphere" in d for d in found) and \
            all(any(f"{r:g}" in d for d in found) for _, r in spheres)
        want = "; ".join(f"sphere r={r:g} at {list(c)}" for c, r in spheres)
        rows.append(ModelRow(engine, "collision_spheres", link, want, "; ".join(found) if found else "missing",
                             0.0 if ok else float("inf"), ok))
    return rows


def _limit_diff(want: tuple[float, float], got) -> float:
    """Relative difference of joint limits, an infinite limit equal only to one of the same sign."""
    w, g = np.asarray(want, float), np.asarray(got, float)
    if g.shape != w.shape:
        return float("inf")
    same_inf = np.isinf(w) & (w == g)
    if np.any(np.isinf(w) & ~same_inf) or np.any(np.isinf(g) & ~same_inf):
        return float("inf")
    finite = ~same_inf
    return _rel(w[finite], g[finite]) if finite.any() else 0.0


def _loaded(engine: str, spec: RobotSpec, physics) -> LoadedModel:
    """What ``engine`` loaded of ``spec`` (with ``physics``, or its defaults), the engine closed after."""
    backend = make_backend(engine, spec) if physics is None else make_backend(engine, spec, physics)
    try:
        return backend.loaded_model()
    finally:
        backend.close()


def _compare_robot_model(engine: str, spec: RobotSpec, physics) -> list[ModelRow]:
    """compare_model for a robot other than the walker: its DOF, its limits (infinite ones too)
    and its collision shapes, spheres and capsules, each found with its radius."""
    loaded = _loaded(engine, spec, physics)
    rows: list[ModelRow] = []

    def add(quantity: str, item: str, want, got, diff: float | None = None) -> None:
        if got is None:
            rows.append(ModelRow(engine, quantity, item, _show(want), "missing", float("inf"), False))
            return
        diff = _rel(want, got) if diff is None else diff
        rows.append(ModelRow(engine, quantity, item, _show(want), _show(got), diff, diff <= REL_TOL))

    for link in spec.moving_links:
        ls = spec.links[link]
        if ls.mass_kg == 0 and not any(ls.inertia_diag) and link not in loaded.link_mass_kg:
            # A massless root link (Gymnasium's root joints all sit on the torso) that the engine
            # folds into the next body: nothing to load, nothing missing.
            rows.append(ModelRow(engine, "mass_kg", link, "0", "folded (massless)", 0.0, True))
            continue
        add("mass_kg", link, ls.mass_kg, loaded.link_mass_kg.get(link))
        add("com_m", link, ls.com_m, loaded.link_com_m.get(link))
        add("inertia_diag_kgm2", link, ls.inertia_diag, loaded.link_inertia_diag.get(link))
    add("total_moving_mass_kg", "robot", sum(spec.links[n].mass_kg for n in spec.moving_links),
        sum(loaded.link_mass_kg.get(n, 0.0) for n in spec.moving_links))
    for joint in spec.dof_joints:
        js, got = spec.joints[joint], loaded.joint_limits.get(joint)
        add("limits", joint, (js.lower, js.upper), got, None if got is None else _limit_diff((js.lower, js.upper), got))
    add("n_dof", "robot", spec.n_dof, loaded.n_dof)
    for name, desc in loaded.contact_geometry.items():
        rows.append(ModelRow(engine, "contact_geometry", name, "", desc, 0.0, True))
    for link in spec.colliding_links:
        rows.append(_shape_row(engine, link, spec.links[link].shapes, loaded.contact_geometry))
    return rows


def _shape_row(engine: str, link: str, shapes, geometry: dict[str, str]) -> ModelRow:
    """Each engine lists its shapes as "<kind> size=... pos=... on <link>" (in its own words for
    the kind): the link must have as many as the URDF, each with its radius."""
    found = [d for d in geometry.values() if d.endswith(f"on {link}") or f"on {link}," in d]
    # DART has no capsule (its URDF parser and FCL lack one): a capsule is a cylinder "(of a
    # capsule)" and its two end spheres, three entries for one URDF shape.
    capsules = sum("(of a capsule)" in d for d in found)
    ok = len(found) - 2 * capsules == len(shapes) and all(any(f"{sh.radius_m:g}" in d for d in found) for sh in shapes)
    want = "; ".join(f"{sh.kind} r={sh.radius_m:g}" + (f" l={sh.length_m:g}" if sh.kind == "capsule" else "")
                     + f" at {list(sh.origin_m)}" for sh in shapes)
    return ModelRow(engine, "collision_shapes", link, want, "; ".join(found) if found else "missing",
                    0.0 if ok else float("inf"), ok)


def _show(value) -> str:
    if isinstance(value, (tuple, list, np.ndarray)):
        return "[" + ", ".join(f"{float(v):.6g}" for v in value) + "]"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def replay(engines: list[str], n_steps: int = 150, seed: int = 0) -> dict[str, np.ndarray]:
    """Run the same open-loop torques from the same bent start in every engine.

    Returns per engine an array (n_steps, 2 + 4 + 2): x, z (m), four leg angles (rad),
    two contacts, one row per control step.
    """
    spec = load_spec()
    torques = open_loop_torques(n_steps, seed)
    out = {}
    for engine in engines:
        backend = make_backend(engine, spec)
        try:
            backend.set_state(bent_start(spec), np.zeros(6))
            rows = []
            for tau in torques:
                backend.step(tau)
                q, _, contacts = backend.read()
                x, z = spec.waist_position(q)
                rows.append([x, z, *q[2:], *contacts])
            out[engine] = np.array(rows)
        finally:
            backend.close()
    return out


def divergence_rows(runs: dict[str, np.ndarray], dt_s: float = 0.02) -> list[dict]:
    rows = []
    for a, b in itertools.combinations(runs, 2):
        diff = np.abs(runs[a] - runs[b])
        for k in range(diff.shape[0]):
            row = {"t_s": (k + 1) * dt_s, "pair": f"{a}-{b}", "dz_m": diff[k, 1], "dx_m": diff[k, 0],
                   "max_joint_rad": diff[k, 2:6].max()}
            row.update({f"d_{n}_rad": diff[k, 2 + i] for i, n in enumerate(LEG_LABELS)})
            rows.append(row)
    return rows


def replay_rows(runs: dict[str, np.ndarray], dt_s: float = 0.02) -> list[dict]:
    rows = []
    for engine, traj in runs.items():
        for k, r in enumerate(traj):
            row = {"t_s": (k + 1) * dt_s, "engine": engine, "x_m": r[0], "z_m": r[1],
                   "contact_footR": int(r[6]), "contact_footL": int(r[7])}
            row.update({f"q_{n}_rad": r[2 + i] for i, n in enumerate(LEG_LABELS)})
            rows.append(row)
    return rows


def plot_replay(runs: dict[str, np.ndarray], out_png: Path, dt_s: float = 0.02) -> Path:
    from biped_bench.analysis.style import apply_style, engine_color
    from biped_bench.store.io import save_figure

    apply_style()
    import matplotlib.figure

    fig = matplotlib.figure.Figure(figsize=(11, 7.5))
    axes = fig.subplots(2, 2)
    t = (np.arange(next(iter(runs.values())).shape[0]) + 1) * dt_s
    ax = axes[0, 0]
    for engine, traj in runs.items():
        ax.plot(t, traj[:, 1], color=engine_color(engine), label=engine, lw=1.6)
    ax.set(title="Waist height, same torques in every engine", xlabel="time (s)", ylabel="waist height (m)")
    ax.legend()
    ax = axes[0, 1]
    for engine, traj in runs.items():
        ax.plot(t, traj[:, 2], color=engine_color(engine), label=f"{engine} hipR", lw=1.4)
        ax.plot(t, traj[:, 4], color=engine_color(engine), ls="--", label=f"{engine} kneeR", lw=1.2)
    ax.set(title="Right hip (solid) and knee (dashed)", xlabel="time (s)", ylabel="angle (rad)")
    ax.legend(ncol=2, fontsize=8)
    for (a, b), ls, color in zip(itertools.combinations(runs, 2), PAIR_STYLES, PAIR_COLORS):
        diff = np.abs(runs[a] - runs[b])
        label = f"{a} vs {b}"
        axes[1, 0].semilogy(t, np.maximum(diff[:, 1], 1e-12), ls=ls, color=color, label=label)
        axes[1, 1].semilogy(t, np.maximum(diff[:, 2:6].max(axis=1), 1e-12), ls=ls, color=color, label=label)
    axes[1, 0].set(title="Waist height divergence between engines", xlabel="time (s)", ylabel="|dz| (m)")
    axes[1, 1].set(title="Largest joint-angle divergence between engines", xlabel="time (s)",
                   ylabel="max |dq| over hips and knees (rad)")
    for ax in axes[1]:
        ax.legend()
    fig.suptitle("biped-bench check: cross-engine replay from a slightly bent start", fontsize=13)
    fig.tight_layout()
    return save_figure(fig, out_png)


def replay_film(runs: dict[str, np.ndarray], out: Path, gif: bool = True, dt_s: float = 0.02) -> list[Path]:
    """The replay as a side-by-side film, one panel per engine: ``replay.mp4`` (and ``replay.gif``)
    in ``out``, the step where the waists part by more than 5 cm framed. Returns the files."""
    from biped_bench.render.film import Film, FilmRow, Track, write_gif_within, write_mp4

    spec = load_spec()
    start = bent_start(spec)
    x0, z0 = spec.waist_origin_m
    tracks = []
    for engine, traj in runs.items():
        # Rows are (x, z, four leg angles, two contacts) after each step; the film starts at the
        # bent start, 5 mm above the ground (no contact), and wants the canonical coordinates.
        q = np.column_stack([traj[:, 0] - x0, traj[:, 1] - z0, traj[:, 2:6]])
        tracks.append(Track(engine, np.vstack([start, q]), np.vstack([np.zeros(2), traj[:, 6:8]])))
    film = Film([FilmRow("open-loop replay: the same torques from the same bent start", tracks)], spec,
                step_s=dt_s, title="biped-bench check: one torque sequence in every engine")
    files = [out / "replay.mp4"]
    write_mp4(film.frames(), files[0], fps=1 / dt_s)
    if gif:
        files.append(out / "replay.gif")
        write_gif_within(film, files[1])
    return files


# --- another robot ----------------------------------------------------------------------------


def robot_start(robot: Robot, lift_m: float = 0.005) -> np.ndarray:
    """The robot's initial pose (robot.toml's init_q) lifted ``lift_m`` (m), each actuated joint
    bent 0.05 rad towards the middle of its range (off a limit: a knife edge, see bent_start)."""
    spec = robot.spec
    q = np.array(robot.init_q, float)
    q[1] += lift_m
    for j in spec.actuated_joints:
        i, js = spec.dof_joints.index(j), spec.joints[j]
        mid = 0.0 if not (np.isfinite(js.lower) and np.isfinite(js.upper)) else 0.5 * (js.lower + js.upper)
        q[i] += 0.05 * np.sign(mid - q[i]) if mid != q[i] else 0.05
    return q


def robot_torques(spec: RobotSpec, n_steps: int, seed: int = 0, control_dt_s: float = 0.02,
                  fraction: float = 0.1) -> np.ndarray:
    """Torques (N m), (n_steps, n actuated): ``fraction`` of each joint's effort times a sine at
    1.2 Hz (joint k a quarter turn of phase after joint k-1) plus seeded noise, clipped to 1."""
    t = np.arange(n_steps) * control_dt_s
    rng = np.random.default_rng(seed)
    n = len(spec.actuated_joints)
    a = 0.5 * np.sin(2 * np.pi * 1.2 * t[:, None] + 0.5 * np.pi * np.arange(n)[None, :])
    a = np.clip(a + 0.1 * rng.standard_normal(a.shape), -1.0, 1.0)
    effort = np.array([spec.joints[j].effort or 1.0 for j in spec.actuated_joints])
    return a * effort * fraction


def robot_replay(robot: Robot, engines: list[str], n_steps: int = 150, seed: int = 0,
                 physics: dict | None = None) -> dict[str, np.ndarray]:
    """:func:`replay` for another robot: per engine (n_steps, 2 + n_dof - 2 + n contacts): the root's
    x, z (m), the other coordinates (rad or m), the contacts, one row per control step."""
    from biped_bench.backends.base import PhysicsConfig

    spec = robot.spec
    out = {}
    for engine in engines:
        config = PhysicsConfig.from_dict(robot.physics_for(engine, physics))
        torques = robot_torques(spec, n_steps, seed, config.control_dt_s)
        backend = make_backend(engine, spec, config)
        try:
            backend.set_state(robot_start(robot), np.zeros(spec.n_dof))
            rows = []
            for tau in torques:
                backend.step(tau)
                q, _, contacts = backend.read()
                rows.append([*spec.root_position(q), *q[2:], *contacts])
            out[engine] = np.array(rows)
        finally:
            backend.close()
    return out


def robot_columns(spec: RobotSpec) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """replay.csv's and divergence.csv's columns for another robot (a ``robot`` column added)."""
    joints = spec.dof_joints[2:]
    replay_cols = ("t_s", "robot", "engine", "z_m", "x_m", *(f"q_{j}" for j in joints),
                   *(f"contact_{c}" for c in spec.contact_links))
    div_cols = ("t_s", "robot", "pair", "dz_m", "dx_m", *(f"d_{j}" for j in joints), "max_joint_rad")
    return replay_cols, div_cols


def robot_rows(robot: Robot, runs: dict[str, np.ndarray], dt_s: float) -> tuple[list[dict], list[dict]]:
    """replay.csv's and divergence.csv's rows for another robot (angles in rad, sliders in m)."""
    spec = robot.spec
    joints, n = spec.dof_joints[2:], spec.n_dof
    replay_rows_, div_rows = [], []
    for engine, traj in runs.items():
        for k, r in enumerate(traj):
            row = {"t_s": (k + 1) * dt_s, "robot": robot.name, "engine": engine, "x_m": r[0], "z_m": r[1]}
            row.update({f"q_{j}": r[2 + i] for i, j in enumerate(joints)})
            row.update({f"contact_{c}": int(r[n + i]) for i, c in enumerate(spec.contact_links)})
            replay_rows_.append(row)
    for a, b in itertools.combinations(runs, 2):
        diff = np.abs(runs[a] - runs[b])
        for k in range(diff.shape[0]):
            row = {"t_s": (k + 1) * dt_s, "robot": robot.name, "pair": f"{a}-{b}", "dz_m": diff[k, 1],
                   "dx_m": diff[k, 0], "max_joint_rad": diff[k, 2:n].max()}
            row.update({f"d_{j}": diff[k, 2 + i] for i, j in enumerate(joints)})
            div_rows.append(row)
    return replay_rows_, div_rows


def plot_robot_replay(robot: Robot, runs: dict[str, np.ndarray], out_png: Path, dt_s: float) -> Path:
    """replay.png for another robot: root height, the first actuated joint, and their divergence."""
    from biped_bench.analysis.style import apply_style, engine_color
    from biped_bench.store.io import save_figure

    apply_style()
    import matplotlib.figure

    spec, n = robot.spec, robot.spec.n_dof
    first = spec.dof_joints.index(spec.actuated_joints[0])
    fig = matplotlib.figure.Figure(figsize=(11, 7.5))
    axes = fig.subplots(2, 2)
    t = (np.arange(next(iter(runs.values())).shape[0]) + 1) * dt_s
    for engine, traj in runs.items():
        axes[0, 0].plot(t, traj[:, 1], color=engine_color(engine), label=engine, lw=1.6)
        axes[0, 1].plot(t, traj[:, first], color=engine_color(engine), label=engine, lw=1.4)
    axes[0, 0].set(title=f"{spec.root_link} height, same torques in every engine", xlabel="time (s)", ylabel="z (m)")
    axes[0, 1].set(title=spec.actuated_joints[0], xlabel="time (s)", ylabel="angle (rad)")
    for (a, b), ls, color in zip(itertools.combinations(runs, 2), itertools.cycle(PAIR_STYLES),
                                 itertools.cycle(PAIR_COLORS)):
        diff = np.abs(runs[a] - runs[b])
        axes[1, 0].semilogy(t, np.maximum(diff[:, 1], 1e-12), ls=ls, color=color, label=f"{a} vs {b}")
        axes[1, 1].semilogy(t, np.maximum(diff[:, 2:n].max(axis=1), 1e-12), ls=ls, color=color, label=f"{a} vs {b}")
    axes[1, 0].set(title="Root height divergence", xlabel="time (s)", ylabel="|dz| (m)")
    axes[1, 1].set(title="Largest joint divergence", xlabel="time (s)", ylabel="max |dq| (rad or m)")
    for ax in axes.flat if len(runs) > 1 else axes[0]:
        ax.legend(fontsize=8)
    fig.suptitle(f"biped-bench check --robot {robot.name}: cross-engine replay", fontsize=13)
    fig.tight_layout()
    return save_figure(fig, out_png)


def _run_robot(robot: Robot, engines: list[str], out: Path, steps: int, seed: int,
               physics: dict | None) -> tuple[list[dict], list[Path], list[dict], float]:
    """check's files for another robot: (model rows, files, divergence rows, control step in s)."""
    from biped_bench.backends.base import PhysicsConfig
    from biped_bench.store.io import write_csv

    rows = [{**r.as_dict(), "robot": robot.name} for engine in engines for r in
            compare_model(engine, robot.spec, PhysicsConfig.from_dict(robot.physics_for(engine, physics)))]
    files = [write_csv(out / "model.csv", rows, ("robot", *MODEL_COLUMNS))]
    runs = robot_replay(robot, engines, steps, seed, physics)
    dt_s = PhysicsConfig.from_dict(robot.physics_for(engines[0], physics)).control_dt_s
    replay_cols, div_cols = robot_columns(robot.spec)
    rep, div = robot_rows(robot, runs, dt_s)
    files.append(write_csv(out / "replay.csv", rep, replay_cols))
    files.append(write_csv(out / "divergence.csv", div, div_cols))
    files.append(plot_robot_replay(robot, runs, out / "replay.png", dt_s))
    return rows, files, div, dt_s


def resolve_robot(robot: "str | Robot") -> Robot:
    """The robot by name or folder; :class:`InputError` (an input error, exit 2) if unknown or broken."""
    from biped_bench.experiments.result import InputError

    try:
        return load_robot(robot)
    except RobotError as exc:
        raise InputError(str(exc)) from exc


# --- the experiment ---------------------------------------------------------------------------


def run(engines: list[str], out: Path, steps: int = 150, seed: int = 0, video: bool = True,
        overwrite: bool = False, command: str = "biped-bench check", ready: Callable[[], None] = lambda: None,
        status: Callable[[str], AbstractContextManager] = lambda what: nullcontext(),
        robot: "str | Robot" = "walker") -> Result:
    """``biped-bench check`` in ``out``: model.csv, replay.csv, divergence.csv, replay.png (and with
    ``video`` replay.mp4 and replay.gif), then the manifest. ``ready`` is called once ``out`` is
    prepared (:class:`InputError` if it cannot be), ``status(what)`` wraps the filming.

    Result: rows are model.csv's; summary has ``bad`` (the loaded values that differ from the URDF),
    ``divergence`` (divergence.csv's rows) and ``steps`` (and, for another robot, ``robot``,
    ``control_dt_s`` and ``notes``). ``robot``: a name or folder (:class:`InputError` if unknown).
    """
    from biped_bench.store.io import finish_out_dir, write_csv

    the_robot = resolve_robot(robot)
    prepare(out, overwrite)
    ready()
    if not the_robot.is_walker:
        rows, files, div, dt_s = _run_robot(the_robot, engines, out, steps, seed, None)
        notes = ["no film for this robot (the film draws the walker)"] if video else []
        finish_out_dir(out, command, files, {"robot": the_robot.record(), "notes": notes})
        return Result(rows, files, {"bad": [r for r in rows if not r["ok"]], "divergence": div, "steps": steps,
                                    "robot": the_robot.name, "control_dt_s": dt_s, "notes": notes})
    rows = [r.as_dict() for engine in engines for r in compare_model(engine)]
    files = [write_csv(out / "model.csv", rows, MODEL_COLUMNS)]
    runs = replay(engines, steps, seed)
    files.append(write_csv(out / "replay.csv", replay_rows(runs), REPLAY_COLUMNS))
    div = divergence_rows(runs)
    files.append(write_csv(out / "divergence.csv", div, DIVERGENCE_COLUMNS))
    files.append(plot_replay(runs, out / "replay.png"))
    if video:
        with status("filming the replay (replay.mp4, replay.gif)"):
            files += replay_film(runs, out)
    finish_out_dir(out, command, files)
    return Result(rows, files, {"bad": [r for r in rows if not r["ok"]], "divergence": div, "steps": steps})


def model_table(rows: list[dict]) -> Table:
    """The loaded model against the URDF: one line per engine and quantity, then each difference."""
    table = Table(title="Loaded model vs URDF (model.csv has every value)")
    for col in ("engine", "quantity", "items", "max rel. diff", "status"):
        table.add_column(col)
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if r["quantity"] != "contact_geometry":
            groups.setdefault((r["engine"], r["quantity"]), []).append(r)
    for (engine, quantity), grp in groups.items():
        n_ok = sum(r["ok"] for r in grp)
        status = "[green]match[/]" if n_ok == len(grp) else f"[bold red]{len(grp) - n_ok} DIFFER[/]"
        table.add_row(engine, quantity, str(len(grp)), f"{max(r['rel_diff'] for r in grp):.1e}", status)
    for r in rows:
        if not r["ok"]:
            table.add_row(r["engine"], r["quantity"], r["item"], f"URDF {r['urdf']}", f"[red]loaded {r['loaded']}[/]")
    return table


def divergence_table(div: list[dict], steps: int, control_dt_s: float = 0.02) -> Table:
    """Per pair of engines, the largest waist-height and joint-angle divergence: first 0.5 s and all."""
    table = Table(title=f"Cross-engine replay: {steps} steps ({steps * control_dt_s:g} s), same torques, same start")
    for col in ("pair", "max |dz| first 0.5 s (m)", "max |dz| (m)", "max |dq| first 0.5 s (rad)", "max |dq| (rad)"):
        table.add_column(col)
    for pair in dict.fromkeys(r["pair"] for r in div):
        prs = [r for r in div if r["pair"] == pair]
        early = [r for r in prs if r["t_s"] <= 0.5 + 1e-9]
        table.add_row(pair, f"{max(r['dz_m'] for r in early):.2e}", f"{max(r['dz_m'] for r in prs):.2e}",
                      f"{max(r['max_joint_rad'] for r in early):.2e}", f"{max(r['max_joint_rad'] for r in prs):.2e}")
    return table
