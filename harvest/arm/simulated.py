"""``SimulatedArm``: the arm interface in-process, with injectable faults.

It drives :class:`harvest.arm.sim_robot.SimulatedUR` (the robot model's kinematics and
limits, servo tracking with lag, trapezoidal moves). Two clocks:

* ``realtime=False`` (default, for tests and planning dry-runs): simulated time advances
  only while the arm is commanded; ``move_j`` of 3 s returns at once with 3 s of
  simulated motion done;
* ``realtime=True``: simulated time follows the wall clock, ``stream_joint_trajectory``
  sleeps to each 2 ms deadline (the baseline of ``harvest bench servo``).

Faults (:meth:`SimulatedArm.inject_fault`): protective stop, emergency stop, lost
connection and slow responses, now or after a delay of simulated time (so a fault can
be placed at any point of a stream). A lost connection stops the robot, as the control
script's RTDE watchdog does on a real controller.
"""

from __future__ import annotations

import enum
import time
from contextlib import nullcontext

import numpy as np

from harvest.arm.interface import (
    Arm,
    ArmStatus,
    ArmTimeout,
    CommandRefused,
    ConnectionLost,
    EmergencyStop,
    JointLimits,
    NotConnected,
    ProtectiveStop,
    RobotMode,
    SafetyState,
    StreamReport,
    check_trajectory,
)
from harvest.arm.realtime import collector_paused
from harvest.arm.sim_robot import DT, Mode, SimulatedUR
from harvest_core.transforms import Transform


class Fault(enum.Enum):
    PROTECTIVE_STOP = "protective_stop"
    EMERGENCY_STOP = "emergency_stop"
    CONNECTION_LOST = "connection_lost"
    SLOW_RESPONSE = "slow_response"


class SimulatedArm(Arm):
    """In-process arm with the same interface and errors as :class:`URRTDEArm`.

    Args:
        model: robot model name for :func:`harvest.robot.RobotModel.load`.
        q0: initial joint positions (6,) [rad].
        realtime: follow the wall clock (see module docstring).
        timeout_s: a call that would take longer than this raises :class:`ArmTimeout`.
        deadline_tolerance_s: a stream cycle later than this past its deadline counts as missed.
    """

    def __init__(self, model: str = "ur5e", q0=None, realtime: bool = False, timeout_s: float = 2.0,
                 deadline_tolerance_s: float = 0.0002) -> None:
        from harvest.robot import RobotModel

        self.model = RobotModel.load(model)
        self._limits = self.model.joint_limits
        self.robot = SimulatedUR(self.model, q0)
        self.realtime = realtime
        self.timeout_s = timeout_s
        self.deadline_tolerance_s = deadline_tolerance_s
        self._connected = False
        self._link_up = True
        self._safety = SafetyState.NORMAL
        self._robot_mode = RobotMode.RUNNING
        self._program_running = False
        self._scheduled: list[tuple[float, Fault, float]] = []
        self._response_delay_s = 0.0
        self._digital_out = 0
        self._wall0 = 0.0
        self.commands: list[str] = []
        """Names of commands that reached the simulated controller (for tests)."""

    # ------------------------------------------------------------------ faults
    def inject_fault(self, fault: Fault | str, after_s: float = 0.0, delay_s: float = 0.5) -> None:
        """Schedule ``fault`` ``after_s`` seconds of simulated time from now.

        ``SLOW_RESPONSE`` makes every later call take ``delay_s`` longer (beyond
        ``timeout_s``: the call raises :class:`ArmTimeout`).
        """
        fault = Fault(fault)
        self._scheduled.append((self.robot.time + max(0.0, after_s), fault, delay_s))
        self._scheduled.sort(key=lambda item: item[0])
        if after_s <= 0:
            self._fire_due()

    def release_emergency_stop(self) -> None:
        """The operator releases the e-stop and powers the arm on again (robot RUNNING, program stopped)."""
        if self._safety == SafetyState.EMERGENCY_STOP:
            self._safety = SafetyState.NORMAL
            self._robot_mode = RobotMode.RUNNING

    def restore_link(self) -> None:
        """The network comes back: ``connect()`` works again."""
        self._link_up = True

    def clear_slow_response(self) -> None:
        self._response_delay_s = 0.0

    def _fire_due(self) -> None:
        while self._scheduled and self._scheduled[0][0] <= self.robot.time + 1e-12:
            _, fault, delay = self._scheduled.pop(0)
            if fault == Fault.PROTECTIVE_STOP:
                self.robot.halt()
                self._safety = SafetyState.PROTECTIVE_STOP
                self._program_running = False
            elif fault == Fault.EMERGENCY_STOP:
                self.robot.halt()
                self._safety = SafetyState.EMERGENCY_STOP
                self._robot_mode = RobotMode.POWER_OFF
                self._program_running = False
            elif fault == Fault.CONNECTION_LOST:
                self.robot.halt()  # the control script's watchdog stops the robot
                self._link_up = False
                self._program_running = False
            elif fault == Fault.SLOW_RESPONSE:
                self._response_delay_s = delay

    # ------------------------------------------------------------------ time
    def _step(self, n: int = 1) -> None:
        for _ in range(n):
            self.robot.step()
            if self.robot.fault is not None and self._safety == SafetyState.NORMAL:
                self._safety = SafetyState.PROTECTIVE_STOP
                self._program_running = False
            if self._scheduled:
                self._fire_due()

    def _catch_up(self) -> None:
        """Realtime mode: step the simulation up to the wall clock."""
        if self.realtime:
            due = int((time.monotonic() - self._wall0) / DT) - int(round(self.robot.time / DT))
            if due > 0:
                self._step(min(due, 5000))

    def _wait(self, seconds: float) -> None:
        if seconds <= 0:
            return
        if self.realtime:
            time.sleep(seconds)
            self._catch_up()
        else:
            self._step(int(round(seconds / DT)))

    def _enter(self, action: str, motion: bool = False) -> None:
        """Common start of every call: connection, response delay, faults."""
        if not self._connected:
            raise NotConnected(f"{action}: the arm is not connected; call connect() first")
        self._catch_up()
        if self._response_delay_s > 0:
            if self._response_delay_s > self.timeout_s:
                self._wait(self.timeout_s)
                raise ArmTimeout(
                    f"{action}: the controller did not answer within {self.timeout_s:g} s; check the network "
                    "and the controller's load"
                )
            self._wait(self._response_delay_s)
        if not self._link_up:
            self._connected = False
            raise ConnectionLost(f"{action}: the connection to the controller dropped; call connect() again")
        if motion:
            self._raise_for_status(self.status(), action)
            if self.robot.mode == Mode.FREEDRIVE:
                raise CommandRefused(f"{action}: the arm is in freedrive; call freedrive(False) first")

    # ------------------------------------------------------------------ connection
    def connect(self) -> None:
        if not self._link_up:
            raise ConnectionLost("connect: the simulated controller cannot be reached; call restore_link() first")
        self._connected = True
        self._wall0 = time.monotonic() - self.robot.time
        if self._safety == SafetyState.NORMAL and self._robot_mode == RobotMode.RUNNING:
            self._program_running = True

    def disconnect(self) -> None:
        if self._connected and self._link_up:
            self.robot.stop(10.0)
        self._connected = False

    @property
    def connected(self) -> bool:
        return self._connected

    # ------------------------------------------------------------------ state
    @property
    def limits(self) -> JointLimits:
        return self._limits

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self.robot.time

    def status(self) -> ArmStatus:
        if not self._connected:
            raise NotConnected("status: the arm is not connected; call connect() first")
        self._catch_up()
        return ArmStatus(self._robot_mode, self._safety, self._program_running, connected=self._link_up,
                         freedrive=self.robot.mode == Mode.FREEDRIVE)

    def joint_positions(self) -> np.ndarray:
        self._enter("joint_positions")
        return self.robot.q.copy()

    def tcp_pose(self) -> Transform:
        self._enter("tcp_pose")
        return self.robot.tcp_pose()

    @property
    def digital_outputs(self) -> int:
        return self._digital_out

    # ------------------------------------------------------------------ motion
    def _run_until_done(self, action: str, expected_s: float) -> None:
        limit = expected_s * 1.5 + 1.0
        t_end = self.robot.time + limit
        while not self.robot.motion_done or self.robot.moving:
            if self.realtime:
                time.sleep(DT)
                self._catch_up()
            else:
                self._step()
            self._raise_if_faulted(action)
            if self.robot.time > t_end:
                self.robot.stop(4.0)
                raise ArmTimeout(f"{action}: motion did not finish within {limit:.1f} s; the robot was stopped")

    def _raise_if_faulted(self, action: str) -> None:
        if not self._link_up:
            self._connected = False
            raise ConnectionLost(f"{action}: the connection dropped during the motion (the robot was stopped); "
                                 "call connect() again")
        if self._safety != SafetyState.NORMAL or self._robot_mode != RobotMode.RUNNING:
            self._raise_for_status(self.status(), action)

    def move_j(self, q, speed: float = 1.05, acc: float = 1.4) -> None:
        q = self._check_move_j_args(q, speed, acc)
        self._enter("move_j", motion=True)
        self.commands.append("moveJ")
        self.robot.move_j(q, speed, acc)
        self._run_until_done("move_j", self.robot._prof[1])

    def move_l(self, X_B_T: Transform, speed: float = 0.25, acc: float = 1.2) -> None:
        self._check_move_l_args(X_B_T, speed, acc)
        self._enter("move_l", motion=True)
        self.commands.append("moveL")
        self.robot.move_l(X_B_T, speed, acc)
        self._run_until_done("move_l", self.robot._prof[1])
        if self.robot.fault:
            self._raise_for_status(self.status(), "move_l")

    def stream_joint_trajectory(self, samples, dt: float = DT, lookahead_time: float = 0.1,
                                gain: float = 300.0) -> StreamReport:
        arr = check_trajectory(samples, dt, self.limits)
        if abs(dt / DT - round(dt / DT)) > 1e-6:
            raise CommandRefused(f"dt must be a multiple of the 2 ms control period, got {dt}")
        start_err = float(np.abs(arr[0] - self.robot.q).max())
        if start_err > 0.05:
            raise CommandRefused(
                f"the trajectory starts {start_err:.3f} rad away from the current joint positions; "
                "move_j to its first sample first"
            )
        self._enter("stream_joint_trajectory", motion=True)
        self.commands.append("servoJ")
        n_sub = int(round(dt / DT))
        actual = np.empty_like(arr)
        lateness = np.zeros(len(arr))
        with collector_paused() if self.realtime else nullcontext():  # as URRTDEArm's stream
            self._stream(arr, dt, n_sub, actual, lateness, lookahead_time, gain)
        missed = int(np.count_nonzero(lateness > self.deadline_tolerance_s))
        return StreamReport(dt, arr, actual, lateness, missed, self.deadline_tolerance_s,
                            float(np.abs(self.robot.q - arr[-1]).max()))

    def _stream(self, arr, dt, n_sub, actual, lateness, lookahead_time, gain) -> None:
        t_cycle = time.perf_counter()
        for i, sample in enumerate(arr):
            self.robot.servo_j(sample, dt, lookahead_time, gain)
            if self.realtime:
                deadline = t_cycle + dt
                _sleep_until(deadline)
                now = time.perf_counter()
                lateness[i] = now - deadline
                t_cycle = now
                self._catch_up()
            else:
                self._step(n_sub)
            actual[i] = self.robot.q
            self._raise_if_faulted("stream_joint_trajectory")
        # hold the last sample until the robot has settled, then stop servoing
        t_end = self.robot.time + 0.5
        while np.abs(self.robot.q - arr[-1]).max() > 1e-4 and self.robot.time < t_end:
            self.robot.servo_j(arr[-1], dt, lookahead_time, gain)
            self._wait(dt) if self.realtime else self._step(n_sub)
            self._raise_if_faulted("stream_joint_trajectory")
        self.robot.stop(10.0)
        self._run_until_done("stream_joint_trajectory", 0.5)

    def stop(self) -> None:
        self._enter("stop")
        self.commands.append("stopJ")
        self.robot.stop(4.0)
        self._run_until_done("stop", 1.0)

    # ------------------------------------------------------------------ IO and modes
    def set_cutter(self, closed: bool) -> None:
        self._enter("set_cutter")
        bit = 1 << self.cutter_output
        self._digital_out = (self._digital_out | bit) if closed else (self._digital_out & ~bit)
        self.commands.append("setStandardDigitalOut")

    def freedrive(self, on: bool) -> None:
        self._enter("freedrive", motion=on)
        self.robot.set_freedrive(bool(on))
        self.commands.append("freedriveMode" if on else "endFreedriveMode")

    def recover_protective_stop(self) -> None:
        if not self._connected:
            raise NotConnected("recover_protective_stop: the arm is not connected; call connect() first")
        if self._safety == SafetyState.EMERGENCY_STOP:
            raise EmergencyStop("recover_protective_stop: the robot is emergency-stopped, not protective-stopped; "
                                "release the e-stop first")
        self._safety = SafetyState.NORMAL
        self.robot.fault = None
        self._program_running = self._robot_mode == RobotMode.RUNNING
        self.commands.append("unlockProtectiveStop")


def _sleep_until(deadline: float) -> None:
    """Sleep to an absolute ``time.perf_counter`` deadline (coarse sleep, then a short spin)."""
    remaining = deadline - time.perf_counter()
    if remaining > 0.0003:
        time.sleep(remaining - 0.0002)
    while time.perf_counter() < deadline:
        pass


__all__ = ["SimulatedArm", "Fault", "ProtectiveStop", "EmergencyStop"]
