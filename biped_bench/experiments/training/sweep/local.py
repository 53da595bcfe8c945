"""Running a grid point: its ``train`` attempts, each a worker process
(:mod:`biped_bench.experiments.training.worker`) on a CPU of its own, retried as a resume; and the
local executor, a thread pool of such runs."""

from __future__ import annotations

import collections
import concurrent.futures as cf
import itertools
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import biped_bench
from biped_bench.experiments.training.sweep.folder import (LOG_NAME, _failed_row, _is_debris, _read_text,
                                                           _refusal, _row, _status)
from biped_bench.experiments.training.sweep.grid import RunSpec
from biped_bench.process import placement
from biped_bench.store import runs
from biped_bench.store.io import utc_timestamp
from biped_bench.store.paths import command_line, relative_to

# Exit code of `biped-bench train` for bad input or an unusable run folder: retrying cannot help.
EXIT_BAD_INPUT = 2


# Failpoint of the signal test: with this set, the sweep sends itself a second SIGTERM while it
# stops (before sweep.csv is written) and a third after saying "interrupted", where a SIGTERM
# once ended it by the default handler (exit -15) instead of 130 on a loaded machine.
SIGNAL_AGAIN_ENV = "BIPED_BENCH_FAILPOINT_SWEEP_SIGNAL_AGAIN"


_live_children: set[subprocess.Popen] = set()  # train processes of this sweep, to stop on Ctrl-C


_children_lock = threading.Lock()


def _die_with_parent() -> None:
    """In the child, before exec: get SIGTERM when the thread that started us dies.

    A Ray worker killed (or cancelled) mid-run then takes its training process with it (which
    marks the run interrupted) instead of leaving it training on while the retried task resumes
    the same folder. Only an async-signal-safe prctl call runs here.
    """
    if _PRCTL is not None:
        _PRCTL(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG


def _load_prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()


# The CPU of this sweep worker thread (local executor): its runs are held to it (see placement).
_worker = threading.local()


def _claim_cpu(slots: itertools.count, cpus: list[int]) -> None:
    """Give the calling worker thread a CPU of its own (round robin over ``cpus``)."""
    _worker.cpu = cpus[next(slots) % len(cpus)]


def _child_env() -> dict[str, str]:
    from biped_bench import agents

    env = dict(os.environ)
    if getattr(_worker, "cpu", None) is not None:
        env[placement.CPU_ENV] = str(_worker.cpu)
    # One thread per run: parallel runs would otherwise oversubscribe the cores.
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    agents.one_thread_xla(env)  # ...JAX (SBX presets) included, as every biped-bench process does
    # Seeded runs give the same learning curve whatever executor or node runs them.
    env.setdefault("PYTHONHASHSEED", "0")
    # The child runs in the results folder: it imports this biped_bench, installed or not.
    package_root = str(Path(biped_bench.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([package_root, *filter(None, [env.get("PYTHONPATH")])])
    return env


def _train_command(spec: RunSpec, run: Path, steps: int, overrides: Sequence[str], train_args: Sequence[str],
                   resume: bool, tensorboard: Path | None = None) -> list[str]:
    """The ``biped-bench train`` arguments of a grid point (without ``biped-bench``), as typed in
    the results folder (``run.parent``): what its config.json and sweep.log record.

    ``tensorboard``: the sweep's ``--tensorboard`` folder, given to new and resumed runs alike
    (a run does not record it), relative to the results folder: the command is written into the
    run's sweep.log and config.json, which hold no absolute path."""
    base = ["train"]
    if tensorboard is not None:
        base += ["--tensorboard", relative_to(tensorboard, run.parent)]
    if resume:
        return [*base, "--resume", run.name, "--no-progress"]
    sets = [x for item in overrides for x in ("--set", item)]
    return [*base, "--backend", spec.backend, "--algo", spec.algo, "--preset", spec.preset, "--seed", str(spec.seed),
            "--steps", str(steps), "--out", ".", "--name", run.name, *sets, *(train_args or ()), "--no-progress"]


# The ``train`` options a sweep gives its new runs -> (TrainConfig field, type); "flag": no value.
TRAIN_OPTIONS: dict[str, tuple[str, Any]] = {
    "--eval-every": ("eval_every_steps", int), "--eval-every-episodes": ("eval_every_episodes", int),
    "--eval-episodes": ("eval_episodes", int), "--checkpoint-every": ("checkpoint_every_steps", int),
    "--goal-distance": ("goal_distance_m", float), "--stop-on-success": ("stop_on_success", "flag"),
    "--success-rule": ("success_rule", str), "--randomize": ("randomize", list), "--robot": ("robot", str)}


def train_options(train_args: Sequence[str]) -> dict[str, Any]:
    """``train_args`` (``biped-bench train`` options, e.g. ``--eval-every 200``) as TrainConfig
    fields; ValueError naming an option a sweep does not pass on."""
    fields: dict[str, Any] = {}
    words = list(train_args or ())
    while words:
        word = words.pop(0)
        if word not in TRAIN_OPTIONS:
            raise ValueError(f"train option {word!r} cannot be given to a sweep's runs: "
                             f"valid are {', '.join(TRAIN_OPTIONS)}")
        name, kind = TRAIN_OPTIONS[word]
        if kind == "flag":
            fields[name] = True
        elif not words:
            raise ValueError(f"train option {word} needs a value")
        elif kind is list:
            fields.setdefault(name, []).append(words.pop(0))
        else:
            fields[name] = kind(words.pop(0))
    return fields


def _worker_spec(spec: RunSpec, run: Path, steps: int, overrides: Sequence[str], train_args: Sequence[str],
                 resume: bool, tensorboard: Path | None = None) -> tuple[dict[str, Any], list[str]]:
    """The worker's spec of a grid point's attempt (see :mod:`biped_bench.experiments.training.worker`)
    and the ``train`` arguments it stands for (:func:`_train_command`)."""
    argv = _train_command(spec, run, steps, overrides, train_args, resume, tensorboard)
    config = None if resume else {"backend": spec.backend, "algo": spec.algo, "preset": spec.preset,
                                  "seed": spec.seed, "total_steps": steps, **train_options(train_args)}
    board = relative_to(tensorboard, run.parent) if tensorboard is not None else None
    return {"run": run.name, "config": config, "set": list(overrides),
            "command": command_line(argv, cwd=run.parent), "tensorboard": board}, argv


def _worker_command(spec_file: Path) -> list[str]:
    """The worker process of one attempt (no CLI: a spec file)."""
    return [sys.executable, "-m", "biped_bench.experiments.training.worker", str(spec_file)]


def _attempt(cmd: list[str], run: Path, header: str) -> tuple[int, list[str]]:
    """Run one ``train`` process; its output goes to RUN/sweep.log. Returns (exit code, last lines).

    A new run's folder does not exist until ``train`` makes it (and ``train --name`` refuses an
    existing folder), so output is held in memory until the folder appears.
    """
    tail: collections.deque[str] = collections.deque(maxlen=40)
    held: list[str] = []
    log = None

    def emit(line: str | None = None) -> None:
        nonlocal log
        if line is not None:
            held.append(line)
        if log is None and run.is_dir():
            log = open(run / LOG_NAME, "a", encoding="utf-8")
        if log is not None and held:
            log.writelines(held)
            log.flush()
            held.clear()

    emit(header)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            env=_child_env(), cwd=run.parent, text=True, errors="replace", process_group=0,
                            preexec_fn=_die_with_parent if _PRCTL is not None else None)
    with _children_lock:
        _live_children.add(proc)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            tail.append(line.rstrip("\n"))
            emit(line)
        rc = proc.wait()
    finally:
        with _children_lock:
            _live_children.discard(proc)
        if proc.poll() is None:  # we are being torn down: do not leave the run training alone
            proc.terminate()
            proc.wait()
        rc = proc.returncode
        emit(f"== exit code {rc}\n")
        if log is not None:
            log.close()
    return rc, list(tail)


def _error_text(rc: int, tail: list[str], status: dict[str, Any] | None, attempt_started: float,
                run: Path) -> str:
    """The error of a failed attempt: status.json's if this attempt wrote it, else the output's."""
    try:
        fresh = (run / runs.STATUS).stat().st_mtime >= attempt_started - 1.0
    except OSError:
        fresh = False
    if status and status.get("state") == "failed" and status.get("error") and fresh:
        return str(status["error"])
    errors = [line.strip() for line in tail if line.strip().startswith("error:")]
    if errors:
        return errors[-1].removeprefix("error:").strip()
    if rc < 0:
        return f"killed by signal {signal.Signals(-rc).name}"
    lines = [line.strip() for line in tail if line.strip()]
    return " | ".join(lines[-3:]) or f"exit code {rc}"


def run_one(spec: RunSpec, out: Path, steps: int, overrides: Sequence[str] = (), train_args: Sequence[str] = (),
            retries: int = 2, tensorboard: Path | None = None, *,
            stop: threading.Event | None = None) -> dict[str, Any]:
    """Bring grid point ``spec`` to finished, in ``out/spec.name``; returns its sweep.csv row.

    - no folder: ``biped-bench train --name`` (``steps`` environment steps, each ``overrides``
      item as ``--set``, ``train_args`` as further ``train`` options);
    - a finished run: skipped, no process started, nothing touched;
    - any other run (created, running but killed, interrupted, failed): ``train --resume``.

    A non-zero exit is retried up to ``retries`` times, each retry a ``--resume``, except exit
    code 2 (bad input or an unusable folder), which would fail again. ``stop`` set means the
    sweep is being interrupted: no retry. ``tensorboard``: every attempt logs TensorBoard events
    into ``tensorboard/spec.name``. ``wall_s`` in the row is this call's time (s).
    """
    run = Path(out) / spec.name
    t0 = time.perf_counter()
    settled = _settled(spec, run, steps, overrides)
    if settled is not None:
        return settled
    attempts = 0
    while True:
        attempts += 1
        rc, error = _one_attempt(spec, run, steps, overrides, train_args, tensorboard,
                                 f"attempt {attempts} of {retries + 1}")
        if rc == 0:
            return _row(spec, run, "finished", attempts, time.perf_counter() - t0)
        if stop is not None and stop.is_set():
            return _row(spec, run, "interrupted", attempts, time.perf_counter() - t0,
                        "the sweep was interrupted; the run resumes from its last checkpoint in the next sweep")
        if rc == EXIT_BAD_INPUT or attempts > retries:
            return _row(spec, run, "failed", attempts, time.perf_counter() - t0,
                        f"{error} (exit code {rc}, attempt {attempts})")


def _settled(spec: RunSpec, run: Path, steps: int, overrides: Sequence[str]) -> dict[str, Any] | None:
    """The row of a grid point whose folder needs no training (skipped: finished) or must get
    none (failed: another run, or trained by another process); None: train it."""
    from biped_bench import agents

    if not run.exists() or _is_debris(run):
        return None
    # sweep() refuses such a grid before it starts (check_grid); a folder made since is failed here.
    refusal = _refusal(spec, run, steps, agents.parse_overrides(list(overrides)))
    if refusal:
        return _row(spec, run, "failed", 0, 0.0, refusal)
    if _status(run).get("state") == "finished":
        return _row(spec, run, "skipped", 0, 0.0)
    holder = runs.lock_holder(run)
    if holder is not None:  # trained by someone else now: not this sweep's to resume
        return _row(spec, run, "failed", 0, 0.0, f"{run.name} is being trained by another process "
                    f"(pid {holder.get('pid', '?')} on {holder.get('host', '?')}); rerun the sweep once it ends")
    return None


def _one_attempt(spec: RunSpec, run: Path, steps: int, overrides: Sequence[str], train_args: Sequence[str],
                 tensorboard: Path | None, which: str) -> tuple[int, str]:
    """One worker process training grid point ``spec`` (new, or resumed where its folder is a
    run); returns its exit code and, for a failure, its error."""
    import tempfile

    from biped_bench.experiments.training.worker import write_spec

    earlier_log = ""
    if _is_debris(run):
        # A new run's folder must not exist, and there is nothing in it to resume: start the
        # run anew, keeping what its log said.
        earlier_log = _read_text(run / LOG_NAME)
        shutil.rmtree(run)
    spec_json, argv = _worker_spec(spec, run, steps, overrides, train_args, runs.is_run(run), tensorboard)
    started = time.time()
    header = (f"{earlier_log}== biped-bench sweep: {which}, {utc_timestamp(started)}, "
              f"host {os.uname().nodename}: biped-bench {' '.join(argv)}\n")
    with tempfile.TemporaryDirectory(prefix="biped-bench-worker-") as tmp:
        # Named by the run: its process list (ps, /proc) says which run a worker trains.
        spec_file = write_spec(Path(tmp) / f"{run.name}.json", **spec_json)
        rc, tail = _attempt(_worker_command(spec_file), run, header)
    return rc, ("" if rc == 0 else _error_text(rc, tail, _status(run), started, run))


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _signal_again_failpoint() -> None:
    """With :data:`SIGNAL_AGAIN_ENV` set: a SIGTERM to this process, now."""
    if os.environ.get(SIGNAL_AGAIN_ENV):
        os.kill(os.getpid(), signal.SIGTERM)


def _run_local(specs: Sequence[RunSpec], out: Path, call: Callable[..., dict[str, Any]], workers: int,
               summary: _Summary, rows: dict[str, dict[str, Any]]) -> None:
    """Threads, each waiting on one train subprocess at a time; fills ``rows`` (name -> row)."""
    stop = threading.Event()
    pool = cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sweep", initializer=_claim_cpu,
                                 initargs=(itertools.count(), placement.allowed_cpus()))
    futures = {pool.submit(call, spec, stop=stop): spec for spec in specs}
    try:
        pending = set(futures)
        while pending:
            done, pending = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
            for f in done:
                spec = futures[f]
                try:
                    rows[spec.name] = f.result()
                except Exception as exc:  # a bug or an OS error around one run: record it, go on
                    rows[spec.name] = _failed_row(spec, out, "failed", f"{type(exc).__name__}: {exc}")
                summary.done(rows[spec.name])
            summary.refresh()
    except KeyboardInterrupt:
        _signal_again_failpoint()  # a second signal while the sweep stops: ignored
        stop.set()
        for f in futures:
            f.cancel()
        with _children_lock:
            for proc in _live_children:
                proc.send_signal(signal.SIGTERM)  # train marks its run interrupted and exits 130
        for f, spec in futures.items():
            if spec.name not in rows and not f.cancelled():
                try:
                    rows[spec.name] = f.result()
                except Exception as exc:
                    rows[spec.name] = _failed_row(spec, out, "interrupted", f"{type(exc).__name__}: {exc}")
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
