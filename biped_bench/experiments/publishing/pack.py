"""``biped-bench pack``: a copy of a results folder that is data only, to commit or to share.

A results folder as training leaves it holds more than anyone else should get: checkpoints and
``model.zip`` (pickles, which run code when opened), logs, lock files, and runs stopped half-way
whose checkpoints are what would resume them. The evaluations ``transfer`` made are not in it
at all: they are cached under ``out/eval/``, keyed by each policy's hash. ``pack`` copies what
is data (CSV, JSON, PNG, Markdown, HTML, policy weights as ``.npz``, films) and:

- leaves out every run that is not finished (a sweep or bench run again starts it afresh, and
  a seeded run repeats bit for bit, so only the core-hours are lost);
- keeps the policies of all, none or some seeds' runs (``--policies 0``: only seed 0's, which
  ``gait`` replays): a run without its policy keeps its config, curves and evaluations;
- with ``--no-train-rows``, keeps only the evaluation rows of each run's ``progress.csv`` (the
  rows ``curves``, ``time-to-walk`` and ``report`` read; the training episodes' rows are nine
  tenths of its bytes), and records that in ``pack.json``;
- copies each kept run's cached evaluations into its ``eval/`` folder, where ``transfer`` finds
  them before it looks for the policy: a packed bench's transfer matrix is rebuilt without a
  single policy.

It writes into a hidden sibling folder (``.OUT.packing-PID``) and renames it into place at the
end, so the copy is whole or absent: Ctrl-C, SIGTERM or a full disk removes the part-copy, and
the part-copy of a pack killed outright (SIGKILL: no handler runs) is removed by the next pack
beside it once its process is gone. It never writes over an existing folder; ``pack.json``
records what was left out and why. Copying a packed bench back under ``out/`` and running the same ``bench`` command
goes on from its finished runs.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from biped_bench.store.io import MANIFEST, ResultExistsError, parse_json, write_json
from biped_bench.store.io import utc_timestamp
from biped_bench.experiments.result import Result

# (.toml and .urdf: a folder robot that its run carries, in robot/: TOML and XML, read as data.)
DATA_SUFFIXES = (".csv", ".json", ".png", ".md", ".html", ".npz", ".mp4", ".gif", ".toml", ".urdf")
# Folders that are never data: resumable state, caches, TensorBoard's binary event logs.
SKIP_DIRS = ("checkpoints", "__pycache__", "tensorboard")
PACK_JSON = "pack.json"
TRAJECTORY = "trajectory.csv"
# The part-copy beside --out: ".OUT-NAME.packing-PID", PID the pack's process.
PART_COPY = re.compile(r"^\.(?P<name>.+)\.packing-(?P<pid>[0-9]+)$")
# Failpoint for the interruption tests: with this set to TERM, INT or KILL, pack sends itself that
# signal right after copying its first file, so that a test stops it half-way at a point that does
# not depend on how busy the machine is (a test that signals from outside races the copy).
SIGNAL_AFTER_FIRST_FILE_ENV = "BIPED_BENCH_FAILPOINT_PACK_SIGNAL"


def policy_seeds(text: str) -> set[int] | None:
    """``--policies``: ``all`` -> None (every seed), ``none`` -> {}, seeds (``0``, ``0-2``,
    ``0,3``) -> that set. ValueError naming the accepted forms for anything else."""
    from biped_bench.experiments.training.sweep import parse_seeds

    text = str(text).strip().lower()
    if text == "all":
        return None
    if text == "none":
        return set()
    try:
        return set(parse_seeds(text))
    except ValueError as exc:
        raise ValueError(f"--policies is 'all', 'none' or seeds: {exc}") from None


def _cached_evaluations(run: Path) -> list[Path]:
    """The finished evaluations of ``run``'s policy in the evaluation cache (``out/eval/``)."""
    from biped_bench.store import runs
    from biped_bench.experiments.training.evaluate import default_eval_dir

    if not runs.has_policy(run) and not (run / runs.MODEL).is_file():
        return []
    root = default_eval_dir(run, "x", 0, 1).parent
    return sorted(d for d in root.glob("*") if (d / MANIFEST).is_file()) if root.is_dir() else []


def read_manifest(path: Path, shown: Path | None = None) -> dict[str, Any]:
    """The manifest.json at ``path`` as an object, checked: ValueError naming ``shown`` (default
    ``path``: the source file, not the part-copy) for one that is not JSON, too deep, not an
    object, or whose ``files`` is not a list of names (a number in it raised TypeError)."""
    shown = shown or path
    data = parse_json(path.read_bytes(), f"{shown}")
    if not isinstance(data, dict):
        raise ValueError(f"{shown}: not a results manifest (a JSON object with the files of the result)")
    listed = data.get("files", [])
    bad = [f for f in listed if not isinstance(f, str)] if isinstance(listed, list) else [listed]
    if bad:
        raise ValueError(f'{shown}: "files" is to be a list of file names (strings), not {json.dumps(bad[0])[:80]}')
    return data


def _mend_manifests(root: Path, src: Path) -> None:
    """A manifest that lists files the copy left out lists what it has, and names the rest
    under ``left_out_by_pack`` (a reader checks a manifest's files against the folder); a
    broken one is refused, named by its path under ``src``."""
    for path in root.rglob(MANIFEST):
        manifest = read_manifest(path, src / path.relative_to(root))
        listed = manifest.get("files")
        if not isinstance(listed, list):
            continue
        missing = [f for f in listed if not (path.parent / f).is_file()]
        if missing:
            manifest["files"] = [f for f in listed if f not in missing]
            manifest["left_out_by_pack"] = missing
            write_json(path, manifest)


def _pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine now (one of another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clear_part_copies(folder: Path, note: Callable[[str], None] = lambda text: None) -> list[Path]:
    """Remove the part-copies (``.NAME.packing-PID``) in ``folder`` that a pack killed outright
    (SIGKILL, a lost machine: no handler ran) left behind: those whose process is gone, or whose
    PID is this process's own (reused; this pack has not made its own yet). Those of a pack still
    running are left, and said. ``note`` gets one line for each; returns the removed ones."""
    removed = []
    if not folder.is_dir():
        return removed
    for p in sorted(folder.iterdir()):
        m = PART_COPY.match(p.name)
        if not m or p.is_symlink() or not p.is_dir():
            continue
        pid = int(m["pid"])
        if pid != os.getpid() and _pid_alive(pid):
            note(f"left {p}: the part-copy of a pack still running (process {pid})")
            continue
        shutil.rmtree(p)
        removed.append(p)
        note(f"removed {p}: the part-copy of a pack that was killed (process {pid} is gone)")
    return removed


def _failpoint() -> None:
    """Send this process the signal :data:`SIGNAL_AFTER_FIRST_FILE_ENV` names, if it is set."""
    name = os.environ.get(SIGNAL_AFTER_FIRST_FILE_ENV)
    if name:
        os.kill(os.getpid(), getattr(signal, f"SIG{name.upper()}"))


def run(src: Path, out: Path, policies: str = "all", trajectories: bool = False, command: str = "",
        train_rows: bool = True, note: Callable[[str], None] = lambda text: None) -> Result:
    """:func:`pack` for a caller: rows (one per run found: {"run", "state", "policy"}, "policy"
    whether its weights are in the copy), files (every file of the copy, pack.json last) and
    summary (what pack.json holds)."""
    from biped_bench.process.interrupt import interruptible

    with interruptible():
        record, done = _pack(src, out, policies, trajectories, command, train_rows, note)
    out = Path(out)
    rows = [{"run": r, "state": "finished", "policy": r not in record["policies_left_out"]}
            for r in record["runs_packed"]]
    rows += [{"run": r, "state": state, "policy": False} for r, state in record["runs_left_out"].items()]
    files = [out / f for f in done.files] + [p for d in done.added for p in sorted((out / d).iterdir())]
    return Result(rows=rows, files=[*files, out / PACK_JSON], summary=record)


def pack(src: Path, out: Path, policies: str = "all", trajectories: bool = False, command: str = "",
         train_rows: bool = True, note: Callable[[str], None] = lambda text: None) -> dict[str, Any]:
    """Copy the data of results folder ``src`` into the new folder ``out`` (see the module's
    docstring); returns what ``pack.json`` holds. ResultExistsError if ``out`` exists,
    ValueError for a bad ``src`` or ``--policies``, before anything is written. ``train_rows``
    False: a finished run's progress.csv keeps its eval and robust rows only.

    SIGINT and SIGTERM stop it as KeyboardInterrupt, its part-copy removed; the part-copies that
    killed packs left beside ``out`` are removed first (:func:`clear_part_copies`, each said to
    ``note``)."""
    from biped_bench.process.interrupt import interruptible

    with interruptible():
        return _pack(src, out, policies, trajectories, command, train_rows, note)[0]


def dir_skip(name: str, is_link: bool) -> str | None:
    """Why a folder named ``name`` is not copied (resumable state, caches, hidden or symlinked
    folders), as pack.json counts it, or None to enter it. Unfinished runs are left out apart."""
    if name in SKIP_DIRS or name.startswith(".") or is_link:
        return f"{name}/ folders"
    return None


def file_skip(name: str, kind: str, *, trajectories: bool, policy_kept: bool) -> str | None:
    """Why a file named ``name`` is not copied, as pack.json counts it, or None to copy it.

    ``kind``: "file" (a regular file), "link" (a symlink) or "other" (a fifo, a socket...);
    ``trajectories``: --trajectories; ``policy_kept``: False in a run whose policy --policies
    leaves out. A pure function: the same name and options give the same answer anywhere."""
    from biped_bench.store.runs import POLICY_JSON, POLICY_NPZ

    if name.startswith("."):
        return "hidden files (locks)"
    if kind != "file":
        return "links and special files"
    if Path(name).suffix.lower() not in DATA_SUFFIXES:
        return f"{Path(name).suffix or name} files (not data)"
    if not policy_kept and name in (POLICY_JSON, POLICY_NPZ):
        return "policies (--policies)"
    if name == TRAJECTORY and not trajectories:
        return "trajectories (--trajectories)"
    return None


def _kind_of(path: Path) -> str:
    """"link", "file" or "other" for ``path`` (as :func:`file_skip` takes it)."""
    return "link" if path.is_symlink() else "file" if path.is_file() else "other"


@dataclass
class _Copy:
    """What the copy has done so far: the files copied (relative to src), the left-out ones by
    reason, the train rows left out and the cached evaluations added (relative to the copy)."""

    files: list[str] = field(default_factory=list)
    skipped: Counter[str] = field(default_factory=Counter)
    thinned: int = 0
    added: list[str] = field(default_factory=list)


def _plan(src: Path, out: Path, policies: str) -> tuple[dict[Path, str], list[Path], set[Path]]:
    """(unfinished runs -> their state, finished runs, finished runs whose policy is left out),
    checked before anything is written: ValueError or ResultExistsError for a bad request."""
    from biped_bench.store import runs

    keep_seeds = policy_seeds(policies)
    if not src.is_dir():
        raise ValueError(f"{src}: not a folder")
    if out.exists():
        raise ResultExistsError(f"{out} exists; pack writes a new folder and never over one: choose another --out")
    s, o = src.resolve(), out.resolve()
    if o == s or s in o.parents or o in s.parents:
        raise ValueError(f"--out {out} and {src} must not hold one another")
    try:
        found = runs.find_runs([src])
    except ValueError:  # a folder without runs (a transfer's, a figure's) is packed all the same
        found = []
    left_out_runs = {r.resolve(): runs.run_state(r) for r in found if runs.run_state(r) != "finished"}
    finished = [r for r in found if r.resolve() not in left_out_runs]
    no_policy = {r.resolve() for r in finished
                 if keep_seeds is not None and runs.read_config(r).seed not in keep_seeds}
    return left_out_runs, finished, no_policy


def _copy_tree(src: Path, tmp: Path, left_out_runs: dict[Path, str], finished: set[Path], no_policy: set[Path],
               trajectories: bool, train_rows: bool, done: _Copy) -> None:
    """Copy into ``tmp`` every file under ``src`` that :func:`file_skip` keeps, in folders that
    :func:`dir_skip` enters and that are no unfinished run; counts the rest in ``done``."""
    from biped_bench.store.runs import PROGRESS

    for root, dirs, names in os.walk(src):
        here = Path(root)
        kept = []
        for d in sorted(dirs):
            if (here / d).resolve() in left_out_runs:
                continue
            reason = dir_skip(d, (here / d).is_symlink())
            if reason:
                done.skipped[reason] += 1
            else:
                kept.append(d)
        dirs[:] = kept  # prune what is never copied
        policy_kept = here.resolve() not in no_policy
        for name in sorted(names):
            p = here / name
            reason = file_skip(name, _kind_of(p), trajectories=trajectories, policy_kept=policy_kept)
            if reason:
                done.skipped[reason] += 1
                continue
            rel = p.relative_to(src)
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            if not train_rows and name == PROGRESS and here.resolve() in finished:
                done.thinned += _copy_without_train_rows(p, tmp / rel)
            else:
                shutil.copyfile(p, tmp / rel)
            done.files.append(str(rel))
            if len(done.files) == 1:
                _failpoint()


def _copy_evaluations(src: Path, tmp: Path, finished: list[Path], trajectories: bool, done: _Copy) -> None:
    """Each finished run's cached evaluations into its eval/ folder in the copy, where the run
    has none of its own by that name (the run's own evaluation wins, as it does for transfer)."""
    for run in finished:
        for ev in _cached_evaluations(run):
            dest = tmp / run.relative_to(src) / "eval" / ev.name
            if dest.exists() or (run / "eval" / ev.name / MANIFEST).is_file():
                continue
            dest.mkdir(parents=True)
            for f in sorted(ev.iterdir()):
                if f.name == TRAJECTORY and not trajectories:
                    done.skipped["trajectories (--trajectories)"] += 1
                elif f.name == MANIFEST:
                    manifest = read_manifest(f)
                    manifest["run"] = "../.."  # the evaluated run, from its new place
                    write_json(dest / MANIFEST, manifest)
                elif f.is_file() and not f.is_symlink():
                    shutil.copyfile(f, dest / f.name)
            done.added.append(str(dest.relative_to(tmp)))


def _pack(src: Path, out: Path, policies: str, trajectories: bool, command: str, train_rows: bool,
          note: Callable[[str], None]) -> tuple[dict[str, Any], _Copy]:
    """:func:`pack` inside its signal handlers: (what pack.json holds, what was copied)."""
    src, out = Path(src), Path(out)
    left_out_runs, finished, no_policy = _plan(src, out, policies)
    clear_part_copies(out.parent, note)
    tmp = out.parent / f".{out.name}.packing-{os.getpid()}"
    done = _Copy()
    try:
        tmp.mkdir(parents=True)
        _copy_tree(src, tmp, left_out_runs, {r.resolve() for r in finished}, no_policy, trajectories, train_rows,
                   done)
        _copy_evaluations(src, tmp, finished, trajectories, done)
        _mend_manifests(tmp, src)
        s = src.resolve()
        record = {
            "command": command,
            "packed_utc": utc_timestamp(),
            "runs_packed": sorted(str(r.relative_to(src)) for r in finished),
            "runs_left_out": {str(r.relative_to(s)): st for r, st in sorted(left_out_runs.items())},
            "policies_left_out": sorted(str(r.relative_to(src)) for r in finished if r.resolve() in no_policy),
            "evaluations_added": sorted(done.added),
            "files_left_out": dict(sorted(done.skipped.items())),
            "train_rows_left_out": done.thinned,
            "files": len(done.files) + len(done.added),
        }
        write_json(tmp / PACK_JSON, record)
        os.rename(tmp, out)  # whole or absent; fails, rather than merging, if out appeared meanwhile
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):  # a full or read-only disk: said with this note (see console.disk_error_message)
            exc.add_note(f"pack's part-copy {tmp.name} is removed and {out} was not made")
        raise
    return record, done


def _copy_without_train_rows(src: Path, dest: Path) -> int:
    """Copy progress.csv ``src`` to ``dest`` with its header and its non-train rows, byte for
    byte; returns how many train rows it left out."""
    left = 0
    with open(src, newline="") as fin, open(dest, "w", newline="") as fout:
        header = fin.readline()
        fout.write(header)
        if not header.startswith("kind,"):  # not the layout train writes: copied whole
            fout.write(fin.read())
            return 0
        for line in fin:
            if line.startswith("train,"):  # kind is the first column
                left += 1
            else:
                fout.write(line)
    return left



def summary_lines(result: Result, policies: str) -> list[str]:
    """What ``biped-bench pack`` prints of a :func:`run` (rich markup): runs and files packed,
    evaluations added, what was left out."""
    record, out = result.summary, result.files[-1].parent
    left = record["runs_left_out"]
    lines = [f"packed {len(record['runs_packed'])} finished runs and {record['files']} files into {out}"
             + (f"; {len(record['evaluations_added'])} cached evaluations added to their runs' eval/"
                if record["evaluations_added"] else "")]
    if left:
        lines.append(f"[yellow]left out {len(left)} unfinished runs[/]: "
                     + ", ".join(f"{r} ({s})" for r, s in left.items()))
    if record["policies_left_out"]:
        lines.append(f"policies left out (--policies {policies}): {len(record['policies_left_out'])} runs")
    if record["train_rows_left_out"]:
        lines.append(f"training rows left out of progress.csv (--no-train-rows): {record['train_rows_left_out']:,}")
    if record["files_left_out"]:
        lines.append("not copied: " + ", ".join(f"{n} {k}" for k, n in record["files_left_out"].items()))
    return lines
