"""The controller's runtime state: which program runs (ur_rtde's control script, a custom one, or
none), what a program arriving on the script port replaces or is refused for, and the stops that
end it (protective and emergency stops, a program's end).
"""

from __future__ import annotations

import time

from harvest.arm.sim_robot import Mode
from harvest.ur_emulator import custom
from harvest.ur_emulator.state import (
    POWER_OFF,
    RUNNING,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    SAFETY_ROBOT_EMERGENCY_STOP,
)


class RuntimeState:
    """Programs and stops of :class:`harvest.ur_emulator.controller.URControllerEmulator` (its lock,
    robot, modes and log): the stops on request, and the calls its parts make."""

    # ------------------------------------------------------------------ fault API: stops
    def trigger_protective_stop(self, reason: str = "requested") -> None:
        """Protective stop now: robot halted, program stopped, safety_status_bits bit 2."""
        with self._lock:
            self.protective_stop(reason)

    def trigger_emergency_stop(self) -> None:
        """Emergency stop now: robot halted and powered off, program stopped, bit 7."""
        with self._lock:
            self.robot.halt()
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.robot_mode = POWER_OFF
            self.stop_program("emergency stop", halt=True)
            self.event("fault: emergency stop")

    def release_emergency_stop(self) -> None:
        """The operator releases the e-stop button (then: power on, brake release)."""
        with self._lock:
            if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
                self.safety_mode = SAFETY_NORMAL
                self.event("emergency stop released")

    # ------------------------------------------------------------------ used by the parts
    def protective_stop(self, reason: str) -> None:
        with self._lock:
            self.robot.halt()
            self.robot.fault = None
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self.ps_time = time.monotonic()
            self.stop_program(f"protective stop ({reason})", halt=True)
            self.event(f"fault: protective stop ({reason})")

    def stop_program(self, why: str, halt: bool = False) -> None:
        with self._lock:
            robot = self.robot
            if halt:
                robot.halt()
            elif robot.mode not in (Mode.IDLE, Mode.FREEDRIVE) or robot.moving:
                robot.stop(10.0)
            if robot.mode == Mode.FREEDRIVE:
                robot.set_freedrive(False)
            if self.program_name is not None:
                self.event(f"program stopped: {why}")
            self.program.clear()
            self.custom = None

    @property
    def program_name(self) -> str | None:
        """The running program (the control script or a custom one), None when stopped."""
        return self.program.name or (self.custom.name if self.custom is not None else None)

    def program_received(self, name: str | None, text: str) -> None:
        """A complete program arrived on the script port (``name`` None: a one-line program)."""
        with self._lock:
            self.scripts.append(text)
            del self.scripts[:-20]
            label = name or "<one-line>"
            if self.robot_mode != RUNNING or self.safety_mode != SAFETY_NORMAL:
                self.event(f"program {label} rejected: robot not running or not in normal safety mode")
                return
            if name == "rtde_control":
                if "def process_cmd(cmd):" not in text or "signal_ready()" not in text:
                    self.event("program rtde_control refused: it is not ur_rtde's control script (no process_cmd "
                               "/ signal_ready); only that script and the custom-script subset are emulated")
                    return
                self.control_script = text
                self.stop_program("new program")
                self.program.start(name, text)
                self.event(f"program started: {name}")
                return
            try:
                parsed_name, statements = custom.parse(text)
                secondary = text.lstrip().startswith("sec ")
                if secondary and any(st.name in custom.BLOCKING for st in statements):
                    raise custom.CompileError("a secondary program cannot move the robot or wait")
            except custom.CompileError as exc:
                self.event(f"script {label} refused (not started): {exc}")
                return
            if secondary:  # runs beside the running program, at once (it holds no motion and no waits)
                custom.CustomProgram(self, parsed_name, statements).run_now()
                return
            self.stop_program("new program")
            self.custom = custom.CustomProgram(self, parsed_name, statements)
            self.event(f"program started: {parsed_name} (custom script, {len(statements)} statements)")

    def end_custom_program(self, halt: bool = False) -> None:
        with self._lock:
            if self.custom is not None:
                self.event(f"program stopped: {self.custom.name} ended")
                self.custom = None
                if halt:
                    self.robot.halt()
