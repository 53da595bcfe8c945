"""An SBX run is held to one CPU, so that its learning curve does not depend on the cores.

These tests hold on a busy machine: every test keeps its CPU locks in a folder of its own (the
``private_locks`` fixture), so that a biped-bench run training beside them, or a second copy of
these tests, cannot hold a CPU they expect free; and none needs an idle core (the choice from
load samples is tested on given samples, the reading of /proc/stat under any load).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

from biped_bench.process import placement
from tests.conftest import ROOT, run_cli

CPUS = placement.allowed_cpus()
needs_two_cpus = pytest.mark.skipif(len(CPUS) < 2 or not shutil.which("taskset"),
                                    reason="needs two CPUs (and taskset) to tell placements apart")
# Big enough layers that XLA splits its loops by the allowed CPUs (it leaves small ones whole).
SPRINT = ["--algo", "td3", "--preset", "sprint", "--steps", "500", "--set", "learning_starts=250",
          "--eval-every", "250", "--eval-episodes", "1", "--checkpoint-every", "1000", "--no-progress"]


@pytest.fixture(autouse=True)
def private_locks(tmp_path, monkeypatch) -> dict[str, str]:
    """CPU locks in this test's own folder, for this process and the runs it starts; the
    environment to pass to :func:`placement.one_cpu`."""
    locks = tmp_path / "cpu-locks"
    locks.mkdir()
    monkeypatch.setenv(placement.LOCK_DIR_ENV, str(locks))
    monkeypatch.delenv(placement.CPU_ENV, raising=False)
    return {placement.LOCK_DIR_ENV: str(locks)}


def _on_cpu(cpu: int | None, argv: list[str]) -> list[str]:
    """``argv`` run on CPU ``cpu`` only (None: wherever it may)."""
    return argv if cpu is None else ["taskset", "-c", str(cpu), *argv]


def _actor_params(run) -> list[np.ndarray]:
    import jax

    from biped_bench.agents import algorithm_class

    model = algorithm_class("td3", "sbx").load(run / "model.zip", device="cpu")
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(model.policy.actor_state.params)]


@needs_two_cpus
def test_sbx_run_is_the_same_on_one_cpu_and_on_all(tmp_path):
    """Before runs were held to one CPU, a run under `taskset -c 0` and the same run free to use
    both CPUs had different weights from their first update on. The first compiles into an empty
    compilation cache and the second loads from it: the cache changes nothing either."""
    pytest.importorskip("sbx")
    cmd = [sys.executable, "-m", "biped_bench.cli", "train", "--backend", "mujoco", "--seed", "3", *SPRINT,
           "--out", str(tmp_path)]
    cache = tmp_path / "jax-cache"
    env = {**os.environ, "PYTHONHASHSEED": "0", "BIPED_BENCH_JAX_CACHE": str(cache)}  # no sweep CPU
    for name, cpu in (("pinned", CPUS[0]), ("free", None)):
        res = subprocess.run(_on_cpu(cpu, [*cmd, "--name", name]), cwd=ROOT, env=env, capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        if name == "pinned":
            cached = sorted(p.name for p in cache.iterdir() if p.name.endswith("-cache"))
            assert cached, "the first run left nothing in the compilation cache"
    assert sorted(p.name for p in cache.iterdir() if p.name.endswith("-cache")) == cached  # all hits
    pinned, free = _actor_params(tmp_path / "pinned"), _actor_params(tmp_path / "free")
    assert len(pinned) == len(free) > 0
    for a, b in zip(pinned, free):
        np.testing.assert_array_equal(a, b)
    status = json.loads((tmp_path / "free" / "status.json").read_text())
    assert status["cpu"] in CPUS
    assert json.loads((tmp_path / "pinned" / "status.json").read_text())["cpu"] == CPUS[0]


def test_one_cpu_honours_the_sweep_cpu_and_gives_the_cpus_back(private_locks):
    before = os.sched_getaffinity(0)
    with placement.one_cpu({**private_locks, placement.CPU_ENV: str(CPUS[-1])}) as cpu:
        assert cpu == CPUS[-1]
        assert os.sched_getaffinity(0) == {CPUS[-1]}
    assert os.sched_getaffinity(0) == before
    # A CPU this process may not use is ignored: the idlest allowed one is taken instead.
    with placement.one_cpu({**private_locks, placement.CPU_ENV: str(max(CPUS) + 1000)}) as cpu:
        assert cpu in CPUS
    assert os.sched_getaffinity(0) == before


@needs_two_cpus
def test_a_sweep_cpu_held_by_another_run_gives_way_to_a_free_one(private_locks):
    """Two sweeps of one worker each both ask for the first CPU: the second gets another."""
    held = placement._claim(CPUS[0], private_locks[placement.LOCK_DIR_ENV])  # the other sweep's run
    assert held is not None
    try:
        with placement.one_cpu({**private_locks, placement.CPU_ENV: str(CPUS[0])}) as cpu:
            assert cpu in CPUS and cpu != CPUS[0]
    finally:
        os.close(held)
    with placement.one_cpu({**private_locks, placement.CPU_ENV: str(CPUS[0])}) as cpu:
        assert cpu == CPUS[0]  # free again: the sweep's choice stands


def test_lock_folder_is_the_temp_folder_unless_set(tmp_path):
    assert placement.lock_dir({}) == tempfile.gettempdir()  # machine-wide: every run sees every other
    assert placement.lock_dir({placement.LOCK_DIR_ENV: str(tmp_path / "x")}) == str(tmp_path / "x")
    fd = placement._claim(0, str(tmp_path / "new" / "folder"))  # a folder not there yet is made
    assert fd is not None and (tmp_path / "new" / "folder" / "biped-bench-cpu0.lock").exists()
    os.close(fd)


# Two samples of /proc/stat (user nice system idle iowait irq softirq steal guest guest_nice), 1 s
# apart: cpu0 busy 95 jiffies of 100 (90 user, 3 system, 1 irq, 1 softirq), cpu1 3, cpu2 3, cpu3 40
# (30 of them steal; its 60 idle and 10 iowait jiffies are not busy time).
STAT_BEFORE = """cpu  4000 10 900 90000 300 20 30 100 0 0
cpu0 1000 0 200 20000 100 5 10 0 0 0
cpu1 1000 5 300 25000 50 5 5 0 0 0
cpu2 1000 5 200 25000 50 5 5 0 0 0
cpu3 1000 0 200 20000 100 5 10 100 0 0
intr 123 0 0
ctxt 456
btime 1700000000
"""
STAT_AFTER = """cpu  4100 10 910 90160 310 21 31 130 0 0
cpu0 1090 0 203 20005 100 6 11 0 0 0
cpu1 1002 5 301 25097 50 5 5 0 0 0
cpu2 1001 5 202 25097 50 5 5 0 0 0
cpu3 1007 0 203 20060 110 5 10 130 0 0
intr 789 0 0
ctxt 999
btime 1700000000
"""


def test_busy_time_is_read_per_cpu_from_proc_stat_text():
    before, after = placement.busy_from_stat(STAT_BEFORE), placement.busy_from_stat(STAT_AFTER)
    assert set(before) == {0, 1, 2, 3}  # the all-CPU "cpu" line and the others are no CPU
    assert {c: after[c] - before[c] for c in before} == {0: 95, 1: 3, 2: 3, 3: 40}
    assert placement.busy_from_stat("cpu0 7 1 2 99\n") == {0: 10}  # an old kernel's four fields
    assert placement.busy_from_stat("") == {}


def test_the_idlest_cpu_of_two_samples_is_chosen():
    before, after = placement.busy_from_stat(STAT_BEFORE), placement.busy_from_stat(STAT_AFTER)
    assert placement.rank_by_idleness([0, 1, 2, 3], before, after) == [2, 1, 3, 0]  # tie 1-2: the higher
    assert placement.rank_by_idleness([0, 3], before, after) == [3, 0]  # steal is busy time too
    assert placement.rank_by_idleness([0, 1], before, after)[0] == 1  # the busy core is passed over
    # A CPU missing from a sample (nothing known of it) comes after every measured one.
    assert placement.rank_by_idleness([0, 5], before, after) == [0, 5]
    assert placement.rank_by_idleness([0, 1], {}, {}) == [1, 0]  # no /proc/stat: the higher CPU


@needs_two_cpus
def test_busy_time_of_a_core_running_a_spinner_is_read_from_proc_stat():
    """The real /proc/stat, under whatever load: a core that a spinning process is pinned to is
    busy the whole time (what else runs there shares the core; steal counts as busy), and its
    busy time is that core's alone, not the machine's."""
    hz = os.sysconf("SC_CLK_TCK")
    core = CPUS[0]
    busy = subprocess.Popen(_on_cpu(core, [sys.executable, "-c", "while True: pass"]))
    try:
        time.sleep(0.5)  # started and spinning
        t0, before = time.monotonic(), placement._busy_jiffies()
        time.sleep(1.0)
        after, elapsed = placement._busy_jiffies(), time.monotonic() - t0
        assert busy.poll() is None
    finally:
        busy.kill()
        busy.wait()
    assert set(CPUS) <= set(before) and set(CPUS) <= set(after)
    spent = after[core] - before[core]
    assert 0.7 * elapsed * hz <= spent <= 1.1 * elapsed * hz + 2, (spent, elapsed, hz)
    assert placement.idlest_cpu(CPUS, window_s=0.05) in CPUS


@needs_two_cpus
def test_a_cpu_another_run_holds_is_passed_over(private_locks):
    locks = private_locks[placement.LOCK_DIR_ENV]
    held = placement._claim(CPUS[-1], locks)  # the CPU an idle machine's tie would give
    assert held is not None
    try:
        with placement.one_cpu(private_locks) as cpu:
            assert cpu != CPUS[-1] and cpu in CPUS
            assert placement._claim(cpu, locks) is None  # held by the block...
    finally:
        os.close(held)
    again = placement._claim(cpu, locks)  # ...and let go after it
    assert again is not None
    os.close(again)


@needs_two_cpus
def test_runs_started_at_once_take_different_cpus():
    code = ("import time\nfrom biped_bench.process import placement\n"
            "with placement.one_cpu() as cpu:\n    print(cpu, flush=True)\n    time.sleep(2)\n")
    # os.environ has this test's lock folder (private_locks): the two runs share it, and no other.
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    cpus = [int(p.communicate(timeout=60)[0]) for p in procs]
    assert len(set(cpus)) == 2 and set(cpus) <= set(CPUS)


@needs_two_cpus
def test_sweep_gives_each_worker_a_cpu_of_its_own(tmp_path):
    pytest.importorskip("sbx")
    res = run_cli("sweep", "--backends", "pybullet", "--algos", "td3", "--presets", "sprint", "--seeds", "0,1",
                  "--steps", "300", "--workers", "2", "--out", str(tmp_path),
                  "--set", "learning_starts=100", "--set", "net_arch=[16,16]", "--set", "batch_size=32")
    assert res.returncode == 0, res.stderr + res.stdout
    cpus = {json.loads((tmp_path / f"pybullet-td3-sprint-s{s}" / "status.json").read_text())["cpu"] for s in (0, 1)}
    assert cpus == set(CPUS[:2])
