"""Real file-system faults for tests: a full disk and a read-only file system.

A command runs in a private mount namespace (``unshare -m``) over a small tmpfs mounted on a
folder of the test's; the namespace, and the mount with it, end with the command, so the
mount never shows outside it. What the command left on the tmpfs is copied back to a folder
on the real disk, for the test to read. Nothing is mocked: the kernel answers ``ENOSPC`` or
``EROFS`` as it would to a user whose disk filled up.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest

from tests.conftest import ROOT


def _can_unshare() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=4k tmpfs /mnt 2>/dev/null || "
                            "mount -t tmpfs -o size=4k tmpfs \"$(mktemp -d)\""], capture_output=True)
    return probe.returncode == 0


CAN_UNSHARE = _can_unshare()
needs_mount_namespace = pytest.mark.skipif(
    not CAN_UNSHARE, reason="needs 'unshare -m' and tmpfs mounts (root or CAP_SYS_ADMIN) to make a real full disk")


def run_on_small_fs(args: Sequence[str], mount: Path, copy_in: Sequence[Path] = (), size_bytes: int = 1 << 20,
                    read_only: bool = False, fill: bool = False, copy_out: Path | None = None,
                    cwd: Path | None = None, timeout: float = 600,
                    env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run ``biped-bench ARGS`` with a tmpfs of ``size_bytes`` mounted on ``mount``.

    ``copy_in``: folders copied onto the tmpfs first (as ``mount/NAME``), then ``fill`` fills
    what space is left (a disk that is full already) or ``read_only`` remounts it read-only.
    ``copy_out``: where the tmpfs's contents are copied after the command (to be read).
    """
    mount.mkdir(parents=True, exist_ok=True)
    steps = [f"mount -t tmpfs -o size={int(size_bytes)} tmpfs {shlex.quote(str(mount))}"]
    steps += [f"cp -a {shlex.quote(str(src))} {shlex.quote(str(mount))}/" for src in copy_in]
    if fill:
        steps.append(f"dd if=/dev/zero of={shlex.quote(str(mount / '.filler'))} bs=4096 2>/dev/null; true")
    if read_only:
        steps.append(f"mount -o remount,ro {shlex.quote(str(mount))}")
    command = shlex.join([sys.executable, "-m", "biped_bench.cli", *args])
    out_step = ""
    if copy_out:  # the filler is not the command's; a read-only mount keeps it (rm fails quietly)
        out_step = (f"; rm -f {shlex.quote(str(mount / '.filler'))} 2>/dev/null; "
                    f"cp -a {shlex.quote(str(mount))}/. {shlex.quote(str(copy_out))}/")
    if copy_out:
        copy_out.mkdir(parents=True, exist_ok=True)
    script = " && ".join(steps) + f" && {{ {command}; rc=$?{out_step}; exit $rc; }}"
    full_env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    full_env.update({"PYTHONHASHSEED": "0", **(env or {})})
    return subprocess.run(["unshare", "-m", "sh", "-c", script], cwd=cwd or ROOT, capture_output=True,
                          text=True, timeout=timeout, env=full_env)
