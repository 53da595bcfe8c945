"""The Ray executor: one Ray task per run, on whatever node Ray places it (every node seeing the
results folder at the same path)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from biped_bench.experiments.training.sweep.folder import _failed_row
from biped_bench.experiments.training.sweep.grid import RunSpec
from biped_bench.experiments.training.sweep.live import _Summary
from biped_bench.experiments.training.sweep.local import run_one

# Ray retries a task whose worker process or node died; each retry resumes the run.
RAY_TASK_RETRIES = 3


def _run_ray(specs: Sequence[RunSpec], out: Path, call_args: dict[str, Any], workers: int, address: str | None,
             summary: _Summary, rows: dict[str, dict[str, Any]]) -> None:
    """One Ray task per run; fills ``rows`` (name -> row)."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"  # before importing ray: no usage report is ever sent
    import ray

    init: dict[str, Any] = {"address": address or None, "include_dashboard": False, "log_to_driver": False}
    if not address:
        init["num_cpus"] = workers  # a local cluster of `workers` CPUs: that many runs at a time
        # Ray runs its workers at niceness 15, and so their training runs: beside anything else
        # busy on the machine (tests, another sweep) they got next to no CPU and ran 5x slower
        # than the local executor's. The runs are the work here, so they run at normal priority.
        os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(**init)
    try:
        # One task per run; Ray places them, one per CPU, and re-runs a task whose worker died
        # (the retried run_one then resumes the run from its last checkpoint).
        task = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES)(run_one)
        refs = {task.remote(spec, out, **call_args): spec for spec in specs}
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
                for ref in ready:
                    spec = refs[ref]
                    try:
                        rows[spec.name] = ray.get(ref)
                    except Exception as exc:  # the task itself failed (node lost, worker died too often)
                        rows[spec.name] = _failed_row(spec, out, "failed", f"{type(exc).__name__}: {exc}")
                    summary.done(rows[spec.name])
                summary.refresh()
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)  # kills the worker; its train process gets SIGTERM
            raise
    finally:
        ray.shutdown()
