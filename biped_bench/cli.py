"""The ``biped-bench`` command line. Each command is one experiment; see ``--help``.

Commands import their engines and libraries only when they run, so ``--help`` is quick.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(
    name="biped-bench",
    help="How much do your results depend on the physics engine? One planar biped walker, "
         "three engines (PyBullet, MuJoCo, DART), one gymnasium env, one command per experiment. "
         "Every command writes CSV and PNG files into a results folder.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
console = Console()
err = Console(stderr=True)


@app.callback()
def _root() -> None:
    """biped-bench: one walker, three engines, one env."""


def fail(message: str, code: int = 2) -> None:
    """Print a clear error and exit: no traceback for input mistakes."""
    err.print(f"[bold red]error:[/] {message}")
    raise typer.Exit(code)


def _backends(text: str) -> list[str]:
    from biped_bench.backends import UnknownBackendError, parse_backends

    try:
        return parse_backends(text)
    except UnknownBackendError as exc:
        fail(str(exc))
        raise  # unreachable


@app.command()
def check(
    backends: str = typer.Option("all", help="Engines to check, comma-separated, or 'all'."),
    out: Path = typer.Option(Path("results/check"), help="Folder for model.csv, replay.csv, divergence.csv and replay.png."),
    steps: int = typer.Option(150, min=1, help="Control steps (50 Hz) of the cross-engine replay."),
    seed: int = typer.Option(0, help="Seed of the open-loop torque sequence."),
    overwrite: bool = typer.Option(False, help="Replace a finished check in --out."),
) -> None:
    """Show what each engine loaded beside the URDF, and replay one torque sequence in all engines.

    Part 1 compares masses, COMs, inertias, joint limits, DOF and contact geometry, flagging any
    difference. Part 2 runs the same open-loop torques from the same slightly bent start in every
    engine and writes how far waist height and joint angles drift apart between each pair.
    Exits with status 1 if any loaded value differs from the URDF.
    """
    from biped_bench.experiments import check as chk
    from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, write_csv

    engines = _backends(backends)
    try:
        prepare_out_dir(out, overwrite)
    except ResultExistsError as exc:
        fail(str(exc))
    rows = []
    for engine in engines:
        rows += [r.as_dict() for r in chk.compare_model(engine)]
    table = Table(title="Loaded model vs URDF (model.csv has every value)")
    for col in ("engine", "quantity", "items", "max rel. diff", "status"):
        table.add_column(col)
    bad = [r for r in rows if not r["ok"]]
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if r["quantity"] != "contact_geometry":
            groups.setdefault((r["engine"], r["quantity"]), []).append(r)
    for (engine, quantity), grp in groups.items():
        n_ok = sum(r["ok"] for r in grp)
        status = "[green]match[/]" if n_ok == len(grp) else f"[bold red]{len(grp) - n_ok} DIFFER[/]"
        table.add_row(engine, quantity, str(len(grp)), f"{max(r['rel_diff'] for r in grp):.1e}", status)
    for r in bad:
        table.add_row(r["engine"], r["quantity"], r["item"], f"URDF {r['urdf']}", f"[red]loaded {r['loaded']}[/]")
    console.print(table)
    files = [write_csv(out / "model.csv", rows, chk.MODEL_COLUMNS)]
    runs = chk.replay(engines, steps, seed)
    files.append(write_csv(out / "replay.csv", chk.replay_rows(runs), chk.REPLAY_COLUMNS))
    div = chk.divergence_rows(runs)
    files.append(write_csv(out / "divergence.csv", div, chk.DIVERGENCE_COLUMNS))
    if len(engines) > 0:
        files.append(chk.plot_replay(runs, out / "replay.png"))
    summary = Table(title=f"Cross-engine replay: {steps} steps ({steps * 0.02:g} s), same torques, same start")
    for col in ("pair", "max |dz| first 0.5 s (m)", "max |dz| (m)", "max |dq| first 0.5 s (rad)", "max |dq| (rad)"):
        summary.add_column(col)
    for pair in dict.fromkeys(r["pair"] for r in div):
        prs = [r for r in div if r["pair"] == pair]
        early = [r for r in prs if r["t_s"] <= 0.5 + 1e-9]
        summary.add_row(pair, f"{max(r['dz_m'] for r in early):.2e}", f"{max(r['dz_m'] for r in prs):.2e}",
                        f"{max(r['max_joint_rad'] for r in early):.2e}", f"{max(r['max_joint_rad'] for r in prs):.2e}")
    console.print(summary)
    finish_out_dir(out, "biped-bench " + " ".join(sys.argv[1:]), files)
    console.print(f"wrote {', '.join(str(f) for f in files)}")
    if bad:
        err.print(f"[bold red]{len(bad)} loaded values differ from the URDF[/]")
        raise typer.Exit(1)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
