"""Helpers the emulator tests share: a fresh loopback address per emulator, and waiting for a
condition that another link shows a package or two later.

Each test file passes its own last octet, so that files running in one process never share an
address (the second octet follows the process id: parallel runs never collide either).
"""

from __future__ import annotations

import itertools
import os
import time

_counter = itertools.count(1)


def loopback_address(last_octet: int) -> str:
    """A 127.0.0.0/8 address no other emulator of this process has used."""
    return f"127.{os.getpid() % 200 + 20}.{next(_counter)}.{last_octet}"


def eventually(predicate, timeout_s: float, poll_s: float) -> bool:
    """True as soon as ``predicate()`` is; its value at the end of ``timeout_s`` otherwise."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())
