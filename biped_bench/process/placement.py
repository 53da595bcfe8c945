"""Where a process runs: holding it to one CPU core.

XLA (behind SBX) compiles its loops for the number of CPUs the process may use: with two
allowed CPUs it splits element-wise loops in two, with one it does not, and the two builds
round differently. A seeded SBX run therefore reproduced only on the same CPU placement (a
run pinned with ``taskset`` and the same run unpinned parted at their first update). Holding
every SBX process to one CPU makes its learning curve the same on any core and any machine
with the same instruction set; the run is single-threaded anyway. A run holds a lock file on
its CPU while it trains, so that runs started at the same moment, which all see an idle
machine, still go to different CPUs. The lock files are machine-wide (in the temp folder) so
that every run on the machine sees every other; ``$BIPED_BENCH_LOCK_DIR`` puts them elsewhere
(the tests use a folder of their own, so that a run training beside them cannot interfere).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Iterator

try:
    import fcntl
except ImportError:  # not POSIX: no CPU locks (nor affinity)
    fcntl = None

# Set by a sweep for each of its workers: the CPU a run is held to.
CPU_ENV = "BIPED_BENCH_CPU"
# Where the CPU lock files are (default: the temp folder, shared by every run on the machine).
LOCK_DIR_ENV = "BIPED_BENCH_LOCK_DIR"


def allowed_cpus() -> list[int]:
    """The CPUs this process may run on, in order (all of them where affinity is unknown)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return list(range(os.cpu_count() or 1))


def busy_from_stat(stat: str) -> dict[int, int]:
    """Busy time of each CPU so far (user + nice + system + irq + softirq + steal), in jiffies,
    from the text of ``/proc/stat`` (the "cpuN" lines; the all-CPU "cpu" line is not a CPU)."""
    busy: dict[int, int] = {}
    for line in stat.splitlines():
        name, *fields = line.split() or [""]
        if name.startswith("cpu") and name[3:].isdigit():
            v = [int(x) for x in fields[:8]] + [0] * (8 - len(fields[:8]))  # old kernels: fewer fields
            busy[int(name[3:])] = v[0] + v[1] + v[2] + v[5] + v[6] + v[7]
    return busy


def _busy_jiffies() -> dict[int, int]:
    """:func:`busy_from_stat` of this machine now (empty where there is no ``/proc/stat``)."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            return busy_from_stat(f.read())
    except OSError:
        return {}


def rank_by_idleness(cpus: list[int], before: dict[int, int], after: dict[int, int]) -> list[int]:
    """``cpus``, the one least busy between two :func:`busy_from_stat` samples first.

    Ties go to the higher CPU (CPU 0 tends to carry the system's own interrupts); a CPU missing
    from either sample (nothing known of it) comes after those measured."""
    def key(c: int) -> tuple[bool, int, int]:
        known = c in before and c in after
        return (not known, after[c] - before[c] if known else 0, -c)

    return sorted(cpus, key=key)


def by_idleness(cpus: list[int], window_s: float = 0.1) -> list[int]:
    """``cpus``, the least busy over the next ``window_s`` seconds first (:func:`rank_by_idleness`)."""
    before = _busy_jiffies()
    time.sleep(window_s)
    return rank_by_idleness(cpus, before, _busy_jiffies())


def idlest_cpu(cpus: list[int], window_s: float = 0.1) -> int:
    """The CPU of ``cpus`` that was least busy over the next ``window_s`` seconds."""
    return by_idleness(cpus, window_s)[0]


def lock_dir(environ: dict[str, str] | None = None) -> str:
    """The folder of the CPU lock files: ``$BIPED_BENCH_LOCK_DIR``, else the temp folder."""
    environ = os.environ if environ is None else environ
    return environ.get(LOCK_DIR_ENV) or tempfile.gettempdir()


def _claim(cpu: int, directory: str | None = None) -> int | None:
    """Take CPU ``cpu``'s lock file (in ``directory``, default :func:`lock_dir`) for this process:
    its descriptor, or None if another biped-bench process holds it. The lock goes when the
    descriptor is closed or the process ends, however it ends."""
    if fcntl is None:
        return None
    directory = lock_dir() if directory is None else directory
    path = os.path.join(directory, f"biped-bench-cpu{cpu}.lock")
    try:
        os.makedirs(directory, exist_ok=True)
        fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def choose_cpu(environ: dict[str, str] | None = None) -> tuple[int, int | None]:
    """(the CPU to hold a run to, the descriptor of its lock or None).

    The only allowed CPU if there is one; ``$BIPED_BENCH_CPU`` if it is allowed (a sweep's
    choice) and no other biped-bench run holds it; else the idlest allowed CPU that no other biped-bench run holds (two runs starting
    at once both see an idle machine; the locks keep them apart), or the idlest if all are held.
    ``environ`` (default ``os.environ``) gives both variables: the CPU and the lock folder.
    """
    environ = os.environ if environ is None else environ
    directory = lock_dir(environ)
    cpus = allowed_cpus()
    if len(cpus) == 1:
        return cpus[0], None
    wanted = environ.get(CPU_ENV, "")
    if wanted.isdigit() and int(wanted) in cpus:
        fd = _claim(int(wanted), directory)
        if fd is not None:
            return int(wanted), fd
        # Another biped-bench run holds it (another sweep, whose workers also start at the first
        # CPU, or a run started by hand): a free CPU rather than half of a shared one.
        for cpu in by_idleness(cpus):
            fd = _claim(cpu, directory)
            if fd is not None:
                return cpu, fd
        return int(wanted), None
    ranked = by_idleness(cpus)
    for cpu in ranked:
        fd = _claim(cpu, directory)
        if fd is not None:
            return cpu, fd
    return ranked[0], None


@contextlib.contextmanager
def one_cpu(environ: dict[str, str] | None = None) -> Iterator[int | None]:
    """Hold this process to one CPU (:func:`choose_cpu`) inside the block; gives the CPU, or None
    where affinity cannot be set. The process's CPUs are given back after, so that a caller (a
    test session, a notebook) is not left pinned."""
    try:
        before = os.sched_getaffinity(0)
    except AttributeError:
        yield None
        return
    cpu, lock = choose_cpu(environ)
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError:
        cpu = None
    try:
        yield cpu
    finally:
        if cpu is not None:
            os.sched_setaffinity(0, before)
        if lock is not None:
            os.close(lock)
