"""Stopping long commands cleanly: SIGINT and SIGTERM as KeyboardInterrupt.

:func:`interruptible` turns them into KeyboardInterrupt wherever they arrive; inside
:func:`deferred` (a write that must not be cut, e.g. a checkpoint) they are held and raised
as KeyboardInterrupt right after the block.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator


def raise_keyboard_interrupt(signum: int, frame: object) -> None:
    """A signal handler: the signal as KeyboardInterrupt, naming it."""
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def _handled(handler) -> Iterator[None]:
    """SIGINT and SIGTERM go to ``handler`` inside the block, the previous handlers after it.
    Outside the main thread (where signals never arrive) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGINT and SIGTERM raise KeyboardInterrupt inside the block, so that a command stops its
    children and writes what it knows: a command started in the background inherits SIGINT
    ignored, and SIGTERM would otherwise end it without either."""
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
        raise KeyboardInterrupt(f"signal {pending[0]} (held until the checkpoint was written)")
