"""Where results go by default, and paths written so that a results folder can travel.

No written file holds an absolute path: a results folder is copied, downloaded and shared,
and a path of the machine that made it means nothing elsewhere (and says who made it).
Paths inside a file are relative to the folder of the file that names them; commands are
recorded with their path arguments relative to the working directory they ran in.
"""

from __future__ import annotations

import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

# Every command writes under this git-ignored folder by default (never into the committed
# results/): OUT_ROOT/runs, OUT_ROOT/transfer, ... BIPED_BENCH_OUT moves it.
OUT_ROOT_ENV = "BIPED_BENCH_OUT"
DEFAULT_OUT_ROOT = "out"


def out_root() -> Path:
    """The folder default outputs go to (``out``, or ``$BIPED_BENCH_OUT``)."""
    return Path(os.environ.get(OUT_ROOT_ENV) or DEFAULT_OUT_ROOT)


def default_out(name: str) -> Path:
    """The default output folder of a command: ``out/NAME``."""
    return out_root() / name


def relative_to(path: Path | str, start: Path | str) -> str:
    """``path`` relative to the folder ``start`` (POSIX separators), ``..`` where it must."""
    return Path(os.path.relpath(Path(path).absolute(), Path(start).absolute())).as_posix()


def portable_arg(arg: str, cwd: Path | None = None) -> str:
    """A command-line word with an absolute path made relative to ``cwd`` (options kept)."""
    cwd = Path(cwd or Path.cwd())
    if "=" in arg and arg.startswith("--"):
        key, value = arg.split("=", 1)
        return f"{key}={portable_arg(value, cwd)}"
    if os.path.isabs(arg):
        return relative_to(arg, cwd)
    return arg


def command_line(argv: Sequence[str] | None = None, cwd: Path | None = None) -> str:
    """The command as the user can type it again from the folder it ran in: ``biped-bench ...``
    with every absolute path made relative to ``cwd``."""
    words = list(sys.argv[1:] if argv is None else argv)
    return shlex.join(["biped-bench", *(portable_arg(w, cwd) for w in words)])


def check_out_dir(out: Path, what: str = "--out") -> Path:
    """``out`` if it can be a results folder: not an existing file, not a filesystem root or a
    home folder (a result written there would be mixed into everything else). ValueError else."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{what} {out}: exists and is not a folder")
    resolved = out.resolve()
    if resolved == Path(resolved.anchor) or resolved == Path.home().resolve():
        raise ValueError(f"{what} {out}: is {'the filesystem root' if resolved == Path(resolved.anchor) else 'your home folder'}; "
                         "give a folder of its own, e.g. out/NAME")
    return out
