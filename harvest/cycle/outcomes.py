"""The states a harvest cycle passes through and the outcomes it can end in.

Decides how a cycle ends: every outcome is a code (:class:`Outcome`) with a message beside
it for people; which outcomes end the run (:attr:`Outcome.ends_run`), which send the arm home
first (:data:`RETREAT_AFTER`), which outcome an arm error is (:func:`arm_outcome`) and
which a view that gave no estimate is (:func:`view_failure_outcome`).
"""

from __future__ import annotations

import enum

import numpy as np

from harvest_core.errors import HarvestError


class State(enum.StrEnum):
    START = "start"
    MOVE_TO_SCAN = "move_to_scan"
    CAPTURE = "capture"
    DETECT = "detect"
    LIFT_3D = "lift_3d"
    TO_BASE = "to_base"
    SECOND_VIEW = "second_view"
    PLAN = "plan"
    APPROACH = "approach"
    CUT = "cut"
    RETREAT = "retreat"
    DROP = "drop"
    SAFE_RETREAT = "safe_retreat"
    STOPPED = "stopped"
    DONE = "done"


class Outcome(enum.StrEnum):
    HARVESTED = "harvested"
    PLANNED = "planned"
    """dry runs: a plan was made, nothing moved"""
    BAD_INPUT = "bad_input"
    """dry runs: the frame could not be read (a missing, damaged or wrong-size image) or lacks
    what the plan needs (the joints at capture)"""
    NO_SCAN_POSE = "no_scan_pose"
    NO_NODE = "no_node"
    NO_DEPTH = "no_depth"
    LOW_QUALITY = "low_quality"
    OUT_OF_REACH = "out_of_reach"
    COLLISION = "collision"
    PLANNING_FAILED = "planning_failed"
    PROTECTIVE_STOP = "protective_stop"
    EMERGENCY_STOP = "emergency_stop"
    CONNECTION_LOST = "connection_lost"
    ARM_ERROR = "arm_error"
    CAMERA_ERROR = "camera_error"
    INTERRUPTED = "interrupted"

    @property
    def ends_run(self) -> bool:
        return self in (Outcome.PROTECTIVE_STOP, Outcome.EMERGENCY_STOP, Outcome.CONNECTION_LOST,
                        Outcome.CAMERA_ERROR, Outcome.INTERRUPTED)


class ViewFailure(enum.StrEnum):
    """Why a view gave no 3D estimate of the node (the view's ``failure``; its ``error`` is the
    sentence)."""

    NO_NODE = "no_node"
    """nothing detected that could be the node"""
    NO_NODE_NEAR_AIM = "no_node_near_aim"
    """detections, but none near where the camera was aimed (``perception.max_pick_offset_mm``)"""
    NO_DEPTH_FRAME = "no_depth_frame"
    """the camera delivered no depth from this place (a later view inside the foliage)"""
    NO_DEPTH = "no_depth"
    """the 3D stage found no usable depth at a keypoint (:class:`harvest_core.errors.NoDepthError`)"""
    LIFT_FAILED = "lift_failed"
    """the 3D stage refused the keypoints otherwise (degenerate or malformed)"""


class CycleAborted(HarvestError):
    """The run ended early: the arm faulted or the operator interrupted (the message says why)."""

    def __init__(self, message: str, outcome: Outcome, stopped_by: str = ""):
        super().__init__(message)
        self.outcome = outcome
        self.stopped_by = stopped_by
        """for INTERRUPTED: ``Ctrl-C`` or ``SIGTERM`` (:func:`harvest_core.signals.stop_name`)"""


RETREAT_AFTER = (Outcome.NO_NODE, Outcome.NO_DEPTH, Outcome.LOW_QUALITY, Outcome.OUT_OF_REACH, Outcome.COLLISION,
                 Outcome.PLANNING_FAILED)
"""Outcomes after which the arm (standing at a scan pose, nothing sent toward the plant) goes home."""

_FAILURE_OUTCOMES = {ViewFailure.NO_NODE: Outcome.NO_NODE, ViewFailure.NO_NODE_NEAR_AIM: Outcome.NO_NODE,
                     ViewFailure.NO_DEPTH_FRAME: Outcome.NO_DEPTH, ViewFailure.NO_DEPTH: Outcome.NO_DEPTH,
                     ViewFailure.LIFT_FAILED: Outcome.LOW_QUALITY}


def view_failure_outcome(failure: ViewFailure | None) -> Outcome:
    """The cycle's outcome when its best view gave no estimate for ``failure`` (None: no node)."""
    return _FAILURE_OUTCOMES[failure or ViewFailure.NO_NODE]


def arm_outcome(exc: Exception) -> Outcome:
    """The outcome of an arm error, by its type (:mod:`harvest.arm.interface`)."""
    from harvest.arm.interface import ConnectionLost, EmergencyStop, NotConnected, ProtectiveStop

    if isinstance(exc, ProtectiveStop):
        return Outcome.PROTECTIVE_STOP
    if isinstance(exc, EmergencyStop):
        return Outcome.EMERGENCY_STOP
    if isinstance(exc, (ConnectionLost, NotConnected)):
        return Outcome.CONNECTION_LOST
    return Outcome.ARM_ERROR


def summarize(results: list) -> dict:
    """Counts per outcome and mean timings of cycle results (:class:`harvest.cycle.records.CycleResult`)."""
    counts: dict[str, int] = {}
    for r in results:
        counts[r.outcome.value] = counts.get(r.outcome.value, 0) + 1
    done = [r for r in results if r.outcome == Outcome.HARVESTED]

    def mean(k: str) -> float:
        return float(np.mean([r.timings[k] for r in done])) if done else float("nan")

    return {"cycles": len(results), "harvested": len(done), "outcomes": counts,
            "mean_motion_s": mean("motion_s"), "mean_plan_ms": mean("plan_ms"), "mean_pose3d_ms": mean("pose3d_ms"),
            "mean_perception_ms": mean("perception_ms"), "mean_wall_s": mean("wall_s")}
