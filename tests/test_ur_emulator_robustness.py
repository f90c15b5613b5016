"""The emulator under hostile input: garbage, truncated and huge packages, unknown commands and
invalid UTF-8 on every port; afterwards a fresh real ur_rtde client moves the robot and the
emulator's memory and threads are where they were. A client that stops reading its stream
loses packages for a while, then its connection, and never the controller its clock. Loopback addresses only (127.x.y.z, one per module); bounded in count (about 260
connections) and time.
"""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from loopback import eventually, loopback_address

from harvest.ur_emulator import URControllerEmulator, wire
from harvest.ur_emulator.process import EmulatorProcess

pytestmark = pytest.mark.network

Q0 = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]


def _address() -> str:
    return loopback_address(6)


def _rss_kb(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def _eventually(predicate, timeout_s: float = 5.0) -> bool:
    return eventually(predicate, timeout_s, poll_s=0.01)


def _exchange(host: str, port: int, data: bytes, read: bool = False, until: bytes = b"") -> bytes:
    """Connect, send ``data``, read what comes back within a moment (if asked; at most until ``until``
    has come), close."""
    with socket.create_connection((host, port), timeout=2.0) as s:
        try:
            s.sendall(data)
        except OSError:  # the emulator may close first (a line too long)
            pass
        reply = b""
        if read:
            s.settimeout(0.3)
            try:
                while len(reply) < 1 << 16 and not (until and until in reply):
                    chunk = s.recv(1 << 16)
                    if not chunk:
                        break
                    reply += chunk
            except OSError:
                pass
        return reply


def _pkg(kind: int, payload: bytes = b"") -> bytes:
    return wire.package(kind, payload)


def _rtde_cases(rng: np.random.Generator) -> list[bytes]:
    v2 = _pkg(wire.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    return [
        rng.integers(0, 256, 2048, dtype=np.uint8).tobytes(),  # garbage
        b"\x00",  # a truncated header
        b"\x00\x0a\x56",  # a header announcing 7 payload bytes that never come
        struct.pack(">HB", 65535, wire.DATA_PACKAGE) + b"\x01" * 300,  # a huge length field, cut short
        struct.pack(">HB", 1, wire.REQUEST_PROTOCOL_VERSION),  # a size below the header's own
        _pkg(0) + _pkg(255) + _pkg(ord("X"), b"junk") + _pkg(wire.TEXT_MESSAGE, b"hello"),  # unknown commands
        v2 + _pkg(wire.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 500.0) + b"\xff\xfe\xfd,timestamp,"),
        v2 + _pkg(wire.CONTROL_PACKAGE_SETUP_INPUTS, "input_int_register_0,\u00e9t\u00e9,".encode("latin-1")),
        v2 + _pkg(wire.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", float("nan")) + b"timestamp,"),
        v2 + _pkg(wire.DATA_PACKAGE, b"\x07" + b"\x00" * 40),  # data for a recipe that does not exist
        v2 + _pkg(wire.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_30,") + _pkg(wire.DATA_PACKAGE, b"\x01\x00"),
        _pkg(wire.REQUEST_PROTOCOL_VERSION),  # no payload
        _pkg(wire.CONTROL_PACKAGE_START) + _pkg(wire.CONTROL_PACKAGE_PAUSE),  # start with no recipe
    ]


def _script_cases(rng: np.random.Generator) -> list[bytes]:
    return [
        rng.integers(0, 256, 2048, dtype=np.uint8).tobytes(),
        b"def broken():\n  \xff\xfe textmsg(\"\xc3\x28\")\nend\n",  # invalid UTF-8
        b"x" * (100 * 1024) + b"\n",  # a line over the 64 KiB bound
        b"def never_ends():\n  textmsg(\"a\")\n",  # a program cut short
        b"def foo():\n  bogus_function(1, 2)\nend\n",  # outside the emulated subset: refused
        b"set_standard_digital_out(9, True)\n",  # a one-line program with a runtime error
        b"def rtde_control():\n  textmsg(\"not the real one\")\nend\n",  # a control script that is not ur_rtde's
    ]


def _dashboard_cases(rng: np.random.Generator) -> list[bytes]:
    return [
        rng.integers(0, 256, 2048, dtype=np.uint8).tobytes(),
        b"robotmode\xff\xfe\n\xc3\x28\n",  # invalid UTF-8
        b"emulator drop_connections abc\n",
        b"emulator stall_stream -1\nemulator nonsense\nemulator\n",
        b"no such command\n" * 20,
        b"\n\r\n  \n",
    ]


def test_garbage_on_every_port_then_a_real_client_moves_and_memory_is_bounded():
    import rtde_control
    import rtde_receive

    rng = np.random.default_rng(16)
    with EmulatorProcess(_address(), q0=Q0) as emu:
        host, pid = emu.host, emu._proc.pid
        threads0 = emu.state()["threads"]
        cases = [(30004, c) for c in _rtde_cases(rng)] + [(30003, c) for c in _script_cases(rng)] + \
            [(29999, c) for c in _dashboard_cases(rng)]
        for port, data in cases:  # warm-up round: allocator and caches settle
            _exchange(host, port, data)
        rss0 = _rss_kb(pid)
        t0 = time.monotonic()
        n = 0
        for _ in range(9):
            for port, data in cases:
                _exchange(host, port, data)
                n += 1
        assert n >= 230
        # every connection was served and has ended (what is left: our control line)
        assert _eventually(lambda: sum(emu.state()["connections"].values()) <= 1), emu.state()["connections"]
        elapsed = time.monotonic() - t0

        # the dashboard: errors, not dropped connections; a 4 MB line is refused at once
        reply = _exchange(host, 29999, b"emulator drop_connections abc\nrobotmode\n", read=True,
                          until=b"Robotmode: RUNNING\n")
        assert b"emulator: error: drop_connections needs a number" in reply  # ... and the line still answers:
        assert b"Robotmode: RUNNING" in reply
        t_line = time.monotonic()
        reply = _exchange(host, 29999, b"a" * (4 << 20), read=True, until=b"bytes\n")
        assert b"line longer than" in reply and time.monotonic() - t_line < 3.0
        assert b"could not understand" in _exchange(host, 29999, b"\xff\xfe\xfd\n", read=True, until=b"'\n")

        # (a connection the kernel queued may still be waiting for the server's accept() under load:
        # its program ends at the first control tick after it arrives; one that never ends fails here)
        assert _eventually(lambda: emu.state()["program"] is None), emu.state()["program"]
        state = emu.state()
        events = " | ".join(e for _, e in state["events"])
        assert "rtde: " in events and "script foo refused" in events and "not ur_rtde's control script" in events
        assert state["loop_faults"] == 0  # (a program that never ended failed just above)
        rss1 = _rss_kb(pid)
        assert rss1 - rss0 < 20 * 1024, f"RSS grew {rss1 - rss0} kB over {n} connections ({elapsed:.1f} s)"

        c = rtde_control.RTDEControlInterface(host)
        r = rtde_receive.RTDEReceiveInterface(host)
        try:
            target = [q + 0.1 for q in Q0]
            assert c.moveJ(target, 3.0, 40.0)
            assert _eventually(lambda: np.abs(np.array(r.getActualQ()) - target).max() < 1e-9, 1.0)
        finally:
            c.disconnect()
            r.disconnect()
        assert _eventually(lambda: emu.state()["threads"] <= threads0), (emu.state()["threads"], threads0)


def _stream(host: str) -> socket.socket:
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((host, 30004))
    s.sendall(_pkg(wire.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)))
    assert s.recv(16)
    names = ",".join(n for n in wire.OUTPUT_TYPES if not n.startswith(("output_", "input_")))
    s.sendall(_pkg(wire.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 500.0) + b"timestamp," + names.encode()))
    time.sleep(0.05)
    s.recv(1 << 16)
    s.sendall(_pkg(wire.CONTROL_PACKAGE_START))
    return s


def test_a_client_behind_loses_packages_one_that_never_reads_is_dropped_and_the_clock_keeps_pace():
    host = _address()
    with URControllerEmulator(host, q0=Q0) as emu:
        emu.rtde.stuck_timeout_s = 0.5  # (3 s by default) and a small send buffer: seconds, not tens
        emu.rtde.send_buffer_bytes = 32768
        with _stream(host), _stream(host) as late:  # the first one never reads
            t_wall, t_robot = time.monotonic(), emu.time
            time.sleep(0.3)  # "late" does not read for 0.3 s, then reads on
            late.settimeout(0.5)
            late_data = b""
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                late_data = (late_data + late.recv(1 << 16))[-(1 << 16):]
            assert _eventually(lambda: "has not read its data stream" in " | ".join(emu.events("rtde")), 5.0)
            rate = (emu.time - t_robot) / (time.monotonic() - t_wall)
            assert rate > 0.2, rate  # the 500 Hz loop never waited on the stuck socket (it froze before)
            events = " | ".join(emu.events("rtde"))
            assert "reads again" in events and events.count("dropped") == 1, events
            assert _eventually(lambda: len(emu.rtde.conns) == 1)  # "late" kept its connection


def test_a_secondary_program_runs_beside_the_control_program_and_may_not_move():
    host = _address()
    with URControllerEmulator(host, q0=Q0) as emu:
        emu.program_received("rtde_control", "def rtde_control():\n  def process_cmd(cmd):\n  end\n"
                                              "  signal_ready()\nend\n")
        _exchange(host, 30003, b"sec io():\n  set_standard_digital_out(4, True)\nend\n"
                               b"sec mover():\n  movej([0, 0, 0, 0, 0, 0], a=1.0, v=1.0)\nend\n")
        assert _eventually(lambda: "script mover refused" in " | ".join(emu.events("script")))
        assert emu.digital_outputs == 1 << 4 and emu.program_running and emu.state()["program"] == "rtde_control"
        np.testing.assert_allclose(emu.joint_positions(), Q0)
