"""Planning retries (harvest.cycle.retries): start poses, the outcome by the error's type, when
another estimate is planned on; with the real planner, no simulated cell."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.cell import PerceptionSection
from harvest.cycle.outcomes import Outcome
from harvest.cycle.retries import Retries, first_plan, plan_on, plan_outcome, plan_starts
from harvest.planning.errors import (
    CollisionError,
    IKConvergenceError,
    JointLimitError,
    NodeGeometryError,
    OutOfReachError,
)
from harvest.planning.plan import Planner, PlanSettings
from harvest.planning.workspace import drop_configuration, scan_configuration, synthetic_node
from harvest.robot import RobotModel
from harvest_core.errors import PlanningError


class _V:
    def __init__(self, q, name, points_B=None):
        self.q, self.viewpoint, self.points_B = np.asarray(q, float), name, points_B


def test_starts_are_where_the_arm_stands_then_each_other_pose_looked_from():
    q0 = np.zeros(6)
    views = [_V(q0 + 1e-4, "V2"), _V(q0 + 0.1, "V1"), _V(q0 + 0.1 + 1e-4, "swing +20 deg"), _V(q0 + 0.2, "V3")]
    starts = plan_starts(q0, views)
    assert [name for _, name in starts] == ["", "V1", "V3"]


@pytest.mark.parametrize("exc, outcome", [(OutOfReachError("collision"), Outcome.OUT_OF_REACH),
                                          (JointLimitError("x"), Outcome.OUT_OF_REACH),
                                          (CollisionError("out of reach"), Outcome.COLLISION),
                                          (IKConvergenceError("x"), Outcome.PLANNING_FAILED),
                                          (NodeGeometryError("x"), Outcome.PLANNING_FAILED)])
def test_a_planning_error_s_outcome_follows_its_type(exc, outcome):
    assert plan_outcome(exc) == outcome


def test_only_collisions_and_planning_failures_are_retried_and_never_when_confirming():
    r = Retries(["a"])
    pc, confirm = PerceptionSection(), PerceptionSection(confirm_view=True)
    assert r.allowed(Outcome.COLLISION, pc) and r.allowed(Outcome.PLANNING_FAILED, pc)
    assert not r.allowed(Outcome.OUT_OF_REACH, pc) and not r.allowed(Outcome.COLLISION, confirm)
    assert r.failure("no cut") == "no cut"
    r.planned.append("b")
    assert r.failure("no cut") == "no cut (planned on 2 views' estimates)"


def _est(name, N, P):
    return _V(np.zeros(6), name, {"N": np.asarray(N, float), "P": np.asarray(P, float)})


def test_another_estimate_is_planned_on_only_where_another_trusted_view_agrees_with_it():
    """After the first estimate's plan failed, a trusted estimate that no other trusted view
    agrees with (N 12 mm, peduncle 25 deg: the confirm tolerances) is not planned on; one that
    agrees with the failed estimate, or with a later view, is."""
    pc = PerceptionSection()
    first = _est("V2", [0.0, -0.6, 0.3], [0.04, -0.6, 0.3])
    near = _est("swing +20 deg", [0.005, -0.6, 0.3], [0.045, -0.6, 0.31])  # 5 mm, 14 deg off: agrees
    off = _est("swing -20 deg", [0.025, -0.6, 0.3], [0.05, -0.6, 0.33])  # 25 mm off: disagrees with both
    r = Retries([first])
    assert r.unplanned([first, off], pc) is None
    assert r.unplanned([first, off, near], pc) is near
    r.planned.append(near)
    assert r.unplanned([first, off, near], pc) is None
    like_off = _est("V1", [0.028, -0.6, 0.302], [0.053, -0.6, 0.331])  # a later view confirms the other one
    assert r.unplanned([first, off, near, like_off], pc) is off


@pytest.fixture(scope="module")
def planner():
    return Planner(RobotModel.load("ur5e", cutter="default"), PlanSettings())


def test_the_first_workable_start_is_used_and_the_first_reason_is_kept(planner):
    robot = planner.robot
    q_scan, q_drop = scan_configuration(robot), drop_configuration(robot)
    rng = np.random.default_rng(3)
    node = next(n for n in (synthetic_node(rng, robot) for _ in range(20)) if _plans(planner, n, q_scan, q_drop))
    in_floor = q_scan.copy()
    in_floor[1] = 0.6  # the arm lowered into the floor: no cycle starts there
    plan, q_start, name = first_plan(planner, node, [(in_floor, ""), (q_scan, "V2")], q_drop)
    assert name == "V2" and np.allclose(q_start, q_scan) and np.allclose(plan.segments[0].q[0], q_scan)
    with pytest.raises(PlanningError) as info:
        first_plan(planner, node, [(in_floor, ""), (in_floor, "V1")], q_drop)
    first = info.value
    attempt = plan_on(planner, _V(in_floor, "V1", {"N": node.N, "P": node.P, "U": node.U, "D": node.D}),
                      [(in_floor, "")], q_drop)
    assert attempt.outcome == plan_outcome(first) and attempt.reason == str(first) and attempt.plan is None


def _plans(planner, node, q_start, q_drop) -> bool:
    try:
        planner.plan(node, q_start, q_drop)
        return True
    except PlanningError:
        return False
