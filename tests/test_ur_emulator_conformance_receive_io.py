"""ur_rtde 1.6.5 against the emulator: the rows of RTDEReceiveInterface and RTDEIOInterface
(docs/ur-rtde-conformance.md; the other rows are in the other ``test_ur_emulator_conformance_*.py``).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
import ur_conformance as conformance
from ur_conformance import MODEL, Q0, Q1, _eventually, _once, _standing

pytestmark = pytest.mark.network
cell, x = conformance.cell, conformance.x  # fixtures: this module's emulator and clients; x restores them per row

RECEIVE: dict[str, object] = {}
IO: dict[str, object] = {}


# ==================================================================== RTDEReceiveInterface
def _recv_kinematics(x, name):
    r = x.r
    assert x.c.moveJ(Q1, 3.0, 40.0) and _standing(x)
    q = np.array(r.getActualQ())
    np.testing.assert_allclose(q, Q1, atol=1e-9)
    value = getattr(r, name)()
    expected = {"getActualQ": Q1, "getTargetQ": Q1, "getActualTCPPose": MODEL.tcp_pose_ur(q),
                "getTargetTCPPose": MODEL.tcp_pose_ur(q), "getActualQd": [0] * 6, "getTargetQd": [0] * 6,
                "getTargetQdd": [0] * 6, "getActualTCPSpeed": [0] * 6, "getTargetTCPSpeed": [0] * 6}[name]
    np.testing.assert_allclose(value, expected, atol=1e-9)
    if name in ("getActualQd", "getTargetQd", "getActualTCPSpeed", "getTargetTCPSpeed"):
        assert x.c.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.0)  # moving: the model's derivatives
        assert _eventually(lambda: abs(getattr(r, "getActualQd" if "TCP" in name else name)()[0] - 0.1) < 1e-12)
        if "TCP" in name:
            jac = MODEL.jacobian(np.array(r.getActualQ()), frame="tcp", reference="world")
            np.testing.assert_allclose(getattr(r, name)(), jac @ [0.1, 0, 0, 0, 0, 0], atol=1e-4)
        assert x.c.speedStop(10.0)
    elif name == "getTargetQdd":
        assert x.c.speedJ([0.5, 0, 0, 0, 0, 0], 1.0, 0.0)  # 0.5 s ramp at 1 rad/s^2
        assert _eventually(lambda: abs(r.getTargetQdd()[0] - 1.0) < 1e-9)
        assert x.c.speedStop(10.0)


def _recv_state(x, name):
    r = x.r
    expected = {"getRobotMode": 7, "getSafetyMode": 1, "getRuntimeState": 2, "getRobotStatus": 3,
                "getSafetyStatusBits": 1, "getJointMode": [253] * 6, "isProtectiveStopped": False,
                "isEmergencyStopped": False}[name]
    assert getattr(r, name)() == expected
    if name in ("isProtectiveStopped", "getSafetyStatusBits", "getSafetyMode"):
        x.emu.trigger_protective_stop()
        assert _eventually(r.isProtectiveStopped) and r.getSafetyMode() == 3 and r.getSafetyStatusBits() & 4
    elif name in ("isEmergencyStopped", "getRobotMode", "getJointMode"):
        x.emu.trigger_emergency_stop()
        assert _eventually(r.isEmergencyStopped) and r.getRobotMode() == 3 and r.getJointMode() == [239] * 6
    else:
        x.c.stopScript()
        assert _eventually(lambda: r.getRuntimeState() == 1 and r.getRobotStatus() == 1)


def _recv_io(x, name):
    r, io = x.r, x.io
    if name in ("getDigitalOutState", "getActualDigitalOutputBits"):
        assert io.setStandardDigitalOut(2, True)
        assert _eventually(lambda: r.getDigitalOutState(2) and r.getActualDigitalOutputBits() & 4)
        assert io.setStandardDigitalOut(2, False)
        assert _eventually(lambda: not r.getDigitalOutState(2))
    elif name in ("getStandardAnalogOutput0", "getStandardAnalogOutput1"):
        i = int(name[-1])
        assert io.setAnalogOutputVoltage(i, 0.25)
        assert _eventually(lambda: abs(getattr(r, name)() - 2.5) < 1e-12)  # 0-10 V
        assert io.setAnalogOutputCurrent(i, 0.5)
        assert _eventually(lambda: abs(getattr(r, name)() - 0.012) < 1e-12)  # 4-20 mA
    elif name in ("getSpeedScaling", "getSpeedScalingCombined", "getTargetSpeedFraction"):
        assert getattr(r, name)() == 1.0
        assert io.setSpeedSlider(0.5)  # the slider: speed scaling (the trajectory limiter) stays 1
        expected = 1.0 if name == "getSpeedScaling" else 0.5  # combined = scaling * fraction (client-side)
        assert _eventually(lambda: r.getTargetSpeedFraction() == 0.5 and getattr(r, name)() == expected)
        assert io.setSpeedSlider(1.0)
        assert _eventually(lambda: getattr(r, name)() == 1.0)
        x.c.stopScript()
        assert _eventually(lambda: not x.c.isProgramRunning())
        assert getattr(r, name)() == (1.0 if name == "getTargetSpeedFraction" else 1.0)
    elif name in ("getPayload", "getPayloadCog", "getPayloadInertia"):
        assert x.c.setTargetPayload(0.8, [0.0, 0.0, 0.05], [0.01, 0.01, 0.02, 0.0, 0.0, 0.0])
        expected = {"getPayload": 0.8, "getPayloadCog": [0, 0, 0.05],
                    "getPayloadInertia": [0.01, 0.01, 0.02, 0, 0, 0]}[name]
        assert _eventually(lambda: np.allclose(getattr(r, name)(), expected, atol=1e-12))
        assert x.c.setTargetPayload(0.0, [0.0, 0.0, 0.0], [0.0] * 6)
    elif name in ("getOutputIntRegister", "getOutputDoubleRegister"):
        assert x.c.sendCustomScriptFunction("regs", "write_output_integer_register(12, 42)\n"
                                                    "write_output_float_register(13, 2.5)")
        assert _eventually(lambda: r.getOutputIntRegister(12) == 42 and r.getOutputDoubleRegister(13) == 2.5)
        assert _eventually(x.c.isProgramRunning)


def _recv_time(x, name):
    r = x.r
    if name == "getTimestamp":
        t_wall, t_robot = time.monotonic(), r.getTimestamp()
        time.sleep(0.3)
        rate = (r.getTimestamp() - t_robot) / (time.monotonic() - t_wall)
        assert 0.7 < rate < 1.3  # controller time keeps up with the wall clock
        assert round(r.getTimestamp() / 0.002, 6).is_integer()  # in whole 2 ms steps
    else:  # initPeriod / waitPeriod: client-side timing helpers
        t0 = time.monotonic()
        for _ in range(10):
            r.waitPeriod(r.initPeriod())
        assert time.monotonic() - t0 >= 10 * 0.002 * 0.9


def _recv_accelerometer(x, name):
    assert x.c.moveJ(Q1, 3.0, 40.0) and _standing(x)
    rot = MODEL.fk_flange(np.array(Q1)).rotation
    np.testing.assert_allclose(x.r.getActualToolAccelerometer(), rot.T @ [0, 0, 9.81], atol=1e-9)


CONSTANTS = {"getActualCurrent": [0.0] * 6, "getTargetCurrent": [0.0] * 6, "getTargetMoment": [0.0] * 6,
             "getJointControlOutput": [0.0] * 6, "getJointTemperatures": [30.0] * 6,
             "getActualJointVoltage": [48.0] * 6, "getActualMainVoltage": 48.0, "getActualRobotVoltage": 48.0,
             "getActualRobotCurrent": 0.5, "getActualMomentum": 0.0, "getActualExecutionTime": 0.3,
             "getActualTCPForce": [0.0] * 6, "getFtRawWrench": [0.0] * 6, "getActualDigitalInputBits": 0,
             "getStandardAnalogInput0": 0.0, "getStandardAnalogInput1": 0.0}


def _recv_constant(x, name):
    assert getattr(x.r, name)() == CONSTANTS[name]
    if name == "getActualDigitalInputBits":
        assert not any(x.r.getDigitalInState(i) for i in range(8))


def _recv_connection(x, name):
    import rtde_receive

    r2 = rtde_receive.RTDEReceiveInterface(x.host, -1.0, ["timestamp", "actual_q"])  # a restricted recipe
    try:
        assert r2.isConnected()
        np.testing.assert_allclose(r2.getActualQ(), Q0, atol=1e-12)
        r2.disconnect()  # then reconnect (on a live link ur_rtde 1.6.5 can crash: not done)
        assert not r2.isConnected()
        assert r2.reconnect() and r2.isConnected()
        np.testing.assert_allclose(r2.getActualQ(), Q0, atol=1e-12)
    finally:
        r2.disconnect()
    assert not r2.isConnected()


def _recv_recording(x, name):
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"harvest-record-{os.getpid()}.csv"
    try:
        assert x.r.startFileRecording(str(path), ["timestamp", "actual_q"])
        time.sleep(0.1)
        assert x.r.stopFileRecording()
        rows_ = path.read_text().strip().splitlines()
        assert rows_[0].startswith("timestamp") and len(rows_) > 10
    finally:
        path.unlink(missing_ok=True)


for _names, _fn in (
    (("getActualQ", "getTargetQ", "getActualTCPPose", "getTargetTCPPose", "getActualQd", "getTargetQd",
      "getTargetQdd", "getActualTCPSpeed", "getTargetTCPSpeed"), _recv_kinematics),
    (("getRobotMode", "getSafetyMode", "getRuntimeState", "getRobotStatus", "getSafetyStatusBits", "getJointMode",
      "isProtectiveStopped", "isEmergencyStopped"), _recv_state),
    (("getDigitalOutState", "getActualDigitalOutputBits", "getStandardAnalogOutput0", "getStandardAnalogOutput1",
      "getSpeedScaling", "getSpeedScalingCombined", "getTargetSpeedFraction", "getPayload", "getPayloadCog",
      "getPayloadInertia", "getOutputIntRegister", "getOutputDoubleRegister"), _recv_io),
    (("getTimestamp", "initPeriod", "waitPeriod"), _recv_time),
    (("getActualToolAccelerometer",), _recv_accelerometer),
    (tuple(CONSTANTS) + ("getDigitalInState",), _recv_constant),
    (("isConnected", "disconnect", "reconnect"), _once(_recv_connection)),
    (("startFileRecording", "stopFileRecording"), _once(_recv_recording)),
):
    for _n in _names:
        RECEIVE[_n] = _fn
CONSTANTS["getDigitalInState"] = None  # checked with getActualDigitalInputBits
RECEIVE["getDigitalInState"] = lambda x, name: _recv_constant(x, "getActualDigitalInputBits")


# ==================================================================== RTDEIOInterface
def _io_outputs(x, name):
    io, r = x.io, x.r
    bit = {"setStandardDigitalOut": 1, "setConfigurableDigitalOut": 8 + 3, "setToolDigitalOut": 16 + 1}[name]
    n = {"setStandardDigitalOut": 1, "setConfigurableDigitalOut": 3, "setToolDigitalOut": 1}[name]
    assert getattr(io, name)(n, True)
    assert _eventually(lambda: r.getActualDigitalOutputBits() == 1 << bit)
    assert getattr(io, name)(n, False)
    assert _eventually(lambda: r.getActualDigitalOutputBits() == 0)


def _io_analog(x, name):
    _recv_io(x, "getStandardAnalogOutput0" if name == "setAnalogOutputVoltage" else "getStandardAnalogOutput1")


def _io_slider(x, name):
    io, r, c = x.io, x.r, x.c
    assert io.setSpeedSlider(0.5)
    assert _eventually(lambda: r.getTargetSpeedFraction() == 0.5)
    try:
        assert c.moveJ(Q1, 1.0, 40.0, True)  # cruising at the slider's share of 1 rad/s
        peak = 0.0
        while c.getAsyncOperationProgress() >= 0:
            peak = max(peak, max(abs(v) for v in r.getActualQd()))
            time.sleep(0.002)
        assert 0.48 < peak <= 0.5 + 1e-9, peak
    finally:
        assert io.setSpeedSlider(1.0)


def _io_registers(x, name):
    io = x.io
    if name == "setInputIntRegister":
        assert io.setInputIntRegister(20, -7)
        assert _eventually(lambda: x.emu.state()["inputs"].get("input_int_register_20") == -7)
    else:
        assert io.setInputDoubleRegister(21, 3.25)
        assert _eventually(lambda: x.emu.state()["inputs"].get("input_double_register_21") == 3.25)


def _io_connection(x, name):
    import rtde_io

    assert x.io.isConnected()
    if name == "isConnected":
        # a second IO interface: its input fields are in use by the first; the controller answers IN_USE
        with pytest.raises(RuntimeError, match="already in use"):
            rtde_io.RTDEIOInterface(x.host)
        assert "in use by" in x.events("rtde: input recipe")
    elif name == "reconnect":  # after a disconnect (on a live link ur_rtde 1.6.5 can crash: not done)
        x.io.disconnect()
        assert x.io.reconnect() and x.io.isConnected()
    else:
        x.io.disconnect()
        assert not x.io.isConnected()
        x.io = rtde_io.RTDEIOInterface(x.host)  # its fields were released: a new interface gets them
    assert x.io.setStandardDigitalOut(0, True)
    assert _eventually(lambda: x.r.getDigitalOutState(0))
    assert x.io.setStandardDigitalOut(0, False)


for _names, _fn in ((("setStandardDigitalOut", "setConfigurableDigitalOut", "setToolDigitalOut"), _io_outputs),
                    (("setAnalogOutputVoltage", "setAnalogOutputCurrent"), _io_analog),
                    (("setSpeedSlider",), _io_slider),
                    (("setInputIntRegister", "setInputDoubleRegister"), _io_registers),
                    (("isConnected", "disconnect", "reconnect"), _io_connection)):
    for _n in _names:
        IO[_n] = _fn


@pytest.mark.parametrize("name", sorted(RECEIVE))
def test_receive(x, name):
    RECEIVE[name](x, name)


@pytest.mark.parametrize("name", sorted(IO))
def test_io(x, name):
    IO[name](x, name)
