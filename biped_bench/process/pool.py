"""Jobs in this process or in a pool of processes: evaluations that `transfer` and
`robustness` spread over the cores."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import sys
from typing import Any, Callable, Iterator, Sequence

# Runtimes that run threads of their own once imported: a child forked from a process that holds
# them can deadlock on a lock one of those threads held at the fork (JAX warns so at os.fork; it
# hung a transfer forked from pytest's process, which had trained with SBX).
THREADED_RUNTIMES = ("jax",)


def start_method() -> str:
    """How the pool starts its processes: 'spawn' (a fresh interpreter) once a threaded runtime
    is imported in this process, else the platform's default ('fork' on Linux, which starts
    sooner and keeps every result made so far: DART's FCL contacts depend on memory layout)."""
    if any(name in sys.modules for name in THREADED_RUNTIMES):
        return "spawn"
    return mp.get_start_method(allow_none=False)


def as_completed(fn: Callable[..., Any], calls: Sequence[tuple], workers: int) -> Iterator[tuple[int, Any]]:
    """``(k, fn(*calls[k]))`` for every call, as each finishes: in this process, in order, for one
    worker (or one call), else in a pool of ``workers`` processes started by :func:`start_method`
    (``fn`` and its arguments must pickle). An exception in a call is raised here."""
    if workers <= 1 or len(calls) <= 1:
        for k, args in enumerate(calls):
            yield k, fn(*args)
        return
    context = mp.get_context(start_method())
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(fn, *args): k for k, args in enumerate(calls)}
        for future in cf.as_completed(futures):
            yield futures[future], future.result()
