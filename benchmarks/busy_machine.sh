#!/usr/bin/env bash
# Run a command (a pytest run) on a busy machine: a CPU hog pinned to every allowed core, and a
# real SBX `biped-bench train` in the background that holds a machine-wide CPU lock, as another
# user's run would. The command's exit status is this script's; the hogs and the run are ended
# after it (only the processes this script started).
#
#   benchmarks/busy_machine.sh .venv/bin/python -m pytest -q
#   benchmarks/busy_machine.sh .venv/bin/python -m pytest -q tests/test_placement.py
#
# PYTHON (default .venv/bin/python) runs the background training; TRAIN_STEPS (default 1000000)
# is long enough that it trains throughout. The background run's folder is a temp folder,
# removed after; its log is shown if it ended early.
set -u
cd "$(dirname "$0")/.."
[ $# -gt 0 ] || { echo "usage: $0 COMMAND [ARG...]   (e.g. $0 .venv/bin/python -m pytest -q)" >&2; exit 2; }
PYTHON=${PYTHON:-.venv/bin/python}
TRAIN_STEPS=${TRAIN_STEPS:-1000000}
work=$(mktemp -d "${TMPDIR:-/tmp}/busy-machine.XXXXXX")
pids=()

cleanup() {
    for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null; done
    for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null; done
    rm -rf "$work"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

cpus=$("$PYTHON" -c 'import os; print(*sorted(os.sched_getaffinity(0)))') || exit 2
# The interpreter itself, not a wrapper (a pyenv shim forks it, and a kill of $! would miss it).
real_python=$("$PYTHON" -c 'import sys; print(sys.executable)')
for cpu in $cpus; do
    if command -v taskset >/dev/null; then
        taskset -c "$cpu" "$real_python" -c 'while True: pass' &
    else
        "$real_python" -c 'while True: pass' &
    fi
    pids+=($!)
done
echo "busy_machine: a hog on each of CPUs $cpus (pids ${pids[*]})"

# A real SBX run (td3/sprint-small: held to one CPU, whose machine-wide lock it takes), with the
# default lock folder whatever this shell has set.
env -u BIPED_BENCH_LOCK_DIR -u BIPED_BENCH_CPU PYTHONHASHSEED=0 "$PYTHON" -m biped_bench.cli train \
    --backend mujoco --algo td3 --preset sprint-small --steps "$TRAIN_STEPS" --no-progress \
    --out "$work" --name background >"$work/train.log" 2>&1 &
train=$!
pids+=($train)
for _ in $(seq 240); do  # until it trains: its status.json names its CPU
    grep -q '"cpu"' "$work/background/status.json" 2>/dev/null && break
    kill -0 "$train" 2>/dev/null || break
    sleep 0.5
done
if ! kill -0 "$train" 2>/dev/null; then
    echo "busy_machine: the background biped-bench train ended before the command started:" >&2
    cat "$work/train.log" >&2
    exit 1
fi
echo "busy_machine: biped-bench train (pid $train) training: $(cat "$work/background/status.json" 2>/dev/null)"

echo "busy_machine: running: $*"
start=$(date +%s)
"$@"
rc=$?
echo "busy_machine: exit status $rc after $(( $(date +%s) - start )) s, on the busy machine"
kill -0 "$train" 2>/dev/null || { echo "busy_machine: (the background run had ended before the command did)"; tail -5 "$work/train.log"; }
exit $rc
