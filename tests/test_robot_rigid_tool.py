"""The tool's rigid-body motion bound (MotionBounds.rigid_tool_steps) and the path check that
uses it where the cutter passes close to an obstacle."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from harvest.robot import RobotModel
from harvest.robot.collision import CollisionChecker
from harvest.robot.obstacles import Cylinder, Floor


def _surface_points(obj, rng, k):
    """Points on a capsule's surface, or a box's corners, in the part's own frame."""
    g = obj.geometry
    if hasattr(g, "halfLength"):
        u = rng.normal(size=(k, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        return u * g.radius + np.column_stack([np.zeros(k), np.zeros(k), rng.choice([-1.0, 1.0], k) * g.halfLength])
    return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * np.asarray(g.halfSide)


@pytest.mark.parametrize("name", ["ur3e", "ur5e", "ur10e"])
def test_rigid_tool_bound_holds_within_every_step(name):
    """Along random joint paths whose joints partly cancel (the case the bound is for), no
    sampled point of wrist 3 or the cutter moves from a sample to any point a fraction tau
    into the step further than tau times the step's bound (what the advancement within a
    step needs), the bound is nearly attained, and it is well below the per-joint one."""
    robot = RobotModel.load(name, cutter="default")
    checker = CollisionChecker(robot)
    gm, gd = checker.geom_model, checker.geom_data
    tool = [k for k, p in enumerate(checker.parts) if p.group >= 6]
    assert {checker.parts[k].name for k in tool} >= {"wrist_3", "cutter_body"}
    rng = np.random.default_rng(21)
    pts = {k: _surface_points(gm.geometryObjects[k], rng, 80) for k in tool}
    worst, ratio = 0.0, []
    for _ in range(6):
        q0 = rng.uniform(-np.pi, np.pi, 6)
        dq = rng.uniform(-1.2, 1.2, 6)
        dq[2] = -dq[1] * rng.uniform(0.6, 1.4)  # shoulder and elbow against each other
        s = np.linspace(0, 1, 41)
        qs = q0 + dq * (3 * s**2 - 2 * s**3)[:, None]  # eased: uneven steps
        bound = checker.rigid_tool_steps(qs)
        assert bound.shape == (len(qs) - 1,) and np.all(bound > 0)
        per_joint = checker.step_bounds(qs)[:, 6:8].max(axis=1)
        ratio.append(np.median(bound / per_joint))
        for i in range(len(qs) - 1):
            pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, qs[i])
            start = {k: pts[k] @ gd.oMg[k].rotation.T + gd.oMg[k].translation for k in tool}
            for tau in (0.25, 0.5, 1.0):
                pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, qs[i] + tau * (qs[i + 1] - qs[i]))
                moved = max(np.linalg.norm(pts[k] @ gd.oMg[k].rotation.T + gd.oMg[k].translation - start[k],
                                           axis=1).max() for k in tool)
                worst = max(worst, moved / (tau * bound[i]))
    assert 0.5 < worst <= 1.0
    assert np.median(ratio) < 0.6


def test_path_check_with_the_rigid_bound_agrees_and_queries_less():
    """The rigid-body bound leaves every verdict and first colliding sample as the per-joint
    bounds give them, on random paths that take the cutter past a stem, with fewer queries."""
    robot = RobotModel.load("ur5e", cutter="default")
    stem = Cylinder((0.0, -0.55, 0.4), (0.0, 0.0, 1.0), 0.006, 0.8, "stem")
    checker = CollisionChecker(robot, (stem, Floor(-0.05)), 0.003)
    rng = np.random.default_rng(22)
    q0 = np.radians([90, -120, 110, 10, 90, 0])
    saved, collided, total = 0, 0, [0, 0]
    for _ in range(24):
        d = rng.uniform(-0.6, 0.6, 6)
        d[2] = -d[1] * rng.uniform(0.7, 1.3)
        qs = np.linspace(q0, q0 + d, 500)
        checker.rigid_tool_bound = False
        plain = checker.check_path(qs)
        checker.rigid_tool_bound = True
        rigid = checker.check_path(qs)
        assert (rigid.ok, rigid.first_collision) == (plain.ok, plain.first_collision)
        assert rigid.checks <= plain.checks
        saved += rigid.checks < plain.checks
        collided += not plain.ok
        total[0] += plain.checks
        total[1] += rigid.checks
    assert saved >= 2 and 0 < collided < 24
    assert total[1] < 0.9 * total[0]
