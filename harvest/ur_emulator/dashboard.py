"""The dashboard server (port 29999): one request line in, one reply line out.

Replies are the ones PolyScope 5.11 gives and ``ur_rtde``'s DashboardClient checks
(``Stopped``, ``Protective stop releasing``, ...). A line is bounded
(:data:`MAX_LINE` bytes; a longer one is answered with an error and the connection
closed) and split in linear time. ``emulator ...`` lines drive the emulator's faults and
read its state; a malformed one is answered with an error, never a dropped connection.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time

from harvest.ur_emulator import net
from harvest.ur_emulator.state import (
    IDLE,
    POWER_OFF,
    ROBOT_MODE_NAMES,
    RUNNING,
    SAFETY_NAMES,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    SAFETY_ROBOT_EMERGENCY_STOP,
)

MAX_LINE = 16384
PARTIAL_LINE_S = 30.0  # the rest of a started request line must arrive within this
FAULTS_HELP = ("use protective_stop, emergency_stop, release_emergency_stop, drop_connections [s], "
               "stall_stream [s], resume, state, status, script or shutdown")


class DashboardServer:
    """Dashboard side of :class:`harvest.ur_emulator.controller.URControllerEmulator`."""

    def __init__(self, emu) -> None:
        self.emu = emu
        self.socks: set[socket.socket] = set()
        self.control_socks: set[socket.socket] = set()  # sent 'emulator ...': not dropped by drop_connections
        self.popup: str | None = None
        self._stop_after_reply: set[socket.socket] = set()
        """connections that asked for a shutdown: the emulator stops once the reply is sent (a real
        controller answers 'Shutting down' before it goes down; stopping first closed this
        connection before the reply, and the client read an end of file)"""
        self.user_role = "PROGRAMMER"

    def serve(self, sock: socket.socket, peer: str) -> None:
        emu = self.emu
        with emu._lock:
            self.socks.add(sock)
        net.keepalive(sock)
        net.send_timeout(sock, 5.0)
        reader = net.LineReader(MAX_LINE)
        partial_since: float | None = None
        try:
            sock.sendall(b"Connected: Universal Robots Dashboard Server\n")
            while emu.running:
                if not net.wait_readable(sock, 1.0):
                    if reader.pending and partial_since and time.monotonic() - partial_since > PARTIAL_LINE_S:
                        emu.event(f"dashboard: {peer} left a request unfinished for {PARTIAL_LINE_S:g} s: closed")
                        return
                    continue
                data = sock.recv(65536)
                if not data:
                    return
                try:
                    lines = reader.feed(data)
                except net.LineTooLong:
                    emu.event(f"dashboard: {peer} sent a line longer than {MAX_LINE} bytes: connection closed")
                    sock.sendall(f"could not understand: line longer than {MAX_LINE} bytes\n".encode())
                    return
                partial_since = (partial_since or time.monotonic()) if reader.pending else None
                for line in lines:
                    reply, close = self.answer(line.decode("utf-8", errors="replace").strip(), sock)
                    sock.sendall((reply + "\n").encode("utf-8", errors="replace"))
                    self._stop_if_asked(sock)
                    if close:
                        return
        except OSError:
            pass
        finally:
            with emu._lock:
                self.socks.discard(sock)
                self.control_socks.discard(sock)
            net.close(sock)
            self._stop_if_asked(sock)  # the reply could not be sent: stop all the same

    def drop_all(self) -> None:
        with self.emu._lock:
            socks = [s for s in self.socks if s not in self.control_socks]
        for s in socks:
            net.shutdown(s)

    # ------------------------------------------------------------------ requests
    def answer(self, request: str, sock: socket.socket | None = None) -> tuple[str, bool]:
        """One dashboard request -> (reply line, close connection)."""
        emu = self.emu
        req = request.strip()
        low = req.lower()
        with emu._lock:
            if low.startswith("emulator"):
                if sock is not None:
                    self.control_socks.add(sock)
                return self._emulator(low.split()[1:], sock), False
            if low == "polyscopeversion":
                major, minor, bugfix, build = emu.version
                return f"URSoftware {major}.{minor}.{bugfix}.{build} (Jul 27 2021)", False
            if low == "version":
                return ".".join(str(v) for v in emu.version), False
            if low == "get serial number":
                return emu.serial_number, False
            if low == "get robot model":
                return "UR5", False
            if low == "is in remote control":
                return "true", False
            if low == "robotmode":
                return f"Robotmode: {ROBOT_MODE_NAMES.get(emu.robot_mode, 'RUNNING')}", False
            if low == "safetystatus":
                return f"Safetystatus: {SAFETY_NAMES[emu.safety_mode]}", False
            if low == "safetymode":
                return f"Safetymode: {SAFETY_NAMES[emu.safety_mode]}", False
            if low == "programstate":
                name = emu.program_name
                return (f"PLAYING {name}" if name else "STOPPED <unnamed>"), False
            if low == "running":
                return f"Program running: {'true' if emu.program_name else 'false'}", False
            if low == "get loaded program":
                return "No program loaded", False
            if low == "isprogramsaved":
                return "false <unnamed>", False
            if low == "stop":
                emu.stop_program("dashboard stop")
                emu.event("dashboard: stop")
                return "Stopped", False
            if low == "pause":  # no program loaded from the dashboard can run here
                return "Failed to execute: pause", False
            if low == "play":
                return "Failed to execute: play", False
            if low.startswith("load "):
                return f"File not found: {req[5:]}", False
            if low == "power on":
                if emu.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
                    return "Failed to execute: power on (emergency stop active)", False
                if emu.robot_mode == POWER_OFF:
                    emu.robot_mode = IDLE
                emu.event("dashboard: power on")
                return "Powering on", False
            if low == "power off":
                emu.robot_mode = POWER_OFF
                emu.stop_program("power off", halt=True)
                emu.event("dashboard: power off")
                return "Powering off", False
            if low == "brake release":
                if emu.robot_mode == POWER_OFF:
                    return "Failed to execute: brake release (robot is powered off)", False
                emu.robot_mode = RUNNING
                emu.event("dashboard: brake release")
                return "Brake releasing", False
            if low == "unlock protective stop":
                if emu.safety_mode != SAFETY_PROTECTIVE_STOP:
                    return "Protective stop releasing", False
                if time.monotonic() - emu.ps_time < emu.unlock_delay_s:
                    return (f"Cannot unlock protective stop until {emu.unlock_delay_s:g}s after occurrence. "
                            "Always inspect cause of protective stop before unlocking"), False
                emu.safety_mode = SAFETY_NORMAL
                emu.event("dashboard: protective stop unlocked")
                return "Protective stop releasing", False
            if low == "close safety popup":
                emu.event("dashboard: safety popup closed")
                return "closing safety popup", False
            if low == "close popup":
                self.popup = None
                emu.event("dashboard: popup closed")
                return "closing popup", False
            if low.startswith("popup"):
                self.popup = req[5:].strip()
                emu.event(f"dashboard: popup {self.popup!r}")
                return "showing popup", False
            if low.startswith("addtolog"):
                emu.event(f"log: {req[8:].strip()}")
                return "Added log message", False
            if low == "restart safety":
                if emu.safety_mode != SAFETY_NORMAL:
                    emu.safety_mode = SAFETY_NORMAL
                    emu.robot_mode = POWER_OFF
                emu.event("dashboard: restart safety")
                return "Restarting safety", False
            if low.startswith("setuserrole"):
                role = req.split(" ", 1)[-1].strip()
                self.user_role = role.upper()
                emu.event(f"dashboard: user role {role}")
                return f"Setting user role: {role}", False
            if low == "shutdown":
                emu.event("dashboard: shutdown")
                emu.robot_mode = POWER_OFF
                emu.stop_program("shutdown", halt=True)
                self._stop_when_answered(sock)
                return "Shutting down", True
            if low == "quit":
                return "Disconnected", True
            return f"could not understand: '{req}'", False

    def _stop_when_answered(self, sock: socket.socket | None) -> None:
        """Stop the emulator once the reply on ``sock`` is sent (at once without one). Called with
        the emulator's lock held."""
        if sock is None:
            threading.Thread(target=self.emu.stop, daemon=True).start()
        else:
            self._stop_after_reply.add(sock)

    def _stop_if_asked(self, sock: socket.socket) -> None:
        """Stop the emulator (on a thread of its own) if ``sock`` asked for a shutdown that is not
        under way yet."""
        with self.emu._lock:
            asked = sock in self._stop_after_reply
            self._stop_after_reply.discard(sock)
        if asked:
            threading.Thread(target=self.emu.stop, daemon=True).start()

    def _emulator(self, words: list[str], sock: socket.socket | None = None) -> str:
        emu = self.emu
        kind = words[0] if words else ""
        arg = None
        if len(words) > 2 or (len(words) == 2 and kind not in ("drop_connections", "stall_stream")):
            return f"emulator: error: '{' '.join(words)}' has too many words; {FAULTS_HELP}"
        if len(words) == 2:
            try:
                arg = float(words[1])
            except ValueError:
                arg = math.nan
            if not (math.isfinite(arg) and arg >= 0):
                return f"emulator: error: {kind} needs a number of seconds >= 0, got '{words[1]}'"
        if kind == "state":
            return json.dumps(emu.state())
        if kind == "status":
            return json.dumps(emu.status())
        if kind == "script":
            return json.dumps(emu.control_script)
        if kind == "shutdown":
            self._stop_when_answered(sock)
            return "emulator: shutting down"
        if kind == "protective_stop":
            emu.protective_stop("requested through the dashboard")
        elif kind == "emergency_stop":
            emu.trigger_emergency_stop()
        elif kind == "release_emergency_stop":
            emu.release_emergency_stop()
        elif kind == "drop_connections":
            threading.Thread(target=emu.drop_connections, args=(arg if arg is not None else 0.5,),
                             daemon=True).start()
        elif kind == "stall_stream":
            emu.stall_stream(arg if arg is not None else math.inf)
        elif kind == "resume":
            emu.resume()
        else:
            return f"emulator: error: unknown command '{kind}'; {FAULTS_HELP}"
        return f"emulator: {kind} ok"
