"""Real-time scheduling for control threads (Linux SCHED_FIFO), as a control PC would use.

Opt-in everywhere (``rt_priority=None`` is the default): it needs root or CAP_SYS_NICE and
is silently skipped without it. New threads inherit the policy of the thread that creates
them, which is how the ur_rtde clients' receive threads get it too.
"""

from __future__ import annotations

import gc
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass


def enter_realtime(priority: int | None):
    """Switch the calling thread to SCHED_FIFO at ``priority`` (1..99); returns what
    :func:`leave_realtime` restores, or None when nothing changed."""
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return None
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return old
    except (PermissionError, OSError):
        return None


def leave_realtime(restore) -> None:
    """Undo :func:`enter_realtime`."""
    if restore is not None:
        try:
            os.sched_setscheduler(0, restore[0], restore[1])
        except OSError:
            pass


def realtime_permitted(priority: int = 1) -> bool:
    """Can this process use SCHED_FIFO?"""
    restore = enter_realtime(priority)
    leave_realtime(restore)
    return restore is not None


# --------------------------------------------------------------------------- timing budgets
#
# Measured on the project's machines (2-core AMD EPYC VM, Python 3.11, the emulator and the
# ur_rtde client each in a process of their own, 0-2 CPU-bound processes beside them and other
# jobs sharing the machine): the longest wait for a new state package seen by the 500 Hz
# servoJ stream (``StreamReport.extra["longest_state_gap_s"]``; `harvest bench servo` reports it
# per scheduling class), and the time from injecting a fault to the stream noticing it
# (``detected_at_s`` on the error), 2026-12-17:
#
#   SCHED_FIFO (client and emulator):  longest state gap 4.1-6.1 ms over 16 streams with 2 busy
#                                      processes; protective stop, e-stop and dropped link noticed
#                                      0.8-5.5 ms after injection, a stalled stream 20.2-21.3 ms
#                                      (stall_timeout_s 20 ms)
#   normal scheduling:                 longest state gap 19-98 ms per 1 s stream with 1-2 busy
#                                      processes (median 38 ms)
#
# The budgets below take twice the worst measured gap as the scheduling jitter a cycle may see.
MEASURED_STATE_GAP_S = {True: 0.0061, False: 0.098}
"""Worst measured gap between state packages [s], with SCHED_FIFO (True) and without (False)."""
CYCLE_S = 0.002


@dataclass(frozen=True)
class StreamBudgets:
    """How long a 500 Hz stream may wait for what, for one scheduling class (see the figures above).

    ``jitter_s``: the delay any one cycle may see from scheduling alone; ``stall_timeout_s``: no new
    state for this long is a lost link (``URRTDEArm(stall_timeout_s=...)``); ``stream_watchdog_hz``:
    the controller's watchdog while streaming (its period covers one jitter, so a cycle that is merely
    late never stops the robot)."""

    realtime: bool
    jitter_s: float
    stall_timeout_s: float
    stream_watchdog_hz: float

    @property
    def notice_s(self) -> float:
        """A fault the controller reports (protective stop, e-stop, closed link) is noticed within
        two cycles and one jitter."""
        return 2 * CYCLE_S + self.jitter_s

    @property
    def stall_notice_s(self) -> float:
        """A stalled state stream is noticed within the stall timeout, one cycle and one jitter."""
        return self.stall_timeout_s + CYCLE_S + self.jitter_s

    @property
    def watchdog_stop_s(self) -> float:
        """After the stream falls silent, the controller's watchdog stops the robot within one
        watchdog period and one jitter (of the controller's own loop)."""
        return 1.0 / self.stream_watchdog_hz + self.jitter_s


def stream_budgets(realtime: bool) -> StreamBudgets:
    """The budgets for SCHED_FIFO (``realtime=True``: the defaults of ``URRTDEArm``, 20 ms stall
    timeout and a 50 Hz stream watchdog) or normal scheduling (200 ms and 5 Hz)."""
    jitter = 2.0 * MEASURED_STATE_GAP_S[bool(realtime)]
    if realtime:
        return StreamBudgets(True, jitter, stall_timeout_s=0.02, stream_watchdog_hz=50.0)
    return StreamBudgets(False, jitter, stall_timeout_s=0.2, stream_watchdog_hz=5.0)


# --------------------------------------------------------------------------- the garbage collector
#
# A full (generation 2) collection of the cyclic garbage collector holds the GIL while it scans every
# tracked object of the process, and no other thread runs meanwhile: not the keep-alive thread (the
# 200 ms idle watchdog), not the stream (its 20 ms watchdog under SCHED_FIFO). Measured 2026-12-18 on
# an idle machine: 160 ms in a process that has imported torch, torchvision, open3d, cv2 and pinocchio
# (380 000 objects), 200-260 ms in the test process. CI saw one stop a stream: "no update of
# input_int_register_0 for 20 ms (the last update arrived 23 ms ago, nothing unread)".
#
# So, while a connection holds a controller's watchdog, the objects that existed when it connected are
# frozen (gc.freeze: moved to a generation the collector never scans); a full collection then scans only
# what was created since, a small fraction. And while a stream runs, automatic collection is off
# (gc.disable): a stream allocates no lasting garbage, and any pause is a missed deadline.

_gc_lock = threading.Lock()
_frozen_by = 0  # connections holding the freeze
_undo_freeze = False  # did we freeze first (else someone else froze before us: leave theirs)
_paused_by = 0  # streams holding automatic collection off
_was_enabled = True


def freeze_collector() -> None:
    """A connection to a controller starts: freeze the objects that exist now (counted; pair with
    :func:`thaw_collector`). They return to the collector's care when the last connection ends."""
    global _frozen_by, _undo_freeze
    with _gc_lock:
        if _frozen_by == 0:
            _undo_freeze = gc.get_freeze_count() == 0
        _frozen_by += 1
        gc.freeze()


def thaw_collector() -> None:
    """A connection ends: when it was the last, unfreeze (unless the process had frozen objects itself
    before, which only it may undo)."""
    global _frozen_by
    with _gc_lock:
        if _frozen_by == 0:
            return
        _frozen_by -= 1
        if _frozen_by == 0 and _undo_freeze:
            gc.unfreeze()


@contextmanager
def collector_paused():
    """No automatic garbage collection while the block runs (a stream); restored after (counted, so
    that two streams in one process may overlap)."""
    global _paused_by, _was_enabled
    with _gc_lock:
        if _paused_by == 0:
            _was_enabled = gc.isenabled()
            gc.disable()
        _paused_by += 1
    try:
        yield
    finally:
        with _gc_lock:
            _paused_by -= 1
            if _paused_by == 0 and _was_enabled:
                gc.enable()
