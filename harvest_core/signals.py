"""SIGTERM ends a command as Ctrl-C does: a process manager's stop (``systemctl stop``, ``docker
stop``, ``kill PID``) reaches the same handlers, so the arm is stopped first, the cycle log gets
its ``run_end`` record, and the command exits 143 (128 + SIGTERM) instead of dying silently.

:func:`sigterm_interrupts` (the command line runs every command inside it) makes SIGTERM raise
:class:`Terminated` in the main thread; it is a ``KeyboardInterrupt``, so what catches Ctrl-C
catches it too. A second SIGTERM while the first is handled ends the process at once (the
controller's watchdog then stops a robot in motion). Commands with their own handler (``train``
saves a checkpoint) install it inside and restore this one after.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread while :func:`sigterm_interrupts` is active."""


def stop_name(exc: BaseException) -> str:
    """What stopped the command, for messages: ``SIGTERM`` or ``Ctrl-C``."""
    return "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C"


def _raise_terminated(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second one ends the process at once
    raise Terminated()


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` inside the block (in the main thread only: elsewhere,
    where no handler can be installed, the block runs as it is)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
