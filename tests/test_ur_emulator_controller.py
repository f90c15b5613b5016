"""The loopback UR controller driven by the real ur_rtde 1.6.5 client (no mocks), each test with an
emulator process of its own. (The wire format on raw sockets and faults injected into an in-process
emulator: test_ur_emulator_in_process.py.)"""

from __future__ import annotations

import time

import numpy as np
import pytest
from loopback import eventually, loopback_address

from harvest.arm.realtime import realtime_permitted
from harvest.ur_emulator.process import EmulatorProcess

pytestmark = pytest.mark.network

Q0 = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
RT = 10 if realtime_permitted(10) else None  # the emulator runs like a controller where permitted


def _address() -> str:
    return loopback_address(3)


def _eventually(predicate, timeout_s: float = 0.5) -> bool:
    return eventually(predicate, timeout_s, poll_s=0.002)


def _state_from_now(r, emulator) -> None:
    """Wait until the receive interface holds a state package made no earlier than now, in controller
    time. A call that blocks until the robot is there (or at rest) returns on the control interface's
    package; the receive interface reads its own stream, a few packages behind under load (soak,
    session 14: 0.004 rad/s read after stopJ returned, the last step of the deceleration)."""
    now = emulator.status()["time"]
    assert _eventually(lambda: r.getTimestamp() >= now, 2.0), f"no state package from t={now:.3f} s on"


@pytest.fixture
def emulator():
    emu = EmulatorProcess(_address(), unlock_delay_s=0.4, q0=Q0, rt_priority=RT).start()
    yield emu
    emu.stop()


# ------------------------------------------------------------------ the real client
def test_dashboard_answers_what_the_client_checks(emulator):
    import dashboard_client

    d = dashboard_client.DashboardClient(emulator.host)
    d.connect()
    try:
        assert d.polyscopeVersion().startswith("5.11.1")
        assert d.getSerialNumber().isdigit()
        assert d.isInRemoteControl()
        assert d.robotmode() == "Robotmode: RUNNING"
        assert d.safetystatus() == "Safetystatus: NORMAL"
        assert "STOPPED" in d.programState()
        d.stop()  # raises unless the reply is exactly "Stopped"
        d.powerOff()
        assert d.robotmode() == "Robotmode: POWER_OFF"
        d.powerOn()
        assert d.robotmode() == "Robotmode: IDLE"
        d.brakeRelease()
        assert d.robotmode() == "Robotmode: RUNNING"
        d.closeSafetyPopup()
        emulator.trigger_protective_stop()
        assert d.safetystatus() == "Safetystatus: PROTECTIVE_STOP"
        with pytest.raises(Exception, match="Cannot unlock"):
            d.unlockProtectiveStop()  # refused right after the stop, as a real robot does
        time.sleep(0.45)
        d.unlockProtectiveStop()
        assert d.safetystatus() == "Safetystatus: NORMAL"
        d.quit()
    finally:
        d.disconnect()


def test_receive_control_and_io_interfaces(emulator):
    import rtde_control
    import rtde_io
    import rtde_receive

    from harvest.robot import RobotModel

    model = RobotModel.load("ur5e")
    r = rtde_receive.RTDEReceiveInterface(emulator.host)
    c = io = None
    try:
        assert r.getRuntimeState() == 1 and r.getRobotMode() == 7 and r.getSafetyMode() == 1
        t_wall, t_robot = time.monotonic(), r.getTimestamp()
        time.sleep(0.3)
        rate = (r.getTimestamp() - t_robot) / (time.monotonic() - t_wall)
        assert 0.8 < rate < 1.2  # controller time keeps up with the wall clock
        np.testing.assert_allclose(r.getActualTCPPose(), model.tcp_pose_ur(np.array(r.getActualQ())), atol=1e-9)

        c = rtde_control.RTDEControlInterface(emulator.host)
        assert c.isProgramRunning()
        # the receive interface sees it in its next state package (a few ms later; more under load)
        t_end = time.monotonic() + 2.0
        while r.getRuntimeState() != 2 and time.monotonic() < t_end:
            time.sleep(0.002)
        assert r.getRuntimeState() == 2
        target = [q + 0.2 for q in Q0]
        assert c.moveJ(target, 1.0, 2.0)
        _state_from_now(r, emulator)
        np.testing.assert_allclose(r.getActualQ(), target, atol=1e-6)
        np.testing.assert_allclose(r.getActualTCPPose(), model.tcp_pose_ur(np.array(target)), atol=1e-6)
        pose = r.getActualTCPPose()
        goal = list(pose)
        goal[2] -= 0.05
        assert c.moveL(goal, 0.25, 1.2)
        _state_from_now(r, emulator)
        np.testing.assert_allclose(r.getActualTCPPose()[:3], goal[:3], atol=1e-4)

        assert c.speedJ([0.2, 0, 0, 0, 0, 0], 2.0, 0.0)
        time.sleep(0.3)
        assert abs(r.getActualQd()[0] - 0.2) < 1e-6
        assert c.speedStop(5.0)
        _state_from_now(r, emulator)
        assert max(abs(v) for v in r.getActualQd()) < 1e-9
        for stop in (c.stopJ, c.stopL):  # these return None in ur_rtde: check the robot instead
            assert c.speedJ([0.0, 0.3, 0, 0, 0, 0], 3.0, 0.0)
            assert _eventually(lambda: abs(r.getActualQd()[1] - 0.3) < 1e-6)
            stop(4.0, False)
            _state_from_now(r, emulator)
            assert max(abs(v) for v in r.getActualQd()) < 1e-9
        assert c.servoStop(10.0)

        q_before = r.getActualQ()
        assert c.setTcp([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
        time.sleep(0.01)
        flange = model.fk(np.array(q_before))
        np.testing.assert_allclose(r.getActualTCPPose()[:3], flange.apply([0.0, 0.0, 0.1]), atol=1e-9)
        assert c.setTcp([0.0] * 6)

        io = rtde_io.RTDEIOInterface(emulator.host)
        assert io.setStandardDigitalOut(3, True)
        assert _eventually(lambda: r.getDigitalOutState(3))
        assert emulator.digital_outputs == 0b1000
        assert io.setStandardDigitalOut(3, False)
        assert _eventually(lambda: not r.getDigitalOutState(3)), emulator.state()["inputs"]

        # the watchdog stops the program when the client falls silent...
        assert c.setWatchdog(25.0)
        time.sleep(0.2)
        assert not c.isProgramRunning()
        assert "watchdog" in " ".join(emulator.events())
        assert c.moveJ(Q0, 1.0, 1.0) is False  # ...and the client refuses (False, not an exception)
        assert c.reuploadScript()
        time.sleep(0.1)
        assert c.isProgramRunning()

        # a target beyond the joint limits (URRTDEArm never sends one) trips a protective stop; from then
        # on the client refuses commands and the bits say why
        assert c.moveJ([7.0] + Q0[1:], 1.0, 1.0) is False
        assert _eventually(lambda: r.isProtectiveStopped())
        assert r.getSafetyMode() == 3 and "outside the joint limits" in " ".join(emulator.events("fault"))
        assert c.moveJ(Q0, 1.0, 1.0) is False
        time.sleep(0.4)
        emulator.ask("unlock protective stop")
        assert c.reuploadScript()
        time.sleep(0.1)
        assert c.moveJ(Q0, 1.0, 2.0)
        pose = r.getActualTCPPose()
        assert c.moveJ_IK([pose[0] + 0.03, *pose[1:]], 1.0, 2.0)
        np.testing.assert_allclose(r.getActualTCPPose()[:3], [pose[0] + 0.03, *pose[1:3]], atol=1e-5)
        # a command the emulator does not model fails honestly (program stops, the client gets False)
        c.forceMode([0.0] * 6, [0, 0, 1, 0, 0, 0], [0, 0, 5, 0, 0, 0], 2, [0.1] * 6)  # realtime: True at once
        assert _eventually(lambda: not c.isProgramRunning())
        assert "forceMode is refused" in " ".join(emulator.events("program stopped"))
        assert c.reuploadScript()
        assert _eventually(c.isProgramRunning)
        c.stopScript()
        assert not c.isProgramRunning()
    finally:
        for obj in (io, c, r):
            if obj is not None:
                obj.disconnect()


def test_two_controllers_side_by_side():
    import rtde_control
    import rtde_receive

    with EmulatorProcess(_address(), q0=Q0) as a, EmulatorProcess(_address(), q0=Q0) as b:
        ca = rtde_control.RTDEControlInterface(a.host)
        rb = rtde_receive.RTDEReceiveInterface(b.host)
        try:
            assert ca.moveJ([q + 0.1 for q in Q0], 1.0, 2.0)
            np.testing.assert_allclose(a.joint_positions(), np.array(Q0) + 0.1, atol=1e-6)
            np.testing.assert_allclose(rb.getActualQ(), Q0)  # the other robot did not move
        finally:
            ca.disconnect()
            rb.disconnect()


# ------------------------------------------------------------------ invalid input
def test_invalid_arguments_are_script_errors_and_the_controller_keeps_running(emulator):
    """What the client lets through and no controller can execute stops the program with the reason;
    the controller's clock keeps running and the next command works."""
    import rtde_control
    import rtde_receive

    nan = float("nan")
    c = rtde_control.RTDEControlInterface(emulator.host)
    r = rtde_receive.RTDEReceiveInterface(emulator.host)
    pose = None
    try:
        pose = r.getActualTCPPose()
        cases = [
            (lambda: c.moveJ(Q0, 0.0, 1.0), "movej: the speed must be a positive finite number, got 0.0"),
            (lambda: c.moveJ(Q0, 1.0, 0.0), "movej: the acceleration must be a positive finite number"),
            (lambda: c.moveL(pose, 0.0, 1.2), "movel: the speed must be a positive finite number"),
            (lambda: c.moveJ([nan, *Q0[1:]], 1.0, 1.0), "movej: the joint target must be 6 finite numbers"),
            (lambda: c.moveL([nan, *pose[1:]], 0.25, 1.2), "movel: the pose must be 6 finite numbers"),
            (lambda: c.speedJ([nan, 0, 0, 0, 0, 0], 1.0, 0.0), "speedj: the joint speeds must be 6 finite"),
            (lambda: c.speedJ([0.1, 0, 0, 0, 0, 0], 0.0, 0.0), "speedj: the acceleration must be a positive"),
            (lambda: c.servoJ([float("inf"), *Q0[1:]], 0.5, 0.5, 0.002, 0.1, 300), "servoj: the joint target"),
            (lambda: c.speedStop(-1.0), "speed_stop: the deceleration must be a positive"),
        ]
        for call, reason in cases:
            t_robot = r.getTimestamp()
            result = call()
            assert result is not True or reason.startswith(("speedj", "servoj"))  # realtime: True at once
            assert _eventually(lambda: not c.isProgramRunning(), 2.0), reason
            assert reason in " ".join(emulator.events("program stopped")), (reason, emulator.events()[-3:])
            assert _eventually(lambda t=t_robot: r.getTimestamp() > t + 0.01), "the controller's clock stopped"
            assert c.reuploadScript()
            assert _eventually(c.isProgramRunning, 2.0)
        assert emulator.state()["loop_faults"] == 0  # refused by the commands, not caught as faults
        target = [q + 0.05 for q in Q0]
        assert c.moveJ(target, 2.0, 8.0)
        assert _eventually(lambda: np.abs(np.array(r.getActualQ()) - target).max() < 1e-9, 1.0)
    finally:
        c.disconnect()
        r.disconnect()
