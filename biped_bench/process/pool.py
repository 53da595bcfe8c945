"""Jobs in this process or in a pool of processes: evaluations that `transfer` and
`robustness` spread over the cores."""

from __future__ import annotations

import concurrent.futures as cf
from typing import Any, Callable, Iterator, Sequence


def as_completed(fn: Callable[..., Any], calls: Sequence[tuple], workers: int) -> Iterator[tuple[int, Any]]:
    """``(k, fn(*calls[k]))`` for every call, as each finishes: in this process, in order, for one
    worker (or one call), else in a pool of ``workers`` processes (``fn`` and its arguments must
    pickle). An exception in a call is raised here."""
    if workers <= 1 or len(calls) <= 1:
        for k, args in enumerate(calls):
            yield k, fn(*args)
        return
    with cf.ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(fn, *args): k for k, args in enumerate(calls)}
        for future in cf.as_completed(futures):
            yield futures[future], future.result()
