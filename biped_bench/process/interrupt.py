"""Stopping long commands cleanly: SIGINT and SIGTERM as KeyboardInterrupt.

:func:`interruptible` turns them into KeyboardInterrupt wherever they arrive; inside
:func:`deferred` (a write that must not be cut, e.g. a checkpoint) they are held and raised
as KeyboardInterrupt right after the block. Two rules make the outcome the same whatever the
timing:

- a SIGINT the process inherited ignored stays ignored: a shell's ``&`` starts a background
  command so, and a Ctrl-C meant for the foreground must not stop it (SIGTERM still does);
- the first stop signal stops the command, and every later one is ignored: while it writes
  what it knows (a second signal could cut status.json's write) and, in the command line
  (:func:`command_line_process`), to the process's end: a second SIGTERM used to meet the
  default handler, restored as the command exited, and turn its exit status 130 into -15
  after it had said "interrupted". Called from Python (a notebook), the handlers are put back
  when the block ends, so the next Ctrl-C interrupts the notebook as before.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

_STOPS = (signal.SIGINT, signal.SIGTERM)
_stopped = threading.Event()  # a stop signal has come (both are ignored until the block ends)
_exit_after_stop = threading.Event()  # the command line: after a stop, deaf to the process's end


def command_line_process() -> None:
    """Say that this process is the command line, which exits after a stop: from the first stop
    signal on, SIGINT and SIGTERM stay ignored to its end."""
    _exit_after_stop.set()


def stop_signals() -> list[int]:
    """The signals that stop a command here: SIGTERM, and SIGINT unless it is ignored (the
    process inherited it so)."""
    return [signal.SIGTERM] + ([] if signal.getsignal(signal.SIGINT) == signal.SIG_IGN else [signal.SIGINT])


def _ignore_further_stops() -> None:
    _stopped.set()
    for sig in _STOPS:
        signal.signal(sig, signal.SIG_IGN)


def raise_keyboard_interrupt(signum: int, frame: object) -> None:
    """A signal handler: the first stop signal as KeyboardInterrupt, naming it; later ones are
    ignored (see the module docstring)."""
    _ignore_further_stops()
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def _handled(handler) -> Iterator[None]:
    """The stop signals (:func:`stop_signals`) go to ``handler`` inside the block, the previous
    handlers after it (a stopped command line keeps ignoring them). Outside the main thread
    (where signals never arrive), or once stopped, it does nothing."""
    if threading.current_thread() is not threading.main_thread() or _stopped.is_set():
        yield  # no signals here; or stopped already: the rest is ignored
        return
    previous = {sig: signal.signal(sig, handler) for sig in stop_signals()}
    try:
        yield
    finally:
        if not (_stopped.is_set() and _exit_after_stop.is_set()):  # a stopped command line stays deaf
            for sig, old in previous.items():
                signal.signal(sig, old)
            _stopped.clear()


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGTERM (and SIGINT, unless the process inherited it ignored) raise KeyboardInterrupt
    inside the block, so that a command stops its children and writes what it knows: SIGTERM
    would otherwise end it without either."""
    with _handled(raise_keyboard_interrupt):
        yield


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM through the block (a checkpoint write: cut, it leaves no
    checkpoint), then raise KeyboardInterrupt at its end if one came, so the command stops
    right after the block and not inside it."""
    pending: list[int] = []
    with _handled(lambda signum, frame: pending.append(signum)):
        yield
    if pending:  # only when the block ended normally: an error in it goes on as it was
        _ignore_further_stops()
        raise KeyboardInterrupt(f"signal {pending[0]} (held until the checkpoint was written)")
