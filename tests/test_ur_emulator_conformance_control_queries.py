"""ur_rtde 1.6.5 against the emulator: the rows of RTDEControlInterface's queries, the refused calls and
its constants (docs/ur-rtde-conformance.md; the other rows are in the other
``test_ur_emulator_conformance_*.py``).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
import ur_conformance as conformance
from ur_conformance import MODEL, Q0, Q1, _eventually, _flange, _standing, rows

from harvest_core.transforms import Transform

pytestmark = pytest.mark.network
cell, x = conformance.cell, conformance.x  # fixtures: this module's emulator and clients; x restores them per row

CONTROL: dict[str, object] = {}


# ==================================================================== control: queries
@rows(CONTROL, "getActualToolFlangePose")
def _flange_pose(x, name):
    assert x.c.setTcp([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])  # the flange is not the TCP
    time.sleep(0.02)  # (setTcp answers nothing in the registers: they hold the flange pose a cycle later)
    q = x.r.getActualQ()
    np.testing.assert_allclose(x.c.getActualToolFlangePose(), _flange(q), atol=1e-12)  # right on the first call
    assert x.c.moveJ(Q1, 3.0, 40.0) and _standing(x)
    time.sleep(0.02)
    np.testing.assert_allclose(x.c.getActualToolFlangePose(), _flange(Q1), atol=1e-12)


@rows(CONTROL, "getStepTime")
def _step_time(x, name):
    time.sleep(0.15)  # no regular command's answer is held in the registers
    n0 = x.n_events()
    first = x.c.getStepTime()  # ur_rtde reads the register before the controller answers: the live flange x
    assert first == pytest.approx(_flange(x.r.getActualQ())[0], abs=1e-12)
    assert _eventually(lambda: "getStepTime: the client read" in x.events_since(n0))  # ... the emulator says so
    time.sleep(0.05)
    assert x.c.getStepTime() == 0.002  # from the second call: the live answer


@rows(CONTROL, "getJointTorques")
def _torques(x, name):
    x.c.getJointTorques()
    time.sleep(0.05)
    assert x.c.getJointTorques() == [0.0] * 6  # beyond the arm's own: no external load exists here


@rows(CONTROL, "getActualJointPositionsHistory")
def _history(x, name):
    assert x.c.speedJ([0, 0, 0, 0, 0, 0.5], 20.0, 0.0)
    assert _eventually(lambda: x.r.getActualQd()[5] == 0.5)
    x.c.getActualJointPositionsHistory(50)
    time.sleep(0.05)
    q_now, q_then = np.array(x.r.getActualQ()), np.array(x.c.getActualJointPositionsHistory(50))
    assert 0.03 < q_now[5] - q_then[5] < 0.1, (q_now, q_then)  # ~100 ms ago at 0.5 rad/s (+ read latency)
    assert x.c.speedStop(10.0)
    n0 = x.n_events()
    x.c.getActualJointPositionsHistory(5000)  # beyond the buffer: a runtime error, as documented
    x.expect_refusal("beyond the buffer", n0)


@rows(CONTROL, "getForwardKinematics")
def _fk(x, name):
    c = x.c
    np.testing.assert_allclose(c.getForwardKinematics(), x.r.getActualTCPPose(), atol=1e-12)
    tcp = [0.0, 0.01, 0.12, 0.0, 0.1, 0.0]
    expected = (MODEL.fk_flange(np.array(Q1)) @ Transform.from_ur_pose(tcp)).as_ur_pose()
    np.testing.assert_allclose(c.getForwardKinematics(Q1, tcp), expected, atol=1e-12)
    n0 = x.n_events()
    with pytest.raises(RuntimeError):
        c.getForwardKinematics(Q1)  # the client sends no offset; the script would read stale registers
    x.expect_refusal("without a TCP offset", n0)


@rows(CONTROL, "getInverseKinematics")
def _ik(x, name):
    c = x.c
    pose = list(MODEL.tcp_pose_ur(np.array(Q1)))
    q = c.getInverseKinematics(pose)
    np.testing.assert_allclose(MODEL.tcp_pose_ur(np.array(q)), pose, atol=1e-10)
    np.testing.assert_allclose(q, Q1, atol=1e-8)  # nearest the current joints
    far_branch = [Q1[0], Q1[1], Q1[2], Q1[3], Q1[4] + 2 * math.pi - 0.4, Q1[5]]
    q2 = c.getInverseKinematics(pose, far_branch, 1e-10, 1e-10)
    np.testing.assert_allclose(MODEL.tcp_pose_ur(np.array(q2)), pose, atol=1e-10)
    assert abs(q2[4] - (Q1[4] + 2 * math.pi)) < 1e-8  # the turn of wrist 2 nearest qnear
    n0 = x.n_events()
    assert c.getInverseKinematics([2.0, 0, 0.3, 0, math.pi, 0]) == []  # out of reach: never [] silently
    x.expect_refusal("no solution", n0)


@rows(CONTROL, "getInverseKinematicsHasSolution")
def _ik_has(x, name):
    pose = list(MODEL.tcp_pose_ur(np.array(Q1)))
    assert x.c.getInverseKinematicsHasSolution(pose)
    assert x.c.getInverseKinematicsHasSolution(pose, Q1, 1e-10, 1e-10)
    assert not x.c.getInverseKinematicsHasSolution([2.0, 0, 0.3, 0, math.pi, 0])
    assert x.c.isProgramRunning()


@rows(CONTROL, "isJointsWithinSafetyLimits", "isPoseWithinSafetyLimits")
def _within(x, name):
    c = x.c
    if name == "isJointsWithinSafetyLimits":
        assert c.isJointsWithinSafetyLimits(Q1)
        assert not c.isJointsWithinSafetyLimits([7.0, *Q0[1:]])
    else:
        assert c.isPoseWithinSafetyLimits(list(MODEL.tcp_pose_ur(np.array(Q1))))
        assert not c.isPoseWithinSafetyLimits([2.0, 0, 0.3, 0, math.pi, 0])
    assert c.isProgramRunning()


@rows(CONTROL, "poseTrans")
def _pose_trans(x, name):
    a, b = [0.1, 0.2, 0.3, 0.4, -0.5, 0.6], [0.05, -0.1, 0.2, -0.3, 0.2, 0.1]
    expected = (Transform.from_ur_pose(a) @ Transform.from_ur_pose(b)).as_ur_pose()
    np.testing.assert_allclose(x.c.poseTrans(a, b), expected, atol=1e-12)


@rows(CONTROL, "getTargetWaypoint")
def _waypoint(x, name):
    c = x.c
    np.testing.assert_allclose(c.getTargetWaypoint(), x.r.getActualTCPPose(), atol=1e-12)  # no move: the TCP
    assert c.moveJ(Q1, 0.5, 1.0, True)
    np.testing.assert_allclose(c.getTargetWaypoint(), MODEL.tcp_pose_ur(np.array(Q1)), atol=1e-12)
    assert c.stopJ(10.0) is None


@rows(CONTROL, "getAsyncOperationProgress", "getAsyncOperationProgressEx", once=True)
def _async(x, name):
    c = x.c
    assert c.getAsyncOperationProgress() < 0 and not c.getAsyncOperationProgressEx().isAsyncOperationRunning()
    assert c.moveJ(Q1, 1.0, 4.0, True)
    status = c.getAsyncOperationProgressEx()
    assert status.isAsyncOperationRunning() and c.getAsyncOperationProgress() >= 0
    assert _eventually(lambda: not c.getAsyncOperationProgressEx().isAsyncOperationRunning())
    np.testing.assert_allclose(x.r.getActualQ(), Q1, atol=1e-9)


@rows(CONTROL, "isSteady")
def _steady(x, name):
    assert x.c.isSteady()
    assert x.c.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.0)
    assert _eventually(lambda: x.r.getActualQd()[0] > 0.05)
    assert not x.c.isSteady()
    assert x.c.speedStop(5.0) and x.c.isSteady()


@rows(CONTROL, "isProgramRunning", "stopScript", "reuploadScript", once=True)
def _program(x, name):
    c = x.c
    assert c.isProgramRunning() and x.r.getRuntimeState() == 2
    c.stopScript()
    assert not c.isProgramRunning() and not c.moveJ(Q1, 1.0, 1.0)
    assert c.reuploadScript()
    assert _eventually(c.isProgramRunning)
    assert c.moveJ(Q1, 3.0, 40.0)


@rows(CONTROL, "getRobotStatus")
def _robot_status(x, name):
    assert x.c.getRobotStatus() == 3  # bit 0 power on, bit 1 program running
    x.c.stopScript()
    assert _eventually(lambda: x.c.getRobotStatus() == 1)


@rows(CONTROL, "isConnected", "disconnect", "reconnect", once=True)
def _connection(x, name):
    c = x.c
    assert c.isConnected()
    c.disconnect()
    assert not c.isConnected()
    assert _eventually(lambda: x.emu.state()["connections"]["rtde"] == 2)  # the emulator let it go
    assert c.reconnect() and c.isConnected()  # (reconnect() on a live link loops in ur_rtde 1.6.5: not done)
    assert _eventually(c.isProgramRunning)
    assert c.moveJ(Q1, 3.0, 40.0)


@rows(CONTROL, "FLAG_UPPER_RANGE_REGISTERS")
def _upper_range(x, name):
    """A second control interface on the upper register range (24..47), without the external
    force/torque input the first one holds, runs its own program through registers 24.."""
    rc = x.rc
    cls = rc.RTDEControlInterface
    flags = int(cls.FLAG_UPPER_RANGE_REGISTERS) | int(cls.FLAG_NO_EXT_FT) | int(cls.FLAG_UPLOAD_SCRIPT)
    x.d.stop()  # (else it would first wait 3 s for a "ready" in output_int_register_24 that no program writes)
    c2 = cls(x.host, -1.0, flags)
    try:
        assert c2.isProgramRunning() and c2.moveJ(Q1, 3.0, 40.0) and _standing(x)
        np.testing.assert_allclose(x.r.getActualQ(), Q1, atol=1e-9)
        assert x.emu.state()["inputs"].get("input_double_register_24") == pytest.approx(Q1[0])
    finally:
        c2.disconnect()
        x.d.stop()  # its program (registers 24..) would keep running: the first interface re-uploads its own


@rows(CONTROL, "FLAG_NO_EXT_FT")
def _no_ext_ft(x, name):
    """Without FLAG_NO_EXT_FT a second control interface also claims external_force_torque, which
    the first one holds: IN_USE, and the client raises, as on a real controller."""
    cls = x.rc.RTDEControlInterface
    with pytest.raises(RuntimeError, match="already in use"):
        cls(x.host, -1.0, int(cls.FLAG_UPPER_RANGE_REGISTERS) | int(cls.FLAG_UPLOAD_SCRIPT))
    assert "external_force_torque in use by" in x.events("rtde: input recipe")
    assert x.c.moveJ(Q1, 3.0, 40.0)  # the first interface was not disturbed


@rows(CONTROL, "initPeriod", "waitPeriod", once=True)
def _period(x, name):
    t0 = time.monotonic()
    for _ in range(25):
        t = x.c.initPeriod()
        x.c.waitPeriod(t)
    assert time.monotonic() - t0 >= 25 * 0.002 * 0.9  # client-side: sleeps to the 2 ms period


@rows(CONTROL, "sendCustomScriptFunction", "sendCustomScript", "sendCustomScriptFile")
def _custom(x, name):
    c = x.c
    lines = "movej([0.1, -1.57, 1.57, -1.57, -1.57, 0.0], a=4.0, v=2.0)\nset_standard_digital_out(5, True)"
    if name == "sendCustomScriptFunction":
        assert c.sendCustomScriptFunction("custom_move", lines)
    else:
        script = ("def custom_move():\n write_output_integer_register(0, 1)\n " + lines.replace("\n", "\n ")
                  + "\n write_output_integer_register(0, 2)\nend\n")
        if name == "sendCustomScript":
            assert c.sendCustomScript(script)
        else:
            path = Path(os.environ.get("TMPDIR", "/tmp")) / f"harvest-custom-{os.getpid()}.script"
            path.write_text(script)
            try:
                assert c.sendCustomScriptFile(str(path))
            finally:
                path.unlink()
    assert _eventually(lambda: x.r.getActualQ()[0] == pytest.approx(0.1, abs=1e-9) and x.r.getDigitalOutState(5))
    assert _eventually(c.isProgramRunning)  # the client re-uploaded its control script
    assert x.io.setStandardDigitalOut(5, False)
    # outside the subset: refused before it starts, with the line in the log (checked on the raw port
    # in test_ur_emulator_robustness: the client would wait 600 s for its "done")


@rows(CONTROL, "setCustomScriptFile")
def _custom_file(x, name):
    import json

    text = json.loads(x.emu.ask("emulator script"))  # ur_rtde's own control script, as it sent it
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"harvest-control-{os.getpid()}.script"
    try:
        path.write_text(text)
        x.c.setCustomScriptFile(str(path))
        assert _eventually(x.c.isProgramRunning) and x.c.moveJ(Q1, 3.0, 40.0)
        path.write_text("def rtde_control():\n  textmsg(\"my own control loop\")\nend\n")
        n0 = x.n_events()
        x.c.setCustomScriptFile(str(path))  # a control script that is not ur_rtde's: refused, loudly
        assert _eventually(lambda: "not ur_rtde's control script" in x.events_since(n0))
        assert not x.c.moveJ(Q0, 1.0, 1.0)
    finally:
        path.unlink()


# ==================================================================== control: refused
REFUSED_CALLS = {
    "forceMode": lambda c: c.forceMode([0.0] * 6, [0, 0, 1, 0, 0, 0], [0, 0, 5, 0, 0, 0], 2, [0.1] * 6),
    "forceModeSetDamping": lambda c: c.forceModeSetDamping(0.1),
    "forceModeSetGainScaling": lambda c: c.forceModeSetGainScaling(0.5),
    "servoC": lambda c: c.servoC([-0.49, -0.13, 0.49, 2.22, 2.22, 0.0], 0.1, 0.5, 0.0),
    "toolContact": lambda c: c.toolContact([0, 0, 1, 0, 0, 0]),
    "moveUntilContact": lambda c: c.moveUntilContact([0, 0, -0.01, 0, 0, 0]),
    "startContactDetection": lambda c: c.startContactDetection([0, 0, 1, 0, 0, 0]),
    "stopContactDetection": lambda c: c.stopContactDetection(),
    "readContactDetection": lambda c: c.readContactDetection(),
    "ftRtdeInputEnable": lambda c: c.ftRtdeInputEnable(True, 0.5),
    "enableExternalFtSensor": lambda c: c.enableExternalFtSensor(True, 0.5),
    "setExternalForceTorque": lambda c: c.setExternalForceTorque([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]),
    "setGravity": lambda c: c.setGravity([0.0, 0.0, 9.82]),
    "directTorque": lambda c: c.directTorque([0.0] * 6),
    "getMassMatrix": lambda c: c.getMassMatrix(),
    "getCoriolisAndCentrifugalTorques": lambda c: c.getCoriolisAndCentrifugalTorques(),
    "getTargetJointAccelerations": lambda c: c.getTargetJointAccelerations(),
    "getJacobian": lambda c: c.getJacobian(),
    "getJacobianTimeDerivative": lambda c: c.getJacobianTimeDerivative(),
}
REFUSAL_WORDS = {"setExternalForceTorque": "malformed RTDE input"}


def _refused(x, name):
    n0 = x.n_events()
    try:
        result = REFUSED_CALLS[name](x.c)
    except RuntimeError:  # some of these the client itself cannot decode (registers it never subscribed)
        result = None
    realtime = ("forceMode", "directTorque", "setExternalForceTorque", "servoC")  # the client does not wait
    assert result is not True or name in realtime
    x.expect_refusal(REFUSAL_WORDS.get(name, name), n0)


for _name in REFUSED_CALLS:
    CONTROL[_name] = _refused


@rows(CONTROL, "FEATURE_BASE", "FEATURE_CUSTOM", "FEATURE_TOOL", "Feature", "FLAGS_DEFAULT", "FLAG_CUSTOM_SCRIPT",
      "FLAG_DISABLE_REMOTE_CONTROL_CHECK", "FLAG_NO_WAIT", "FLAG_UPLOAD_SCRIPT", "FLAG_USE_EXT_UR_CAP",
      "FLAG_VERBOSE", "Flags")
def _constant(x, name):
    cls = x.rc.RTDEControlInterface
    values = {"FEATURE_BASE": 0, "FEATURE_TOOL": 1, "FEATURE_CUSTOM": 2, "FLAGS_DEFAULT": 1, "FLAG_UPLOAD_SCRIPT": 1,
              "FLAG_USE_EXT_UR_CAP": 2, "FLAG_VERBOSE": 4, "FLAG_NO_WAIT": 16, "FLAG_CUSTOM_SCRIPT": 32,
              "FLAG_DISABLE_REMOTE_CONTROL_CHECK": 128}
    if name in values:
        assert int(getattr(cls, name)) == values[name]
    else:
        assert len(getattr(cls, name).__members__) == (3 if name == "Feature" else 9)


@pytest.mark.parametrize("name", sorted(CONTROL))
def test_control(x, name):
    CONTROL[name](x, name)
