"""``biped-bench check``: what each engine loaded, and how far the engines drift apart.

Two parts:
1. Model: every engine's loaded masses, COMs, inertias, joint limits, DOF count and contact
   geometry beside the URDF's values, differences flagged.
2. Replay: from the same slightly bent start, the same open-loop torque sequence in every
   engine; the divergence of waist height and of each joint angle between every pair of
   engines over time.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.table import Table

from biped_bench.backends import make_backend
from biped_bench.env.gym_env import LEG_LABELS
from biped_bench.experiments.result import Result, prepare
from biped_bench.experiments.engines.torques import open_loop_torques
from biped_bench.model.spec import WalkerSpec, load_spec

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


def compare_model(engine: str, spec: WalkerSpec | None = None) -> list[ModelRow]:
    """One row per (quantity, link or joint): the URDF's value beside what ``engine`` loaded."""
    spec = spec or load_spec()
    backend = make_backend(engine, spec)
    try:
        loaded = backend.loaded_model()
    finally:
        backend.close()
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


# --- the experiment ---------------------------------------------------------------------------


def run(engines: list[str], out: Path, steps: int = 150, seed: int = 0, video: bool = True,
        overwrite: bool = False, command: str = "biped-bench check", ready: Callable[[], None] = lambda: None,
        status: Callable[[str], AbstractContextManager] = lambda what: nullcontext()) -> Result:
    """``biped-bench check`` in ``out``: model.csv, replay.csv, divergence.csv, replay.png (and with
    ``video`` replay.mp4 and replay.gif), then the manifest. ``ready`` is called once ``out`` is
    prepared (:class:`InputError` if it cannot be), ``status(what)`` wraps the filming.

    Result: rows are model.csv's; summary has ``bad`` (the loaded values that differ from the URDF),
    ``divergence`` (divergence.csv's rows) and ``steps``.
    """
    from biped_bench.store.io import finish_out_dir, write_csv

    prepare(out, overwrite)
    ready()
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


def divergence_table(div: list[dict], steps: int) -> Table:
    """Per pair of engines, the largest waist-height and joint-angle divergence: first 0.5 s and all."""
    table = Table(title=f"Cross-engine replay: {steps} steps ({steps * 0.02:g} s), same torques, same start")
    for col in ("pair", "max |dz| first 0.5 s (m)", "max |dz| (m)", "max |dq| first 0.5 s (rad)", "max |dq| (rad)"):
        table.add_column(col)
    for pair in dict.fromkeys(r["pair"] for r in div):
        prs = [r for r in div if r["pair"] == pair]
        early = [r for r in prs if r["t_s"] <= 0.5 + 1e-9]
        table.add_row(pair, f"{max(r['dz_m'] for r in early):.2e}", f"{max(r['dz_m'] for r in prs):.2e}",
                      f"{max(r['max_joint_rad'] for r in early):.2e}", f"{max(r['max_joint_rad'] for r in prs):.2e}")
    return table
