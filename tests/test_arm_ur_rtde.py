"""The UR arm with the REAL ur_rtde 1.6.5 client against the loopback emulator (no mocks).

The arm is :class:`IsolatedURArm`, what cells use: :class:`URRTDEArm` in a child process,
so a crash of the client library becomes a ConnectionLost here. Every test gets its own
emulator process on its own 127.x.y.z address, so tests never collide and can run side by
side; fixtures disconnect the client before stopping it.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
from loopback import loopback_address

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
from harvest.arm.realtime import CYCLE_S, realtime_permitted, stream_budgets
from harvest.arm.trajectory import ruckig_samples
from harvest.ur_emulator.process import EmulatorProcess
from harvest_core.transforms import Transform

pytestmark = pytest.mark.network

Q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
# Real-time scheduling where permitted (root / CAP_SYS_NICE), as on a control PC; HARVEST_TEST_NO_RT=1
# runs the tests under normal scheduling, as on a machine without that right. The stall timeout, the
# stream watchdog and every latency budget below come from the scheduling jitter measured for that class
# (harvest.arm.realtime): a starved emulator or client must not fake a stalled stream, and a fault must
# still be noticed within its budget.
RT = 10 if realtime_permitted(10) and not os.environ.get("HARVEST_TEST_NO_RT") else None
BUDGETS = stream_budgets(RT is not None)
# the test process itself runs at normal priority: the error reaches it one normal-scheduling jitter later
CALLER_DELAY_S = stream_budgets(False).jitter_s
STALL_S = max(0.5, 2.5 * BUDGETS.stall_notice_s)  # a stall that ends well after its budget


def _address() -> str:
    return loopback_address(2)


@pytest.fixture
def emulator():
    emu = EmulatorProcess(_address(), unlock_delay_s=0.3, q0=Q0, rt_priority=RT).start()
    yield emu
    try:  # the controller's side of the test, shown by pytest when the test failed (captured output)
        print("emulator events, last 40:", *emu.events()[-40:], sep="\n  ")
    except Exception as exc:  # noqa: BLE001 - an emulator a test shut down has no events to give
        print(f"emulator events: not available ({exc})")
    emu.stop()


@pytest.fixture
def arm(emulator):
    a = IsolatedURArm(emulator.host, rt_priority=RT, stall_timeout_s=BUDGETS.stall_timeout_s,
                      stream_watchdog_hz=BUDGETS.stream_watchdog_hz)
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


@pytest.mark.skipif(RT is None, reason="SCHED_FIFO is not permitted here (or HARVEST_TEST_NO_RT=1)")
def test_the_keep_alive_thread_kicks_beside_real_time_threads_while_the_caller_computes(emulator):
    """With rt_priority, the clients' receive threads and the emulator run under SCHED_FIFO; the idle
    watchdog (200 ms) must still be fed while the caller spends a second of Python on path checks
    (a normal-priority keep-alive thread missed it in 4 of 4 such runs)."""
    from harvest.arm.ur_rtde_arm import URRTDEArm

    a = URRTDEArm(emulator.host, rt_priority=RT, stall_timeout_s=BUDGETS.stall_timeout_s,
                  stream_watchdog_hz=BUDGETS.stream_watchdog_hz)
    a.connect()
    try:
        start = a.tcp_pose()
        far = Transform(start.rotation, start.translation + np.array([0.15, -0.1, 0.1]))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            a._check_linear_path(far, 0.05, 0.5, a.joint_positions())
        events = [e for _, e in emulator.state()["events"]]
        assert emulator.state()["program"] == "rtde_control", events[-5:]
        a.move_j(Q0 + 0.05)  # and the arm still moves
    finally:
        a.disconnect()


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
    # 30 mrad of servo lag, plus how far the robot moves while the state read back may be one jitter old
    v_peak = float(np.abs(np.diff(samples, axis=0)).max()) / report.dt
    assert err.max() < 0.03 + v_peak * BUDGETS.jitter_s, (err.max(), v_peak)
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
    """Stream, inject ``fault`` 0.1 s after the emulator started servoing; (error, seconds from the
    injection to the stream noticing it, seconds to the error reaching this process)."""
    q = arm.joint_positions()
    samples = ruckig_samples([q, q + np.array([0.5, -0.4, 0.4, 0.3, 0.3, 0.6])], arm.limits)
    t_fault = []

    def inject():
        t_end = time.monotonic() + 30.0
        while emulator.state()["mode"] != "servo" and time.monotonic() < t_end:
            time.sleep(0.005)
        time.sleep(0.1)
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
    noticed = getattr(info.value, "detected_at_s", t_error)
    return info.value, noticed - t_fault[0], t_error - t_fault[0]


def _wait_still(emulator, timeout_s: float) -> bool:
    """True once the emulated robot stands still (polled for up to ``timeout_s``)."""
    t_end = time.monotonic() + timeout_s
    while emulator.moving:
        if time.monotonic() > t_end:
            return False
        time.sleep(0.005)
    return True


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
             "stall_stream": lambda: emulator.stall_stream(STALL_S)}[kind]
    exc, noticed, reached = _stream_with_fault(arm, emulator, fault)
    assert isinstance(exc, error), repr(exc)
    # budgets from the measured jitter (BUDGETS): a stall is noticed after the stall timeout, the rest at once
    budget = BUDGETS.stall_notice_s if kind == "stall_stream" else BUDGETS.notice_s
    assert noticed <= budget, f"noticed {noticed * 1e3:.1f} ms after the fault (budget {budget * 1e3:.0f} ms)"
    assert reached <= budget + CALLER_DELAY_S, f"error raised here {reached * 1e3:.1f} ms after the fault"
    # the controller stops the robot: at once on a safety stop, by its watchdog once the inputs stop
    stop_budget = {"protective_stop": 2 * CYCLE_S, "emergency_stop": 2 * CYCLE_S,
                   "drop_connections": BUDGETS.watchdog_stop_s,
                   "stall_stream": BUDGETS.stall_notice_s + BUDGETS.watchdog_stop_s}[kind]
    assert _wait_still(emulator, stop_budget + CALLER_DELAY_S)
    assert _stop_latency(emulator, prefix) <= stop_budget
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
        emulator.resume()
        pid = arm.client_pid
        arm.connect()
        # a lost link is connected again from a fresh client process: the old one's ur_rtde clients may be
        # reconnecting on their own, and tearing them down then crashed it once (SIGSEGV, a soak run)
        assert arm.client_pid not in (None, pid)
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
    exc, _, reached = _stream_with_fault(arm, emulator, lambda: os.kill(pid, signal.SIGSEGV))
    assert isinstance(exc, ConnectionLost), repr(exc)
    assert "client process ended (killed by SIGSEGV)" in str(exc) and "call connect() again" in str(exc)
    # the socket closes when the process has ended (after a core dump, where those are enabled)
    assert reached < 0.5, f"error raised {reached * 1e3:.1f} ms after the crash"
    assert _wait_still(emulator, BUDGETS.watchdog_stop_s + CALLER_DELAY_S)  # the stream watchdog stops the robot
    assert not arm.connected
    with pytest.raises(NotConnected):
        arm.joint_positions()
    arm.connect()  # a fresh client process
    assert arm.client_pid not in (None, pid)
    arm.move_j(Q0 + 0.05)
    np.testing.assert_allclose(arm.joint_positions(), Q0 + 0.05, atol=1e-3)


def test_ctrl_c_during_a_move_interrupts_the_call_and_the_arm_can_stop(arm, emulator, ctrl_c_reaches_python):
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


def test_client_process_ends_with_its_parent_not_with_the_thread_that_connected(tmp_path):
    """An orphaned client would keep kicking the controller's watchdog with nobody in control: a client
    busy in a call dies with its parent process (SIGKILL included), but not when the thread that called
    connect() ends."""
    import subprocess
    import sys

    script = tmp_path / "parent.py"
    script.write_text(
        "import threading, time\n"
        "from harvest.arm.isolated import IsolatedURArm\n"
        "from harvest.arm.interface import ConnectionLost\n"
        "def connect(arm):\n"
        "    try:\n"
        "        arm.connect()\n"
        "    except ConnectionLost:\n"
        "        pass\n"
        f"idle = IsolatedURArm({_address()!r}, connect_timeout_s=0.3)\n"
        "t = threading.Thread(target=connect, args=(idle,))\n"
        "t.start(); t.join()\n"  # the connecting thread has ended: the client must live on
        f"busy = IsolatedURArm({_address()!r}, connect_timeout_s=120)\n"
        "threading.Thread(target=connect, args=(busy,), daemon=True).start()\n"  # retries for 120 s
        "t_end = time.monotonic() + 60\n"
        "while busy.client_pid is None and time.monotonic() < t_end:\n"
        "    time.sleep(0.05)\n"
        "time.sleep(0.5)\n"  # now in its connect() retry loop
        "print(idle.client_pid, busy.client_pid, flush=True)\n"
        "time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        idle_pid, busy_pid = parent.stdout.readline().split()
        assert idle_pid != "None", "the client died with the thread that connected it"
        busy = int(busy_pid)
        os.kill(int(idle_pid), 0)
        os.kill(busy, 0)
        parent.kill()
        parent.wait(timeout=10)
        t_end = time.monotonic() + 10.0
        while True:
            try:
                os.kill(busy, 0)
            except ProcessLookupError:
                break
            if time.monotonic() > t_end:
                os.kill(busy, signal.SIGKILL)
                pytest.fail("the ur_rtde client process, busy in connect(), outlived its parent")
            time.sleep(0.05)
    finally:
        if parent.poll() is None:
            parent.kill()
        parent.stdout.close()
