"""``python -m biped_bench.experiments.training.worker SPEC.json``: one training run in a process
of its own, as a sweep starts it (a CPU of its own, one thread, a kill on Ctrl-C).

The spec is a JSON file (:func:`write_spec`): ``run``, the run folder as the command names it
(relative to the working directory, the results folder); ``config``, the
:class:`~biped_bench.store.runs.TrainConfig` fields of a new run but its overrides (absent or
null: resume the run there from its last checkpoint); ``set``, the overrides as ``key=value``
texts, parsed as ``train --set`` parses them; ``command``, what config.json and status.json record as the
command that makes the run (``biped-bench train ...``, as a user types it: it is what makes a
committed run reproducible); ``tensorboard``, a folder for TensorBoard events (or null).

It prints and exits as ``biped-bench train --no-progress`` does, which a sweep reads: the run
folder, then the finished lines (exit 0); ``error: ...`` and exit 2 for a run that cannot be
made or trained (bad input: a retry would fail the same way), ``error: training failed: ...``
and exit 1 for a failure during training, the interrupted line and exit 130 on SIGTERM or
Ctrl-C (the run stays resumable).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from biped_bench.store.io import write_json

EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 1, 2, 130


def write_spec(path: Path, run: str | Path, command: str, config: dict[str, Any] | None = None,
               set: Sequence[str] = (), tensorboard: str | Path | None = None) -> Path:  # noqa: A002  (the key's name)
    """Write a worker's spec file (see the module docstring); ``config``: TrainConfig fields of a
    new run but its overrides, which ``set`` gives as ``key=value`` texts (``train --set``);
    None to resume ``run``."""
    return write_json(Path(path), {"run": str(run), "config": config, "set": list(set), "command": command,
                                   "tensorboard": str(tensorboard) if tensorboard is not None else None})


def main(argv: list[str] | None = None) -> int:
    """Train the run of the spec file named in ``argv``; returns the exit status."""
    from biped_bench.process.console import disk_error_message, make_console
    from biped_bench.process.interrupt import command_line_process

    command_line_process()  # after a stop signal, the rest are ignored until the process ends
    args = sys.argv[1:] if argv is None else argv
    err = make_console(stderr=True)
    if len(args) != 1:
        err.print("usage: python -m biped_bench.experiments.training.worker SPEC.json", highlight=False)
        return EXIT_BAD_INPUT
    try:
        spec = json.loads(Path(args[0]).read_text(encoding="utf-8"))
        return _work(spec, make_console(), err)
    except OSError as exc:  # a full or read-only disk: one line, as the command line says it
        message = disk_error_message(exc)
        if message is None:
            raise
        return _error(err, message, EXIT_FAILED)


def _error(err, message: str, code: int) -> int:
    from rich.markup import escape

    err.print(f"[bold red]error:[/] {escape(message)}")
    return code


def _work(spec: dict[str, Any], console, err) -> int:
    """The run of ``spec``: made (or resumed) and trained; the command's lines and exit status."""
    from biped_bench import agents
    from biped_bench.experiments.training import train as tr
    from biped_bench.store import runs

    run, command = Path(spec["run"]), str(spec.get("command") or "")
    board = Path(spec["tensorboard"]) if spec.get("tensorboard") else None
    fresh = spec.get("config") is not None
    try:
        tr.check_tensorboard(board)
        if fresh:
            config = runs.TrainConfig(**spec["config"], overrides=agents.parse_overrides(list(spec.get("set") or [])))
            run = runs.create_run(config, run.parent, run.name, command=command)
        else:
            runs.read_config(run)
    except (ValueError, TypeError) as exc:  # a bad configuration or folder: not a run
        return _error(err, str(exc), EXIT_BAD_INPUT)
    console.print(f"run folder: [bold]{run}[/]")
    try:
        result = tr.resume(run, tensorboard=board, command=command, fresh=fresh)
    except ValueError as exc:  # RunError (finished, locked, corrupt), an untrusted checkpoint
        return _error(err, str(exc), EXIT_BAD_INPUT)
    except KeyboardInterrupt as exc:
        err.print(tr.interrupted_line(run, board, exc), highlight=False)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001  recorded in status.json (or said why not)
        return _error(err, f"training failed: {type(exc).__name__}: {exc} ({tr.fault_where(run, exc)})", EXIT_FAILED)
    for line in tr.finished_lines(result.summary):
        console.print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
