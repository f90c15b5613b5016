"""``URRTDEArm``: the arm interface on ``ur_rtde`` (a UR e-Series controller or the emulator).

Four client objects: ``RTDEControlInterface`` (commands through the control script),
``RTDEReceiveInterface`` (state at 500 Hz), ``RTDEIOInterface`` (digital outputs) and
``DashboardClient`` (modes, protective-stop recovery).

How it stays safe with a library that returns ``False`` instead of raising:

* every return value is checked; a ``False`` (or a ``RuntimeError`` from a lost socket) is
  diagnosed from the received state and raised as the specific error: connection lost,
  emergency stop, protective stop, program not running, timeout, refused;
* targets are checked against the robot model's limits before anything is sent; a
  ``move_l`` is first followed along its straight path with the model's kinematics, so a
  path through a joint limit or out of reach is refused, not started;
* moves are sent asynchronously and watched every few milliseconds (safety bits, program
  state, data stream, progress), so a fault during a move raises at once and the watchdog
  keeps being kicked;
* the control script's RTDE watchdog is always armed (``watchdog_hz`` while idle, with a
  keep-alive thread; ``stream_watchdog_hz`` while streaming): if this process stops
  talking, or the link drops, the controller stops the robot by itself;
* ``servoStop()`` ends every stream and precedes any move after one; stream cycles are
  timed with ``initPeriod``/``waitPeriod`` and late cycles are counted.

The class is built in three layers: :mod:`harvest.arm.ur_rtde_link` (connection, keep-alive thread,
result checks), :mod:`harvest.arm.ur_rtde_stream` (the servoJ stream) and this module (state, moves,
stop, IO and modes).
"""

from __future__ import annotations

import time

import numpy as np

from harvest.arm.interface import (
    ArmStatus,
    ArmTimeout,
    CommandRefused,
    ConnectionLost,
    EmergencyStop,
    JointLimits,
    JointLimitViolation,
    SafetyState,
    safety_state_from_bits,
)
from harvest.arm.sim_robot import SimulatedUR, trapezoid
from harvest.arm.ur_rtde_link import FRESH_TIMEOUT_S, PLAYING
from harvest.arm.ur_rtde_stream import URRTDEStreaming
from harvest_core.transforms import Transform


class URRTDEArm(URRTDEStreaming):
    """A UR e-Series arm through ``ur_rtde``.

    Args:
        host: controller address (``127.0.0.x`` for the emulator).
        model: robot model name (joint limits, kinematics for pre-checks).
        frequency: RTDE rate [Hz] (500 on e-Series).
        watchdog_hz: minimum input rate the control script demands while idle; a keep-alive
            thread kicks it at four times this rate.
        stream_watchdog_hz: the same while streaming (a stalled caller stops the robot
            after ``1/stream_watchdog_hz`` s).
        tcp_offset: X_T_K set on the controller at connect (``setTcp``); None: leave it.
        stall_timeout_s: no new state for this long counts as a lost connection.
        connect_timeout_s: how long ``connect()`` keeps retrying an unreachable controller.
        deadline_tolerance_s: a stream cycle later than this past its 2 ms deadline is a miss.
        rt_priority: if given, the streaming thread runs under SCHED_FIFO at this priority while it
            streams (needs CAP_SYS_NICE; silently skipped without it), as ur_rtde does on RT kernels.
        receive_variables: RTDE output recipe of the receive interface (default: the few this
            class reads, which keeps the 500 Hz parsing cheap; None in the list's place: all 58).
    """

    # ------------------------------------------------------------------ state
    @property
    def limits(self) -> JointLimits:
        return self._limits

    def status(self) -> ArmStatus:
        self._require("status")
        st = self._read_status()
        connected = st.connected and self._fresh(FRESH_TIMEOUT_S)
        return ArmStatus(st.robot_mode, st.safety, st.program_running, connected=connected,
                         freedrive=self._freedrive)

    def joint_positions(self) -> np.ndarray:
        return self._actual_q("joint_positions")

    def tcp_pose(self) -> Transform:
        self._require("tcp_pose")
        if not self._connected_now() or not self._fresh(FRESH_TIMEOUT_S):
            raise ConnectionLost(f"tcp_pose: no state from {self.host}; call connect() again")
        return Transform.from_ur_pose(self._r.getActualTCPPose())

    # ------------------------------------------------------------------ motion
    def _watch_motion(self, action: str, expected_s: float, target_q=None) -> None:
        """Poll an asynchronous move until it is done; raise at once on any fault. (The keep-alive
        thread kicks the watchdog meanwhile: this loop only reads state.)"""
        limit = expected_s * 1.5 + 2.0
        t0 = time.monotonic()
        last_ts, last_change = self._r.getTimestamp(), t0
        while True:
            time.sleep(0.002)
            now = time.monotonic()
            try:
                ts = self._r.getTimestamp()
                bits = int(self._r.getSafetyStatusBits())
                running = int(self._r.getRuntimeState()) == PLAYING
                progress = self._c.getAsyncOperationProgress()
            except RuntimeError as exc:
                raise ConnectionLost(f"{action}: the connection failed during the motion ({exc})") from exc
            if ts != last_ts:
                last_ts, last_change = ts, now
            elif now - last_change > max(self.stall_timeout_s, 0.05) or not self._connected_now():
                raise ConnectionLost(f"{action}: the controller stopped sending state during the motion; the "
                                     "watchdog stops the robot; call connect() again")
            state = safety_state_from_bits(bits)
            if state != SafetyState.NORMAL or not running:
                self._raise_for_status(self._read_status(), action)
                raise CommandRefused(f"{action}: the motion was interrupted")
            if progress < 0 and now - t0 > 0.004:
                # the fields are read one by one: a stop in the package that ended the motion shows in
                # the safety bits and program state read after the progress, not in those read before it
                st = self._read_status()
                if st.safety != SafetyState.NORMAL or not st.program_running:
                    self._raise_for_status(st, action)
                    raise CommandRefused(f"{action}: the motion was interrupted")
                break
            if now - t0 > limit:
                self._call("stopJ", self._c.stopJ, 4.0, True)
                raise ArmTimeout(f"{action}: the motion did not finish within {limit:.1f} s; the robot was "
                                 "stopped")
        if target_q is not None:
            err = float(np.abs(np.asarray(self._r.getActualQ()) - target_q).max())
            if err > 1e-3:
                self._raise_the_stop_that_ended(action)
                raise CommandRefused(f"{action}: the motion ended {err:.4f} rad away from its target")

    def move_j(self, q, speed: float = 1.05, acc: float = 1.4) -> None:
        q = self._check_move_j_args(q, speed, acc)
        with self._lock:
            self._ensure_ready("move_j")
            self._leave_servo()
            lead = float(np.abs(q - np.asarray(self._r.getActualQ())).max())
            self._call("moveJ", self._c.moveJ, q.tolist(), float(speed), float(acc), True)
            self._watch_motion("move_j", trapezoid(lead, speed, acc)[0], target_q=q)

    def _check_linear_path(self, X_B_T: Transform, speed: float, acc: float, q_now: np.ndarray) -> float:
        """Follow the straight TCP path with the model (2 ms steps): refuse limits or singular reach."""
        sim = SimulatedUR(self.model, q_now)
        sim.tcp_offset = self._tcp
        sim.move_l(X_B_T, speed, acc)
        duration = sim._prof[1]
        for _ in range(int(duration / sim.dt) + 10):
            sim.step()
            if sim.fault is not None:
                raise JointLimitViolation(f"move_l: the straight path to the target is not feasible "
                                          f"({sim.fault}); nothing was sent. Use move_j or another approach.")
            if sim.motion_done:
                break
        return duration

    def move_l(self, X_B_T: Transform, speed: float = 0.25, acc: float = 1.2) -> None:
        self._check_move_l_args(X_B_T, speed, acc)
        # The path check simulates the whole move (0.1-0.3 s of Python for a long one). It runs before the
        # operation lock is taken and holds nothing the keep-alive thread needs; the start it checked from
        # is compared with the joints read under the lock, and checked again if the arm moved meanwhile.
        for _ in range(3):
            q_checked = self._actual_q("move_l")
            duration = self._check_linear_path(X_B_T, speed, acc, q_checked)
            with self._lock:
                self._ensure_ready("move_l")
                if float(np.abs(np.asarray(self._r.getActualQ()) - q_checked).max()) <= 1e-6:
                    self._move_l_checked(X_B_T, speed, acc, duration)
                    return
        raise CommandRefused("move_l: the arm kept moving while its straight path was checked; stop it first")

    def _actual_q(self, action: str) -> np.ndarray:
        self._require(action)
        if not self._connected_now() or not self._fresh(FRESH_TIMEOUT_S):
            raise ConnectionLost(f"{action}: no state from {self.host}; call connect() again")
        return np.asarray(self._r.getActualQ(), dtype=float)

    def _move_l_checked(self, X_B_T: Transform, speed: float, acc: float, duration: float) -> None:
        """The move itself, under the operation lock, after its path was checked."""
        self._leave_servo()
        self._call("moveL", self._c.moveL, X_B_T.as_ur_pose().tolist(), float(speed), float(acc), True)
        self._watch_motion("move_l", duration)
        err = float(np.linalg.norm(np.asarray(self._r.getActualTCPPose())[:3] - X_B_T.translation))
        if err > 1e-3:
            self._raise_the_stop_that_ended("move_l")
            raise CommandRefused(f"move_l: the motion ended {err * 1e3:.1f} mm away from its target")

    def stop(self) -> None:
        """Decelerate to standstill (4 rad/s^2). The stop is sent asynchronously and watched here, so
        the keep-alive thread keeps the watchdog fed while the arm decelerates."""
        self._require("stop")
        with self._lock:
            if self._servoing:
                self._call("servoStop", self._c.servoStop, 10.0)
                self._servoing = False
            self._call("stopJ", self._c.stopJ, 4.0, True)
            t_end = time.monotonic() + 2.0
            try:
                while np.abs(np.asarray(self._r.getActualQd())).max() > 1e-6:
                    if time.monotonic() > t_end:
                        raise self._diagnose("stop", 2.0)
                    time.sleep(0.004)
            except RuntimeError as exc:
                raise ConnectionLost(f"stop: the connection failed ({exc}); the watchdog stops the robot") from exc

    # ------------------------------------------------------------------ IO and modes
    def set_cutter(self, closed: bool) -> None:
        self._require("set_cutter")
        with self._lock:
            self._call("setStandardDigitalOut", self._io.setStandardDigitalOut, self.cutter_output, bool(closed))
            t_end = time.monotonic() + 0.2
            while bool(self._r.getDigitalOutState(self.cutter_output)) != bool(closed):
                if time.monotonic() > t_end:
                    raise ArmTimeout(f"set_cutter: digital output {self.cutter_output} did not change within "
                                     "0.2 s; check the cutter wiring and the IO configuration")
                time.sleep(0.002)

    @property
    def digital_outputs(self) -> int:
        self._require("digital_outputs")
        return int(self._r.getActualDigitalOutputBits())

    def freedrive(self, on: bool) -> None:
        with self._lock:
            if on:
                self._ensure_ready("freedrive")
                self._leave_servo()
                self._call("freedriveMode", self._c.freedriveMode)
                self._freedrive = True
            else:
                self._require("freedrive")
                self._call("endFreedriveMode", self._c.endFreedriveMode)
                self._freedrive = False

    def recover_protective_stop(self, timeout_s: float = 10.0) -> None:
        """Unlock the protective stop through the dashboard (retrying while the controller refuses,
        e.g. within 5 s of the stop) and restart the control script."""
        self._require("recover_protective_stop")
        with self._lock:
            st = self._read_status()
            if st.safety == SafetyState.EMERGENCY_STOP:
                raise EmergencyStop("recover_protective_stop: the robot is emergency-stopped, not protective-"
                                    "stopped; release the e-stop, power on, release the brakes, then connect()")
            t_end = time.monotonic() + timeout_s
            last = ""
            while self._read_status().safety == SafetyState.PROTECTIVE_STOP:
                try:
                    self._dash.unlockProtectiveStop()
                except RuntimeError as exc:  # the dashboard's refusal ("Cannot unlock ... until 5s ...")
                    last = str(exc)
                if time.monotonic() > t_end:
                    raise ArmTimeout(f"recover_protective_stop: still protective-stopped after {timeout_s:g} s "
                                     f"({last})")
                time.sleep(0.1)
            if not self._c.isProgramRunning():
                self._call("reuploadScript", self._c.reuploadScript)
                t_run = time.monotonic() + 5.0
                while not self._c.isProgramRunning():
                    if time.monotonic() > t_run:
                        raise ArmTimeout("recover_protective_stop: the control script did not start within 5 s")
                    time.sleep(0.01)
            if self.tcp_offset is not None:
                self._call("setTcp", self._c.setTcp, self.tcp_offset.as_ur_pose().tolist())
            self._call("setWatchdog", self._c.setWatchdog, self.watchdog_hz)
            self._servoing = False
