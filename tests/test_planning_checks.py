"""Trajectory checks: every kind of violation is caught and named."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.planning.checks import check_trajectory, require_ok
from harvest.planning.errors import CollisionError, LimitViolationError
from harvest.planning.trajectory import joint_move
from harvest.robot import RobotModel
from harvest.robot.collision import CollisionChecker
from harvest.robot.obstacles import Sphere


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("ur5e", cutter="default")


def _seg(robot):
    q0 = np.radians([90, -120, 110, 10, 90, 0])
    return joint_move("m", q0, q0 + 0.5, robot.joint_limits, 0.002)


def test_clean_trajectory_passes(robot):
    s = _seg(robot)
    report = check_trajectory(s.t, s.q, s.qd, s.qdd, robot.joint_limits)
    assert report.ok and report.max_velocity_ratio <= 1 + 1e-9
    assert require_ok(report) is report


@pytest.mark.parametrize("what", ["position", "velocity", "acceleration", "jump"])
def test_violations_are_found(robot, what):
    s = _seg(robot)
    q, qd, qdd = s.q.copy(), s.qd.copy(), s.qdd.copy()
    k = len(q) // 2
    lim = robot.joint_limits
    if what == "position":
        q[k, 2] = lim.upper[2] + 0.01
    elif what == "velocity":
        qd[k, 1] = lim.velocity[1] * 1.01
    elif what == "acceleration":
        qdd[k, 4] = -lim.acceleration[4] * 1.01
    else:
        q[k:, 0] += 0.05  # a 50 mrad step in one tick
    report = check_trajectory(s.t, q, qd, qdd, lim)
    assert not report.ok
    assert report.first_violation
    with pytest.raises(LimitViolationError):
        require_ok(report)


def test_collision_is_found(robot):
    s = _seg(robot)
    X = robot.fk(s.q[len(s.q) // 2])
    checker = CollisionChecker(robot, (Sphere(tuple(X.translation), 0.03, "ball"),), 0.003)
    report = check_trajectory(s.t, s.q, s.qd, s.qdd, robot.joint_limits, checker)
    assert not report.collision_ok and "ball" in report.first_violation
    with pytest.raises(CollisionError):
        require_ok(report)


def test_a_velocity_mismatch_at_a_seam_is_caught_as_the_arm_would_see_it(robot):
    """Two joint moves, the second entered at speed: with matching velocities the seam passes;
    a second move whose samples start 10 % slower (0.08 rad/s: 40 rad/s^2 over one 2 ms step)
    shows as a finite-difference acceleration over the limit at the seam, in the segment pair
    and in the whole-trajectory check."""
    from harvest.planning.checks import fd_acceleration_violation, seam_violation
    from harvest.planning.cycle_plan import concatenate

    lim = robot.joint_limits
    q0 = np.radians([90, -120, 110, 10, 90, 0])
    v = np.full(6, 0.8)
    a = joint_move("a", q0, q0 + 0.3, lim, 0.002, v1=v)
    b = joint_move("b", a.q[-1], a.q[-1] + 0.6, lim, 0.002, v0=v)
    assert seam_violation(a, b, lim, 0.002) is None
    assert fd_acceleration_violation(concatenate([a, b])[1], 0.002, lim) == ""
    slow = joint_move("b", a.q[-1], a.q[-1] + 0.6, lim, 0.002, v0=v * 0.9)
    reason = seam_violation(a, slow, lim, 0.002)
    assert reason.text.startswith("the seam a -> b:") and "finite difference" in reason.text
    assert (reason.check, reason.blocker, reason.segments) == ("limit", "joint_limit", ("a", "b"))
    t, q, qd, qdd, _ = concatenate([a, slow])
    report = check_trajectory(t, q, qd, qdd, lim)
    assert not report.acceleration_ok and "finite difference" in report.first_violation
    with pytest.raises(LimitViolationError):
        require_ok(report)


@pytest.mark.parametrize("at", [0.3, 0.6, 0.85])
def test_a_joint_move_checked_up_to_a_sample_finds_the_whole_checks_first_collision(robot, at):
    """``segment_collisions(..., upto=k)`` (what the planner checks after a late probe collides)
    reports the same first collision as the whole move's check when that lies before sample k,
    and none where it lies after; ``where`` stays a fraction of the whole move."""
    from harvest.planning.checks import segment_collisions

    s = _seg(robot)
    X = robot.fk(s.q[int(at * (len(s.q) - 1))])
    checker = CollisionChecker(robot, (Sphere(tuple(X.translation), 0.02, "ball"),), 0.003)
    whole = segment_collisions(s, checker)
    assert not whole.ok and "ball" in whole.closest_pair
    first = int(round(whole.where * (len(s.q) - 1)))
    assert 0 < first < int(at * (len(s.q) - 1)) + 1
    for upto in (first + 1, first + 7, len(s.q) - 1):
        head = segment_collisions(s, checker, upto=min(upto, len(s.q) - 1))
        assert (head.ok, head.message, head.where, head.closest_pair, head.checks) == \
            (False, whole.message, whole.where, whole.closest_pair, whole.checks)  # the same queries, too
    assert segment_collisions(s, checker, upto=first).ok  # the exact edge: a collision at upto is past it
    assert not segment_collisions(s, checker, upto=first + 1).ok
    assert segment_collisions(s, checker, upto=first - 1).ok
    with pytest.raises(ValueError, match="from its start"):
        segment_collisions(s, checker, from_end=True, upto=first)
