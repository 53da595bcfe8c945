"""What the comparison experiments share: the walker notes of the runs they replay (a policy
trained on another walker than this checkout's answers another task); and, re-exported from
:mod:`biped_bench.experiments.result` so that the comparison modules name one place, the
:class:`Result`, :class:`InputError`, ``prepare`` and notes every experiment has."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from biped_bench.experiments.result import InputError, Note, Result, prepare, to_stderr

__all__ = ["InputError", "Result", "prepare", "replay_notes", "settled", "to_stderr", "Note"]

_NAME = "\0run\0"  # a run name no folder has: the note of every run of one walker, the same text


def replay_notes(runs: Sequence[Path]) -> list[str]:
    """:func:`~biped_bench.model.versions.replay_note` of the runs, one line per distinct note:
    a run alone by name, several together ("15 runs were trained on walker v1 ...; they are
    replayed on walker v2 ..."). Empty when every run was trained on this checkout's walker."""
    from biped_bench.model.versions import replay_note
    from biped_bench.store.runs import read_config_json

    names: dict[str, list[str]] = {}
    for run in runs:
        text = replay_note(read_config_json(run), _NAME)
        if text is not None:
            names.setdefault(text, []).append(Path(run).name)
    notes = []
    for text, group in names.items():
        head = f"{_NAME} was trained"
        if len(group) > 1 and text.startswith(head):
            rest = text[len(head):].replace("; it is replayed", "; they are replayed", 1)
            notes.append(f"{len(group)} runs were trained{rest}")
        else:  # one run, or a note worded otherwise than this grouping knows: each run its own line
            notes += [text.replace(_NAME, name) for name in group]
    return notes


def settled(row: dict) -> str:
    """``"  (settled: 0.5 outside)"`` where a probability of improvement's 95 % interval
    ``[low, high]`` leaves out 0.5 (the two sides told apart), else ``""``."""
    return "" if row["low"] <= 0.5 <= row["high"] else "  (settled: 0.5 outside)"
