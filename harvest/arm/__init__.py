"""Arm control: one small interface (:class:`Arm`), two implementations.

* :class:`harvest.arm.ur_rtde_arm.URRTDEArm`: a UR e-Series controller through ``ur_rtde``
  (also the loopback emulator, ``harvest ur-emulator``); cells run it through
  :class:`harvest.arm.isolated.IsolatedURArm`, in a child process, so a crash of the
  client library is a lost connection, not a crashed harvest run;
* :class:`harvest.arm.simulated.SimulatedArm`: in-process, with injectable faults.
"""

from harvest.arm.interface import (
    Arm,
    ArmStatus,
    ArmTimeout,
    CommandRefused,
    ConnectionLost,
    EmergencyStop,
    JointLimits,
    JointLimitViolation,
    NotConnected,
    ProtectiveStop,
    RobotMode,
    SafetyState,
    StreamReport,
)

__all__ = [
    "Arm", "ArmStatus", "ArmTimeout", "CommandRefused", "ConnectionLost", "EmergencyStop", "JointLimits",
    "JointLimitViolation", "NotConnected", "ProtectiveStop", "RobotMode", "SafetyState", "StreamReport",
]
