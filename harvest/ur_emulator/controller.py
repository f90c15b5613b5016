"""A loopback UR e-Series controller that the real ``ur_rtde`` client drives.

:class:`URControllerEmulator` listens on one address (a loopback address by default:
127.0.0.2, 127.0.0.3, ... so several run side by side) on the three ports the client
hard-codes, each served by a module of its own:

* 30004 RTDE (:mod:`.rtde_server`; protocol version 2, controller version 5.11.1): output
  recipes streamed at 500 Hz (:mod:`.outputs`), input recipes written by the client
  (:mod:`.inputs`), IN_USE for a field another connection holds;
* 30003 script port (:mod:`.script_server`): receives the client's control script
  (``def rtde_control(): ... end``), whose register command protocol :mod:`.program` runs
  cycle by cycle and :mod:`.commands` (motions, settings) and :mod:`.queries` execute command
  by command on :mod:`.kinematics`; other programs run when they keep to :mod:`.custom`'s subset;
* 29999 dashboard server (:mod:`.dashboard`).

The robot is :class:`harvest.arm.sim_robot.SimulatedUR` with the robot model's kinematics
and limits. Everything that changes the robot happens in one supervised 500 Hz loop
(:mod:`.supervision`; socket threads only store input values), so the model is used from
one thread at a time. Which ur_rtde 1.6.5 call is emulated and which is refused, and how
each is tested: docs/ur-rtde-conformance.md.

The real client cannot run in the same Python process as this server: its constructors
block while holding the GIL, so the server's threads could not answer. Run the server in
its own process (``harvest ur-emulator`` or :class:`harvest.ur_emulator.process.EmulatorProcess`,
which offers the same fault methods); in-process use is for raw-socket tests.

Faults on request, from Python (methods below, and the stops in :mod:`.runtime`, which also
decides which program runs) or through the dashboard with ``emulator <fault> [seconds]``
(``protective_stop``, ``emergency_stop``, ``release_emergency_stop``, ``drop_connections [s]``,
``stall_stream [s]``, ``resume``).
"""

from __future__ import annotations

import ipaddress
import math
import os
import socket
import threading
import time

import numpy as np

from harvest.arm.sim_robot import DT, SimulatedUR
from harvest.ur_emulator import custom, inputs, net, outputs
from harvest.ur_emulator.dashboard import DashboardServer
from harvest.ur_emulator.program import ControlProgram
from harvest.ur_emulator.rtde_server import RTDEServer
from harvest.ur_emulator.runtime import RuntimeState
from harvest.ur_emulator.script_server import ScriptServer
from harvest.ur_emulator.state import RUNNING, SAFETY_NORMAL
from harvest.ur_emulator.supervision import ControlLoop
from harvest_core.errors import ArmError, InputError

RTDE_PORT = 30004
SCRIPT_PORT = 30003
DASHBOARD_PORT = 29999
MAX_CONNECTIONS_PER_PORT = 32
MAX_LOG = 5000


class EmulatorError(ArmError):
    """The emulator could not start (address in use, non-loopback address, ...)."""


def check_loopback(host: str, allow_non_loopback: bool = False) -> None:
    """Refuse to bind anything but a 127.0.0.0/8 address unless explicitly allowed."""
    try:
        addr = ipaddress.ip_address(host)
    except ValueError as exc:
        raise InputError(f"--host must be an IP address such as 127.0.0.2, got {host!r}") from exc
    if not addr.is_loopback and not allow_non_loopback:
        raise InputError(
            f"{host} is not a loopback address: the emulator binds to 127.0.0.0/8 only, so no robot "
            "controller appears on a real network by accident. Pass --allow-non-loopback if you mean it."
        )


class URControllerEmulator(RuntimeState):
    """Loopback UR controller (see module docstring). Use as a context manager.

    Args:
        host: address to bind (loopback unless ``allow_non_loopback``).
        model: robot model name (``harvest.robot.RobotModel.load``).
        q0: initial joint positions [rad].
        frequency: controller rate [Hz] (500 for e-Series).
        version: controller version reported on RTDE (major, minor, bugfix, build).
        unlock_delay_s: a protective stop can be unlocked only this long after it happened
            (5 s on a real robot; tests use less).
        ports: (rtde, script, dashboard).
    """

    def __init__(self, host: str = "127.0.0.2", model: str = "ur5e", q0=None, frequency: float = 500.0,
                 version: tuple[int, int, int, int] = (5, 11, 1, 108318), unlock_delay_s: float = 5.0,
                 serial_number: str = "20205500001", allow_non_loopback: bool = False,
                 ports: tuple[int, int, int] = (RTDE_PORT, SCRIPT_PORT, DASHBOARD_PORT),
                 rt_priority: int | None = None) -> None:
        from harvest.robot import RobotModel

        check_loopback(host, allow_non_loopback)
        self.host = host
        self.ports = ports
        self.frequency = float(frequency)
        self.period = 1.0 / self.frequency
        self.version = tuple(int(v) for v in version)
        self.unlock_delay_s = unlock_delay_s
        self.serial_number = serial_number
        self.rt_priority = rt_priority
        self.model = RobotModel.load(model)
        self.robot = SimulatedUR(self.model, q0, dt=DT if abs(self.period - DT) < 1e-9 else self.period)
        self._lock = threading.RLock()
        self._running = False
        self.threads = net.ThreadSetPerPort(f"ur-emulator-{host}")
        self._listeners: list[socket.socket] = []
        self._refuse_until = 0.0
        self.stall_until = 0.0
        # controller state
        self.robot_mode = RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.ps_time = 0.0
        self.inputs: dict[str, float | int | tuple] = {}
        self.dout = 0
        self.payload_mass = 0.0
        self.payload_cog = np.zeros(3)
        self.payload_inertia = np.zeros(6)
        self.speed_fraction = 1.0
        self.analog_out = [0.0, 0.0]
        self.analog_types = 0  # bit per standard analog output: 1 voltage, 0 current
        self.log: list[tuple[float, str]] = []
        """(simulated time [s], event) for every command and fault, for tests and debugging."""
        self.scripts: list[str] = []
        self.n_events = 0  # events logged since the start (the log keeps the latest)
        self._fk_cache: tuple[bytes, np.ndarray | None] = (b"", None)
        self.custom: custom.CustomProgram | None = None
        self.control_script = ""  # the last control script text received
        # the parts
        self.program = ControlProgram(self)
        self.rtde = RTDEServer(self)
        self.script_server = ScriptServer(self)
        self.dashboard = DashboardServer(self)
        self.loop = ControlLoop(self)

    # ------------------------------------------------------------------ lifecycle
    @property
    def running(self) -> bool:
        return self._running

    def start(self) -> URControllerEmulator:
        if self._running:
            return self
        if self.rt_priority is not None and hasattr(os, "sched_setscheduler"):
            # like a real controller, every thread (control loop and RTDE readers, created after this and
            # inheriting the policy) runs under a real-time policy
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.rt_priority)))
            except OSError:
                self.event("rt priority not permitted: running at normal priority")
        self._running = True
        handlers = (self.rtde.serve, self.script_server.serve, self.dashboard.serve)
        try:
            for port, handler in zip(self.ports, handlers):
                self._listeners.append(net.listen(self.host, port))
                self.threads.spawn(self._accept_loop, self._listeners[-1], handler, port)
        except OSError as exc:
            self.stop()
            raise EmulatorError(
                f"cannot listen on {self.host}: {exc.strerror}; another emulator (or a robot controller) may "
                "already use this address: pick another 127.x.y.z"
            ) from exc
        self.threads.spawn(self.loop.run)
        return self

    def stop(self) -> None:
        self._running = False
        for sock in self._listeners:
            net.close(sock)
        self.rtde.drop_all()
        for part in (self.script_server, self.dashboard):
            with self._lock:
                socks = list(part.socks)
            for s in socks:
                net.shutdown(s)
        self.threads.join(2.0)
        self._listeners.clear()

    def __enter__(self) -> URControllerEmulator:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    def _accept_loop(self, listener: socket.socket, handler, port: int) -> None:
        while self._running:
            try:
                sock, peer = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                if not self._running:
                    return
                time.sleep(0.05)
                continue
            if time.monotonic() < self._refuse_until:
                net.close(sock)
                continue
            if self.threads.count(port) >= MAX_CONNECTIONS_PER_PORT:
                self.event(f"port {port}: connection from {peer[0]}:{peer[1]} refused: "
                           f"{MAX_CONNECTIONS_PER_PORT} connections already open")
                net.close(sock)
                continue
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.threads.spawn_for(port, handler, sock, f"{peer[0]}:{peer[1]}")

    # ------------------------------------------------------------------ fault API: the links
    def drop_connections(self, refuse_for_s: float = 0.5) -> None:
        """Close every client connection and refuse new ones for ``refuse_for_s`` seconds.

        The control script keeps running on a real controller; here, as there, its RTDE
        watchdog (if set) stops the robot once input updates stop arriving.
        """
        self._refuse_until = time.monotonic() + refuse_for_s
        self.event(f"fault: connections dropped (refusing for {refuse_for_s:g} s)")
        self.rtde.drop_all()
        self.script_server.drop_all()
        self.dashboard.drop_all()

    def stall_stream(self, seconds: float = math.inf) -> None:
        """Stop sending RTDE data packages (inputs are still read) for ``seconds``."""
        self.stall_until = time.monotonic() + seconds
        self.event(f"fault: stream stalled for {seconds:g} s")

    def resume(self) -> None:
        """End a stall and stop refusing connections."""
        self.stall_until = 0.0
        self._refuse_until = 0.0

    # ------------------------------------------------------------------ readouts
    def joint_positions(self) -> np.ndarray:
        with self._lock:
            return self.robot.q.copy()

    @property
    def moving(self) -> bool:
        with self._lock:
            return bool(np.abs(self.robot.qd).max() > 1e-9)

    @property
    def program_running(self) -> bool:
        return self.program_name is not None

    @property
    def digital_outputs(self) -> int:
        return self.dout

    @property
    def time(self) -> float:
        return self.robot.time

    @property
    def overruns(self) -> int:
        return self.loop.overruns

    def events(self, prefix: str = "") -> list[str]:
        with self._lock:
            return [e for _, e in self.log if e.startswith(prefix)]

    def status(self) -> dict:
        """The small part of :meth:`state` a caller polls: modes, motion, program, TCP, slider."""
        with self._lock:
            return {"time": self.robot.time, "q": self.robot.q.tolist(), "mode": self.robot.mode.value,
                    "moving": bool(np.abs(self.robot.qd).max() > 1e-9), "robot_mode": self.robot_mode,
                    "safety_mode": self.safety_mode, "program": self.program_name,
                    "tcp_offset": self.robot.tcp_offset.as_ur_pose().tolist(), "speed_fraction": self.speed_fraction,
                    "events_total": self.n_events}

    def state(self) -> dict:
        """A JSON-able snapshot: joints, motion, modes, outputs, program, recent events, resources."""
        with self._lock:
            return {
                "time": self.robot.time, "q": self.robot.q.tolist(), "qd": self.robot.qd.tolist(),
                "moving": bool(np.abs(self.robot.qd).max() > 1e-9), "mode": self.robot.mode.value,
                "robot_mode": self.robot_mode, "safety_mode": self.safety_mode, "program": self.program_name,
                "digital_outputs": self.dout, "overruns": self.loop.overruns, "loop_faults": self.loop.faults,
                "loop_max_late_ms": round(self.loop.max_late_s * 1e3, 3),
                "tcp_offset": self.robot.tcp_offset.as_ur_pose().tolist(),
                "payload": [self.payload_mass, *self.payload_cog.tolist()], "speed_fraction": self.speed_fraction,
                "analog_outputs": list(self.analog_out), "popup": self.dashboard.popup,
                "user_role": self.dashboard.user_role, "threads": len(self.threads),
                "connections": {"rtde": len(self.rtde.conns), "script": len(self.script_server.socks),
                                "dashboard": len(self.dashboard.socks)},
                "events": [[t, e] for t, e in self.log[-200:]], "events_total": self.n_events,
                "inputs": {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.inputs.items()},
            }

    # ------------------------------------------------------------------ used by the parts
    def event(self, text: str) -> None:
        with self._lock:
            self.n_events += 1
            self.log.append((self.robot.time, text))
            if len(self.log) > MAX_LOG:
                del self.log[:1000]

    def apply_inputs(self, conn, names: list[str], values: list) -> None:
        """One input package's values (called by the RTDE reader thread): see :mod:`.inputs`."""
        inputs.apply(self, conn, names, values)

    def malformed_input(self, conn, message: str) -> None:
        inputs.malformed(self, conn, message)

    def flange_matrix(self) -> np.ndarray:
        """4x4 flange pose of the current joints (forward kinematics once per robot state)."""
        key = self.robot.q.tobytes()
        if self._fk_cache[0] != key:
            self._fk_cache = (key, self.model.fk_matrix(self.robot.q, frame="flange"))
        return self._fk_cache[1]

    def output_values(self) -> dict:
        return outputs.output_values(self)

    def value_of(self, values: dict, name: str):
        return outputs.value_of(self, values, name)
