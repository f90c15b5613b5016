"""ur_rtde 1.6.5 against the emulator: the rows of RTDEControlInterface's motion, modes and settings
(docs/ur-rtde-conformance.md; the other rows are in the other ``test_ur_emulator_conformance_*.py``).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import ur_conformance as conformance
from ur_conformance import MODEL, Q0, Q1, _eventually, _standing, rows

from harvest_core.transforms import Transform

pytestmark = pytest.mark.network
cell, x = conformance.cell, conformance.x  # fixtures: this module's emulator and clients; x restores them per row

CONTROL: dict[str, object] = {}


# ==================================================================== RTDEControlInterface: motion
@rows(CONTROL, "moveJ")
def _move_j(x, name):
    assert x.c.moveJ(Q1, 3.0, 40.0) and _standing(x)
    np.testing.assert_allclose(x.r.getActualQ(), Q1, atol=1e-9)
    assert x.c.moveJ([[*Q0, 3.0, 40.0, 0.0], [*Q1, 3.0, 40.0, 0.0], [*Q0, 3.0, 40.0, 0.0]])  # a path, no blends
    assert _standing(x)
    np.testing.assert_allclose(x.r.getActualQ(), Q0, atol=1e-9)
    n0 = x.n_events()
    assert not x.c.moveJ([[*Q1, 3.0, 40.0, 0.05], [*Q0, 3.0, 40.0, 0.0]])  # blends are refused
    x.expect_refusal("blend radius", n0)


@rows(CONTROL, "moveJ_IK")
def _move_j_ik(x, name):
    pose = MODEL.tcp_pose_ur(np.array(Q1))
    assert x.c.moveJ_IK(list(pose), 3.0, 40.0) and _standing(x)
    np.testing.assert_allclose(x.r.getActualQ(), Q1, atol=1e-8)  # the branch nearest the start
    np.testing.assert_allclose(x.r.getActualTCPPose(), pose, atol=1e-9)


@rows(CONTROL, "moveL")
def _move_l(x, name):
    start = np.array(x.r.getActualTCPPose())
    goal = start + [0.04, -0.03, -0.05, 0, 0, 0]
    assert x.c.moveL(list(goal), 0.5, 3.0, True)
    path = []
    while x.c.getAsyncOperationProgress() >= 0:
        path.append(x.r.getActualTCPPose()[:3])
        time.sleep(0.002)
    # the control interface's progress and the receive interface's pose come over two RTDE links: the
    # receive side may still hold the package before the last step (under load)
    _eventually(lambda: np.abs(np.array(x.r.getActualTCPPose()) - goal).max() <= 1e-7, 1.0)
    np.testing.assert_allclose(x.r.getActualTCPPose(), goal, atol=1e-7)
    d = (goal - start)[:3] / np.linalg.norm((goal - start)[:3])
    off_line = [np.linalg.norm((p - start[:3]) - ((p - start[:3]) @ d) * d) for p in path]
    assert len(path) > 5 and max(off_line) < 1e-6  # straight (1 um)
    assert x.c.moveL([[*start, 0.5, 3.0, 0.0]]) and _standing(x)  # a path (6 significant digits)
    np.testing.assert_allclose(x.r.getActualTCPPose(), start, atol=1e-5)


@rows(CONTROL, "moveL_FK")
def _move_l_fk(x, name):
    assert x.c.moveL_FK(Q1, 0.5, 3.0) and _standing(x)
    np.testing.assert_allclose(x.r.getActualTCPPose(), MODEL.tcp_pose_ur(np.array(Q1)), atol=1e-7)


@rows(CONTROL, "movePath")
def _move_path(x, name):
    rc = x.rc
    path = rc.Path()
    path.addEntry(rc.PathEntry(rc.PathEntry.MoveJ, rc.PathEntry.PositionJoints, [*Q1, 3.0, 40.0, 0.0]))
    goal = MODEL.tcp_pose_ur(np.array(Q0))
    path.addEntry(rc.PathEntry(rc.PathEntry.MoveL, rc.PathEntry.PositionTcpPose, [*goal, 0.5, 3.0, 0.0]))
    assert x.c.movePath(path, False) and _standing(x)
    np.testing.assert_allclose(x.r.getActualTCPPose(), goal, atol=1e-5)  # 6 significant digits in the script


@rows(CONTROL, "servoJ")
def _servo_j(x, name):
    c = x.c
    for i in range(1, 151):
        t = c.initPeriod()
        assert c.servoJ([Q0[0] + 0.1 * i / 150, *Q0[1:]], 0.5, 0.5, 0.002, 0.1, 300)
        c.waitPeriod(t)
    assert _eventually(lambda: abs(x.r.getActualQ()[0] - (Q0[0] + 0.1)) < 1e-5)
    assert c.servoStop(10.0)


@rows(CONTROL, "servoL")
def _servo_l(x, name):
    c = x.c
    start = np.array(x.r.getActualTCPPose())
    for i in range(1, 151):
        t = c.initPeriod()
        assert c.servoL(list(start + [0, 0.04 * i / 150, 0, 0, 0, 0]), 0.5, 0.5, 0.002, 0.1, 300)
        c.waitPeriod(t)
    goal = start + [0, 0.04, 0, 0, 0, 0]
    assert _eventually(lambda: np.abs(np.array(x.r.getActualTCPPose()) - goal).max() < 1e-6)
    assert c.servoStop(10.0)


@rows(CONTROL, "servoStop")
def _servo_stop(x, name):
    c = x.c
    for i in range(1, 40):
        t = c.initPeriod()
        c.servoJ([Q0[0] + 0.004 * i, *Q0[1:]], 0.5, 0.5, 0.002, 0.1, 300)
        c.waitPeriod(t)
    assert c.servoStop(5.0)
    assert _standing(x) and c.isSteady()


@rows(CONTROL, "speedJ")
def _speed_j(x, name):
    c, r = x.c, x.r
    q_start = r.getActualQ()[0]
    for _ in range(250):  # ur_rtde's speedJ example: a call every 2 ms with time=1/500
        t = c.initPeriod()
        assert c.speedJ([0.2, 0, 0, 0, 0, 0], 2.0, 1.0 / 500)
        c.waitPeriod(t)
    assert abs(r.getActualQd()[0] - 0.2) < 1e-9  # the speed thread keeps the target until speedStop
    moved = r.getActualQ()[0] - q_start
    assert moved > 0.04, moved  # 0.5 s at up to 0.2 rad/s, 0.1 s of it ramping
    assert c.speedStop(4.0)
    assert _standing(x)


@rows(CONTROL, "speedL")
def _speed_l(x, name):
    c, r = x.c, x.r
    start = np.array(r.getActualTCPPose())
    assert c.speedL([0, 0, 0.05, 0, 0, 0], 0.5, 0.0)
    assert _eventually(lambda: abs(r.getActualTCPSpeed()[2] - 0.05) < 1e-6)
    np.testing.assert_allclose(r.getActualTCPSpeed(), [0, 0, 0.05, 0, 0, 0], atol=1e-6)
    assert c.speedStop(1.0)
    moved = np.array(r.getActualTCPPose()) - start
    assert moved[2] > 0.0025 and np.abs(moved[[0, 1]]).max() < 1e-3 * moved[2] + 1e-6, moved


@rows(CONTROL, "speedStop")
def _speed_stop(x, name):
    assert x.c.speedJ([0, 0, 0, 0, 0, 0.4], 4.0, 0.0)
    assert _eventually(lambda: abs(x.r.getActualQd()[5] - 0.4) < 1e-9)
    assert x.c.speedStop(2.0)  # blocks until stopped
    assert _standing(x)


@rows(CONTROL, "stopJ", "stopL")
def _stop(x, name):
    c, r = x.c, x.r
    stop = getattr(c, name)
    assert c.speedJ([0, 0.3, 0, 0, 0, 0], 3.0, 0.0)
    assert _eventually(lambda: abs(r.getActualQd()[1] - 0.3) < 1e-9)
    stop(4.0, False)  # returns None: the robot is the check
    assert _standing(x)
    assert c.speedJ([0, -0.3, 0, 0, 0, 0], 3.0, 0.0)
    assert _eventually(lambda: abs(r.getActualQd()[1] + 0.3) < 1e-9)
    stop(2.0, True)  # asynchronous: an async operation that ends when the robot stands
    assert _eventually(lambda: c.getAsyncOperationProgress() < 0 and max(abs(v) for v in r.getActualQd()) == 0)


@rows(CONTROL, "jogStart", "jogStop", once=True)
def _jog(x, name):
    c, r = x.c, x.r
    start = np.array(r.getActualTCPPose())
    assert c.jogStart([0, 0, -0.04, 0, 0, 0], c.FEATURE_BASE, 0.5)
    assert _eventually(lambda: abs(r.getActualTCPSpeed()[2] + 0.04) < 1e-6)
    assert c.jogStop()
    assert _standing(x)
    assert r.getActualTCPPose()[2] < start[2] - 0.001
    assert c.jogStart([0, 0, 0.03, 0, 0, 0], c.FEATURE_TOOL, 0.5)  # along the tool's z axis
    tool_z = Transform.from_ur_pose(r.getActualTCPPose()).rotation[:, 2]
    assert _eventually(lambda: np.abs(np.array(r.getActualTCPSpeed()[:3]) - 0.03 * tool_z).max() < 1e-6)
    assert c.jogStop()


@rows(CONTROL, "forceModeStop")
def _force_mode_stop(x, name):
    assert x.c.speedJ([0.2, 0, 0, 0, 0, 0], 4.0, 0.0)
    assert _eventually(lambda: x.r.getActualQd()[0] > 0.19)
    assert x.c.forceModeStop()  # no force mode runs here: end_force_mode() then stopl(10)
    assert _standing(x) and x.c.isProgramRunning()


# ==================================================================== control: modes and settings
@rows(CONTROL, "setTcp", "getTCPOffset", once=True)
def _tcp(x, name):
    offset = [0.01, -0.02, 0.15, 0.1, -0.2, 0.3]
    assert x.c.setTcp(offset)
    np.testing.assert_allclose(x.c.getTCPOffset(), offset, atol=1e-12)
    expected = (MODEL.fk_flange(np.array(x.r.getActualQ())) @ Transform.from_ur_pose(offset)).as_ur_pose()
    assert _eventually(lambda: np.abs(np.array(x.r.getActualTCPPose()) - expected).max() < 1e-12)


@rows(CONTROL, "setPayload", "setTargetPayload")
def _payload(x, name):
    if name == "setPayload":
        assert x.c.setPayload(1.25, [0.01, 0.02, 0.03])
    else:
        assert x.c.setTargetPayload(1.25, [0.01, 0.02, 0.03], [0.1, 0.2, 0.3, 0.0, 0.0, 0.0])
        assert _eventually(lambda: np.allclose(x.r.getPayloadInertia(), [0.1, 0.2, 0.3, 0, 0, 0]))
    assert _eventually(lambda: x.r.getPayload() == 1.25)
    np.testing.assert_allclose(x.r.getPayloadCog(), [0.01, 0.02, 0.03])
    n0 = x.n_events()
    assert not x.c.setPayload(-1.0, [0.0, 0.0, 0.0])  # a negative mass is a script error
    x.expect_refusal("set_payload", n0)


@rows(CONTROL, "setWatchdog", "kickWatchdog", once=True)
def _watchdog(x, name):
    c = x.c
    assert c.setWatchdog(10.0)
    for _ in range(15):  # kicked every 20 ms for 0.3 s: the program keeps running
        assert c.kickWatchdog()
        time.sleep(0.02)
    assert c.isProgramRunning()
    assert _eventually(lambda: not c.isProgramRunning(), 2.0)  # silence: stopped
    assert "watchdog" in x.events("watchdog")


@rows(CONTROL, "teachMode", "endTeachMode", "freedriveMode", "endFreedriveMode", "getFreedriveStatus")
def _freedrive(x, name):
    c = x.c
    on, off = (c.teachMode, c.endTeachMode) if "Teach" in name or name == "teachMode" else \
        (c.freedriveMode, c.endFreedriveMode)
    assert on()
    assert x.emu.state()["mode"] == "freedrive" and c.getFreedriveStatus() == 1 and not c.isSteady()
    n0 = x.n_events()
    assert not c.moveJ(Q1, 1.0, 1.0)  # a move in freedrive is a script error, never a silent no-op
    x.expect_refusal("freedrive", n0)
    x.restore()
    assert on() and off()
    assert x.emu.state()["mode"] == "idle" and c.getFreedriveStatus() == 0


@rows(CONTROL, "triggerProtectiveStop")
def _protective(x, name):
    assert not x.c.triggerProtectiveStop()  # the client sees the stop before any "done"
    assert _eventually(x.r.isProtectiveStopped)
    assert not x.c.moveJ(Q1, 1.0, 1.0)
    assert "triggered by the client" in x.events("fault")


@rows(CONTROL, "zeroFtSensor")
def _zero_ft(x, name):
    assert x.c.zeroFtSensor() and x.c.isProgramRunning()
    assert x.r.getActualTCPForce() == [0.0] * 6 and x.r.getFtRawWrench() == [0.0] * 6


@pytest.mark.parametrize("name", sorted(CONTROL))
def test_control(x, name):
    CONTROL[name](x, name)
