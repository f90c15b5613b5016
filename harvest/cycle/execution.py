"""Execution and safe retreat: what goes to the arm, and how it leaves the plant when
something goes wrong.

Decides how a planned cycle is streamed (:meth:`Motion.execute`: approach and cut stroke
as one trajectory, cutter on, close, retreat and drop as one, cutter off), how the arm moves
between poses (:meth:`Motion.stream_to`, jerk-limited), and what a failure leaves it doing:
stopped (:meth:`Motion.stop_arm`), backed out along the cut stroke and home
(:meth:`Motion.safe_retreat`), and whether it may go on (:meth:`Motion.ready_again`).
"""

from __future__ import annotations

import numpy as np

from harvest.cycle.outcomes import Outcome, State
from harvest_core.errors import HarvestError


class Motion:
    """Moves the arm of ``cell`` (read at each call: a recorder may wrap it) at the planner's
    sample time."""

    def __init__(self, cell):
        self.cell = cell
        self.dt = cell.planner.settings.dt

    def stream_to(self, name: str, q_target) -> float:
        """Jerk-limited joint move from where the arm is to ``q_target``; returns its duration [s]."""
        from harvest.planning.trajectory import joint_move

        arm = self.cell.arm
        q_now = arm.joint_positions()
        if np.abs(np.asarray(q_target) - q_now).max() < 1e-4:
            return 0.0
        seg = joint_move(name, q_now, np.asarray(q_target, float), self.cell.planner.limits, self.dt)
        self.stream_samples(seg.q)
        return float(seg.duration)

    def stream_samples(self, q) -> None:
        if len(q) >= 2:
            self.cell.arm.stream_joint_trajectory(q, self.dt)

    def execute(self, plan, enter, timings: dict, ctx: dict) -> tuple[Outcome, str]:
        """Run ``plan``: approach, cut (cutter on), close, retreat, drop (cutter off).
        ``ctx["in_plant"]`` is True while the cutter is among the plants."""
        from harvest.planning.cycle_plan import concatenate

        arm = self.cell.arm
        segs = {s.name: s for s in plan.segments}
        enter(State.APPROACH, f"{segs['approach'].duration + segs['cut'].duration:.2f} s")
        ctx["in_plant"] = True
        self.stream_samples(concatenate([segs["approach"], segs["cut"]])[1])
        enter(State.CUT, "cutter closed")
        arm.set_cutter(True)
        if "close" in segs:
            self.stream_samples(segs["close"].q)
        enter(State.RETREAT)
        # the retreat ends at speed (through the retreat pose, like the pre-cut pose): streamed
        # as two trajectories the arm would lag behind the drop move's first sample, so the
        # two go as one (a fault in the drop move still backs out to the retreat pose: the
        # joint move there is the drop move's own path, reversed)
        self.stream_samples(concatenate([segs["retreat"], segs["drop"]])[1])
        ctx["in_plant"] = False
        enter(State.DROP)
        arm.set_cutter(False)
        timings["cycle_motion_s"] += plan.duration_s
        timings["motion_s"] = timings["scan_motion_s"] + timings["cycle_motion_s"]
        return Outcome.HARVESTED, f"cut at {np.round(plan.cut_pose.cut.translation, 3).tolist()} m (base)"

    def ready_again(self) -> bool:
        """After an arm error: is the arm ready (after one reconnect, which restarts the control
        program of a UR)? Only then may the next node start."""
        arm = self.cell.arm
        try:
            if arm.status().ready:
                return True
            arm.disconnect()
            arm.connect()
            return bool(arm.status().ready)
        except HarvestError:
            return False

    def stop_arm(self) -> None:
        try:
            self.cell.arm.stop()
        except HarvestError:
            pass  # e-stopped or unreachable: the controller has already stopped the arm

    def safe_retreat(self, ctx: dict) -> str:
        """After a non-fatal arm error: stop, back out of the plant along the stroke, go home."""
        arm = self.cell.arm
        try:
            arm.stop()
            plan = ctx.get("plan")
            if ctx.get("in_plant") and plan is not None:
                self.stream_to("safe_retreat", plan.cut_pose.q_retreat)
            self.stream_to("home", self.cell.q_home)
            return "the arm was stopped, backed out of the plant and went home"
        except HarvestError as exc:
            self.stop_arm()
            return f"the arm was stopped (backing out failed: {exc})"
