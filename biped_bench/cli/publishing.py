"""Commands of the publishing group: what leaves the machine: video, export, pack, report."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from biped_bench.store.paths import check_out_dir, command_line, default_out
from biped_bench.cli.app import app, console, err, fail, engine_list, say_version_drift, TRUST_HELP, progress_bar as make_progress

PANEL = 'Publishing'


@app.command(rich_help_panel=PANEL)
def video(
    paths: list[Path] = typer.Argument(..., help="Finished run folders (one row each), or a folder holding them (at most 6 runs)."),
    backends: str = typer.Option("all", help="Engines to run each policy in (the columns), comma-separated, or 'all'."),
    seed: int = typer.Option(0, min=0, max=2**31 - 1, help="Reset seed of the first episode, 0 to 2**31-1; episode i uses seed + i, as 'biped-bench eval --seed' numbers them."),
    episodes: int = typer.Option(1, min=1, max=20, help="Episodes to film, one MP4 (and GIF) each."),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Film at most this many control steps of each episode (the walker's 50 Hz: default all of it, up to 1600; Hopper's and Walker2d's 125 Hz: up to 1000)."),
    gif: bool = typer.Option(True, "--gif/--no-gif", help="Also write an animated GIF (coarser: for a page or a README)."),
    gif_max_mb: float = typer.Option(5.0, min=0.1, help="Largest GIF (MB): fewer frames and smaller panels until it fits."),
    panel_width: int = typer.Option(360, min=160, max=1920, help="Width of one engine's panel in the MP4 (pixels; 16:9)."),
    out: Path = typer.Option(default_out("video"), help="Folder for video-seedS.mp4, video-seedS.gif, events.csv and manifest.json."),
    overwrite: bool = typer.Option(False, help="Replace a finished video in --out."),
    progress_bar: bool = typer.Option(True, "--progress/--no-progress", help="Show a live progress bar."),
    trust: bool = typer.Option(False, "--trust", help=TRUST_HELP),
) -> None:
    """Film each run's policy in every engine, side by side and in step, from the same start.

    One panel per engine (columns) and one row per run: pass one run trained on each engine
    and the film is the transfer matrix (rows = trained on, columns = evaluated on). The frame
    where a row's engines' waists first part by more than 5 cm is framed, each fall and goal is
    marked in its panel and on the timeline, and events.csv lists them (step, time, distance,
    return). Frames come from biped-bench's own renderer, drawn from each engine's state: the
    same state gives the same pixels in every engine, so what differs is the physics.
    MP4 (H.264, real time at the control rate: 50 frames/s for the walker, 125 for Hopper and
    Walker2d) through PyAV; the GIF at 12.5 frames/s. Runs of another robot (train --robot) are
    filmed the same way, without a goal; the runs of one film are all of one robot.
    """
    from biped_bench.experiments.publishing import video as vid
    from biped_bench.render.frame import View
    from biped_bench.store.io import ResultExistsError

    engines = engine_list(backends)
    say_version_drift(paths)
    progress, on_step = _film_progress(progress_bar and err.is_terminal)
    try:
        with progress:
            result = vid.run(paths, engines, seed, episodes, out, overwrite, command_line(), max_steps, trust, gif,
                             View(panel_width, int(round(panel_width * 9 / 16))), int(gif_max_mb * 1e6),
                             on_step=on_step, note=_replay_note)
    except (ValueError, ResultExistsError) as exc:  # no runs, unfinished, too many, untrusted, --out taken
        fail(str(exc))
    console.print(vid.events_table(result))
    for line in vid.film_lines(result):
        console.print(line)


def _replay_note(text: str) -> None:
    """A run trained on another walker than this checkout's, on stderr (as transfer and gait say it)."""
    from rich.markup import escape

    err.print(escape(text), highlight=False)


def _note(text: str) -> None:
    """A note for the user (a part-copy of a killed pack removed) on stderr."""
    from rich.markup import escape

    err.print(f"[yellow]note:[/] {escape(text)}", highlight=False)


def _film_progress(enabled: bool):
    """(a rich progress bar on stderr, its ``on_step(phase, done, total)``): one bar for the
    episodes simulated, one per film drawn and encoded."""
    label = {"simulate": "simulating episodes", "film": "drawing and encoding frames"}
    task: dict[str, int] = {}
    progress = make_progress(enabled)

    def on_step(phase: str, done: int, total: int) -> None:
        if phase not in task or done == 1:  # one bar for the episodes, one per film
            task[phase] = progress.add_task(label[phase], total=total)
        progress.update(task[phase], completed=done)

    return progress, on_step


@app.command("pack", rich_help_panel=PANEL)
def pack_command(
    src: Path = typer.Argument(..., help="A results folder: a bench's, a sweep's, a run's, or any folder of results."),
    out: Path = typer.Option(..., "--out", help="The new folder for the copy (it must not exist: pack never writes over one)."),
    policies: str = typer.Option("all", help="Whose policies to keep: 'all', 'none', or seeds ('0', '0-2', '0,3'). "
                                 "The other runs keep their config, curves and evaluations, not their weights."),
    trajectories: bool = typer.Option(False, "--trajectories/--no-trajectories",
                                      help="Keep the evaluations' trajectory.csv (megabytes each; eval remakes them)."),
    train_rows: bool = typer.Option(True, "--train-rows/--no-train-rows",
                                    help="Keep the training episodes' rows of each run's progress.csv (about nine "
                                    "tenths of its bytes; curves, time-to-walk and report read only the evaluation rows)."),
) -> None:
    """Copy a results folder as data only, to commit or share: CSV, JSON, PNG, Markdown, HTML,
    policy weights and films; no checkpoints, model.zip, logs or locks, and no unfinished runs
    (they could not be resumed without their checkpoints; a seeded run repeats when started
    again).

    Each kept run gets the evaluations 'transfer' cached for it (under out/eval/) in its own
    eval/ folder, so the transfer matrix of the copy is rebuilt without its policies. The copy
    is written beside --out and renamed into place when whole; pack.json lists what was left
    out. To go on with a packed bench: copy it under out/ and run the same bench command there.
    """
    from rich.markup import escape

    from biped_bench.experiments.publishing import pack
    from biped_bench.store.io import ResultExistsError

    try:
        check_out_dir(out)
        result = pack.run(src, out, policies=policies, trajectories=trajectories, command=command_line(),
                          train_rows=train_rows, note=_note)
    except ResultExistsError as exc:
        fail(str(exc), code=1)
    except ValueError as exc:  # a bad folder, --policies, or a broken manifest.json (named)
        fail(str(exc))
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: pack removed its part-copy
        err.print(f"[yellow]interrupted[/]: pack stopped; its part-copy is removed and {escape(str(out))} was not made",
                  highlight=False)
        raise typer.Exit(130)
    for line in pack.summary_lines(result, policies):
        console.print(line)


@app.command("report", rich_help_panel=PANEL)
def report_command(
    folder: Path = typer.Argument(..., metavar="FOLDER", help="A results folder: searched recursively for finished results and run folders."),
    out: Path = typer.Option(default_out("report"), help="Folder for report.md and report.html; the figures are linked relative to it. Pass FOLDER itself to keep the report beside the results (as bench does)."),
    embed: bool = typer.Option(False, "--embed/--link", help="--link (default): report.html links the figures by relative paths, so keep it where it was written. --embed: the figures inside report.html (base64), one self-contained file to send on its own."),
) -> None:
    """One Markdown page and one HTML page for a results folder.

    Gathers every finished result under FOLDER (check, curves, speed, transfer, gait: each
    recognised by its manifest.json) with its figures, main tables and the command that made
    it, and a table of the runs' configurations and versions. Absent sections are listed as
    not in this folder. Only regular files inside FOLDER are read: a manifest entry that is
    absolute, has a '..' or is a symlink is refused, with a warning. The report is a derived
    view: an earlier report.md and report.html are overwritten.
    """
    from biped_bench.experiments.publishing import report

    try:
        check_out_dir(out)
        result = report.run(folder, out, embed=embed)
    except ValueError as exc:
        fail(str(exc))
    if result.summary["drift"]:
        err.print(f"[yellow]note:[/] {result.summary['drift']}", highlight=False)
    found = ", ".join(f"{row['section']} {row['results']}" for row in result.rows if row["results"])
    console.print(f"found: {found}")
    console.print(f"wrote {result.summary['md']} and {result.summary['html']}")
