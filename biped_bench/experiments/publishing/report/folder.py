"""The safe reader of a results folder: what the report may read, and the results found in it.

The report reads only regular files strictly inside the folder, reached without a symlink:
a manifest entry that is absolute, has a ``..`` component or is (or lies under) a symlink is
refused, named in a warning on the page and on stderr, and never read (see :class:`Folder`).
"""

from __future__ import annotations

import json
import os
import stat
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

MANIFEST = "manifest.json"
# Section kind -> (title, files of which any one marks a result of that kind), in page order.
SECTIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "check": ("Model check and cross-engine replay", ("model.csv", "divergence.csv")),
    "curves": ("Learning curves and final performance", ("final.csv", "curves.csv")),
    "speed": ("Simulation speed", ("speed.csv",)),
    "transfer": ("Transfer between engines", ("transfer_matrix.csv", "transfer.csv")),
    "robustness": ("What the gap is made of: one setting at a time", ("robustness.csv",)),
    "gait": ("Gait", ("gait.csv",)),
    "video": ("Films: each policy in every engine, side by side", ("events.csv",)),
}


# -- what the report may read ------------------------------------------------------------

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
GIF_SIGNATURES = (b"GIF87a", b"GIF89a")


def warn(text: str) -> None:
    """``warning: TEXT`` on stderr, at once (the report's refusals are said as they are found)."""
    sys.stderr.write(f"warning: {text}\n")
    sys.stderr.flush()


class Folder:
    """The results folder under report: it reads only regular files strictly inside it,
    reached without a symlink (neither the file nor a folder on the way may be one), and
    never a path that is absolute or has a ``..`` component. Each entry it refuses is kept
    in :attr:`refused` (and said on stderr), never read."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.root = self.path.resolve()  # FOLDER itself may be a symlink: the user named it
        self.refused: list[str] = []

    def refuse(self, text: str) -> None:
        if text not in self.refused:
            self.refused.append(text)
            warn(text)

    def show(self, path: Path) -> str:
        return show(path, self.root)

    def parts(self, path: Path) -> tuple[str, ...] | None:
        """``path`` (absolute, or relative to the current folder) as parts below the root,
        lexically; None if it is not strictly below it."""
        p = Path(os.path.abspath(path))
        for base in (self.root, Path(os.path.abspath(self.path))):
            try:
                return p.relative_to(base).parts
            except ValueError:
                continue
        return None

    def check(self, parts: Sequence[str], folder: bool = False) -> tuple[Path | None, str | None]:
        """(path, None) for a regular file (or, with ``folder``, a folder) at ``parts`` below
        the root with no symlink on the way; (None, why) for one refused; (None, None) for
        nothing there."""
        if not parts:
            return (self.root, None) if folder else (None, "is the results folder itself, not a file")
        cur = self.root
        for i, part in enumerate(parts):
            cur = cur / part
            try:
                st = os.lstat(cur)
            except (FileNotFoundError, NotADirectoryError):
                return None, None
            except OSError as exc:
                return None, f"cannot be examined ({exc.strerror})"
            last = i == len(parts) - 1
            if stat.S_ISLNK(st.st_mode):
                return None, ("is a symlink" if last else
                              f"is inside a symlinked folder ({'/'.join(parts[:i + 1])})")
            if last:
                if folder and not stat.S_ISDIR(st.st_mode):
                    return None, "is not a folder"
                if not folder and not stat.S_ISREG(st.st_mode):
                    return None, "is not a regular file"
            elif not stat.S_ISDIR(st.st_mode):
                return None, None
        return cur, None

    def file(self, path: Path) -> Path | None:
        """``path`` if the report may read it; None if it is not there or refused (said so)."""
        parts = self.parts(path)
        if parts is None:
            self.refuse(f"{path}: outside {self.path}; not read")
            return None
        found, why = self.check(parts)
        if why:
            self.refuse(f"{'/'.join(parts)} {why}; not read")
        return found

    def entry(self, base: Path, entry: Any, manifest: Path) -> tuple[Path | None, bool]:
        """Entry ``entry`` of ``manifest``, a path relative to ``base`` (the result's folder):
        (its path, False) if the report may read it, (None, False) if nothing is there, and
        (None, True) if it is refused (said so, naming the manifest and the entry)."""
        why = entry_problem(entry)
        found = None
        if why is None:
            base_parts = self.parts(base)
            if base_parts is None:
                why = f"is outside {self.path}"
            else:
                found, why = self.check((*base_parts, *PurePosixPath(entry).parts))
        if why:
            self.refuse(f"{self.show(manifest)} lists {entry!r}, which {why}; not read")
            return None, True
        return found, False

    def read_bytes(self, path: Path) -> bytes:
        """The bytes of a file that :meth:`check` accepted, opened without following a symlink."""
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise OSError(f"{path}: not a regular file")
            return fh.read()

    def walk(self):
        """(folder, its file names) for every folder below the root, symlinked folders not entered."""
        for dirpath, dirnames, filenames in os.walk(self.root, followlinks=False):
            dirnames.sort()
            yield Path(dirpath), sorted(filenames)


def entry_problem(entry: Any) -> str | None:
    """Why a manifest entry is no path inside its result folder, or None."""
    if not isinstance(entry, str) or entry.strip() in ("", ".") or "\x00" in entry:
        return "is not a file name"
    if os.path.isabs(entry) or PureWindowsPath(entry).is_absolute() or PureWindowsPath(entry).drive:
        return "is an absolute path"
    if ".." in PurePosixPath(entry).parts or ".." in PureWindowsPath(entry).parts:
        return "has a '..' component"
    return None


# -- finding results ----------------------------------------------------------------------

@dataclass
class SubResult:
    """A finished result under the folder: its kind, folder, manifest and the files it may read."""

    kind: str  # a key of SECTIONS, or "other"
    path: Path
    manifest: dict[str, Any]
    listed: list[str] = field(default_factory=list)  # the manifest's files that the report may read
    folder: Folder | None = None

    def files(self) -> list[str]:
        return list(self.listed)

    def file(self, name: str) -> Path | None:
        """The result's file ``name`` if there and readable (a regular file, no symlink)."""
        if self.folder is None:
            return self.path / name if (self.path / name).is_file() else None
        return self.folder.file(self.path / name)


def _kind(files: Sequence[str]) -> str:
    names = {Path(f).name for f in files}
    for kind, (_, marks) in SECTIONS.items():
        if names & set(marks):
            return kind
    return "other"


def is_run(folder: Folder, run: Path, say: bool = False) -> bool:
    """A run folder (config.json and status.json) that the report may read; with ``say``, a
    refused config.json or status.json is said so."""
    if say:
        return all([folder.file(run / name) is not None for name in ("config.json", "status.json")])
    parts = folder.parts(run)
    return parts is not None and all(folder.check((*parts, name))[0] is not None
                                     for name in ("config.json", "status.json"))


def _result(folder: Folder, here: Path) -> SubResult | None:
    """The result whose manifest.json is in ``here``, with the entries the report may read;
    None if the manifest itself is refused. An unreadable manifest is a result with no files."""
    mf = here / MANIFEST
    if folder.file(mf) is None:
        return None
    try:
        manifest = json.loads(folder.read_bytes(mf))
        if not isinstance(manifest, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:
        manifest = {"command": f"(unreadable manifest.json: {exc})", "files": []}
    listed = manifest.get("files", [])
    if not isinstance(listed, list):
        folder.refuse(f"{folder.show(mf)}: its files entry is not a list; not read")
        listed = []
    # Entries refused are left out; a missing one is kept (named, never read), as before.
    ok = [e for e in listed if not folder.entry(here, e, mf)[1]]
    return SubResult(_kind(ok), here, manifest, [str(e) for e in ok], folder)


def find_results(folder: Folder) -> tuple[list[SubResult], list[Path], list[Path]]:
    """(finished sub-results, unfinished result folders, run folders) under ``folder``;
    manifests, files and runs that the report may not read are refused, each said so."""
    results: list[SubResult] = []
    marks = {m for _, ms in SECTIONS.values() for m in ms}
    with_marks: set[Path] = set()
    runs: list[Path] = []
    for here, names in folder.walk():
        res = _result(folder, here) if MANIFEST in names else None
        if res is not None:
            results.append(res)
        if names and marks & set(names):
            with_marks.add(here)
        if "config.json" in names and "status.json" in names and is_run(folder, here, say=True):
            runs.append(here)
    finished = {r.path for r in results}
    unfinished = sorted(p for p in with_marks if p not in finished)
    return results, unfinished, sorted(runs)


def show(p: Path, folder: Path) -> str:
    """``p`` as the page names it: relative to ``folder`` (POSIX), or as given if outside it."""
    try:
        return p.resolve().relative_to(folder.resolve()).as_posix() or "."
    except ValueError:
        return str(p)


def runs_from_manifests(results: Sequence[SubResult], folder: Folder) -> list[Path]:
    """The run folders that results list (curves does, with absolute paths), where inside
    ``folder``: a run listed outside it is not read, and is named in one warning per manifest."""
    found = []
    for res in results:
        listed = res.manifest.get("runs", [])
        outside = []
        for entry in listed if isinstance(listed, list) else []:
            if not isinstance(entry, str) or not entry:
                continue
            # An absolute path counts only as the folder it names inside FOLDER; a relative one
            # (curves writes them relative to its manifest, "../runs/X") from the result's folder.
            # Its ".." is resolved lexically: the result's folder was reached without a symlink,
            # and check() below refuses one anywhere on the way to the run.
            path = Path(entry) if os.path.isabs(entry) else res.path / entry
            parts = folder.parts(path) if entry_problem(entry) in (
                None, "is an absolute path", "has a '..' component") else None
            run, why = folder.check(parts, folder=True) if parts is not None else (None, "outside")
            if run is not None and is_run(folder, run):
                found.append(run)
            elif why:
                outside.append(entry)
        if outside:
            folder.refuse(f"{folder.show(res.path / MANIFEST)} lists {len(outside)} run folder"
                          f"{'s' if len(outside) > 1 else ''} outside {folder.path} (or through a symlink), "
                          f"not read: {', '.join(outside)} (report a folder that holds them to show them)")
    return found


def embedded(block: tuple, reader: Folder) -> tuple | None:
    """An image block with its PNG or GIF bytes, read without following a symlink; None if refused."""
    path = block[1]
    try:
        data = reader.read_bytes(path)
    except OSError as exc:
        reader.refuse(f"{reader.show(path)} cannot be embedded ({exc}); not read")
        return None
    gif = Path(path).suffix.lower() == ".gif"
    if not data.startswith(GIF_SIGNATURES if gif else (PNG_SIGNATURE,)):  # the bytes must be what the name says
        reader.refuse(f"{reader.show(path)} is not a {'GIF' if gif else 'PNG'} image; not embedded")
        return None
    return (*block[:3], data)
