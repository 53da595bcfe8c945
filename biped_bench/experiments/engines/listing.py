"""``biped-bench engines``: the engines registered in the ``biped_bench.backends`` entry-point
group, each with who registers it, its version and whether it loads."""

from __future__ import annotations

import warnings

from rich.markup import escape
from rich.table import Table

from biped_bench.experiments.result import Result


def engine_row(name: str, entry) -> dict:
    """One engine's row: its role (reference, optional, plugin), its provider, its version (None:
    not installed) and its status (rich markup: ok with its class, how to install it, or why it
    fails to load); ``loads`` whether its backend class imports."""
    from biped_bench.backends import BACKEND_NAMES, backend_class, engine_version

    role = "reference" if name in BACKEND_NAMES else ("optional" if entry.builtin else "plugin")
    version = engine_version(name)
    try:
        cls = backend_class(name)
        status, loads = f"[green]ok[/] ({escape(cls.__module__)}.{escape(cls.__qualname__)})", True
    except (ImportError, TypeError) as exc:
        # Not installed: how to install it. Installed but broken: why (the import's own error).
        status = (f"[yellow]not installed[/]: {escape(entry.install_hint)}" if version is None and
                  isinstance(exc, ImportError) else f"[bold red]fails to load[/]: {escape(str(exc.__cause__ or exc))}")
        loads = False
    return {"engine": name, "role": role, "provider": entry.provider, "version": version, "status": status,
            "loads": loads}


def run() -> Result:
    """Every registered engine's row (:func:`engine_row`). Summary: ``warnings`` (what the registry
    warned about, e.g. a plugin's engine left out for a name already taken) and
    ``broken_reference`` (reference engines that do not load)."""
    from biped_bench.backends import registry

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        entries = registry()
    rows = [engine_row(name, entry) for name, entry in entries.items()]
    broken = [r["engine"] for r in rows if r["role"] == "reference" and not r["loads"]]
    return Result(rows, [], {"warnings": [str(w.message) for w in caught], "broken_reference": broken})


def table(result: Result) -> Table:
    table = Table(title="Engines (entry-point group biped_bench.backends)")
    for col in ("engine", "role", "registered by", "version", "status"):
        table.add_column(col)
    for r in result.rows:
        table.add_row(r["engine"], r["role"], escape(r["provider"]), r["version"] or "-", r["status"])
    return table
