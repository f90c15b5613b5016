"""The emulator and the clients that the ur_rtde conformance tests share, and their row registry.

Each ``tests/test_ur_emulator_conformance_*.py`` file takes the fixtures ``cell`` (one emulator
process and one client of each kind for the module) and ``x`` (the same, its program and robot
restored before each row), and registers one body per row of docs/ur-rtde-conformance.md with
:func:`rows`.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from loopback import eventually, loopback_address

from harvest.robot import RobotModel
from harvest.ur_emulator.process import EmulatorProcess

Q0 = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
Q1 = [0.15, -1.45, 1.4, -1.5, -1.6, 0.2]
MODEL = RobotModel.load("ur5e")
UNLOCK_S = 0.05


def _address() -> str:
    return loopback_address(5)


def _eventually(predicate, timeout_s: float = 3.0) -> bool:
    return eventually(predicate, timeout_s, poll_s=0.005)


def _standing(x) -> bool:
    """The robot stands: no speed and no acceleration (the receive interface may lag the control
    one by a package or two, and the package in which a move's speed reaches zero still carries
    the last deceleration)."""
    return _eventually(lambda: max(abs(v) for v in x.r.getActualQd()) == 0.0
                       and max(abs(v) for v in x.r.getTargetQdd()) == 0.0, 0.5)


def _flange(q) -> np.ndarray:
    return MODEL.fk_flange(np.asarray(q, dtype=float)).as_ur_pose()


class Cell:
    """The emulator and one client of each kind."""

    def __init__(self, host: str) -> None:
        import dashboard_client
        import rtde_control
        import rtde_io
        import rtde_receive

        self.host = host
        self.emu = EmulatorProcess(host, unlock_delay_s=UNLOCK_S, q0=Q0).start()
        self.c = rtde_control.RTDEControlInterface(host)
        self.r = rtde_receive.RTDEReceiveInterface(host)
        self.io = rtde_io.RTDEIOInterface(host)
        self.d = dashboard_client.DashboardClient(host)
        self.d.connect()
        self.rc = rtde_control

    def events(self, prefix: str = "") -> str:
        return " | ".join(self.emu.events(prefix))

    def n_events(self) -> int:
        return self.emu.status()["events_total"]

    def events_since(self, n: int) -> str:
        st = self.emu.state()
        new = st["events_total"] - n
        return " | ".join(e for _, e in st["events"][len(st["events"]) - new:]) if new > 0 else ""

    def restore(self) -> None:
        """Program running, safety normal, robot powered and at rest at Q0 with no TCP offset."""
        c, d = self.c, self.d
        st = self.emu.status()
        if st["safety_mode"] == 7:
            self.emu.release_emergency_stop()
        if st["safety_mode"] == 3:
            time.sleep(UNLOCK_S)
            d.unlockProtectiveStop()
        if st["robot_mode"] != 7:
            d.powerOn()
            d.brakeRelease()
        if st["program"] is None:
            # decided on the emulator's state: the control interface's own view of the program comes
            # in its own packages and can still say "running" just after a stop (a soak run beside one
            # busy process saw that after the restartSafety row: no re-upload, then a timeout below).
            # Let it see the stop first, or reuploadScript takes the program for running too.
            assert _eventually(lambda: not c.isProgramRunning()), "the control interface never saw the stop"
            assert c.reuploadScript()
            assert _eventually(c.isProgramRunning), self.events()[-600:]
        if st["mode"] == "freedrive":
            assert c.endFreedriveMode()
        if st["moving"]:
            assert c.speedStop(10.0)
        if any(st["tcp_offset"]):
            assert c.setTcp([0.0] * 6)
        if st["speed_fraction"] != 1.0:
            assert self.io.setSpeedSlider(1.0)
            assert _eventually(lambda: self.r.getTargetSpeedFraction() == 1.0)
        moved = np.abs(np.array(st["q"]) - Q0).max() > 1e-9
        if moved:
            assert c.moveJ(Q0, 3.0, 40.0), self.events()[-400:]
        # the receive interface is a link of its own: wait until its packages show the restored state
        assert _eventually(lambda: self.r.getSafetyStatusBits() == 1 and self.r.getRuntimeState() == 2
                           and self.r.getRobotMode() == 7), self._unrestored()
        if moved:  # ... and the robot at rest there
            assert _eventually(lambda: not any(self.r.getTargetQdd()) and not any(self.r.getTargetQd())), \
                "the receive interface did not see the robot at rest"
        if any(st["tcp_offset"]):  # ... and the TCP back on the flange (a row that reads the pose at once)
            assert _eventually(lambda: np.abs(np.array(self.r.getActualTCPPose()) - _flange(self.r.getActualQ()))
                               .max() < 1e-9), "the receive interface did not see the TCP offset reset"

    def _unrestored(self) -> str:
        """What the receive link and the emulator show when restore() timed out (a soak run saw it once
        after the restartSafety row, with no more said)."""
        r = self.r
        st = self.emu.status()
        return (f"the receive interface did not see the restored state: safety bits {r.getSafetyStatusBits()} "
                f"(want 1), runtime {r.getRuntimeState()} (2), robot mode {r.getRobotMode()} (7), connected "
                f"{r.isConnected()}; the control interface: program running {self.c.isProgramRunning()}; the emulator: "
                f"safety {st['safety_mode']}, robot mode {st['robot_mode']}, program {st['program']}; events: "
                f"{self.events()[-500:]}")

    def expect_refusal(self, name: str, n0: int) -> None:
        """The program stopped with a logged reason naming ``name``."""
        assert _eventually(lambda: not self.c.isProgramRunning()), f"{name}: the program kept running"
        text = self.events_since(n0)
        assert "program stopped" in text and name in text, text

    def close(self) -> None:
        for obj in (self.io, self.c, self.r):
            try:
                if obj.isConnected():
                    obj.disconnect()
            except RuntimeError:
                pass
        try:
            self.d.disconnect()
        except RuntimeError:
            pass
        self.emu.stop()


@pytest.fixture(scope="module")
def cell():
    x = Cell(_address())
    yield x
    x.close()


@pytest.fixture
def x(cell):
    cell.restore()
    return cell


def rows(table: dict, *names: str, once: bool = False):
    """Register ``fn(x, name)`` as the test of these rows; ``once``: the body does not depend on the
    name, so it runs for the first row and the other rows report that run's outcome."""
    def register(fn):
        body = _once(fn) if once else fn
        for name in names:
            table[name] = body
        return fn
    return register


_OUTCOMES: dict = {}


def _once(fn):
    def run(x, name):
        if fn not in _OUTCOMES:
            try:
                fn(x, name)
                _OUTCOMES[fn] = None
            except BaseException as exc:  # noqa: BLE001 - every row of the group reports it
                _OUTCOMES[fn] = exc
        if _OUTCOMES[fn] is not None:
            raise AssertionError(f"the shared test of this row failed: {_OUTCOMES[fn]!r}")
    return run
