"""Execution and safe retreat (harvest.cycle.execution) on the in-process arm and the real
planner, no simulated cell: the order of a cycle's moves and the cutter, backing out."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from harvest.arm.simulated import SimulatedArm
from harvest.cycle.execution import Motion
from harvest.cycle.outcomes import Outcome, State
from harvest.planning.plan import Planner, PlanSettings
from harvest.planning.workspace import drop_configuration, scan_configuration, synthetic_node
from harvest.robot import RobotModel
from harvest_core.errors import PlanningError


@pytest.fixture(scope="module")
def planned():
    robot = RobotModel.load("ur5e", cutter="default")
    planner = Planner(robot, PlanSettings())
    q_scan, q_drop = scan_configuration(robot), drop_configuration(robot)
    rng = np.random.default_rng(5)
    for _ in range(30):
        try:
            return planner, q_scan, planner.plan(synthetic_node(rng, robot), q_scan, q_drop)
        except PlanningError:
            continue
    raise AssertionError("no synthetic node planned")


def _motion(planner, q0):
    arm = SimulatedArm("ur5e", q0=q0)
    arm.connect()
    return Motion(SimpleNamespace(arm=arm, planner=planner, q_home=scan_configuration(planner.robot))), arm


def test_a_plan_is_streamed_approach_cut_retreat_drop_with_the_cutter_between(planned):
    planner, q_scan, plan = planned
    motion, arm = _motion(planner, q_scan)
    states, ctx = [], {"plan": plan, "in_plant": False}
    timings = {"scan_motion_s": 1.0, "cycle_motion_s": 0.0}
    outcome, message = motion.execute(plan, lambda s, text="": states.append((s, arm.digital_outputs)), timings, ctx)
    assert outcome == Outcome.HARVESTED and message.startswith("cut at")
    assert [s for s, _ in states] == [State.APPROACH, State.CUT, State.RETREAT, State.DROP]
    assert [out for _, out in states] == [0, 0, 1, 1] and arm.digital_outputs == 0  # closed for the cut only
    assert np.allclose(arm.joint_positions(), plan.segments[-1].q[-1], atol=1e-3)  # the arm tracks within a step and not ctx["in_plant"]
    assert timings["motion_s"] == pytest.approx(1.0 + plan.duration_s)


def test_a_move_reports_its_duration_and_none_when_already_there(planned):
    planner, q_scan, plan = planned
    motion, arm = _motion(planner, q_scan)
    assert motion.stream_to("home", q_scan) == 0.0
    assert motion.stream_to("drop", plan.segments[-1].q[-1]) > 0.5
    assert np.allclose(arm.joint_positions(), plan.segments[-1].q[-1], atol=1e-3)  # the arm tracks within a step


def test_the_safe_retreat_backs_out_along_the_stroke_then_goes_home(planned):
    planner, q_scan, plan = planned
    cut = next(s for s in plan.segments if s.name == "cut")
    motion, arm = _motion(planner, cut.q[-1])  # stopped in the plant, at the cut
    streamed = []
    stream = arm.stream_joint_trajectory
    arm.stream_joint_trajectory = lambda q, dt: (streamed.append(np.array(q)), stream(q, dt))
    note = motion.safe_retreat({"plan": plan, "in_plant": True})
    assert note == "the arm was stopped, backed out of the plant and went home"
    assert np.allclose(streamed[0][-1], plan.cut_pose.q_retreat) and np.allclose(streamed[-1][-1], q_scan)
    assert motion.ready_again()


def test_a_stop_on_an_arm_that_is_gone_is_not_an_error(planned):
    planner, q_scan, _ = planned
    motion, arm = _motion(planner, q_scan)
    arm.disconnect()
    motion.stop_arm()  # NotConnected: the controller has stopped the arm already
    assert "backing out failed" in motion.safe_retreat({"plan": None, "in_plant": False})
