"""``IsolatedURArm``: :class:`URRTDEArm` in a child process of its own.

Why: ``ur_rtde`` 1.6.5 reconnects by itself when a send fails on a socket the controller
has closed, from the sending thread and from its receive thread at once, and that can
crash the whole process with a segmentation fault (seen here about once in ten
connection drops in the middle of a servoJ stream). :class:`URRTDEArm` checks the
connection before every send, which narrows the window but cannot close it. So the
client runs in a child process: if it crashes, this process raises
:class:`ConnectionLost` with the child's exit status, its cycle log stays intact, and the
controller's RTDE watchdog (always armed) stops the robot, as on any lost link.

Every :class:`Arm` call is forwarded over a socket pair and answered with its value or its
error (the same error classes, the same messages). A Ctrl-C in this process is passed on
to the child as an interrupt of the call in progress, so it ends there as it would
in-process; the caller then stops the arm as usual. The child exits when this process
goes away (its socket closes). ``connect()`` starts a fresh child when the old one has died.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection

from harvest.arm.interface import Arm, ArmError, ArmStatus, ConnectionLost, JointLimits, NotConnected, StreamReport
from harvest_core.transforms import Transform

START_TIMEOUT_S = 60.0  # importing the client and the robot model in a fresh interpreter
INTERRUPT_GRACE_S = 5.0  # after a Ctrl-C, how long the child may take to end its call before it is killed


def _signal_name(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _wait(proc: subprocess.Popen, timeout: float) -> int | None:
    """The exit status of ``proc`` once it has ended within ``timeout`` s, else None."""
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        return None


def _die_with_parent(parent_pid: int) -> None:
    """Ask the kernel to kill this process when the thread that started it ends (Linux
    ``PR_SET_PDEATHSIG``): an orphaned client would keep feeding the controller's watchdog with nobody
    in control, and ur_rtde's reconnect threads spin without end once the controller is gone."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the closed socket still ends an idle child
        pass
    if os.getppid() != parent_pid:  # the parent was gone before the request took effect
        os._exit(1)


def _serve(fd: int, parent_pid: int | None = None) -> None:
    """The child: build the arm, answer calls until told to exit or the parent goes away."""
    if parent_pid is not None:
        _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to relay
    conn = Connection(fd)
    host, model, kwargs = conn.recv()

    busy = False

    def interrupted(_signum, _frame):
        if busy:  # only a call in progress is interrupted; a late relay is dropped
            raise KeyboardInterrupt

    signal.signal(signal.SIGUSR1, interrupted)
    try:
        from harvest.arm.ur_rtde_arm import URRTDEArm

        arm = URRTDEArm(host, model, **kwargs)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("err", exc))
        os._exit(1)
    conn.send(("ok", None))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            msg = ("exit",)
        if msg[0] == "exit":
            try:
                arm.disconnect()
            except BaseException:  # noqa: BLE001 - leaving anyway; the watchdog stops the robot
                pass
            conn.close()
            # no interpreter shutdown: the destructors of ur_rtde objects can abort on broken sockets
            os._exit(0)
        _, name, args, kw = msg
        try:
            busy = True
            attr = getattr(arm, name)
            reply = ("ok", attr(*args, **kw) if callable(attr) else attr)
        except BaseException as exc:  # noqa: BLE001 - every error goes back to the caller
            reply = ("err", exc)
        finally:
            busy = False
        try:
            conn.send(reply)
        except Exception as exc:  # noqa: BLE001 - an unpicklable value or error
            conn.send(("err", ArmError(f"{name}: the ur_rtde client process could not return its answer "
                                       f"({type(exc).__name__}: {exc}); {reply[1]!r}")))


class IsolatedURArm(Arm):
    """A UR e-Series arm through ``ur_rtde``, the client in its own process.

    Takes the arguments of :class:`harvest.arm.ur_rtde_arm.URRTDEArm`; behaves as it does
    (same methods, values and errors), and turns a crash of the client into
    :class:`ConnectionLost`.
    """

    def __init__(self, host: str, model: str = "ur5e", **kwargs) -> None:
        from harvest.robot import RobotModel

        self.host = host
        self.model = RobotModel.load(model)
        self._model_name = model
        self._kwargs = dict(kwargs)
        self.cutter_output = int(kwargs.get("cutter_output", 0))
        self._proc = None
        self._conn = None
        self._lock = threading.RLock()
        self._keeper = _Keeper()
        # set when the child reported a lost link: its ur_rtde clients may be reconnecting from their own
        # threads, and tearing them down then (what connect() in the child does first) can crash it
        # (ur_rtde 1.6.5; a soak run saw SIGSEGV in connect() after the controller dropped the links)
        self._link_lost = False

    # ------------------------------------------------------------------ the child process
    @property
    def client_pid(self) -> int | None:
        """Process id of the ur_rtde client (None before ``connect()``)."""
        return self._proc.pid if self._alive() else None

    def _alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def _start(self) -> None:
        self._reap()
        # started with -m so that the caller's __main__ is not imported again
        ours, theirs = socket.socketpair()
        try:
            proc = self._keeper.spawn([sys.executable, "-m", "harvest.arm.isolated", str(theirs.fileno()),
                                       str(os.getpid())], pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()
        conn = Connection(ours.detach())
        conn.send((self.host, self._model_name, self._kwargs))
        if not conn.poll(START_TIMEOUT_S):
            proc.kill()
            proc.wait()
            conn.close()
            self._keeper.release()
            raise ConnectionLost(f"the ur_rtde client process for {self.host} did not start within "
                                 f"{START_TIMEOUT_S:g} s")
        try:
            kind, value = conn.recv()
        except EOFError:
            conn.close()
            how = _signal_name(_wait(proc, 1.0))
            self._keeper.release()
            raise ConnectionLost(f"the ur_rtde client process for {self.host} ended while starting ({how})") from None
        if kind == "err":
            conn.close()
            _wait(proc, 1.0)
            self._keeper.release()  # the kernel ends it if it has not exited yet
            raise value
        self._proc, self._conn = proc, conn

    def _reap(self) -> None:
        if self._proc is None:
            return
        if self._alive():
            try:
                self._conn.send(("exit",))
            except OSError:
                pass
            if _wait(self._proc, 5.0) is None:
                self._proc.kill()
                _wait(self._proc, 1.0)
        self._conn.close()
        self._proc = self._conn = None
        self._keeper.release()

    def _died(self, action: str) -> ConnectionLost:
        how = _signal_name(_wait(self._proc, 1.0))
        self._conn.close()
        self._proc = self._conn = None
        self._keeper.release()
        return ConnectionLost(f"{action}: the ur_rtde client process ended ({how}); the controller's watchdog "
                              "stops the robot; call connect() again")

    def _remote(self, name: str, *args, **kw):
        with self._lock:
            if self._proc is None:
                raise NotConnected(f"{name}: the arm is not connected; call connect() first")
            try:
                self._conn.send(("call", name, args, kw))
            except OSError:
                raise self._died(name) from None
            interrupted: KeyboardInterrupt | None = None  # (Ctrl-C, or SIGTERM: harvest_core.signals.Terminated)
            while True:
                try:
                    if interrupted is not None and not self._conn.poll(INTERRUPT_GRACE_S):
                        self._proc.kill()
                        raise self._died(name)
                    kind, value = self._conn.recv()
                    break
                except EOFError:
                    raise self._died(name) from None
                except KeyboardInterrupt as exc:
                    # end the call in the child as a Ctrl-C would end it in-process, then re-raise here
                    interrupted = exc
                    if self._alive():
                        self._proc.send_signal(signal.SIGUSR1)
            if kind == "err":
                if isinstance(value, ConnectionLost):
                    self._link_lost = True
                raise value
            if interrupted is not None:
                raise interrupted
            return value

    # ------------------------------------------------------------------ Arm
    def connect(self) -> None:
        """Connect; after a lost link, in a fresh client process (the old one is ended, not asked to
        disconnect: the controller's watchdog has stopped the robot already)."""
        with self._lock:
            if self._link_lost and self._alive():
                self._proc.kill()
                _wait(self._proc, 1.0)
                self._reap()
            self._link_lost = False
            if not self._alive():
                self._start()
            self._remote("connect")

    def reconnect(self) -> None:
        self.connect()

    def disconnect(self) -> None:
        with self._lock:
            if self._alive():
                try:
                    self._remote("disconnect")
                except ArmError:
                    pass
            self._reap()

    @property
    def connected(self) -> bool:
        with self._lock:
            if not self._alive():
                return False
            try:
                return bool(self._remote("connected"))
            except ArmError:
                return False

    @property
    def limits(self) -> JointLimits:
        return self.model.joint_limits

    @property
    def missed_deadlines_total(self) -> int:
        return int(self._remote("missed_deadlines_total"))

    @property
    def cycles_total(self) -> int:
        return int(self._remote("cycles_total"))

    def status(self) -> ArmStatus:
        return self._remote("status")

    def joint_positions(self):
        return self._remote("joint_positions")

    def tcp_pose(self) -> Transform:
        return self._remote("tcp_pose")

    def move_j(self, q, speed: float = 1.05, acc: float = 1.4) -> None:
        self._remote("move_j", q, speed, acc)

    def move_l(self, X_B_T: Transform, speed: float = 0.25, acc: float = 1.2) -> None:
        self._remote("move_l", X_B_T, speed, acc)

    def stream_joint_trajectory(self, samples, dt: float = 0.002, lookahead_time: float = 0.1,
                                gain: float = 300.0) -> StreamReport:
        return self._remote("stream_joint_trajectory", samples, dt, lookahead_time, gain)

    def stop(self) -> None:
        self._remote("stop")

    def set_cutter(self, closed: bool) -> None:
        self._remote("set_cutter", closed)

    def freedrive(self, on: bool) -> None:
        self._remote("freedrive", on)

    def recover_protective_stop(self) -> None:
        self._remote("recover_protective_stop")


class _Keeper:
    """Starts the client process from a thread of its own that lives until the process is reaped.

    The child dies with the thread that started it (:func:`_die_with_parent`), so that thread must
    outlive the child whatever thread called ``connect()``: a worker thread that ends would otherwise
    take the client with it. If this whole process dies, so does the keeper thread, and the kernel
    kills the client."""

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._release = threading.Event()

    def spawn(self, cmd: list[str], pass_fds: tuple[int, ...]) -> subprocess.Popen:
        self.release()
        self._release = threading.Event()
        out: list = []
        started = threading.Event()

        def keep() -> None:
            try:
                # a fresh interpreter (never a fork of a process with threads), its own session so that a
                # terminal's Ctrl-C reaches only this process, which relays it
                out.append(subprocess.Popen(cmd, pass_fds=pass_fds, stdin=subprocess.DEVNULL,
                                            start_new_session=True))
            except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread
                out.append(exc)
            started.set()
            self._release.wait()

        self._thread = threading.Thread(target=keep, daemon=True, name="isolated-urarm-keeper")
        self._thread.start()
        started.wait()
        if isinstance(out[0], BaseException):
            raise out[0]
        return out[0]

    def release(self) -> None:
        """The child has been reaped: let the keeper thread end."""
        self._release.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None


if __name__ == "__main__":  # the client process: python -m harvest.arm.isolated FD [PARENT_PID]
    _serve(int(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else None)
