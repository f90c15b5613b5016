"""The loopback UR controller in this process: the address check, the RTDE wire format on raw sockets,
input fields another connection holds, and faults injected into its control loop and its reader
threads (the next real client still moves; a starved reader does not trip the watchdog)."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from loopback import eventually, loopback_address

from harvest.ur_emulator import URControllerEmulator, check_loopback, wire
from harvest_core.errors import InputError

pytestmark = pytest.mark.network

Q0 = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]


def _address() -> str:
    return loopback_address(4)


def _eventually(predicate, timeout_s: float = 0.5) -> bool:
    return eventually(predicate, timeout_s, poll_s=0.002)


def test_refuses_non_loopback_addresses():
    with pytest.raises(InputError):
        check_loopback("192.168.1.5")
    check_loopback("127.4.5.6")
    check_loopback("192.168.1.5", allow_non_loopback=True)
    from harvest.cli import main

    assert main(["ur-emulator", "--host", "10.0.0.7"]) == 2


# ------------------------------------------------------------------ wire level (in-process, raw sockets)
def _send(sock, kind, payload=b""):
    sock.sendall(wire.package(kind, payload))


def _recv(sock):
    head = b""
    while len(head) < 3:
        head += sock.recv(3 - len(head))
    size, kind = wire.HEADER.unpack(head)
    body = b""
    while len(body) < size - 3:
        body += sock.recv(size - 3 - len(body))
    return kind, body


def test_rtde_wire_protocol_v2_recipes_and_500hz_stream():
    host = _address()
    with URControllerEmulator(host, q0=Q0) as emu, socket.create_connection((host, 30004), timeout=2) as s:
        _send(s, wire.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
        assert _recv(s) == (wire.REQUEST_PROTOCOL_VERSION, b"\x01")
        _send(s, wire.GET_URCONTROL_VERSION)
        kind, body = _recv(s)
        assert struct.unpack(">IIII", body)[:3] == (5, 11, 1)
        # an unknown variable is NOT_FOUND (recipe id 0): the client throws on that
        _send(s, wire.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 500.0) + b"timestamp,no_such_thing,")
        kind, body = _recv(s)
        assert body[0] == 0 and body[1:].decode().split(",") == ["DOUBLE", "NOT_FOUND"]
        names = "timestamp,actual_q,runtime_state,actual_digital_output_bits,joint_mode,payload_cog,robot_mode"
        _send(s, wire.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 500.0) + names.encode() + b",")
        kind, body = _recv(s)
        # the types the client's static table expects
        assert body[1:].decode().split(",") == ["DOUBLE", "VECTOR6D", "UINT32", "UINT64", "VECTOR6INT32",
                                                "VECTOR3D", "INT32"]
        ids = []
        for recipe in (b"input_int_register_0,", b"input_int_register_0,input_double_register_0,",
                       b"standard_digital_output_mask,standard_digital_output,"):
            _send(s, wire.CONTROL_PACKAGE_SETUP_INPUTS, recipe)
            ids.append(_recv(s)[1][0])
        assert ids == [1, 2, 3]
        _send(s, wire.CONTROL_PACKAGE_START)
        assert _recv(s) == (wire.CONTROL_PACKAGE_START, b"\x01")  # before any data package
        st = struct.Struct(">Bd6dIQ6i3di")
        stamps = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.3:
            kind, body = _recv(s)
            assert kind == wire.DATA_PACKAGE
            values = st.unpack(body)
            stamps.append(values[1])
        np.testing.assert_allclose(values[2:8], Q0)
        assert values[8] == 1 and values[-1] == 7  # no program yet; robot RUNNING
        steps = np.diff(stamps)
        # one package per 2 ms tick; when this process's threads are starved the loop catches up in
        # whole ticks (the 500 Hz rate itself is checked against the real client's clock below)
        assert np.all(steps > 0) and np.allclose(steps / 0.002, np.round(steps / 0.002), atol=1e-6)
        assert 40 <= len(stamps) <= 160
        # digital outputs through an input recipe (mask, level)
        _send(s, wire.DATA_PACKAGE, struct.pack(">BBB", 3, 0b1001, 0b1000))
        assert _eventually(lambda: emu.digital_outputs == 0b1000)
        _send(s, wire.CONTROL_PACKAGE_PAUSE)


# ------------------------------------------------------------------ supervision and resources
def test_a_fault_in_the_control_loop_is_logged_the_loop_goes_on_and_a_client_moves():
    """Any exception in a cycle (here injected into the robot model's step) becomes a logged fault:
    the robot halts, the program stops, simulated time goes on; the next real client moves."""
    import subprocess
    import sys

    host = _address()
    with URControllerEmulator(host, q0=Q0) as emu:
        emu.program_received("rtde_control", "def rtde_control():\n  def process_cmd(cmd):\n  end\n"
                                              "  signal_ready()\nend\n")
        step = emu.robot.step
        calls = {"n": 0}

        def failing_step():
            calls["n"] += 1
            if calls["n"] == 3:
                raise ZeroDivisionError("injected")
            step()

        emu.robot.step = failing_step
        assert _eventually(lambda: calls["n"] > 10)
        t0 = emu.time
        assert _eventually(lambda: emu.time > t0 + 0.05)  # the clock did not freeze
        assert "fault: control loop error (ZeroDivisionError: injected)" in " ".join(emu.events("fault"))
        assert not emu.program_running and emu.state()["loop_faults"] == 1
        emu.robot.step = step
        code = ("import rtde_control, sys\n"
                f"c = rtde_control.RTDEControlInterface({host!r})\n"
                f"ok = c.moveJ({[q + 0.1 for q in Q0]!r}, 2.0, 8.0)\n"
                "c.disconnect()\nsys.exit(0 if ok else 1)\n")
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        np.testing.assert_allclose(emu.joint_positions(), np.array(Q0) + 0.1, atol=1e-9)


def _raw_rtde(host: str) -> socket.socket:
    s = socket.create_connection((host, 30004), timeout=2)
    _send(s, wire.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    assert _recv(s) == (wire.REQUEST_PROTOCOL_VERSION, b"\x01")
    return s


def test_an_input_field_another_connection_holds_is_in_use_until_it_closes():
    host = _address()
    with URControllerEmulator(host, q0=Q0) as emu, _raw_rtde(host) as a:
        _send(a, wire.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_5,standard_digital_output_mask,")
        assert _recv(a)[1][0] == 1
        with _raw_rtde(host) as b:
            _send(b, wire.CONTROL_PACKAGE_SETUP_INPUTS, b"input_double_register_5,input_int_register_5,")
            kind, body = _recv(b)
            assert body[0] == 0 and body[1:].decode().split(",") == ["DOUBLE", "IN_USE"]
            assert "input_int_register_5 in use by" in " ".join(emu.events("rtde"))
            _send(b, wire.CONTROL_PACKAGE_SETUP_INPUTS, b"input_double_register_5,")  # a free one: accepted
            assert _recv(b)[1][0] == 1
        a.close()
        with _raw_rtde(host) as c:  # released when its holder closed (even before its reader noticed)
            _send(c, wire.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_5,")
            assert _recv(c)[1][0] == 1


def test_the_watchdog_judges_arrival_not_a_starved_reader_and_still_catches_a_silent_client():
    """A reader thread stalled for 0.3 s (as on a loaded machine) while the client keeps kicking
    every 20 ms does not trip a 100 ms watchdog: the bytes waiting unread count as arrived. A client
    that falls silent still stops the program within the period plus the loop's lateness."""
    import threading

    host = _address()
    with URControllerEmulator(host, q0=Q0) as emu, _raw_rtde(host) as s:
        emu.program_received("rtde_control", "def rtde_control():\n  def process_cmd(cmd):\n  end\n"
                                              "  signal_ready()\nend\n")
        _send(s, wire.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_0,input_double_register_0,")
        assert _recv(s)[1][0] == 1
        _send(s, wire.CONTROL_PACKAGE_START)
        assert _recv(s)[0] == wire.CONTROL_PACKAGE_START
        _send(s, wire.DATA_PACKAGE, struct.pack(">Bid", 1, 35, 10.0))  # setWatchdog(10 Hz)
        assert _eventually(lambda: emu.program.watchdog_period == 0.1)
        data = emu.rtde._data
        stalls = {"n": 0}

        def starved_reader(conn, payload, arrival):
            stalls["n"] += 1
            if stalls["n"] == 5:
                time.sleep(0.3)  # the reader thread gets no CPU for 0.3 s
            data(conn, payload, arrival)

        emu.rtde._data = starved_reader
        kicking = threading.Event()
        kicking.set()

        def kick():
            while kicking.is_set():
                _send(s, wire.DATA_PACKAGE, struct.pack(">Bid", 1, 0, 0.0))
                time.sleep(0.02)

        kicker = threading.Thread(target=kick)
        kicker.start()
        try:
            assert _eventually(lambda: stalls["n"] > 25, 3.0)  # past the stall
            assert emu.program_running, emu.events()[-3:]
        finally:
            kicking.clear()
            kicker.join()
        t_silent = emu.time
        assert _eventually(lambda: not emu.program_running, 2.0)
        events = emu.state()["events"]
        t_stop = next(t for t, e in events if e.startswith("watchdog: no update"))
        assert t_stop - t_silent < 0.1 + 0.3, t_stop - t_silent  # the period, plus this machine's lateness


@pytest.mark.parametrize("request_line", ["shutdown", "emulator shutdown"])
def test_a_shutdown_is_answered_before_the_controller_goes_down(request_line):
    """The reply to a dashboard shutdown arrives before the connection closes (a soak run beside a
    busy process once read an end of file instead: the emulator stopped before it replied), then the
    emulator stops."""
    host = _address()
    emu = URControllerEmulator(host, q0=Q0).start()
    try:
        with socket.create_connection((host, 29999), timeout=5) as s:
            got = b""
            s.sendall(request_line.encode() + b"\n")
            while chunk := s.recv(4096):
                got += chunk
        lines = got.decode().splitlines()
        assert lines[0].startswith("Connected: Universal Robots Dashboard Server")
        assert lines[1] == ("Shutting down" if request_line == "shutdown" else "emulator: shutting down")
        assert _eventually(lambda: not emu.running, 5.0)
    finally:
        emu.stop()
