"""``biped-bench engines``: the engines registered in the ``biped_bench.backends`` entry-point
group, each with who registers it, its version and whether it loads."""

from __future__ import annotations

import warnings

from rich.markup import escape
from rich.table import Table

from biped_bench.experiments.result import Result


def engine_row(name: str, entry) -> dict:
    """One engine's row: its role (reference, optional, plugin), its provider, its version (None:
    not installed) and its status (rich markup: ok with its class, how to install it, or why it
    fails to load); ``loads`` whether its backend class imports."""
    from biped_bench.backends import BACKEND_NAMES, backend_class, engine_version

    role = "reference" if name in BACKEND_NAMES else ("optional" if entry.builtin else "plugin")
    version = engine_version(name)
    try:
        cls = backend_class(name)
        status, loads = f"[green]ok[/] ({escape(cls.__module__)}.{escape(cls.__qualname__)})", True
    except (ImportError, TypeError) as exc:
        # Not installed: how to install it. Installed but broken: why (the import's own error).
        status = (f"[yellow]not installed[/]: {escape(entry.install_hint)}" if version is None and
                  isinstance(exc, ImportError) else f"[bold red]fails to load[/]: {escape(str(exc.__cause__ or exc))}")
        loads = False
    return {"engine": name, "role": role, "provider": entry.provider, "version": version, "status": status,
            "loads": loads}


def run() -> Result:
    """Every registered engine's row (:func:`engine_row`). Summary: ``warnings`` (what the registry
    warned about, e.g. a plugin's engine left out for a name already taken) and
    ``broken_reference`` (reference engines that do not load)."""
    from biped_bench.backends import registry

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        entries = registry()
    rows = [engine_row(name, entry) for name, entry in entries.items()]
    broken = [r["engine"] for r in rows if r["role"] == "reference" and not r["loads"]]
    return Result(rows, [], {"warnings": [str(w.message) for w in caught], "broken_reference": broken})


def table(result: Result) -> Table:
    table = Table(title="Engines (entry-point group biped_bench.backends)")
    for col in ("engine", "role", "registered by", "version", "status"):
        table.add_column(col)
    for r in result.rows:
        table.add_row(r["engine"], r["role"], escape(r["provider"]), r["version"] or "-", r["status"])
    return table


# --- robots -----------------------------------------------------------------------------------

ROBOT_COLUMNS = ("robot", "provider", "dof", "actuated_joints", "contact_links", "mass_kg", "control_hz",
                 "reference_env", "description")


def robot_row(robot) -> dict:
    """One robot's row: its name, who provides it (biped-bench, a package, or folder), its DOF,
    actuated joints and contact links, its mass (kg, the root link and below), its control rate
    (Hz, from its default physics) and the gymnasium env it copies (None: none)."""
    from biped_bench.backends.base import PhysicsConfig

    spec = robot.spec
    control_dt_s = PhysicsConfig.from_dict(robot.physics_for("mujoco")).control_dt_s
    return {"robot": robot.name, "provider": robot.provider, "dof": spec.n_dof,
            "actuated_joints": list(spec.actuated_joints), "contact_links": list(spec.contact_links),
            "mass_kg": round(spec.robot_mass_kg, 6), "control_hz": round(1.0 / control_dt_s, 6),
            "reference_env": robot.reference_env, "description": robot.description,
            "urdf": str(robot.urdf_path)}


def robots(path: str | None = None) -> Result:
    """Every registered robot's row (:func:`robot_row`), or with ``path`` that folder's robot
    alone. Summary: ``warnings`` (the registry's, e.g. a plugin left out) and ``broken``
    (``name: message`` of each robot that fails to load; RobotError's message names the file
    and the field)."""
    from biped_bench.model.robots import RobotError, load_robot, load_robot_folder, registry

    rows, broken = [], []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        names = [None] if path is not None else list(registry())
    for name in names:
        try:
            robot = load_robot_folder(path) if path is not None else load_robot(name)
            rows.append(robot_row(robot))
        except (RobotError, ValueError) as exc:
            broken.append(str(exc) if path is not None else f"{name}: {exc}")
    return Result(rows, [], {"warnings": [str(w.message) for w in caught], "broken": broken})


def robots_table(result: Result) -> Table:
    table = Table(title="Robots (biped-bench's, the biped_bench.robots entry points', or a folder)")
    for col in ("robot", "from", "DOF", "actuated joints", "contact links", "mass (kg)", "control (Hz)",
                "gymnasium env"):
        table.add_column(col, overflow="fold")
    for r in result.rows:
        table.add_row(r["robot"], escape(r["provider"]), str(r["dof"]), ", ".join(r["actuated_joints"]),
                      ", ".join(r["contact_links"]), f"{r['mass_kg']:.4g}", f"{r['control_hz']:g}",
                      r["reference_env"] or "-")
    return table
