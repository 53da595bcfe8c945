"""Writing results so that nothing finished is ever overwritten or left half-written.

Every file goes to a temporary name in the same folder and is renamed into place, so a
reader (or a crash) sees the old file or the new one, never a torn one. A results folder
is finished when its ``manifest.json`` exists; that file is written last.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import stat
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"


class ResultExistsError(FileExistsError):
    """A finished result is in the way; biped-bench does not overwrite it."""


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in its folder, renamed into place.
    An OSError that names no file (a full disk fails ``write()``, which names none) names
    ``path``, so the command line can say which file could not be written."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        exc.filename = exc.filename or str(path)
        raise
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes files private; results are for sharing
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is None:
            exc.filename = str(path)
        raise
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def write_json(path: Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=str) + "\n")


def csv_text(rows: Iterable[Mapping[str, Any]], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _fmt(row.get(k, "")) for k in columns})
    return buf.getvalue()


def write_csv(path: Path, rows: Iterable[Mapping[str, Any]], columns: Sequence[str]) -> Path:
    """Write ``rows`` (dicts) with exactly ``columns``, atomically."""
    return atomic_write_text(path, csv_text(rows, columns))


def read_csv(path: Path, required: Sequence[str] = (), numeric: Sequence[str] = (),
             allow_empty: Sequence[str] = ()) -> list[dict[str, str]]:
    """Read a CSV into dicts of strings; raise ValueError naming the file for a bad one.

    A missing file, an empty file, missing ``required`` columns and a row with the wrong
    number of fields are refused. Every column in ``numeric`` must be present and hold a
    finite number (``float`` parses it, and it is neither NaN nor infinite) in every row:
    else the error names the file, the line (1-based, the header is line 1), the column and
    the value. A column also in ``allow_empty`` may be empty instead (progress.csv leaves
    ``eval_episodes`` empty on its training rows); an empty field elsewhere is refused.
    The values are returned as the strings they are; the caller converts them.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: file not found")
    rows: list[dict[str, str]] = []
    lines: list[int] = []  # the line on which each row ends (a quoted field may span lines)
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            for row in reader:
                rows.append(row)
                lines.append(reader.line_num)
            header = reader.fieldnames or []
    except (csv.Error, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable CSV ({exc})") from exc
    missing = [c for c in (*required, *(c for c in numeric if c not in required)) if c not in header]
    if missing:
        raise ValueError(f"{path}: missing columns {missing} (has {header})")
    for row, line in zip(rows, lines):
        if None in row or any(v is None for v in row.values()):
            raise ValueError(f"{path}: row {line} has the wrong number of fields")
        for col in numeric:
            text = row[col]
            if text == "" and col in allow_empty:
                continue
            try:
                ok = math.isfinite(float(text))
            except ValueError:
                ok = False
            if not ok:
                what = "empty" if text == "" else "not a finite number"
                raise ValueError(f"{path}: line {line}, column {col!r}: {text!r} is {what}")
    return rows


# Deeper than any file biped-bench writes (a policy.json is 4 levels deep), far below Python's
# recursion limit: a crafted 200,000-deep file is refused with a message, not a RecursionError.
MAX_JSON_DEPTH = 64


def parse_json(text: str | bytes, what: str, allow_nan: bool = False) -> Any:
    """``text`` parsed as JSON, or ValueError naming ``what`` (a file, an option) and the
    problem: not JSON, nested deeper than :data:`MAX_JSON_DEPTH`, or (unless ``allow_nan``)
    a ``NaN``/``Infinity``, which Python's json accepts and JSON itself does not."""
    if isinstance(text, bytes):
        try:
            text = text.decode()
        except UnicodeDecodeError as exc:
            raise ValueError(f"{what}: not UTF-8 text ({exc})") from None
    depth = _nesting_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise ValueError(f"{what}: JSON nested {depth} levels deep (at most {MAX_JSON_DEPTH})")

    def refuse(constant: str) -> float:
        raise ValueError(f"{what}: {constant} is not a JSON number")

    try:
        return json.loads(text, **({} if allow_nan else {"parse_constant": refuse}))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what}: not valid JSON ({exc})") from None
    except RecursionError:  # unreachable after the depth check; kept as the last guard
        raise ValueError(f"{what}: JSON nested too deeply") from None


def _nesting_depth(text: str) -> int:
    """The deepest nesting of ``[`` and ``{`` in JSON ``text``, brackets inside strings skipped."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _fmt(value: Any) -> Any:
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return f"{value:.10g}"
    return value


def save_figure(fig, path: Path, dpi: int = 120) -> Path:
    """Save a matplotlib figure atomically as PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return atomic_write_bytes(path, opaque_png(buf.getvalue()))


def opaque_png(png: bytes) -> bytes:
    """``png`` without its alpha channel where every pixel is opaque (a figure on a white
    face), re-compressed: the same picture in about 10 % fewer bytes."""
    from PIL import Image

    image = Image.open(io.BytesIO(png))
    if image.mode == "RGBA" and image.getchannel("A").getextrema() == (255, 255):
        image = image.convert("RGB")
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=True)
    return out.getvalue()


def prepare_out_dir(out: Path, overwrite: bool = False) -> Path:
    """Make ``out`` ready for a new result; refuse if it holds a finished one (unless told to),
    or cannot be a results folder (:func:`biped_bench.store.paths.check_out_dir`: ValueError)."""
    from biped_bench.store.paths import check_out_dir

    out = check_out_dir(Path(out))
    if (out / MANIFEST).exists() and not overwrite:
        raise ResultExistsError(
            f"{out} already holds a finished result ({MANIFEST}); choose another --out, "
            "or pass --overwrite to replace it")
    if (out / MANIFEST).exists():
        (out / MANIFEST).unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def finish_out_dir(out: Path, command: str, files: Sequence[Path], extra: Mapping[str, Any] | None = None) -> Path:
    """Mark ``out`` finished: write the manifest (the command, the files, when), last."""
    out = Path(out)
    return write_json(out / MANIFEST, {
        "command": command,
        "finished_utc": utc_timestamp(),
        "files": sorted(str(Path(f).relative_to(out)) for f in files),
        **(extra or {}),
    })


class LinkedFileError(ValueError):
    """A file of a shared folder that is a symbolic link (or not a regular file): it could point
    anywhere on this machine, so it is neither read nor written through."""


def read_regular_file(path: Path, limit: int | None = None) -> bytes:
    """The bytes of the regular file ``path``, opened once without following a link
    (``O_NOFOLLOW``): :class:`LinkedFileError` naming it for a symbolic link or a non-regular
    file (a FIFO, a device), ValueError for one over ``limit`` bytes; other ``OSError``\\ s (not
    found, unreadable) as raised."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise LinkedFileError(f"{path}: is a symbolic link; a shared folder's files are read only as "
                                  "regular files (a link could point anywhere on this machine)") from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise LinkedFileError(f"{path}: not a regular file")
        if limit is not None and st.st_size > limit:
            raise ValueError(f"{path}: {st.st_size} bytes, more than the {limit} such a file may have")
        chunks = []
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
    finally:
        os.close(fd)
    return b"".join(chunks)


def utc_timestamp(when: float | None = None) -> str:
    """``when`` (seconds since the epoch; now where None) as ISO 8601 UTC, ``2026-12-21T16:43:54Z``."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(when))
