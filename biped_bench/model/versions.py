"""Which walker a policy was trained on: every published version of ``walker.urdf``, by its hash.

A run's ``config.json`` records the URDF's hash in ``versions["walker.urdf sha256"]`` (the first
16 hex digits of its sha256) since 2026-12-17; older runs are placed by their ``created_utc``.
A policy replayed on another walker than its own still runs, but its numbers answer another
task: :func:`replay_note` says so, and eval, transfer, gait and video print it.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from biped_bench.model.spec import DEFAULT_URDF

WALKER_KEY = "walker.urdf sha256"  # the key in a run's recorded versions


@dataclass(frozen=True)
class WalkerVersion:
    """One published ``walker.urdf``: its number, the day it came in (UTC), its hash, what changed."""

    number: int
    since_utc: str  # when it was committed, ISO 8601 UTC
    sha16: str  # first 16 hex digits of the URDF's sha256
    change: str

    def label(self) -> str:
        return f"walker v{self.number} ({self.since_utc[:10]}, {self.change})"


# Each version's hash is that of walker.urdf at the commit that made it (git show COMMIT:biped_bench/model/walker.urdf).
WALKER_VERSIONS: tuple[WalkerVersion, ...] = (
    WalkerVersion(1, "2026-12-13T11:28:39Z", "51289150e7208d63", "only the feet collide"),
    WalkerVersion(2, "2026-12-17T01:38:50Z", "a9706db2a1e99af5", "hips and knees get 22 mm collision spheres"),
)


def urdf_sha16(urdf: str | Path = DEFAULT_URDF) -> str:
    """The first 16 hex digits of a URDF file's sha256, as runs record it."""
    return hashlib.sha256(Path(urdf).read_bytes()).hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def current_sha16() -> str:
    """The hash of the walker this checkout ships."""
    return urdf_sha16(DEFAULT_URDF)


def version_of(sha16: str | None) -> WalkerVersion | None:
    """The published version with that hash, or None (an edited or foreign walker)."""
    return next((v for v in WALKER_VERSIONS if v.sha16 == sha16), None)


def current_record() -> dict[str, Any]:
    """What a run or an evaluation records of the walker it uses: hash and version number
    (None for a URDF edited since the last published version)."""
    version = version_of(current_sha16())
    return {"urdf_sha256_16": current_sha16(), "version": version.number if version else None}


def trained_walker(config: Mapping[str, Any]) -> tuple[str | None, WalkerVersion | None, bool]:
    """The walker a run was trained on, from its config.json: ``(sha16, version, recorded)``.
    ``recorded`` is False where the run predates the record and the version was placed by the
    run's ``created_utc`` (the version in force that day); ``sha16`` is then that version's."""
    sha = (config.get("versions") or {}).get(WALKER_KEY)
    if sha:
        return sha, version_of(sha), True
    created = str(config.get("created_utc") or "")
    if not created:
        return None, None, False
    placed = [v for v in WALKER_VERSIONS if v.since_utc <= created]
    version = placed[-1] if placed else None
    return (version.sha16 if version else None), version, False


def replay_note(config: Mapping[str, Any], run_name: str = "this run") -> str | None:
    """One sentence where ``run_name`` was trained on another walker than the one it is replayed on
    now (this checkout's), else None."""
    sha, version, recorded = trained_walker(config)
    now = current_sha16()
    if sha is None or sha == now:
        return None
    then = version.label() if version else f"a walker with URDF hash {sha}"
    current = version_of(now)
    here = current.label() if current else f"this checkout's walker (URDF hash {now}, edited)"
    how = "" if recorded else " (placed by its creation date: it predates the walker record)"
    return f"{run_name} was trained on {then}{how}; it is replayed on {here}."
