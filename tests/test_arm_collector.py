"""The garbage collector never stops the program: while URRTDEArm is connected, the objects that existed
when it connected are frozen, and while it streams, automatic collection is off (harvest.arm.realtime).

A full collection holds the GIL for as long as it scans every tracked object (about 40 ns each here): in a
process that has imported torch and open3d that was 160-260 ms, and CI saw one stop a 500 Hz stream
through its 20 ms watchdog. The stream test below makes a heap whose full collection takes one and a half
stream watchdog periods, then collects in another thread all through a stream, with the real ur_rtde
client in this process against the emulator. Without the freeze it fails at the stream's first samples.
"""

from __future__ import annotations

import gc
import os
import threading
import time

import numpy as np
import pytest
from loopback import loopback_address

from harvest.arm.realtime import (
    collector_paused,
    freeze_collector,
    realtime_permitted,
    stream_budgets,
    thaw_collector,
)

Q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
RT = 10 if realtime_permitted(10) and not os.environ.get("HARVEST_TEST_NO_RT") else None
MAX_OBJECTS = 8_000_000  # about 600 MB of empty lists


def test_freeze_is_counted_and_thawed_by_the_last_connection_only():
    assert gc.get_freeze_count() == 0, "an earlier test left objects frozen"
    junk = [[] for _ in range(1000)]
    freeze_collector()
    freeze_collector()  # a second connection in the same process
    assert gc.get_freeze_count() >= len(junk)
    thaw_collector()
    assert gc.get_freeze_count() >= len(junk), "the first connection to end thawed the other's freeze"
    thaw_collector()
    assert gc.get_freeze_count() == 0
    thaw_collector()  # one too many (a teardown after a failed connect) changes nothing
    assert gc.get_freeze_count() == 0


def test_a_freeze_the_process_made_itself_is_left_alone():
    junk = [[] for _ in range(1000)]
    gc.freeze()  # as a server does before it forks
    try:
        mine = gc.get_freeze_count()
        assert mine >= len(junk)
        freeze_collector()
        thaw_collector()
        assert gc.get_freeze_count() >= mine, "the arm unfroze objects the process had frozen itself"
    finally:
        gc.unfreeze()


def test_collection_is_paused_while_a_stream_runs_and_restored_after():
    assert gc.isenabled()
    with collector_paused():
        assert not gc.isenabled()
        with collector_paused():  # overlapping streams
            assert not gc.isenabled()
        assert not gc.isenabled(), "the inner stream's end re-enabled collection under the outer one"
    assert gc.isenabled()
    gc.disable()  # a process that runs without automatic collection keeps it off
    try:
        with collector_paused():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()
    with pytest.raises(RuntimeError), collector_paused():  # an error in the stream restores it too
        raise RuntimeError("stream failed")
    assert gc.isenabled()


def _full_collection_s() -> float:
    t0 = time.perf_counter()
    gc.collect()
    return time.perf_counter() - t0


def _heap_that_takes(seconds: float) -> tuple[list, float]:
    """Tracked objects enough for a full collection to take ``seconds`` here; and how long one took."""
    heap: list = []
    while (took := _full_collection_s()) < seconds:
        if len(heap) >= MAX_OBJECTS:
            pytest.skip(f"a full collection of {len(heap):,} more objects takes only {took * 1e3:.0f} ms here, "
                        f"under {seconds * 1e3:.0f} ms: with this scheduling class's watchdog nothing to show")
        heap.extend([] for _ in range(500_000))
    return heap, took


@pytest.mark.network
def test_full_collections_in_another_thread_all_through_a_stream_do_not_stop_the_program():
    from harvest.arm.trajectory import ruckig_samples
    from harvest.arm.ur_rtde_arm import URRTDEArm
    from harvest.ur_emulator.process import EmulatorProcess

    budgets = stream_budgets(RT is not None)
    watchdog_s = 1.0 / budgets.stream_watchdog_hz
    heap, took = _heap_that_takes(1.5 * watchdog_s)  # unfrozen, each collection below would stop the program

    host = loopback_address(2)
    samples = ruckig_samples([Q0, Q0 + np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.4])],
                             URRTDEArm(host).limits, dt=0.002)
    stop = threading.Event()
    durations: list[float] = []

    def collect_all_the_time():
        while not stop.is_set():
            t = time.perf_counter()
            gc.collect()
            durations.append(time.perf_counter() - t)
            time.sleep(0.05)  # a Python thread beside a SCHED_FIFO stream: the fewer GIL handovers the better

    with EmulatorProcess(host, q0=Q0, rt_priority=RT) as emu:
        arm = URRTDEArm(host, stall_timeout_s=budgets.stall_timeout_s,
                        stream_watchdog_hz=budgets.stream_watchdog_hz, rt_priority=RT)
        arm.connect()
        collector = threading.Thread(target=collect_all_the_time, daemon=True)
        try:
            collector.start()
            report = arm.stream_joint_trajectory(samples, 0.002)
            arm.move_j(Q0)  # and the idle watchdog held meanwhile: the program still runs
        finally:
            stop.set()
            collector.join(timeout=10)
            arm.disconnect()
        events = [e for _, e in emu.state()["events"]]
    assert report.n_cycles == len(samples) and report.final_error_rad < 1e-3
    assert not any("watchdog" in e and "stopped" in e for e in events), \
        f"full collections took {took * 1e3:.0f} ms before connect; {events[-5:]}"
    assert len(durations) >= 10, "the collecting thread hardly ran: the test showed nothing"
    assert gc.get_freeze_count() == 0, "disconnect left the heap frozen"
    del heap
