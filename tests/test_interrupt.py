"""biped_bench.process.interrupt: one stop signal, one outcome, whatever the timing (real signals, in
child processes of their own)."""

from __future__ import annotations

import signal
import subprocess
import sys

from tests.conftest import ROOT

STOP_THEN_SIGNAL_AGAIN = r"""
import os, signal, sys, time
from biped_bench.process import interrupt
if sys.argv[1] == "cli":
    interrupt.command_line_process()
with interrupt.interruptible():
    try:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.3)
        print("SIGINT went by", flush=True)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
        print("not stopped", flush=True)
    except KeyboardInterrupt as exc:  # as train does: write what it knows, still in the block
        print("stopped by", exc, flush=True)
        with interrupt.deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.3)
        print("wrote what it knows", flush=True)
handler = signal.getsignal(signal.SIGTERM)
print("SIGTERM after:", {signal.SIG_IGN: "ignored", signal.SIG_DFL: "default"}.get(handler, handler), flush=True)
os.kill(os.getpid(), signal.SIGTERM)
time.sleep(0.3)
print("exits 130", flush=True)
sys.exit(130)
"""


def _run(mode: str, sigint_ignored: bool) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", STOP_THEN_SIGNAL_AGAIN, mode], cwd=ROOT, capture_output=True,
                          text=True, timeout=60,
                          preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None)


def test_the_command_line_stops_once_and_exits_130_whatever_comes_after():
    res = _run("cli", sigint_ignored=True)
    # The inherited-ignored SIGINT did nothing; SIGTERM stopped it; the SIGTERMs after it, one
    # inside the write on the way out and one as it exits, were ignored.
    assert res.stdout.splitlines() == ["SIGINT went by", "stopped by signal 15", "wrote what it knows",
                                       "SIGTERM after: ignored", "exits 130"], res.stderr
    assert res.returncode == 130


def test_sigint_stops_a_command_that_did_not_inherit_it_ignored():
    res = _run("cli", sigint_ignored=False)
    assert res.stdout.splitlines()[0] == "stopped by signal 2", res.stdout + res.stderr
    assert res.returncode == 130


def test_called_from_python_the_handlers_are_put_back_after_a_stop():
    res = _run("library", sigint_ignored=True)
    # A notebook's next signal reaches it again: here the default SIGTERM ends the process.
    assert res.stdout.splitlines() == ["SIGINT went by", "stopped by signal 15", "wrote what it knows",
                                       "SIGTERM after: default"], res.stdout + res.stderr
    assert res.returncode == -signal.SIGTERM
