"""Run the emulator in its own process and drive its faults from Python.

The ``ur_rtde`` client's constructors block while holding Python's GIL, so a client and
an emulator can't share one Python process (the emulator's threads could not answer the
handshake). A real controller is another machine anyway: :class:`EmulatorProcess`
starts ``python -m harvest.ur_emulator`` and talks to it over its dashboard port, with
the same fault and read-out methods as :class:`URControllerEmulator`.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from harvest.ur_emulator.controller import DASHBOARD_PORT, EmulatorError, check_loopback

_REPO = Path(__file__).resolve().parents[2]


def check_address_free(host: str) -> None:
    """Raise :class:`EmulatorError` when something already listens on one of the controller's
    ports at ``host`` (another emulator, a demo or a test), before a child is started."""
    from harvest.ur_emulator.controller import RTDE_PORT, SCRIPT_PORT

    busy = []
    for port in (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.5)
            if s.connect_ex((host, port)) == 0:
                busy.append(str(port))
    if busy:
        raise EmulatorError(f"the emulator cannot start on {host}: port {', '.join(busy)} is already in use there "
                            "(another emulator, a demo or a test?); stop it, or use another 127.x.y.z address "
                            "(arm.host in the cell config, --host for harvest ur-emulator)")


class EmulatorProcess:
    """``with EmulatorProcess("127.0.0.7") as emu: ...``: an emulated controller in a child process."""

    def __init__(self, host: str = "127.0.0.2", unlock_delay_s: float = 5.0, q0=None, robot: str = "ur5e",
                 start_timeout_s: float = 30.0, rt_priority: int | None = None) -> None:
        check_loopback(host)
        self.host = host
        self.unlock_delay_s = unlock_delay_s
        self.q0 = q0
        self.robot = robot
        self.start_timeout_s = start_timeout_s
        self.rt_priority = rt_priority
        self._proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._buf = b""

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> EmulatorProcess:
        check_address_free(self.host)
        cmd = [sys.executable, "-m", "harvest.ur_emulator", "--host", self.host, "--robot", self.robot,
               "--unlock-delay", str(self.unlock_delay_s), "--exit-with-stdin"]
        if self.q0 is not None:  # (the command line takes degrees; these come from code, not a person)
            cmd += ["--q0", *[repr(float(np.degrees(v))) for v in self.q0], "--force"]
        if self.rt_priority is not None:
            cmd += ["--rt-priority", str(int(self.rt_priority))]
        env = dict(os.environ)
        env["PYTHONPATH"] = str(_REPO) + os.pathsep + env.get("PYTHONPATH", "")
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      env=env, cwd=_REPO)
        deadline = time.monotonic() + self.start_timeout_s
        output: list[bytes] = []
        line = b""
        while time.monotonic() < deadline:
            line = self._proc.stdout.readline()
            if not line or b"listening" in line:
                break
            output.append(line)
        if b"listening" not in line:
            if line:  # still running after the timeout
                reason = f"no answer within {self.start_timeout_s:.0f} s"
            else:
                try:
                    code = self._proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    code = None
                text = b"".join(output).decode(errors="replace").strip().splitlines()
                first = next((i for i, t in enumerate(text) if t.startswith("error: ")), None)
                reason = (" ".join(t.strip() for t in text[first:]).removeprefix("error: ") if first is not None
                          else text[-1] if text else f"it exited with code {code} and said nothing")
            self.stop()
            raise EmulatorError(f"the emulator on {self.host} did not start: {reason}")
        self._sock = socket.create_connection((self.host, DASHBOARD_PORT), timeout=5.0)
        self._readline()  # welcome
        self.ask("emulator state")  # marks this connection as the control connection
        return self

    def stop(self) -> None:
        if self._sock is not None:
            try:
                self._sock.sendall(b"emulator shutdown\n")
            except OSError:
                pass
            self._sock.close()
            self._sock = None
        if self._proc is not None:
            if self._proc.stdin:
                self._proc.stdin.close()
            try:
                self._proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                self._proc.terminate()
                try:
                    self._proc.wait(timeout=3.0)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
                    self._proc.wait()
            if self._proc.stdout:
                self._proc.stdout.close()
            self._proc = None

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ control channel
    def _readline(self) -> str:
        while b"\n" not in self._buf:
            chunk = self._sock.recv(1 << 16)
            if not chunk:
                raise EmulatorError(f"the emulator on {self.host} closed its control connection")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode()

    def ask(self, request: str) -> str:
        """Send one dashboard line, return the reply line."""
        if self._sock is None:
            raise EmulatorError("the emulator process is not running; call start() first")
        self._sock.sendall(request.encode() + b"\n")
        return self._readline()

    # ------------------------------------------------------------------ faults (as URControllerEmulator)
    def trigger_protective_stop(self) -> None:
        self.ask("emulator protective_stop")

    def trigger_emergency_stop(self) -> None:
        self.ask("emulator emergency_stop")

    def release_emergency_stop(self) -> None:
        self.ask("emulator release_emergency_stop")

    def drop_connections(self, refuse_for_s: float = 0.5) -> None:
        self.ask(f"emulator drop_connections {refuse_for_s}")

    def stall_stream(self, seconds: float = 1e9) -> None:
        self.ask(f"emulator stall_stream {seconds}")

    def resume(self) -> None:
        self.ask("emulator resume")

    # ------------------------------------------------------------------ read-outs
    def state(self) -> dict:
        return json.loads(self.ask("emulator state"))

    def status(self) -> dict:
        """The small part of :meth:`state` that a caller polls (modes, motion, program, TCP, slider)."""
        return json.loads(self.ask("emulator status"))

    def joint_positions(self) -> np.ndarray:
        return np.array(self.state()["q"])

    @property
    def moving(self) -> bool:
        return bool(self.state()["moving"])

    @property
    def digital_outputs(self) -> int:
        return int(self.state()["digital_outputs"])

    @property
    def program_running(self) -> bool:
        return self.state()["program"] is not None

    def events(self, prefix: str = "") -> list[str]:
        return [e for _, e in self.state()["events"] if e.startswith(prefix)]
