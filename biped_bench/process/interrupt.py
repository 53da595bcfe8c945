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

A command that checks its input for a while before it begins (a sweep) catches the stop
signals from its start with :func:`catch_stop_signals`: before :func:`stoppable` begins, a stop
signal exits 130 at once (nothing was made); inside, it is a KeyboardInterrupt.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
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


# -- a command that begins after checking its input (a sweep) --------------------------------

EXIT_INTERRUPTED = 130
_begun = threading.Event()  # the command's work has begun: before it, a stop signal exits at once
_what = ["the command"]  # what begins, for the message of a signal before it


def _caught_stop_signals() -> list[int]:
    """The signals :func:`catch_stop_signals` takes: :func:`stop_signals`, or both where its
    handler is installed already (SIGINT then is ours, not inherited ignored)."""
    if signal.getsignal(signal.SIGINT) is _on_stop_signal:
        return [signal.SIGTERM, signal.SIGINT]
    return stop_signals()


def _on_stop_signal(signum: int, frame: object) -> None:
    """The first stop signal stops the command (KeyboardInterrupt; before it began: exit 130 at
    once, nothing was made); every later one is ignored, to the process's end. A second
    SIGTERM used to meet the default handler, restored as the command exited, and turn its
    exit status 130 into -15 (or cut a results file's write): one stop, one outcome, whatever
    the timing."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        if signal.getsignal(sig) is _on_stop_signal:
            signal.signal(sig, signal.SIG_IGN)
    if not _begun.is_set():
        sys.stderr.write(f"interrupted (signal {signum}) before {_what[0]} began: nothing was started or written\n")
        sys.stderr.flush()
        os._exit(EXIT_INTERRUPTED)
    raise KeyboardInterrupt(f"signal {signum}")


def catch_stop_signals(what: str = "the sweep") -> None:
    """From now on SIGTERM (and SIGINT, unless ignored) stop this process's command with exit
    status 130 (see :func:`_on_stop_signal`); ``what`` names it in the message of a signal that
    comes before it began. Main thread only (signals arrive there)."""
    _what[0] = what
    if threading.current_thread() is threading.main_thread():
        for sig in _caught_stop_signals():
            signal.signal(sig, _on_stop_signal)


@contextlib.contextmanager
def stoppable(what: str = "the sweep") -> Iterator[None]:
    """The command's work itself: a stop signal raises KeyboardInterrupt inside. Handlers
    installed here (a caller other than the command) are put back when the block ends without
    a stop; after a stop the signals stay ignored (the caller is on its way out)."""
    main = threading.current_thread() is threading.main_thread()
    previous = {sig: signal.getsignal(sig) for sig in _caught_stop_signals()} if main else {}
    catch_stop_signals(what)
    _begun.set()
    stopped = False
    try:
        yield
    except KeyboardInterrupt:
        stopped = True
        raise
    finally:
        _begun.clear()
        if main and not stopped:
            for sig, handler in previous.items():
                if handler is not None:
                    signal.signal(sig, handler)
