"""The connection half of :class:`harvest.arm.ur_rtde_arm.URRTDEArm`: its four ``ur_rtde`` clients, the
keep-alive thread that feeds the control script's idle watchdog, and the checks that turn a ``False`` or a
socket failure into the specific error read from the received state.
"""

from __future__ import annotations

import threading
import time

from harvest.arm.interface import (
    Arm,
    ArmStatus,
    ArmTimeout,
    CommandRefused,
    ConnectionLost,
    EmergencyStop,
    NotConnected,
    ProtectiveStop,
    RobotMode,
    SafetyState,
    safety_state_from_bits,
)
from harvest.arm.realtime import enter_realtime, freeze_collector, leave_realtime, thaw_collector
from harvest_core.transforms import Transform

PLAYING = 2
FRESH_TIMEOUT_S = 0.25  # a read or command waits this long for a new state package before calling it lost
RECEIVE_VARIABLES = ["timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "robot_mode", "safety_mode",
                     "safety_status_bits", "runtime_state", "robot_status_bits", "actual_digital_output_bits"]


def _keep_alive_forever(obj) -> None:
    """Never destroy ``obj``: the destructor of a ur_rtde 1.6.5 interface disconnects again and,
    when a socket has broken meanwhile, the uncaught C++ exception (``write: Broken pipe``)
    aborts the whole process. Called after ``disconnect()`` (its threads have ended), the leak
    is one small object per connection."""
    import ctypes

    ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


class URRTDELink(Arm):
    """Connection, watchdog keep-alive and result checks of :class:`harvest.arm.ur_rtde_arm.URRTDEArm`
    (the arguments are documented there); the motion, the stream and the IO build on these."""

    def __init__(self, host: str, model: str = "ur5e", frequency: float = 500.0, watchdog_hz: float = 5.0,
                 stream_watchdog_hz: float = 50.0, tcp_offset: Transform | None = None, cutter_output: int = 0,
                 stall_timeout_s: float = 0.02, connect_timeout_s: float = 5.0,
                 deadline_tolerance_s: float = 0.0002, rt_priority: int | None = None,
                 receive_variables: list[str] | None = None) -> None:
        from harvest.robot import RobotModel

        self.host = host
        self.model = RobotModel.load(model)
        self._limits = self.model.joint_limits
        self.frequency = frequency
        self.dt = 1.0 / frequency
        self.watchdog_hz = watchdog_hz
        self.stream_watchdog_hz = stream_watchdog_hz
        self.tcp_offset = tcp_offset
        self.cutter_output = cutter_output
        self.stall_timeout_s = stall_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.deadline_tolerance_s = deadline_tolerance_s
        self.rt_priority = rt_priority
        self.receive_variables = list(RECEIVE_VARIABLES if receive_variables is None else receive_variables)
        self._c = None  # RTDEControlInterface
        self._r = None  # RTDEReceiveInterface
        self._io = None  # RTDEIOInterface
        self._dash = None  # DashboardClient
        self._lock = threading.RLock()  # one operation at a time (a move, a stream, a stop, ...)
        # held for each single call that writes to the controller (its register handshake included), never
        # across long work, so the keep-alive thread can always kick between two calls
        self._send_lock = threading.Lock()
        self._servoing = False
        self._freedrive = False
        # set when a stream ended on a link that no longer answers: no more kicks, so the controller's
        # watchdog stops the robot as the error says, until connect()
        self._link_lost = False
        self._keepalive: threading.Thread | None = None
        self._keepalive_stop = threading.Event()
        self._froze_collector = False  # this connection holds the collector's freeze (harvest.arm.realtime)
        self._kick_allowed = threading.Event()  # cleared while streaming: the stream feeds the watchdog
        self._kick_allowed.set()
        self._tcp = Transform.identity()
        self.missed_deadlines_total = 0
        self.cycles_total = 0

    # ------------------------------------------------------------------ connection
    def connect(self) -> None:
        """Connect all four clients (retrying for ``connect_timeout_s``); start the control script."""
        import dashboard_client
        import rtde_control
        import rtde_io
        import rtde_receive

        self._teardown()
        deadline = time.monotonic() + self.connect_timeout_s
        while True:
            try:
                self._dash = dashboard_client.DashboardClient(self.host)
                self._dash.connect()
                self._precheck_dashboard()
                # with rt_priority, the clients' receive threads are created under SCHED_FIFO (they
                # inherit it), so the state they deliver is as timely as the stream that reads it
                restore = enter_realtime(self.rt_priority)
                try:
                    self._c = rtde_control.RTDEControlInterface(self.host, self.frequency)
                    self._r = rtde_receive.RTDEReceiveInterface(self.host, self.frequency, self.receive_variables)
                    self._io = rtde_io.RTDEIOInterface(self.host)
                finally:
                    leave_realtime(restore)
                break
            except (ProtectiveStop, EmergencyStop, CommandRefused):
                self._teardown()
                raise
            except RuntimeError as exc:  # ur_rtde raises RuntimeError for socket and protocol failures
                self._teardown()
                if time.monotonic() > deadline:
                    raise ConnectionLost(
                        f"cannot connect to the UR controller at {self.host} within {self.connect_timeout_s:g} s "
                        f"({exc}); check the address, the network and that the robot is on"
                    ) from exc
                time.sleep(0.2)
        # from here on the controller's watchdog counts on this process: a full garbage collection
        # (0.2 s and more in a process that has imported torch and open3d) would stop the program
        freeze_collector()
        self._froze_collector = True
        with self._lock:
            if self.tcp_offset is not None:
                self._call("setTcp", self._c.setTcp, self.tcp_offset.as_ur_pose().tolist())
                self._tcp = self.tcp_offset
            self._call("setWatchdog", self._c.setWatchdog, self.watchdog_hz)
        self._servoing = False
        self._keepalive_stop.clear()
        self._keepalive = threading.Thread(target=self._kick_loop, daemon=True, name=f"urrtde-keepalive-{self.host}")
        # with rt_priority the keep-alive thread runs under SCHED_FIFO too (it inherits the policy of the
        # thread that starts it), as the clients' receive threads do: at normal priority beside them its
        # 50 ms wait was measured returning 0.2-0.3 s late while the caller checked a move_l path, and
        # the 200 ms idle watchdog stopped the program (4 of 8 runs on an idle machine; 0 of 40 with this)
        restore = enter_realtime(self.rt_priority)
        try:
            self._keepalive.start()
        finally:
            leave_realtime(restore)

    def reconnect(self) -> None:
        """After :class:`ConnectionLost`: drop the broken clients and connect again (retrying for
        ``connect_timeout_s``). Motion never resumes by itself; the caller decides what to do next."""
        self.connect()

    def _precheck_dashboard(self) -> None:
        """Refuse early (instead of a 5 s script-start timeout) when the robot cannot run a program."""
        safety = self._dash.safetystatus()
        if "EMERGENCY" in safety:
            raise EmergencyStop(f"the robot at {self.host} is emergency-stopped ({safety}); release the e-stop, "
                                "power on and release the brakes, then connect again")
        if "PROTECTIVE" in safety:
            raise ProtectiveStop(f"the robot at {self.host} is in a protective stop; remove the cause and unlock "
                                 "it (recover_protective_stop() or the teach pendant)")
        mode = self._dash.robotmode()
        if "RUNNING" not in mode:
            raise CommandRefused(f"the robot at {self.host} is not running ({mode}); power it on and release "
                                 "the brakes")

    def disconnect(self) -> None:
        if self._c is not None and self._connected_now():
            try:
                with self._lock, self._send_lock:
                    if self._servoing:
                        self._c.servoStop(4.0)
                    self._c.stopScript()
            except RuntimeError:
                pass
        self._teardown()

    def _teardown(self) -> None:
        self._keepalive_stop.set()
        self._kick_allowed.set()
        if self._keepalive is not None and self._keepalive is not threading.current_thread():
            self._keepalive.join(timeout=5.0)
        self._keepalive = None
        if self._froze_collector:
            self._froze_collector = False
            thaw_collector()
        for obj in (self._io, self._r, self._c):
            if obj is not None:
                try:
                    obj.disconnect()
                except RuntimeError:
                    pass
                _keep_alive_forever(obj)
        if self._dash is not None:
            try:
                if self._dash.isConnected():
                    self._dash.disconnect()
            except RuntimeError:
                pass
        self._c = self._r = self._io = self._dash = None
        self._servoing = False
        self._freedrive = False
        self._link_lost = False

    @property
    def connected(self) -> bool:
        return self._c is not None and self._connected_now()

    def _connected_now(self) -> bool:
        try:
            return bool(self._c.isConnected() and self._r.isConnected())
        except (RuntimeError, AttributeError):
            return False

    def _kick_loop(self) -> None:
        """Kick the idle watchdog at four times its rate, between the calls of whatever operation runs.

        It waits only on ``_send_lock``, which no caller holds across long work (path checks, waits for a
        motion to end), so a slow computation in the caller never starves the watchdog. While a stream
        runs it sleeps without the GIL: each servoJ is an input update, and the stream needs the GIL."""
        period = 1.0 / (4.0 * self.watchdog_hz)
        while not self._keepalive_stop.wait(period):
            self._kick_allowed.wait()
            if self._keepalive_stop.is_set():
                break
            if not self._send_lock.acquire(timeout=period):
                continue  # a command handshake is writing the command register: an input update too
            try:
                if self._c is not None and not self._servoing and not self._link_lost and self._connected_now():
                    self._c.kickWatchdog()
            except RuntimeError:
                pass
            finally:
                self._send_lock.release()

    # ------------------------------------------------------------------ checking results
    def _require(self, action: str) -> None:
        if self._c is None:
            raise NotConnected(f"{action}: the arm is not connected; call connect() first")

    def _call(self, action: str, fn, *args):
        """Call a ur_rtde function; raise the specific error for ``False`` or a socket failure."""
        t0 = time.monotonic()
        try:
            with self._send_lock:
                result = fn(*args)
        except RuntimeError as exc:
            raise ConnectionLost(f"{action}: the connection to {self.host} failed ({exc}); call connect() "
                                 "again") from exc
        if result is False:
            raise self._diagnose(action, time.monotonic() - t0)
        return result

    def _diagnose(self, action: str, elapsed_s: float = 0.0) -> Exception:
        """Why did ``action`` fail? Read the state and return the specific error."""
        if not self._connected_now():
            return ConnectionLost(f"{action}: the connection to {self.host} is lost; call connect() again")
        if not self._fresh(FRESH_TIMEOUT_S):
            return ConnectionLost(f"{action}: the controller at {self.host} stopped sending state; call "
                                  "connect() again")
        st = self._read_status()
        try:
            self._raise_for_status(st, action)
        except (ProtectiveStop, EmergencyStop, CommandRefused) as exc:
            return exc
        if elapsed_s > 2.5:
            return ArmTimeout(f"{action}: the controller did not get ready within {elapsed_s:.1f} s")
        return CommandRefused(f"{action}: the controller refused the command; check the teach pendant log")

    def _fresh(self, timeout_s: float) -> bool:
        """True when a new state package arrives within ``timeout_s``."""
        try:
            ts0 = self._r.getTimestamp()
            t_end = time.monotonic() + timeout_s
            while time.monotonic() < t_end:
                if self._r.getTimestamp() != ts0:
                    return True
                time.sleep(0.0005)
        except RuntimeError:
            return False
        return False

    def _raise_the_stop_that_ended(self, action: str) -> None:
        """A motion ended short of its target: raise the stop that ended it, read from a state package
        newer than the last one (the stop and the end of the motion can arrive in different packages);
        return when there was none."""
        st = self._status_after_newer_state(max(self.stall_timeout_s, 0.05) * 4)
        if st.safety != SafetyState.NORMAL or not st.program_running:
            self._raise_for_status(st, action)

    def _status_after_newer_state(self, timeout_s: float) -> ArmStatus:
        """The status from a state package newer than the last one read (two packages on, or after
        ``timeout_s``)."""
        try:
            ts0 = self._r.getTimestamp()
            t_end = time.monotonic() + timeout_s
            seen = 0
            while seen < 2 and time.monotonic() < t_end:
                time.sleep(0.002)
                ts = self._r.getTimestamp()
                if ts != ts0:
                    seen, ts0 = seen + 1, ts
        except RuntimeError as exc:
            raise ConnectionLost(f"status: the connection to {self.host} failed ({exc})") from exc
        return self._read_status()

    def _read_status(self) -> ArmStatus:
        r = self._r
        try:
            mode = int(r.getRobotMode())
            bits = int(r.getSafetyStatusBits())
            running = int(r.getRuntimeState()) == PLAYING
        except RuntimeError as exc:
            raise ConnectionLost(f"status: the connection to {self.host} failed ({exc})") from exc
        try:
            robot_mode = RobotMode(mode)
        except ValueError:
            robot_mode = RobotMode.NO_CONTROLLER
        return ArmStatus(robot_mode, safety_state_from_bits(bits), running, connected=self._connected_now())

    def _ensure_ready(self, action: str) -> None:
        self._require(action)
        if not self._connected_now() or not self._fresh(FRESH_TIMEOUT_S):
            raise ConnectionLost(f"{action}: no state from {self.host}; call connect() again")
        self._raise_for_status(self._read_status(), action)

    def _leave_servo(self) -> None:
        if self._servoing:
            self._call("servoStop", self._c.servoStop, 10.0)
            self._servoing = False
