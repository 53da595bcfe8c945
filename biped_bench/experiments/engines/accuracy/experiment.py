"""The whole accuracy grid: the reference, every test at every (engine, solver, dt), the speed
rounds; then ``biped-bench accuracy``'s files and table (:func:`run`, :func:`table`)."""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from rich.table import Table

from biped_bench.backends.base import PhysicsConfig
from biped_bench.experiments.engines.accuracy.figures import plot_contacts, plot_energy, plot_friction, plot_tradeoff
from biped_bench.experiments.engines.accuracy.grid import (ACCURACY_COLUMNS, FULL_DTS, MOTION_Q0, QUICK_DTS, make,
                                                           parse_dts, solver_grid, substeps_for)
from biped_bench.experiments.engines.accuracy.markdown import fmt, summary_markdown
from biped_bench.experiments.engines.accuracy.measures import (EnergyMeter, measure_drop, measure_energy,
                                                               measure_limit, measure_motion, measure_slide,
                                                               measure_slope)
from biped_bench.experiments.engines.accuracy.reference import limit_margin, motion_torques, reference_motion
from biped_bench.experiments.engines.accuracy.speed import measure_speed
from biped_bench.experiments.engines.accuracy.variants import Variants
from biped_bench.experiments.engines.accuracy.robots import ROBOT_DTS, ROBOT_QUICK_DTS
from biped_bench.experiments.result import InputError, Result, prepare
from biped_bench.model.robots import Robot, RobotError, load_robot

Progress = Callable[[str, int, int], None]  # (what, settings done, settings in all)


def reference_of(engines: Sequence[str], variants: Variants, torques: np.ndarray) -> tuple[np.ndarray, dict]:
    """The reference's positions (n, 6) from MuJoCo's M and h, and its own checks: how far it
    moves at rtol 1e-8, and from the other engines' M and h (those of ``engines``)."""
    dyn = make("mujoco", variants.airborne, PhysicsConfig())
    ref_q, _ = reference_motion(dyn, MOTION_Q0, np.zeros(6), torques)
    loose_q, _ = reference_motion(dyn, MOTION_Q0, np.zeros(6), torques, rtol=1e-8, atol=1e-10)
    dyn.close()
    others = {}
    for other in ("pybullet", "dart"):
        if other in engines:  # the same reference from another engine's M and h
            d = make(other, variants.airborne, PhysicsConfig())
            others[other] = float(np.abs(reference_motion(d, MOTION_Q0, np.zeros(6), torques)[0] - ref_q).max())
            d.close()
    return ref_q, {"reference_engine": "mujoco", "reference_rtol": 1e-10,
                   "reference_from_other_engines_max_diff_rad": others,
                   "reference_change_rtol_1e-8_rad": float(np.abs(loose_q - ref_q)[:, 2:].max()),
                   "motion_leg_range_rad": [float(v) for v in np.ptp(ref_q[:, 2:], axis=0)],
                   "motion_limit_margin_rad": limit_margin(variants.airborne, ref_q)}


def setting_rows(engine: str, solver: str, dt_s: float, variants: Variants, meter: EnergyMeter,
                 ref_q: np.ndarray, torques: np.ndarray) -> list[dict]:
    """The seven tests' rows of one (engine, solver, dt), in TESTS' order."""
    base = {"engine": engine, "solver": solver, "dt_s": dt_s, "substeps": substeps_for(dt_s)}
    return [{**base, **row} for row in (
        measure_motion(engine, solver, dt_s, variants, ref_q, torques),
        measure_energy(engine, solver, dt_s, variants, meter, gravity=False),
        measure_energy(engine, solver, dt_s, variants, meter, gravity=True),
        measure_drop(engine, solver, dt_s, variants),
        measure_limit(engine, solver, dt_s, variants),
        measure_slide(engine, solver, dt_s, variants),
        measure_slope(engine, solver, dt_s, variants))]


def run_accuracy(engines: Sequence[str], dts: Sequence[float], solvers: dict[str, list[str]],
                 speed_steps: int = 100, speed_rounds: int = 5,
                 progress: Progress | None = None) -> tuple[list[dict], dict]:
    """Every test at every (engine, solver, dt); rows of ACCURACY_COLUMNS, and the reference's
    own checks (its spread across engines and tolerances)."""
    from biped_bench.backends import backend_class

    say = progress or (lambda what, done, total: None)
    settings = [(e, s, dt) for e in engines for s in solvers.get(e, []) for dt in dts]
    total = len(settings) + 2
    with tempfile.TemporaryDirectory(prefix="biped-accuracy-") as tmp:
        variants = Variants.build(Path(tmp))
        torques = motion_torques()
        say("reference (DOP853, rtol 1e-10)", 0, total)
        ref_q, reference_info = reference_of(engines, variants, torques)
        meter = EnergyMeter(variants.free)
        rows = []
        for done, (engine, solver, dt_s) in enumerate(settings, start=1):
            say(f"{engine} {solver} dt {dt_s * 1000:g} ms", done, total)
            rows += setting_rows(engine, solver, dt_s, variants, meter, ref_q, torques)
        meter.close()
    say("speed (raw loop, one core, alternating rounds)", len(settings) + 1, total)
    defaults = {e: backend_class(e).DEFAULT_SOLVER for e in engines}
    speeds = measure_speed(settings, defaults, speed_steps, speed_rounds)
    for (engine, solver, dt_s), r in speeds.items():
        rows.append({"engine": engine, "solver": solver, "dt_s": dt_s, "substeps": substeps_for(dt_s), **r})
    say("done", total, total)
    return rows, reference_info


def run(engines: list[str], out: Path, dt: str | None = None, solvers: str = "all", quick: bool = False,
        speed_steps: int | None = None, speed_rounds: int | None = None, overwrite: bool = False,
        command: str = "biped-bench accuracy", progress: Progress | None = None,
        robot: "str | Robot" = "walker") -> Result:
    """``biped-bench accuracy`` in ``out``: accuracy.csv, the four figures, accuracy.md, the manifest.

    ``dt`` (comma-separated seconds; default FULL_DTS, QUICK_DTS with ``quick``), ``solvers`` and
    ``out`` are checked first (:class:`InputError`). The speed rounds run pinned to one core.
    Result: rows are accuracy.csv's; summary has ``cpu_core``, ``dt_s`` and ``reference``. ``robot``
    other than the walker: its contact-free tests only (:mod:`.robots`), summary ``skipped`` too.
    """
    from biped_bench.process import placement
    from biped_bench.store.io import atomic_write_text, finish_out_dir, write_csv

    try:
        the_robot = load_robot(robot)
        default = (QUICK_DTS if quick else FULL_DTS) if the_robot.is_walker else (ROBOT_QUICK_DTS if quick else ROBOT_DTS)
        dts = parse_dts(dt) if dt is not None else list(default)
        grid = solver_grid(engines, solvers)
    except (RobotError, ValueError) as exc:
        raise InputError(str(exc)) from exc
    if not the_robot.is_walker:
        return _run_robot(the_robot, engines, out, dts, grid, quick, speed_steps, speed_rounds, overwrite, command,
                          progress)
    prepare(out, overwrite)
    steps, rounds = speed_steps or (50 if quick else 100), speed_rounds or (2 if quick else 5)
    with placement.one_cpu() as core:  # the speed rounds on one core, given back after
        rows, reference = run_accuracy(engines, dts, grid, steps, rounds, progress)
    files = [write_csv(out / "accuracy.csv", rows, ACCURACY_COLUMNS),
             plot_tradeoff(rows, out / "tradeoff.png"), plot_energy(rows, out / "energy.png"),
             plot_contacts(rows, out / "contacts.png"), plot_friction(rows, out / "friction.png"),
             atomic_write_text(out / "accuracy.md", summary_markdown(rows, reference, command))]
    finish_out_dir(out, command, files, {"cpu_core": core, "backends": engines, "dt_s": dts, "solvers": grid,
                                         "speed_steps": steps, "speed_rounds": rounds, **reference})
    return Result(rows, files, {"cpu_core": core, "dt_s": dts, "reference": reference})


def _run_robot(robot: Robot, engines: list[str], out: Path, dts: list[float], grid: dict[str, list[str]],
               quick: bool, speed_steps: int | None, speed_rounds: int | None, overwrite: bool, command: str,
               progress: Progress | None) -> Result:
    """:func:`run` for another robot: accuracy.csv (with a ``robot`` column), tradeoff.png and
    accuracy.md of its contact-free tests; the skipped tests and why in the summary and the manifest."""
    from biped_bench.experiments.engines.accuracy.robots import robot_markdown, run_robot_accuracy
    from biped_bench.process import placement
    from biped_bench.store.io import atomic_write_text, finish_out_dir, write_csv

    try:  # a dt must divide the robot's control step
        for d in dts:
            substeps_for(d, PhysicsConfig.from_dict(robot.physics_for("mujoco")).control_dt_s)
    except ValueError as exc:
        raise InputError(f"{robot.name}: {exc}") from exc
    prepare(out, overwrite)
    steps, rounds = speed_steps or (50 if quick else 100), speed_rounds or (2 if quick else 5)
    with placement.one_cpu() as core:
        rows, summary = run_robot_accuracy(robot, engines, dts, grid, steps, rounds, progress)
    files = [write_csv(out / "accuracy.csv", rows, ("robot", *ACCURACY_COLUMNS)),
             plot_tradeoff(rows, out / "tradeoff.png"),
             atomic_write_text(out / "accuracy.md", robot_markdown(robot, rows, summary, command))]
    finish_out_dir(out, command, files, {"cpu_core": core, "robot": robot.record(), "backends": engines, "dt_s": dts,
                                         "solvers": grid, "speed_steps": steps, "speed_rounds": rounds, **summary})
    return Result(rows, files, {"cpu_core": core, "dt_s": dts, "reference": summary, "robot": robot.name,
                                "skipped": summary["skipped"], "notes": summary["notes"]})


def table(result: Result) -> Table:
    """The headline numbers per engine, solver and dt (accuracy.csv has every test)."""
    rows, dts = result.rows, result.summary["dt_s"]
    table = Table(title=f"Accuracy and speed (core {result.summary['cpu_core']}); accuracy.csv has every test")
    for col in ("engine", "solver", "dt (ms)", "motion RMS (rad)", "energy drift g off", "penetration (mm)",
                "stop dist. error", "steps/s"):
        table.add_column(col, justify="left" if col in ("engine", "solver") else "right")
    index = {(r["engine"], r["solver"], r["dt_s"], r["test"]): r for r in rows}
    for e, s in dict.fromkeys((r["engine"], r["solver"]) for r in rows):
        for d in dts:
            table.add_row(e, s, f"{d * 1000:g}", fmt(index.get((e, s, d, "motion")), "rms_error_rad", ".2e"),
                          fmt(index.get((e, s, d, "energy_gravity_off")), "energy_drift_rel", ".2e"),
                          fmt(index.get((e, s, d, "contact_drop")), "penetration_m", ".3g", 1000),
                          fmt(index.get((e, s, d, "friction_slide")), "stop_distance_error_rel", "+.2%"),
                          fmt(index.get((e, s, d, "speed")), "steps_per_s", ",.0f"))
    return table
