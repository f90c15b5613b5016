"""The servoJ stream of :class:`harvest.arm.ur_rtde_arm.URRTDEArm`: one supervised sample per 2 ms cycle
(under SCHED_FIFO with ``rt_priority``), the hold of the last sample until the robot has settled, and the
stop of the stream when anything fails on the way.
"""

from __future__ import annotations

import time

import numpy as np

from harvest.arm.interface import (
    ArmTimeout,
    CommandRefused,
    ConnectionLost,
    SafetyState,
    StreamReport,
    check_trajectory,
    safety_state_from_bits,
)
from harvest.arm.realtime import collector_paused, enter_realtime, leave_realtime
from harvest.arm.ur_rtde_link import PLAYING, URRTDELink
from harvest_core.errors import ArmError

SETTLE_S = 2.0
"""After a stream: how long [s of controller time] the last sample is held at most for the robot to
settle (within 1e-4 rad; servoJ's lookahead filter lags a fast stream: measured up to 0.27 rad at the
stream's end beside three CPU-bound processes, still 0.04 rad 0.5 s later; on a quiet machine 0.0006
rad, settled in about 0.06 s)."""
SETTLE_WALL_S = 6.0
"""... and at most this long of our own time (a controller whose clock stands still)."""
SETTLED_RAD = 1e-3
"""A stream whose robot ends farther than this from the last sample (any joint) raises ArmTimeout."""


class URRTDEStreaming(URRTDELink):
    """``stream_joint_trajectory`` on the connection of :class:`URRTDELink`."""

    def stream_joint_trajectory(self, samples, dt: float = 0.002, lookahead_time: float = 0.1,
                                gain: float = 300.0) -> StreamReport:
        arr = check_trajectory(samples, dt, self.limits)
        if not (0.03 <= lookahead_time <= 0.2 and 100 <= gain <= 2000):
            raise CommandRefused("servoJ needs lookahead_time in [0.03, 0.2] s and gain in [100, 2000]")
        with self._lock:
            self._ensure_ready("stream_joint_trajectory")
            q_now = np.asarray(self._r.getActualQ())
            start_err = float(np.abs(arr[0] - q_now).max())
            if start_err > 0.05:
                raise CommandRefused(f"the trajectory starts {start_err:.3f} rad away from the current joint "
                                     "positions; move_j to its first sample first")
            self._kick_allowed.clear()
            restore = enter_realtime(self.rt_priority)
            try:
                with collector_paused():  # a collection's pause is a missed deadline, or a stopped program
                    report = self._stream(arr, dt, lookahead_time, gain)
                # still under SCHED_FIFO: the stream's watchdog (1/stream_watchdog_hz, 20 ms by default)
                # runs until servoStop arrives; sent at normal priority it came too late beside the
                # real-time threads now and then, and the controller stopped the program
                # the idle watchdog first (an input update, while the stream's 20 ms one still runs), then
                # servoStop: in the other order the 20 ms ran out between the two calls (CI, idle machine)
                self._call("setWatchdog", self._c.setWatchdog, self.watchdog_hz)
                self._call("servoStop", self._c.servoStop, 10.0)
                self._servoing = False
            except BaseException as exc:
                if isinstance(exc, ArmError):
                    # when the stream noticed the fault: CLOCK_MONOTONIC [s], comparable across processes
                    exc.detected_at_s = time.monotonic()
                self._abort_stream()
                raise
            finally:
                leave_realtime(restore)
                self._kick_allowed.set()
            return report

    def _abort_stream(self) -> None:
        """After a failure mid-stream: stop servoing if the controller still answers; else stop kicking,
        so that its watchdog stops the robot (until connect())."""
        self._servoing = False
        try:
            answering = self._connected_now() and self._fresh(0.01)
            if answering and int(self._r.getRuntimeState()) == PLAYING:
                with self._send_lock:
                    self._c.servoStop(10.0)
                    self._c.setWatchdog(self.watchdog_hz)
        except RuntimeError:
            answering = False
        self._link_lost = not answering

    def _stream(self, arr: np.ndarray, dt: float, lookahead: float, gain: float) -> StreamReport:
        """Send one sample per cycle, then hold the last one until the robot has settled. Every cycle,
        the settling ones included, is supervised alike: connection, the call's result, safety bits and
        the age of the newest state package (``stall_timeout_s``)."""
        c, r = self._c, self._r
        n = len(arr)
        actual = np.empty_like(arr)
        lateness = np.empty(n)
        rows = arr.tolist()
        perf = time.perf_counter
        stall = self.stall_timeout_s
        # everything is prepared: from here on the caller must not fall silent for 1/stream_watchdog_hz
        self._call("setWatchdog", c.setWatchdog, self.stream_watchdog_hz)
        last_ts = r.getTimestamp()
        last_change = perf()
        stale_max = 0.0  # the longest wait for a new state package [s]
        prev_t0 = last_change
        cycle_max = 0.0  # the longest time from one cycle's start to the next's [s]: the stream's own lateness
        self._servoing = True

        def cycle(q, label: str, first: bool = False) -> list:
            """One supervised servoJ cycle; returns the joint positions read back."""
            nonlocal last_ts, last_change, stale_max, prev_t0, cycle_max
            t0 = perf()
            cycle_max, prev_t0 = max(cycle_max, t0 - prev_t0), t0
            # never send while the client's receive thread is reconnecting on its own: ur_rtde 1.6.5 then
            # reconnects from two threads at once and can crash the process
            if not (c.isConnected() and r.isConnected()):
                raise ConnectionLost(f"stream_joint_trajectory: the connection to {self.host} dropped at {label}; "
                                     "the watchdog stops the robot; call connect() again")
            try:
                ok = c.servoJ(q, 0.0, 0.0, dt, lookahead, gain)
                q_read = r.getActualQ()
                bits = r.getSafetyStatusBits()
                ts = r.getTimestamp()
            except RuntimeError as exc:
                raise ConnectionLost(f"stream_joint_trajectory: the connection failed at {label} ({exc}); the "
                                     "watchdog stops the robot; call connect() again") from exc
            if not ok:
                raise self._diagnose(f"stream_joint_trajectory ({label})")
            if bits != 1 and safety_state_from_bits(bits) != SafetyState.NORMAL:  # protective stop, e-stop, ...
                self._raise_for_status(self._read_status(), f"stream_joint_trajectory ({label})")
            if ts != last_ts or first:
                stale_max = max(stale_max, t0 - last_change)
                last_ts, last_change = ts, t0
            elif t0 - last_change > stall:
                raise ConnectionLost(f"stream_joint_trajectory: no state from the controller for "
                                     f"{(t0 - last_change) * 1e3:.0f} ms at {label}; stopped streaming (the "
                                     "watchdog stops the robot); call connect() again")
            return q_read

        for i in range(n):
            t_start = c.initPeriod()
            t0 = perf()
            actual[i] = cycle(rows[i], f"sample {i}", first=i == 0)
            c.waitPeriod(t_start)
            lateness[i] = perf() - (t0 + dt)
        # hold the last sample until the robot has settled: up to SETTLE_S of the controller's own time
        # (a controller that falls behind the wall clock, as a starved emulator does, gets its time to
        # follow), at most SETTLE_WALL_S of ours; a robot still away from the end then is an error: the
        # caller would otherwise look, or cut, from where the arm is not
        last = rows[-1]
        ts_start, t_wall_start = last_ts, perf()
        ts_end = last_ts + SETTLE_S
        t_wall_end = t_wall_start + SETTLE_WALL_S
        while True:
            t_start = c.initPeriod()
            if np.abs(np.asarray(cycle(last, "settling")) - arr[-1]).max() < 1e-4 or last_ts >= ts_end \
                    or perf() > t_wall_end:
                break
            c.waitPeriod(t_start)
        missed = int(np.count_nonzero(lateness > self.deadline_tolerance_s))
        self.missed_deadlines_total += missed
        self.cycles_total += n
        final = float(np.abs(np.asarray(r.getActualQ()) - arr[-1]).max())
        if final > SETTLED_RAD:
            held_s, wall_s = last_ts - ts_start, perf() - t_wall_start
            bound = (f"the {SETTLE_S:g} s of controller time" if last_ts >= ts_end
                     else f"our {SETTLE_WALL_S:g} s (the controller's clock advanced {held_s:.3f} s meanwhile)")
            raise ArmTimeout(f"stream_joint_trajectory: the robot ended {final:.4f} rad from the trajectory's end "
                             f"(> {SETTLED_RAD} rad) after holding it for {held_s:.3f} s of controller time "
                             f"({wall_s:.2f} s of ours; the hold ended at {bound}); the robot was stopped")
        return StreamReport(dt, arr, actual, lateness, missed, self.deadline_tolerance_s, final,
                            extra={"longest_state_gap_s": stale_max, "longest_cycle_interval_s": cycle_max})
