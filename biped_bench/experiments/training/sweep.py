"""``biped-bench sweep``: a grid of training runs (engines x algorithms x presets x seeds).

Each grid point is one ordinary run folder, ``OUT/ENGINE-ALGO-PRESET-sSEED``, made and trained
by the real ``biped-bench train`` command in a subprocess. The name has no timestamp, so running
the same sweep again finds the same folders: a finished run is skipped (nothing is started and
nothing in its folder is touched), any other run is resumed with ``train --resume`` from its
last checkpoint. Killing a sweep, a worker or a machine therefore loses at most the steps since
each run's last checkpoint; rerun the same command to go on.

A run that fails is retried (each retry a ``--resume``) and, if it still fails, is recorded as
failed with its error: failures are data, and the other runs go on. A run that fails with exit
code 2 (bad input, an unusable run folder) is not retried: it would fail the same way again.

Two executors give the same results layout:

- ``local`` (default): a thread pool of ``workers`` threads (default: the number of cores), each
  launching and waiting on one ``train`` subprocess at a time, on a CPU of its own (an SBX run
  is held to one CPU: worker k's runs to the k-th allowed CPU, round robin);
- ``ray``: one Ray task (``num_cpus=1``) per run, each calling :func:`run_one` on whatever
  node Ray places it. Without ``--address`` a local Ray instance with ``workers`` CPUs is
  started; with ``--address`` (e.g. ``auto`` or ``HEAD:6379``) the sweep joins an existing
  cluster and uses all of its CPUs. **Every node must see the results folder at the same path**
  (a shared filesystem such as NFS), and have the same Python environment with biped-bench
  installed: the runs communicate only through their run folders. A local instance runs its
  workers at normal priority; a cluster's nodes run them at the niceness they were started with
  (Ray's default is 15: start the nodes with ``RAY_worker_niceness=0`` if they are shared), and
  each run records its niceness in ``status.json``.

One sweep writes a results folder at a time: a second sweep into it is refused with the first
one's pid and command (the folder's ``.sweep.lock``), and each run is trained by one process at a
time (its own lock, see :mod:`biped_bench.store.runs`). Each ``train`` runs in the results folder, so
what it records (its command, its log) names paths relative to it.

With ``--tensorboard DIR`` every run, new or resumed, is given ``train --tensorboard DIR`` (as a
path relative to the results folder, where it runs): its events go to
``DIR/ENGINE-ALGO-PRESET-sSEED``, named as its run folder, and a resumed run logs on into the
same sub-folder (with Ray, every node must see DIR at the same path too).

``OUT/sweep.csv`` gets one row per grid point (its status, attempts, wall time, steps and final
evaluation) when the sweep ends, after the rows of earlier sweeps into the same folder (a second
sweep with other seeds adds rows, never drops any); each run's stdout and stderr are appended
to ``OUT/NAME/sweep.log``. A grid one of whose folders holds another run (another step budget,
another ``--set``) or no run is refused before anything is started or written: a finished run
is never trained over, nor called failed. At most :data:`MAX_SEEDS` seeds and :data:`MAX_RUNS`
runs make a grid.

The first SIGTERM (or SIGINT, unless the shell started the sweep with it ignored, as ``&`` does)
stops the sweep: each run is stopped at its next step and stays resumable, sweep.csv is written
and the command exits 130; any later signal is ignored, so the exit status does not depend on
when they come.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import itertools
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NoReturn, Optional

import typer

from biped_bench.process import placement
from biped_bench.store import runs
from biped_bench.agents import BOUNDS_HELP
from biped_bench.store.paths import check_out_dir, command_line, default_out, relative_to
from biped_bench.store.io import utc_timestamp

SWEEP_COLUMNS = ("name", "backend", "algo", "preset", "seed", "status", "attempts", "wall_s", "timesteps",
                 "train_wall_s", "final_return", "final_distance_m", "final_success_rate", "error", "log")
EXECUTORS = ("local", "ray")
LOG_NAME = "sweep.log"
SWEEP_LOCK = ".sweep.lock"
# A grid is trained run by run (a short one takes minutes): more seeds, or runs, than this is a
# typo (0-9999 for 0-9), which would otherwise train until killed.
MAX_SEEDS = 1_000
MAX_RUNS = 1_000
# Exit code of `biped-bench train` for bad input or an unusable run folder: retrying cannot help.
EXIT_BAD_INPUT = 2
# Ray retries a task whose worker process or node died; each retry resumes the run.
RAY_TASK_RETRIES = 3
EXIT_INTERRUPTED = 130
# Failpoint of the signal test: with this set, the sweep sends itself a second SIGTERM while it
# stops (before sweep.csv is written) and a third after saying "interrupted", where a SIGTERM
# once ended it by the default handler (exit -15) instead of 130 on a loaded machine.
SIGNAL_AGAIN_ENV = "BIPED_BENCH_FAILPOINT_SWEEP_SIGNAL_AGAIN"
# ...and with this set, a SIGTERM as the command starts checking its input (before the sweep began).
SIGNAL_AT_START_ENV = "BIPED_BENCH_FAILPOINT_SWEEP_SIGNAL_AT_START"


@dataclass(frozen=True)
class RunSpec:
    """One grid point: an engine, an algorithm, a preset and a seed."""

    backend: str
    algo: str
    preset: str
    seed: int

    @property
    def name(self) -> str:
        """The run folder's name: deterministic, so that a second sweep finds the same folder."""
        return f"{self.backend}-{self.algo}-{self.preset}-s{self.seed}"


# -- the grid ------------------------------------------------------------------------------

def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,2,5"`` -> [0, 2, 5]; ``"3"`` -> [3]; ``"0-2,7"`` too.

    Seeds are non-negative integers; duplicates are dropped, the order is kept. Raises
    ValueError with the accepted forms for anything else.
    """
    forms = "seeds look like 0-4 (a range, both ends included), 0,2,5 (a list) or 3 (one seed)"
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if lo > hi:
                    raise ValueError
                if hi - lo + 1 + len(seeds) > MAX_SEEDS:
                    raise ValueError(f"seeds {text!r} are {hi - lo + 1 + len(seeds):,} seeds: at most {MAX_SEEDS:,} "
                                     "(each seed is a training run)")
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
        except ValueError as exc:
            if "at most" in str(exc):
                raise
            raise ValueError(f"cannot parse seeds {text!r}: {forms}") from None
    if not seeds or min(seeds) < 0 or max(seeds) >= 2 ** 31 or len(seeds) > MAX_SEEDS:
        raise ValueError(f"cannot parse seeds {text!r}: {forms}, from 0 to {2 ** 31 - 1}, at most {MAX_SEEDS:,} of them")
    return list(dict.fromkeys(seeds))


def parse_names(text: str) -> list[str]:
    """``"ddpg,td3"`` -> ["ddpg", "td3"] (stripped, lower-cased, duplicates dropped)."""
    return list(dict.fromkeys(p.strip().lower() for p in str(text).split(",") if p.strip()))


def expand_grid(backends: Iterable[str], algos: Iterable[str], presets: Iterable[str],
                seeds: Iterable[int]) -> list[RunSpec]:
    """Every combination, seed-major, then engine, algorithm, preset (the order of sweep.csv
    and of training): a sweep stopped part-way has as many seeds of every engine and setup, so
    what it finished already compares like with like.

    Names are checked: an unknown engine raises ``UnknownBackendError``, an unknown algorithm or
    preset ``PresetError`` (both ValueErrors whose message lists the valid values); a grid of
    more than :data:`MAX_RUNS` runs a ValueError.
    """
    from biped_bench import agents
    from biped_bench.backends import parse_engine_set

    backends = [parse_engine_set(b) for b in backends]
    algos = [agents.check_algo(a) for a in algos]
    presets, seeds = list(presets), [int(s) for s in seeds]
    for algo, preset in itertools.product(algos, presets):
        agents.resolve(algo, preset, check=False)  # raises for a preset this algorithm does not have
    specs = list(dict.fromkeys(RunSpec(b, a, p, s) for s, b, a, p in itertools.product(seeds, backends, algos, presets)))
    if len(specs) > MAX_RUNS:
        raise ValueError(f"the grid is {len(specs):,} runs ({len(backends)} engines x {len(algos)} algorithms x "
                         f"{len(presets)} presets x {len(seeds)} seeds): at most {MAX_RUNS:,} (each is a training run)")
    return specs


# -- one run -------------------------------------------------------------------------------

_live_children: set[subprocess.Popen] = set()  # train processes of this sweep, to stop on Ctrl-C
_children_lock = threading.Lock()


def _status(run: Path) -> dict[str, Any]:
    """The run's status.json, or {} where it has none (yet) or it is unreadable."""
    try:
        return runs.read_status(run)
    except (OSError, ValueError):
        return {}


def _read_text(path: Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""


def _config_mismatch(run: Path, spec: RunSpec, steps: int, overrides: dict[str, Any]) -> str | None:
    """Why the existing run folder is not this grid point's run (None when it is)."""
    try:
        have = runs.read_config_json(run)["train"]
    except (KeyError, ValueError) as exc:
        return f"its config.json is unreadable ({exc})"
    want = {**asdict(spec), "total_steps": steps, "overrides": overrides}
    if _stopped_on_success_within(run, have, steps):
        # It walked and stopped before either step budget ran out: a finished run of this grid
        # point (the budget only caps the replay buffer, which never filled).
        want["total_steps"] = have.get("total_steps")
    diff = [f"{k} {have.get(k)!r} (sweep: {v!r})" for k, v in want.items() if have.get(k) != v]
    return ", ".join(diff) or None


def _stopped_on_success_within(run: Path, have: dict[str, Any], steps: int) -> bool:
    """Whether the finished run in ``run`` stopped on success before ``steps`` and its own budget."""
    status = _status(run)
    done = status.get("timesteps")
    return (status.get("state") == "finished" and bool(status.get("stopped_on_success"))
            and isinstance(done, int) and done < min(steps, int(have.get("total_steps") or 0)))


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
    package_root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([package_root, *filter(None, [env.get("PYTHONPATH")])])
    return env


def _train_command(spec: RunSpec, run: Path, steps: int, overrides: Sequence[str], train_args: Sequence[str],
                   resume: bool, tensorboard: Path | None = None) -> list[str]:
    """The ``train`` command of a grid point, to run in the results folder (``run.parent``).

    ``tensorboard``: the sweep's ``--tensorboard`` folder, given to new and resumed runs alike
    (a run does not record it), relative to the results folder: the command is written into the
    run's sweep.log and config.json, which hold no absolute path."""
    base = [sys.executable, "-m", "biped_bench.cli", "train"]
    if tensorboard is not None:
        base += ["--tensorboard", relative_to(tensorboard, run.parent)]
    if resume:
        return [*base, "--resume", run.name, "--no-progress"]
    sets = [x for item in overrides for x in ("--set", item)]
    return [*base, "--backend", spec.backend, "--algo", spec.algo, "--preset", spec.preset, "--seed", str(spec.seed),
            "--steps", str(steps), "--out", ".", "--name", run.name, *sets, *train_args, "--no-progress"]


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


def _row(spec: RunSpec, run: Path, status: str, attempts: int, wall_s: float, error: str = "") -> dict[str, Any]:
    st = _status(run)
    final = st.get("final_eval") or {}

    def num(key: str) -> float | str:
        return float(final[key]) if final.get(key) not in (None, "") else ""

    return {**asdict(spec), "name": spec.name, "status": status, "attempts": attempts, "wall_s": round(wall_s, 3),
            "timesteps": st.get("timesteps", ""), "train_wall_s": st.get("wall_s", ""),
            "final_return": num("return"), "final_distance_m": num("distance_m"),
            "final_success_rate": num("success_rate"),
            # Paths in sweep.csv are relative to its folder (the run's parent): it travels.
            "error": " ".join(error.replace(f"{run.parent.absolute()}{os.sep}", "").split()),
            "log": f"{run.name}/{LOG_NAME}" if (run / LOG_NAME).exists() else ""}


def _is_debris(run: Path) -> bool:
    """A folder left by a ``train`` killed between making it and writing config.json and status.json."""
    return run.is_dir() and not runs.is_run(run) and all(
        p.name == LOG_NAME or (p.name.startswith(".") and p.name.endswith(".tmp")) for p in run.iterdir())


class SweepRefusedError(ValueError):
    """A grid this results folder cannot take (a folder of its holds another run, its sweep.csv
    is unreadable): refused before anything is started or written."""


def _refusal(spec: RunSpec, run: Path, steps: int, overrides: dict[str, Any]) -> str | None:
    """Why ``run`` (grid point ``spec``'s folder) holds something this sweep must not train
    (None when it is missing, debris, or this grid point's run)."""
    if not run.exists() or _is_debris(run):
        return None
    if not runs.is_run(run):
        return f"{run} exists but is not a run folder (no config.json and status.json); move it away"
    mismatch = _config_mismatch(run, spec, steps, overrides)
    if mismatch:
        return f"{run} holds a different run: {mismatch}; use another --out"
    return None


def check_grid(specs: Sequence[RunSpec], out: Path, steps: int, overrides: Sequence[str] = ()) -> None:
    """SweepRefusedError naming the grid points whose folders in ``out`` hold another run (or
    no run), before anything is made: a finished run of another configuration is never
    trained over, nor called failed in sweep.csv."""
    from biped_bench import agents

    parsed = agents.parse_overrides(list(overrides))
    problems = [p for spec in specs if (p := _refusal(spec, Path(out) / spec.name, steps, parsed))]
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise SweepRefusedError(f"{_plural(len(problems), 'grid point')} of {len(specs)} cannot be trained in {out}: "
                                + "; ".join(problems[:3]) + more)


def _earlier_rows(out: Path) -> list[dict[str, Any]]:
    """The rows of ``out/sweep.csv`` written by earlier sweeps ([] where there is none), kept for
    the runs this sweep does not train: sweep.csv lists every run the folder's sweeps planned.
    SweepRefusedError for a sweep.csv that cannot be read (rewriting it would lose it)."""
    from biped_bench.store.io import read_csv

    path = Path(out) / "sweep.csv"
    if not path.exists():
        return []
    try:
        rows = read_csv(path, ("name",))
    except ValueError as exc:
        raise SweepRefusedError(f"{exc}; move it away to sweep into {out}") from None
    return [{c: r.get(c) or "" for c in SWEEP_COLUMNS} for r in rows]


def _merged(earlier: Sequence[dict[str, Any]], now: dict[str, dict[str, Any]],
            specs: Sequence[RunSpec]) -> list[dict[str, Any]]:
    """sweep.csv's rows: the earlier rows in their order, each replaced by this sweep's row of
    the same run, then this grid's new runs in grid order."""
    names = {r["name"] for r in earlier}
    return [now.get(r["name"], r) for r in earlier] + [now[s.name] for s in specs if s.name not in names]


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
    from biped_bench import agents

    out = Path(out)
    run = out / spec.name
    t0 = time.perf_counter()
    if run.exists() and not _is_debris(run):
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
    attempts = 0
    while True:
        attempts += 1
        earlier_log = ""
        if _is_debris(run):
            # `train --name` refuses an existing folder, and there is nothing in it to resume:
            # start the run anew, keeping what its log said.
            earlier_log = _read_text(run / LOG_NAME)
            shutil.rmtree(run)
        cmd = _train_command(spec, run, steps, overrides, train_args, resume=runs.is_run(run), tensorboard=tensorboard)
        started = time.time()
        when = utc_timestamp(started)
        header = (f"{earlier_log}== biped-bench sweep: attempt {attempts} of {retries + 1}, {when}, "
                  f"host {os.uname().nodename}: {' '.join(cmd[2:])}\n")
        rc, tail = _attempt(cmd, run, header)
        if rc == 0:
            return _row(spec, run, "finished", attempts, time.perf_counter() - t0)
        error = _error_text(rc, tail, _status(run), started, run)
        if stop is not None and stop.is_set():
            return _row(spec, run, "interrupted", attempts, time.perf_counter() - t0,
                        "the sweep was interrupted; the run resumes from its last checkpoint in the next sweep")
        if rc == EXIT_BAD_INPUT or attempts > retries:
            return _row(spec, run, "failed", attempts, time.perf_counter() - t0,
                        f"{error} (exit code {rc}, attempt {attempts})")


# -- stopping on a signal ------------------------------------------------------------------

# Whether the sweep has begun (sweep(), under its lock): before it nothing is made, and a stop
# signal ends the command at once.
_sweeping = threading.Event()


def _stop_signals() -> list[signal.Signals]:
    """SIGTERM, and SIGINT unless it is ignored: a sweep started in the background (a shell's
    ``&``) inherits SIGINT ignored, and a Ctrl-C meant for the foreground must not stop it."""
    from biped_bench.process.interrupt import stop_signals

    if signal.getsignal(signal.SIGINT) is _on_stop_signal:  # installed already: both are ours
        return [signal.SIGTERM, signal.SIGINT]
    return stop_signals()


def _on_stop_signal(signum: int, frame: object) -> None:
    """The first stop signal stops the sweep (KeyboardInterrupt; before it began: exit 130 at
    once, nothing was made); every later one is ignored, to the process's end. A second
    SIGTERM used to meet the default handler, restored as the command exited, and turn its
    exit status 130 into -15 (or cut sweep.csv's write): one stop, one outcome, whatever the
    timing."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        if signal.getsignal(sig) is _on_stop_signal:
            signal.signal(sig, signal.SIG_IGN)
    if not _sweeping.is_set():
        sys.stderr.write(f"interrupted (signal {signum}) before the sweep began: nothing was started or written\n")
        sys.stderr.flush()
        os._exit(EXIT_INTERRUPTED)
    raise KeyboardInterrupt(f"signal {signum}")


def catch_stop_signals() -> None:
    """From now on SIGTERM (and SIGINT, unless ignored) stop this process's sweep with exit
    status 130 (see :func:`_on_stop_signal`). Main thread only (signals arrive there)."""
    if threading.current_thread() is threading.main_thread():
        for sig in _stop_signals():
            signal.signal(sig, _on_stop_signal)


@contextlib.contextmanager
def _stoppable() -> Iterator[None]:
    """The sweep itself: a stop signal raises KeyboardInterrupt inside. Handlers installed here
    (a caller other than the command) are put back when the block ends without a stop; after a
    stop the signals stay ignored (the caller is on its way out)."""
    main = threading.current_thread() is threading.main_thread()
    previous = {sig: signal.getsignal(sig) for sig in _stop_signals()} if main else {}
    catch_stop_signals()
    _sweeping.set()
    stopped = False
    try:
        yield
    except KeyboardInterrupt:
        stopped = True
        raise
    finally:
        _sweeping.clear()
        if main and not stopped:
            for sig, handler in previous.items():
                if handler is not None:
                    signal.signal(sig, handler)


def _signal_again_failpoint() -> None:
    """With :data:`SIGNAL_AGAIN_ENV` set: a SIGTERM to this process, now."""
    if os.environ.get(SIGNAL_AGAIN_ENV):
        os.kill(os.getpid(), signal.SIGTERM)


# -- the live summary ----------------------------------------------------------------------

class _Summary:
    """Runs done / running / failed / queued, aggregate steps/s and time left, on stderr.

    Progress is read from the runs' own status.json (written at every checkpoint), so it works
    the same for threads here and Ray tasks on other machines sharing the folder.
    """

    def __init__(self, specs: Sequence[RunSpec], out: Path, steps: int, enabled: bool) -> None:
        from biped_bench.process.console import make_console
        from rich.live import Live

        self.specs, self.out, self.steps = list(specs), out, steps
        self.console = make_console(stderr=True)
        self.enabled = enabled and self.console.is_terminal
        self.t0 = time.time()
        self.rows: dict[str, dict[str, Any]] = {}
        self.start_steps = sum(self._steps_of(s) for s in self.specs)
        self.live = Live(console=self.console, refresh_per_second=2, transient=False) if self.enabled else None

    def _steps_of(self, spec: RunSpec) -> int:
        st = _status(self.out / spec.name)
        try:
            return int(st.get("timesteps") or 0)
        except (TypeError, ValueError):
            return 0

    def _started(self, spec: RunSpec) -> bool:
        # Started in this sweep: its log or status written since the sweep began.
        for f in (LOG_NAME, runs.STATUS):
            try:
                if (self.out / spec.name / f).stat().st_mtime >= self.t0 - 1.0:
                    return True
            except OSError:
                pass
        return False

    def __enter__(self) -> "_Summary":
        if self.live is not None:
            self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.live is not None:
            self.refresh()
            self.live.__exit__(*exc)

    def done(self, row: dict[str, Any]) -> None:
        """Record a finished grid point and say so in one line."""
        self.rows[row["name"]] = row
        style = {"finished": "green", "skipped": "dim", "failed": "bold red"}.get(row["status"], "yellow")
        extra = f": {row['error']}" if row["error"] else ""
        n = row["attempts"]
        self.console.print(f"[{len(self.rows)}/{len(self.specs)}] {row['name']} [{style}]{row['status']}[/] "
                           f"({n} attempt{'' if n == 1 else 's'}, {row['wall_s']:.0f} s){extra}", highlight=False)
        self.refresh()

    def refresh(self) -> None:
        if self.live is None:
            return
        from rich.table import Table
        from rich.text import Text

        now_steps, target, running = 0, 0, []
        for spec in self.specs:
            n = self._steps_of(spec)
            now_steps += n
            row = self.rows.get(spec.name)
            target += n if row and row["status"] == "failed" else self.steps
            if row is None and self._started(spec):
                running.append((spec.name, n))
        elapsed = max(time.time() - self.t0, 1e-9)
        rate = (now_steps - self.start_steps) / elapsed
        failed = sum(r["status"] == "failed" for r in self.rows.values())
        queued = len(self.specs) - len(self.rows) - len(running)
        left = f"~{_duration((target - now_steps) / rate)} left" if rate > 0 else "time left: after the first checkpoints"
        line = (f"sweep: {len(self.rows)}/{len(self.specs)} done ({failed} failed), {len(running)} running, "
                f"{queued} queued; {rate:,.0f} steps/s; {left}")
        if not running:
            self.live.update(Text(line))
            return
        table = Table(title=line, title_justify="left")
        table.add_column("running")
        table.add_column("steps (last checkpoint)", justify="right")
        for name, n in running:
            table.add_row(name, f"{n:,} / {self.steps:,}")
        self.live.update(table)


def _duration(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s" if m else f"{s}s"


# -- executors -----------------------------------------------------------------------------

def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _failed_row(spec: RunSpec, out: Path, status: str, error: str) -> dict[str, Any]:
    return _row(spec, out / spec.name, status, 0, 0.0, error)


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


def check_randomized(engines: Sequence[str], ranges: Sequence[Any], solver: str | None = None) -> None:
    """ValueError naming the engine (or set) of the grid that has none of a randomised setting,
    before any run starts (DART-only runs cannot randomise contact_timeconst_s; a set with one
    engine that has it can)."""
    from biped_bench.env.randomize import lacking

    for e in engines:
        problem = lacking(e.split("+"), ranges, solver)
        if problem:
            raise ValueError(f"{problem}; sweep {e} without it, apart")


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


def sweep(specs: Sequence[RunSpec], out: Path, steps: int, overrides: Sequence[str] = (),
          train_args: Sequence[str] = (), workers: int | None = None, executor: str = "local",
          address: str | None = None, retries: int = 2, live: bool = True,
          tensorboard: Path | None = None) -> list[dict[str, Any]]:
    """Bring every grid point in ``specs`` to finished; writes ``out/sweep.csv``; returns its rows.

    ``steps``: environment steps per run; ``overrides``: ``key=value`` preset fields for every
    run; ``train_args``: further ``biped-bench train`` options for new runs; ``workers``: runs at
    a time (default: the cores here; with a Ray ``address``, the cluster's CPUs decide);
    ``live``: show the live summary on stderr when it is a terminal; ``tensorboard``: a folder
    for every run's TensorBoard events, one sub-folder per run. On Ctrl-C the runs are
    stopped at their next step (their folders stay resumable), sweep.csv is written with what
    is known, and KeyboardInterrupt is re-raised.

    sweep.csv keeps the rows of earlier sweeps into ``out`` (another seed list adds rows, never
    drops them); this sweep's rows replace those of the same runs. A grid whose folders hold
    other runs, or a ``out`` whose sweep.csv is unreadable, raises SweepRefusedError before
    anything is started or written.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}: valid executors are {', '.join(EXECUTORS)}")
    out = Path(out).resolve()  # workers (threads here, Ray tasks elsewhere) may not share our cwd
    check_grid(specs, out, steps, overrides)
    _earlier_rows(out)  # refused before the folder is made
    out.mkdir(parents=True, exist_ok=True)
    workers = workers or default_workers()
    call_args = {"steps": steps, "overrides": list(overrides), "train_args": list(train_args), "retries": retries,
                 # absolute: made relative to each run's results folder when its command is made
                 "tensorboard": Path(tensorboard).absolute() if tensorboard is not None else None}
    summary = _Summary(specs, out, steps, live)
    with _stoppable(), runs.locked(out, command_line(), name=SWEEP_LOCK, doing="written by a sweep"):
        return _sweep_locked(specs, out, workers, executor, address, call_args, summary)


def _sweep_locked(specs: Sequence[RunSpec], out: Path, workers: int, executor: str, address: str | None,
                  call_args: dict[str, Any], summary: "_Summary") -> list[dict[str, Any]]:
    """This grid's rows (grid order); writes sweep.csv, earlier sweeps' rows kept."""
    check_grid(specs, out, call_args["steps"], call_args["overrides"])  # again, under the lock
    earlier = _earlier_rows(out)
    earlier_of = {r["name"]: r for r in earlier}
    rows: dict[str, dict[str, Any]] = {}  # filled as runs end, so an interruption keeps what is known
    try:
        with summary:
            if executor == "local":
                _run_local(specs, out, lambda spec, stop: run_one(spec, out, stop=stop, **call_args),
                           workers, summary, rows)
            else:
                _run_ray(specs, out, call_args, workers, address, summary, rows)
    finally:
        ordered = [rows.get(s.name) or _not_reached(s, out, earlier_of.get(s.name)) for s in specs]
        from biped_bench.store.io import write_csv

        write_csv(out / "sweep.csv", _merged(earlier, {r["name"]: r for r in ordered}, specs), SWEEP_COLUMNS)
    return ordered


def _not_reached(spec: RunSpec, out: Path, earlier: dict[str, Any] | None) -> dict[str, Any]:
    """The row of a grid point an interrupted sweep did not get to: its earlier row if it has
    one (nothing of it changed), "skipped" for a finished run, else "interrupted"."""
    if earlier is not None:
        return earlier
    if _status(out / spec.name).get("state") == "finished":
        return _row(spec, out / spec.name, "skipped", 0, 0.0)
    return _failed_row(spec, out, "interrupted", "the sweep was interrupted before this run ended")


def sweep_args(backends: str, algo: str, preset: str, seeds: str, steps: int, out: Path, *, eval_every: int,
               eval_episodes: int | None = None, workers: int | None = None, stop_on_success: bool = True,
               overrides: Sequence[str] = ()) -> list[str]:
    """The ``biped-bench sweep`` arguments for one algorithm and preset (for bench and transfer --train)."""
    args = ["sweep", "--backends", backends, "--algos", algo, "--presets", preset, "--seeds", seeds,
            "--steps", str(steps), "--out", str(out), "--eval-every", str(eval_every)]
    if eval_episodes is not None:
        args += ["--eval-episodes", str(eval_episodes)]
    if workers:
        args += ["--workers", str(workers)]
    if stop_on_success:
        args += ["--stop-on-success"]
    for item in overrides:
        args += ["--set", item]
    return args


# -- the Python API ------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepSpec:
    """A sweep as ``biped-bench sweep`` takes it: the grid's names as its options' texts
    (engines, algorithms and presets comma-separated, engines of one run joined by ``+``; seeds
    as ``0-4``, ``0,2,5`` or ``3``), and the options of every run."""

    out: Path  # the results folder: one run folder per grid point, and sweep.csv
    backends: str = "all"
    algos: str = "ddpg"
    presets: str = "paper"
    seeds: str = "0-4"
    steps: int = 200_000  # environment steps (50 Hz control steps) per run
    workers: int | None = None  # runs at a time (default: the cores here; a Ray cluster's CPUs with address)
    executor: str = "local"  # "local" (subprocesses here) or "ray" (one Ray task per run)
    address: str | None = None  # the Ray cluster to join (default: start a local one)
    retries: int = 2  # retries of a failed run, each a resume
    overrides: tuple[str, ...] = ()  # "key=value" preset fields for every run (train --set)
    eval_every: int = 10_000  # steps between evaluations
    eval_episodes: int = 5
    checkpoint_every: int = 20_000
    stop_on_success: bool = False
    success_rule: str = "eval"
    randomize: tuple[str, ...] = ()  # "NAME=LO:HI" (train --randomize)
    tensorboard: Path | None = None  # one TensorBoard sub-folder per run in it

    def train_args(self) -> list[str]:
        """The further ``biped-bench train`` options of every new run."""
        from biped_bench.env.randomize import parse_ranges

        randomized = [r.as_text() for r in parse_ranges(list(self.randomize))]
        return ["--eval-every", str(self.eval_every), "--eval-episodes", str(self.eval_episodes),
                "--checkpoint-every", str(self.checkpoint_every), *(["--stop-on-success"] if self.stop_on_success else []),
                *(["--success-rule", self.success_rule] if self.success_rule != "eval" else []),
                *[x for r in randomized for x in ("--randomize", r)]]


@dataclass(frozen=True)
class SweepResult:
    """A sweep's end: this grid's sweep.csv rows (grid order), the files written, the counts."""

    out: Path
    rows: list[dict[str, Any]]
    files: list[Path]
    counts: dict[str, int]  # status -> runs (finished, skipped, failed, interrupted)
    wall_s: float  # this sweep's wall-clock (s)

    @property
    def failed(self) -> int:
        """How many runs failed (the command then exits 1)."""
        return self.counts.get("failed", 0)


def plan(spec: SweepSpec) -> list[RunSpec]:
    """Every input of ``spec`` checked, before anything is made or started; the grid's runs.

    ValueError with the message the command prints (an unknown engine, algorithm, preset or
    field; seeds that do not parse; an empty grid; a bad executor, ``--address`` or
    ``--out``); :class:`SweepRefusedError` for a folder of the grid that holds another run."""
    from biped_bench import agents
    from biped_bench.backends import parse_backends
    from biped_bench.env.randomize import parse_ranges, solver_of

    if spec.tensorboard is not None:
        agents.require_tensorboard()  # first: the checks below import SB3, which takes seconds
        check_out_dir(spec.tensorboard, "--tensorboard")
    backends, overrides = spec.backends, list(spec.overrides)
    engines = parse_backends(backends) if "+" not in backends else parse_names(backends)
    if spec.success_rule not in runs.SUCCESS_RULES:
        raise ValueError(f"unknown success rule {spec.success_rule!r}: valid are {', '.join(runs.SUCCESS_RULES)}")
    algo_list = list(agents.ALGORITHMS) if spec.algos.strip().lower() == "all" else parse_names(spec.algos)
    parsed = agents.parse_overrides(overrides)
    for algo, preset in itertools.product(algo_list, parse_names(spec.presets)):
        agents.resolve(algo, preset, parsed)
    specs = expand_grid(engines, algo_list, parse_names(spec.presets), parse_seeds(spec.seeds))
    check_randomized(engines, parse_ranges(list(spec.randomize)), solver_of(parsed.get("env")))
    _check_executor(spec, specs)
    check_out_dir(spec.out)
    check_grid(specs, Path(spec.out).resolve(), spec.steps, overrides)  # sweep() checks again, under the lock
    _earlier_rows(Path(spec.out).resolve())
    return specs


def _check_executor(spec: SweepSpec, specs: Sequence[RunSpec]) -> None:
    """ValueError for an empty grid, an unknown executor, an address without Ray or Ray missing."""
    if not specs:
        raise ValueError("the grid is empty: give at least one engine, algorithm, preset and seed")
    if spec.executor not in EXECUTORS:
        raise ValueError(f"unknown executor {spec.executor!r}: valid executors are {', '.join(EXECUTORS)}")
    if spec.address and spec.executor != "ray":
        raise ValueError("--address is for --executor ray")
    if spec.executor == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError("--executor ray needs Ray: pip install 'biped-bench[ray]'")


def run(spec: SweepSpec, grid: Sequence[RunSpec] | None = None, live: bool = True) -> SweepResult:
    """Bring every run of ``spec``'s grid to finished (see :func:`sweep`); the notebook's
    ``biped-bench sweep``. ``grid``: the runs :func:`plan` returned (planned here if None).
    Raises what :func:`plan` raises, :class:`~biped_bench.store.runs.RunLockedError` when
    another sweep writes the folder, KeyboardInterrupt on a stop signal (sweep.csv written);
    a failed run is a row, not an exception (see :attr:`SweepResult.failed`)."""
    specs = list(grid) if grid is not None else plan(spec)
    t0 = time.perf_counter()
    rows = sweep(specs, spec.out, spec.steps, list(spec.overrides), spec.train_args(), spec.workers, spec.executor,
                 spec.address, spec.retries, live=live, tensorboard=spec.tensorboard)
    counts = dict(collections.Counter(r["status"] for r in rows))
    return SweepResult(out=Path(spec.out), rows=rows, files=[Path(spec.out) / "sweep.csv"], counts=counts,
                       wall_s=time.perf_counter() - t0)


# -- the command ---------------------------------------------------------------------------

def results_table(rows: Sequence[dict[str, Any]], title: str):
    """A rich table of sweep.csv's main columns."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("run", "status", "attempts", "wall (s)", "steps", "final return", "distance (m)", "success", "error"):
        table.add_column(col, justify="left" if col in ("run", "status", "error") else "right")
    style = {"finished": "green", "skipped": "dim", "failed": "bold red"}
    for r in rows:
        def fmt(key: str, spec: str) -> str:
            return format(r[key], spec) if isinstance(r[key], (int, float)) else str(r[key])

        table.add_row(r["name"], f"[{style.get(r['status'], 'yellow')}]{r['status']}[/]", str(r["attempts"]),
                      fmt("wall_s", ".0f"), str(r["timesteps"]), fmt("final_return", ".1f"),
                      fmt("final_distance_m", ".2f"), fmt("final_success_rate", ".0%"), r["error"])
    return table


def sweep_command(
    backends: str = typer.Option("all", help="Engines, comma-separated, or 'all' (pybullet, mujoco, dart). Join engines with '+' for a run that trains in several: 'pybullet+mujoco,pybullet+dart,mujoco+dart' is leave-one-out."),
    algos: str = typer.Option("ddpg", help="Algorithms, comma-separated: ddpg, td3, sac (or 'all')."),
    presets: str = typer.Option("paper", help="Presets, comma-separated (biped_bench/agents/presets.json): paper, fast."),
    seeds: str = typer.Option("0-4", help=f"Seeds: a range '0-4' (both ends included), a list '0,2,5' or one '3'; at most {MAX_SEEDS:,} seeds, and a grid of at most {MAX_RUNS:,} runs."),
    steps: int = typer.Option(200_000, min=1, help="Environment steps (50 Hz control steps) per run."),
    out: Path = typer.Option(default_out("sweep"), help="Results folder: one run folder per grid point, and sweep.csv."),
    workers: Optional[int] = typer.Option(None, min=1, help="Runs at a time (default: the number of cores). With --address, the cluster's CPUs decide."),
    executor: str = typer.Option("local", help="'local' (subprocesses on this machine) or 'ray' (one Ray task per run)."),
    address: Optional[str] = typer.Option(None, help="Ray cluster to join, e.g. 'auto' or 'HEAD:6379' (default: start a local one). Needs a results folder shared by every node."),
    retries: int = typer.Option(2, min=0, help="Retries of a failed run, each resuming it from its last checkpoint."),
    set_: list[str] = typer.Option([], "--set", help="Override a preset field in every run: --set batch_size=128 --set 'net_arch=[64,64]'. " + BOUNDS_HELP),
    eval_every: int = typer.Option(10_000, min=1, help="Steps between deterministic evaluations (at the next episode end)."),
    eval_episodes: int = typer.Option(5, min=1, help="Episodes per evaluation."),
    checkpoint_every: int = typer.Option(20_000, min=1, help="Steps between checkpoints (at the next episode end)."),
    stop_on_success: bool = typer.Option(False, help="End each run once it walks, by --success-rule."),
    success_rule: str = typer.Option("eval", help="When a run walks: 'eval' (an evaluation's episodes all walk) or 'robust' (then also 9 of 10 fresh episodes in every training engine)."),
    randomize: list[str] = typer.Option([], "--randomize", metavar="NAME=LO:HI", help="Domain randomisation in every run (see 'biped-bench train --help')."),
    tensorboard: Optional[Path] = typer.Option(None, "--tensorboard", metavar="DIR", help="Log every run for TensorBoard into DIR/ENGINE-ALGO-PRESET-sSEED, one sub-folder per run, named as its run folder ('tensorboard --logdir DIR' compares them); resumed runs log on into theirs. Needs pip install 'biped-bench\\[tensorboard]'."),
) -> None:
    """Train every combination of engines x algorithms x presets x seeds; writes OUT/sweep.csv.

    Each grid point is a run folder OUT/ENGINE-ALGO-PRESET-sSEED trained by 'biped-bench train'
    in its own process (one thread each, OMP_NUM_THREADS=1). Run the same command again to go
    on after a crash or a kill: finished runs are skipped untouched, the others resume from
    their last checkpoint. A failing run is retried (--retries, each a resume), then recorded
    as failed with its error while the others go on; the command exits with status 1 if any
    run failed. '--executor ray' runs one Ray task per run, on a local Ray instance or, with
    --address, on a cluster whose nodes all mount OUT at the same path. SIGTERM (or Ctrl-C)
    stops every run resumable and exits 130. --tensorboard DIR
    passes 'train --tensorboard DIR' to every run, new or resumed (see 'biped-bench train
    --help' for the tags).
    """
    from biped_bench.process.console import make_console

    err = make_console(stderr=True)
    catch_stop_signals()  # a stop signal from here on exits 130, whenever it comes
    if os.environ.get(SIGNAL_AT_START_ENV):
        os.kill(os.getpid(), signal.SIGTERM)

    def fail(message: str) -> NoReturn:
        from rich.markup import escape

        # Escaped: rich would take "[ray]" in "pip install 'biped-bench[ray]'" for markup.
        err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
        raise typer.Exit(EXIT_BAD_INPUT)

    spec = SweepSpec(out=out, backends=backends, algos=algos, presets=presets, seeds=seeds, steps=steps,
                     workers=workers, executor=executor, address=address, retries=retries, overrides=tuple(set_),
                     eval_every=eval_every, eval_episodes=eval_episodes, checkpoint_every=checkpoint_every,
                     stop_on_success=stop_on_success, success_rule=success_rule, randomize=tuple(randomize),
                     tensorboard=tensorboard)
    try:  # every input is checked before anything is made or started
        grid = plan(spec)
    except SweepRefusedError as exc:
        fail(f"{exc}; nothing was started or written")
    except ValueError as exc:  # unknown engine, algorithm, preset or field; seeds that do not parse
        fail(str(exc))
    err.print(f"sweep: {len(grid)} run{'' if len(grid) == 1 else 's'} x {steps:,} steps into {out} ({executor}, "
              f"{'cluster CPUs' if address else _plural(workers or default_workers(), 'worker')})", highlight=False)
    try:
        result = run(spec, grid)
    except runs.RunLockedError as exc:  # another sweep writes this folder
        fail(f"{exc}; nothing was started")
    except SweepRefusedError as exc:  # a folder of the grid holds another run: nothing was started or written
        fail(f"{exc}; nothing was started or written")
    except KeyboardInterrupt as exc:  # SIGTERM, or SIGINT unless ignored; any later one is ignored
        err.print(f"[yellow]interrupted[/] ({exc}): {out}/sweep.csv has what is known; every run folder is "
                  "resumable: run the same command again to go on", highlight=False)
        _signal_again_failpoint()  # where a second SIGTERM once ended the process with -15
        raise typer.Exit(EXIT_INTERRUPTED)
    _print_result(result, err)


def _print_result(result: SweepResult, err) -> None:
    """The sweep's table on stdout; exit status 1 (said on stderr) if a run failed."""
    from biped_bench.process.console import make_console

    rows, counts = result.rows, result.counts
    console = make_console()
    console.print(results_table(rows, f"sweep: {len(rows)} runs in {result.wall_s:.0f} s: "
                                      + ", ".join(f"{n} {s}" for s, n in counts.items())))
    console.print(f"wrote {result.out / 'sweep.csv'}", highlight=False)
    if result.failed:
        err.print(f"[bold red]{result.failed} run(s) failed[/]; see the error column of sweep.csv and each "
                  f"run's {LOG_NAME}; rerun the same command to retry them")
        raise typer.Exit(1)
