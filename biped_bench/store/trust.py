"""Pickles only from this machine, unless told: a local record of the pickle files it wrote.

``model.zip`` (cloudpickle values inside) and ``replay_buffer.pkl`` (a pickle) run code when
loaded. A run folder may come from anyone, so a hash kept inside it proves nothing; the
record of what this machine wrote lives outside every run folder, in the user's data folder:

- ``$BIPED_BENCH_STATE_DIR/written.sha256`` if that is set to an absolute path (``~`` is
  expanded first); a relative one is ignored, with a warning, as the XDG spec ignores a
  relative ``XDG_DATA_HOME``: it would be read from the current folder, so a downloaded run
  folder one works in could hold a record trusting its own pickles; else
- ``$XDG_DATA_HOME/biped-bench/written.sha256`` (an absolute ``XDG_DATA_HOME``), else
- ``~/.local/share/biped-bench/written.sha256``.

One line per file, ``<sha256>  <name>``, as ``sha256sum`` writes them. A file is trusted when
its content's hash is in the record (the name is only for people reading it). Appends take an
exclusive ``flock`` and write each line with one ``os.write``, so processes recording at the
same moment lose nothing; lines that do not parse are skipped.

A pickle is checked and loaded from the same bytes: :func:`read_trusted` opens it once (not
through a link), reads it, hashes what it read and returns those bytes for the loader, so a
file swapped in after the check is never opened. With ``trust``, opening a pickle this machine
did not write is said on stderr (which file, its sha256).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import re
import sys
from pathlib import Path

from biped_bench.agents.policy import sha256_file
from biped_bench.store.io import LinkedFileError, read_regular_file

__all__ = ["RECORD_NAME", "STATE_DIR_ENV", "UntrustedFileError", "is_trusted", "read_trusted", "record_path",
           "record_written", "recorded_hashes", "require_trusted"]

STATE_DIR_ENV = "BIPED_BENCH_STATE_DIR"
RECORD_NAME = "written.sha256"
_LINE = re.compile(rb"^([0-9a-f]{64})(?:\s.*)?$")


class UntrustedFileError(ValueError):
    """A pickle file that this machine did not write, and no ``--trust``."""


def record_path() -> Path:
    """Where this machine's record of written pickle files is (see the module docstring)."""
    state = os.environ.get(STATE_DIR_ENV)
    if state and os.path.isabs(os.path.expanduser(state)):
        return Path(state).expanduser() / RECORD_NAME
    if state:
        _warn_relative(state)
    xdg = os.environ.get("XDG_DATA_HOME")
    # The XDG spec: a relative XDG_DATA_HOME is invalid and is to be ignored.
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".local" / "share"
    return base / "biped-bench" / RECORD_NAME


_warned: set[str] = set()


def _warn_relative(state: str) -> None:
    """Say once per process that a relative state folder is ignored (and where the record is)."""
    if state not in _warned:
        _warned.add(state)
        print(f"warning: {STATE_DIR_ENV}={state!r} is relative and is ignored (it would be read from the "
              "current folder, which may be a downloaded run folder); set an absolute path",
              file=sys.stderr)


def record_written(path: Path) -> str:
    """Record ``path``'s content as written by this machine; returns its sha256 (hex).

    Call it once the file is final (after the rename into place): the hash is of its bytes.
    """
    path = Path(path)
    digest = sha256_file(path)
    # The name is a comment; keep the line one line whatever the name holds.
    name = re.sub(r"[^\x20-\x7e]", "?", path.name)
    line = f"{digest}  {name}\n".encode()
    record = record_path()
    # Private: whoever can write the record can make any pickle "trusted".
    record.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd = os.open(record, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            written = os.write(fd, line)  # one write: a line is never split between processes
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
    if written != len(line):
        raise OSError(f"{record}: short write ({written} of {len(line)} bytes)")
    return digest


def recorded_hashes() -> set[str]:
    """The sha256 digests in this machine's record (empty if there is none yet)."""
    try:
        fd = os.open(record_path(), os.O_RDONLY)
    except FileNotFoundError:
        return set()
    try:
        fcntl.flock(fd, fcntl.LOCK_SH)  # no half-appended line from a writer
        chunks = []
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
    finally:
        os.close(fd)  # closing releases the lock
    out = set()
    for raw in b"".join(chunks).split(b"\n"):
        m = _LINE.match(raw.strip())
        if m:  # garbled lines are skipped, not fatal
            out.add(m.group(1).decode())
    return out


def is_trusted(path: Path) -> bool:
    """Whether this machine wrote ``path`` (its content's sha256 is in the record); a link or
    a missing file is not trusted."""
    try:
        blob = read_regular_file(Path(path))
    except (OSError, ValueError):
        return False
    return hashlib.sha256(blob).hexdigest() in recorded_hashes()


def read_trusted(path: Path, trust: bool = False) -> bytes:
    """The bytes of the pickle-based file ``path`` (model.zip, replay_buffer.pkl: loading it
    runs code), read once: load from them (``io.BytesIO``), never from ``path`` again.

    Raises :class:`UntrustedFileError` unless this machine wrote those bytes or ``trust`` is set
    (then one line on stderr names the file and its sha256); a symbolic link is refused even
    with ``trust`` (UntrustedFileError naming it); a missing file raises ``FileNotFoundError``.
    """
    path = Path(path)
    try:
        blob = read_regular_file(path)
    except LinkedFileError as exc:
        raise UntrustedFileError(f"{exc}; a pickle is never opened through a link") from None
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: file not found") from None
    digest = hashlib.sha256(blob).hexdigest()
    if digest in recorded_hashes():
        return blob
    if trust:
        print(f"--trust: opening {path}, a pickle this machine did not write (sha256 {digest})", file=sys.stderr)
        return blob
    raise UntrustedFileError(
        f"{path} is a pickle: loading it runs whatever code is inside it, and this machine did not "
        f"write it (its sha256 {digest} is not in {record_path()}). Replay the exported policy "
        "instead (policy.npz + policy.json in the run folder: data, never code), or pass --trust "
        "if you trust whoever made this file.")


def require_trusted(path: Path, trust: bool = False) -> None:
    """Raise :class:`UntrustedFileError` unless this machine wrote ``path`` or ``trust`` is set
    (see :func:`read_trusted`, which to load the file is the one to call: this check alone
    leaves a window in which the file can be swapped). A missing file with ``trust`` passes:
    the loader will say so."""
    if trust and not os.path.lexists(path):
        return
    read_trusted(path, trust)
