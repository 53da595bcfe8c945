"""Stopping long commands cleanly: SIGINT and SIGTERM as KeyboardInterrupt."""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator


def raise_keyboard_interrupt(signum: int, frame: object) -> None:
    """A signal handler: the signal as KeyboardInterrupt, naming it."""
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGINT and SIGTERM raise KeyboardInterrupt inside the block, so that a command stops its
    children and writes what it knows: a command started in the background inherits SIGINT
    ignored, and SIGTERM would otherwise end it without either. Outside the main thread (where
    signals never arrive) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, raise_keyboard_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
