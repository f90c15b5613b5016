"""The UR arm with the REAL ur_rtde 1.6.5 client against the loopback emulator (no mocks).

The arm is :class:`IsolatedURArm`, what cells use: :class:`URRTDEArm` in a child process,
so a crash of the client library becomes a ConnectionLost here. Every test gets its own
emulator process on its own 127.x.y.z address, so tests never collide and can run side by
side; fixtures disconnect the client before stopping it.
"""

from __future__ import annotations

import itertools
import os
import signal
import threading
import time

import numpy as np
import pytest

from core.transforms import Transform
from harvest.arm import (
    CommandRefused,
    ConnectionLost,
    EmergencyStop,
    JointLimitViolation,
    NotConnected,
    ProtectiveStop,
    SafetyState,
)
from harvest.arm.isolated import IsolatedURArm
from harvest.arm.realtime import realtime_permitted
from harvest.arm.trajectory import ruckig_samples
from harvest.ur_emulator.process import EmulatorProcess

pytestmark = pytest.mark.network

Q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
_counter = itertools.count(1)
# Real-time scheduling where permitted (root / CAP_SYS_NICE), as on a control PC: the fault tests
# hold the 50 ms budget, so a starved emulator or client must not fake a stalled stream.
RT = 10 if realtime_permitted(10) else None


def _address() -> str:
    return f"127.{os.getpid() % 200 + 20}.{next(_counter)}.2"


@pytest.fixture
def emulator():
    emu = EmulatorProcess(_address(), unlock_delay_s=0.3, q0=Q0, rt_priority=RT).start()
    yield emu
    emu.stop()


@pytest.fixture
def arm(emulator):
    a = IsolatedURArm(emulator.host, rt_priority=RT)
    a.connect()
    yield a
    a.disconnect()


def test_not_connected_and_unreachable():
    a = IsolatedURArm(_address(), connect_timeout_s=0.3)
    with pytest.raises(NotConnected):
        a.joint_positions()
    with pytest.raises(NotConnected):
        a.move_j(Q0)
    with pytest.raises(ConnectionLost, match="cannot connect"):
        a.connect()  # nothing listens there
    assert not a.connected
    a.disconnect()
    assert a.client_pid is None


def test_connect_read_move_j_move_l_and_limits(arm, emulator):
    np.testing.assert_allclose(arm.joint_positions(), Q0, atol=1e-12)
    np.testing.assert_allclose(arm.tcp_pose().as_matrix(), arm.model.fk(Q0).as_matrix(), atol=1e-9)
    st = arm.status()
    assert st.ready and st.safety == SafetyState.NORMAL

    target = Q0 + np.array([0.25, -0.2, 0.3, 0.1, -0.2, 0.4])
    arm.move_j(target, speed=1.5, acc=3.0)
    np.testing.assert_allclose(arm.joint_positions(), target, atol=1e-3)
    np.testing.assert_allclose(emulator.joint_positions(), target, atol=1e-3)

    start = arm.tcp_pose()
    goal = Transform(start.rotation, start.translation + np.array([0.05, -0.04, 0.06]))
    arm.move_l(goal, speed=0.3, acc=1.5)
    end = arm.tcp_pose()
    assert np.linalg.norm(end.translation - goal.translation) < 1e-3
    assert np.abs(end.rotation - goal.rotation).max() < 1e-3

    n_commands = len(emulator.events("command"))
    bad = arm.joint_positions().copy()
    bad[2] = arm.limits.upper[2] + 0.05
    with pytest.raises(JointLimitViolation):
        arm.move_j(bad)
    far = Transform(start.rotation, start.translation + np.array([2.0, 0.0, 0.0]))  # out of reach
    with pytest.raises(JointLimitViolation):
        arm.move_l(far)
    assert len(emulator.events("command")) == n_commands  # nothing was sent


def test_stream_tracks_ruckig_trajectory_cutter_freedrive(arm, emulator):
    q = arm.joint_positions()
    samples = ruckig_samples([q, q + np.array([0.4, -0.3, 0.3, 0.2, 0.2, 0.5]), q], arm.limits)
    report = arm.stream_joint_trajectory(samples)
    assert report.n_cycles == len(samples)
    err = report.tracking_error_rad()
    assert err.max() < 0.03, err.max()
    assert report.final_error_rad < 1e-3
    np.testing.assert_allclose(emulator.joint_positions(), samples[-1], atol=1e-3)
    assert 0 <= report.missed_deadlines <= report.n_cycles
    assert "command: servoStop" in emulator.events("command")
    # a move right after a stream works (servoStop came first)
    arm.move_j(q + 0.1)

    arm.set_cutter(True)
    assert emulator.digital_outputs & (1 << arm.cutter_output)
    arm.set_cutter(False)
    assert not emulator.digital_outputs & (1 << arm.cutter_output)

    arm.freedrive(True)
    assert emulator.state()["mode"] == "freedrive" and arm.status().freedrive
    arm.freedrive(False)
    assert emulator.state()["mode"] == "idle" and not arm.status().freedrive
    arm.stop()
    assert not emulator.moving


def _stream_with_fault(arm, emulator, fault):
    q = arm.joint_positions()
    samples = ruckig_samples([q, q + np.array([0.5, -0.4, 0.4, 0.3, 0.3, 0.6])], arm.limits)
    t_fault = []

    def inject():
        time.sleep(0.4)
        t_fault.append(time.monotonic())
        fault()

    th = threading.Thread(target=inject)
    th.start()
    try:
        with pytest.raises(Exception) as info:
            arm.stream_joint_trajectory(samples)
        t_error = time.monotonic()
    finally:
        th.join()
    return info.value, t_error - t_fault[0]


def _stop_latency(emulator, fault_prefix: str) -> float:
    """Simulated time from the fault to the program stop (the robot halts with it)."""
    events = emulator.state()["events"]
    t_fault = next(t for t, e in events if e.startswith(fault_prefix))
    t_stop = next(t for t, e in events if e.startswith("program stopped") and t >= t_fault)
    return t_stop - t_fault


@pytest.mark.parametrize(
    "kind, error, prefix",
    [("protective_stop", ProtectiveStop, "fault: protective stop"),
     ("emergency_stop", EmergencyStop, "fault: emergency stop"),
     ("drop_connections", ConnectionLost, "fault: connections dropped"),
     ("stall_stream", ConnectionLost, "fault: stream stalled")],
)
def test_fault_mid_stream_stops_robot_raises_specific_error_and_recovers(arm, emulator, kind, error, prefix):
    fault = {"protective_stop": emulator.trigger_protective_stop, "emergency_stop": emulator.trigger_emergency_stop,
             "drop_connections": lambda: emulator.drop_connections(0.5),
             "stall_stream": lambda: emulator.stall_stream(0.5)}[kind]
    exc, latency = _stream_with_fault(arm, emulator, fault)
    assert isinstance(exc, error), repr(exc)
    assert latency < 0.05, f"error raised {latency * 1e3:.1f} ms after the fault"
    time.sleep(0.03)
    assert not emulator.moving
    assert _stop_latency(emulator, prefix) <= 0.05
    # recover and move again
    if kind == "protective_stop":
        with pytest.raises(ProtectiveStop):
            arm.move_j(Q0)
        arm.recover_protective_stop()
    elif kind == "emergency_stop":
        with pytest.raises(EmergencyStop):
            arm.recover_protective_stop()
        emulator.release_emergency_stop()
        assert emulator.ask("power on") == "Powering on"
        assert emulator.ask("brake release") == "Brake releasing"
        arm.connect()
    else:
        time.sleep(0.5)
        emulator.resume()
        arm.connect()
    arm.move_j(Q0 + 0.05)
    np.testing.assert_allclose(arm.joint_positions(), Q0 + 0.05, atol=1e-3)


def test_fault_during_move_j_and_connect_refusals(arm, emulator):
    far = Q0 + np.array([1.0, 0.0, 0.0, 0.0, 0.0, 1.0])

    def later():
        time.sleep(0.3)
        emulator.trigger_protective_stop()

    th = threading.Thread(target=later)
    th.start()
    t0 = time.monotonic()
    with pytest.raises(ProtectiveStop):
        arm.move_j(far, speed=0.5, acc=1.0)
    assert time.monotonic() - t0 < 1.0  # raised at the stop, not at the end of the 2 s move
    th.join()
    assert not emulator.moving
    arm.disconnect()
    with pytest.raises(ProtectiveStop):
        arm.connect()  # refused early through the dashboard, not after a 5 s script timeout
    emulator.ask("unlock protective stop")
    emulator.ask("power off")
    with pytest.raises(CommandRefused):
        arm.connect()
    emulator.ask("power on")
    emulator.ask("brake release")
    arm.connect()
    assert arm.status().ready


def test_client_crash_mid_stream_is_connection_lost_and_robot_stops(arm, emulator):
    """What ur_rtde 1.6.5 sometimes does when the controller drops the link mid-stream:
    the client process dies (here: SIGSEGV on purpose). This process carries on."""
    pid = arm.client_pid
    exc, latency = _stream_with_fault(arm, emulator, lambda: os.kill(pid, signal.SIGSEGV))
    assert isinstance(exc, ConnectionLost), repr(exc)
    assert "client process ended (killed by SIGSEGV)" in str(exc) and "call connect() again" in str(exc)
    # the socket closes when the process has ended (after a core dump, where those are enabled)
    assert latency < 0.5, f"error raised {latency * 1e3:.1f} ms after the crash"
    time.sleep(0.1)  # the stream watchdog (50 Hz) stops the robot
    assert not emulator.moving
    assert not arm.connected
    with pytest.raises(NotConnected):
        arm.joint_positions()
    arm.connect()  # a fresh client process
    assert arm.client_pid not in (None, pid)
    arm.move_j(Q0 + 0.05)
    np.testing.assert_allclose(arm.joint_positions(), Q0 + 0.05, atol=1e-3)


def test_ctrl_c_during_a_move_interrupts_the_call_and_the_arm_can_stop(arm, emulator):
    """A Ctrl-C reaches this process; the move in the client ends as it would in-process."""
    far = Q0 + np.array([1.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        arm.move_j(far, speed=0.5, acc=1.0)
    assert time.monotonic() - t0 < 1.0  # interrupted, not after the 2 s move
    arm.stop()
    assert not emulator.moving
    assert arm.connected
    q = arm.joint_positions()
    assert 0.0 < q[0] - Q0[0] < 1.0  # it had moved part of the way


def test_client_process_does_not_rerun_the_callers_script(tmp_path):
    """A user's script without a ``__main__`` guard runs once: the client is started with
    ``python -m``, not by re-importing the caller's main module."""
    import subprocess
    import sys

    script = tmp_path / "no_guard.py"
    script.write_text(
        "from harvest.arm.isolated import IsolatedURArm\n"
        "from harvest.arm.interface import ConnectionLost\n"
        "print('script ran', flush=True)\n"
        f"arm = IsolatedURArm({_address()!r}, connect_timeout_s=0.3)\n"
        "try:\n"
        "    arm.connect()\n"
        "except ConnectionLost as exc:\n"
        "    print('refused:', exc, flush=True)\n"
        "arm.disconnect()\n")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("script ran") == 1, out.stdout
    assert "refused: cannot connect" in out.stdout
