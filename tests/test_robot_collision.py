"""Collision geometry: coal distances through Pinocchio, the motion bound, path checks."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from harvest.robot import RobotModel
from harvest.robot.collision import CollisionChecker, set_obstacle_pose
from harvest.robot.obstacles import Cylinder, Floor, Sphere
from harvest_core.transforms import Transform


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("ur5e", cutter="default")


def _surface_points(obj, rng, k=24):
    """Points on a capsule's or box's surface in its own frame."""
    g = obj.geometry
    if hasattr(g, "halfLength"):  # capsule
        u = rng.normal(size=(k, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        z = rng.choice([-1.0, 1.0], k) * g.halfLength
        return u * g.radius + np.column_stack([np.zeros(k), np.zeros(k), z])
    h = np.asarray(g.halfSide)
    return rng.choice([-1.0, 1.0], (k, 3)) * h


@pytest.mark.parametrize("name", ["ur3e", "ur5e", "ur10e"])
def test_motion_bound_holds_for_every_part(name):
    """No point of any part moves further than sum_j R[j, group] |dq_j| (the stated bound)."""
    robot = RobotModel.load(name, cutter="default")
    checker = CollisionChecker(robot)
    gm, gd = checker.geom_model, checker.geom_data
    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(150):
        q = rng.uniform(-np.pi, np.pi, 6)
        dq = rng.normal(0, 0.02, 6)
        pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, q)
        before = [gd.oMg[k].homogeneous.copy() for k in range(len(checker.parts))]
        pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, q + dq)
        for k, part in enumerate(checker.parts):
            if part.group < 1:
                continue
            pts = _surface_points(gm.geometryObjects[k], rng)
            A, B = before[k], gd.oMg[k].homogeneous
            disp = np.linalg.norm(pts @ A[:3, :3].T + A[:3, 3] - (pts @ B[:3, :3].T + B[:3, 3]), axis=1).max()
            worst = max(worst, disp / (np.abs(dq) @ checker.group_reach[:, part.group]))
    assert worst <= 1.0


@pytest.mark.parametrize("name", ["ur3e", "ur5e", "ur10e"])
def test_self_pair_relative_motion_bound(name):
    """Seen from the proximal part of a self-collision pair (base, shoulder, upper arm), no
    point of the distal part (wrist 2, wrist 3, cutter) moves further than the distal part's
    own bound sum_j R[j, group] |dq_j| (what the path check uses for the self pairs)."""
    robot = RobotModel.load(name, cutter="default")
    checker = CollisionChecker(robot)
    gm, gd = checker.geom_model, checker.geom_data
    pairs = [(p.first, p.second) for p in gm.collisionPairs
             if checker.parts[p.first].group >= 0 and checker.parts[p.second].group >= 0]
    assert {checker.parts[b].group for _, b in pairs} <= {5, 6, 7}
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(150):
        q = rng.uniform(-np.pi, np.pi, 6)
        dq = rng.normal(0, 0.02, 6) * rng.choice([0.0, 1.0], 6, p=[0.3, 0.7])
        if not np.any(dq):
            continue
        pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, q)
        before = [gd.oMg[k].homogeneous.copy() for k in range(len(checker.parts))]
        pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, q + dq)
        after = [gd.oMg[k].homogeneous.copy() for k in range(len(checker.parts))]
        for a, b in pairs:
            pts = _surface_points(gm.geometryObjects[b], rng)
            # the distal part's points in the proximal part's frame, before and after
            rel0 = np.linalg.inv(before[a]) @ before[b]
            rel1 = np.linalg.inv(after[a]) @ after[b]
            disp = np.linalg.norm(pts @ rel0[:3, :3].T + rel0[:3, 3] - (pts @ rel1[:3, :3].T + rel1[:3, 3]), axis=1)
            worst = max(worst, disp.max() / (np.abs(dq) @ checker.group_reach[:, checker.parts[b].group]))
    assert 0.05 < worst <= 1.0


def test_joint_frames_match_pinocchio(robot):
    checker = CollisionChecker(robot)
    qs = np.random.default_rng(6).uniform(-np.pi, np.pi, (20, 6))
    F = checker.joint_frames(qs)
    for q, frames in zip(qs, F):
        pin.forwardKinematics(robot.model, robot.data, q)
        for k in range(6):
            np.testing.assert_allclose(frames[k], robot.data.oMi[k + 1].homogeneous, atol=1e-12)


@pytest.mark.parametrize("name", ["ur3e", "ur5e", "ur10e"])
def test_axis_distances_bound_sampled_surfaces(name):
    """Every sampled surface point of a part is at most axis_distances from each joint axis
    that moves it, and the bound is attained (within a few mm) by the densest samples."""
    robot = RobotModel.load(name, cutter="default")
    checker = CollisionChecker(robot)
    gm, gd = checker.geom_model, checker.geom_data
    rng = np.random.default_rng(7)
    qs = rng.uniform(-np.pi, np.pi, (40, 6))
    r = checker.axis_distances(qs)
    gaps = []
    for q, rq in zip(qs, r):
        pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, q)
        seen = np.zeros((6, 8))
        for k, part in enumerate(checker.parts):
            if part.group < 1:
                continue
            pts = _surface_points(gm.geometryObjects[k], rng, 400)
            X = gd.oMg[k].homogeneous
            world = pts @ X[:3, :3].T + X[:3, 3]
            for j in range(6):
                o, z = robot.data.oMi[j + 1].translation, robot.data.oMi[j + 1].rotation[:, 2]
                d = world - o
                rho = np.linalg.norm(d - np.outer(d @ z, z), axis=1).max()
                seen[j, part.group] = max(seen[j, part.group], rho)
        assert np.all(seen <= rq + 1e-9)
        gaps.append((rq - seen)[:, 1:].max())
    assert np.median(gaps) < 0.01


@pytest.mark.parametrize("name", ["ur3e", "ur5e", "ur10e"])
def test_configuration_motion_bound_holds_on_sampled_surfaces(name):
    """Along random multi-step joint paths (long enough for several anchors), no sampled
    surface point of any part moves in a step further than motion_steps says (absolutely,
    and for the self pairs relative to the proximal part), and the bound is well below the
    constant one."""
    robot = RobotModel.load(name, cutter="default")
    checker = CollisionChecker(robot)
    gm, gd = checker.geom_model, checker.geom_data
    self_pairs = [(p.first, p.second) for p in gm.collisionPairs
                  if checker.parts[p.first].group >= 0 and checker.parts[p.second].group >= 0]
    rng = np.random.default_rng(8)
    worst, ratio = 0.0, []
    for _ in range(6):
        q0 = rng.uniform(-np.pi, np.pi, 6)
        q1 = q0 + rng.uniform(-1.5, 1.5, 6) * rng.choice([0.0, 1.0], 6, p=[0.2, 0.8])
        s = np.linspace(0, 1, 121)
        qs = q0 + (q1 - q0) * (3 * s**2 - 2 * s**3)[:, None]  # eased: uneven steps
        steps = checker.motion_steps(qs)
        ratio.append(steps.sum(axis=0)[6:] / checker.motion_steps(qs, configuration=False).sum(axis=0)[6:])
        placements = []
        for q in qs:
            pin.updateGeometryPlacements(robot.model, robot.data, gm, gd, q)
            placements.append([gd.oMg[k].homogeneous.copy() for k in range(len(checker.parts))])
        pts = {k: _surface_points(gm.geometryObjects[k], rng, 60) for k in range(len(checker.parts))}
        for i in range(len(qs) - 1):
            A, B = placements[i], placements[i + 1]
            for k, part in enumerate(checker.parts):
                if part.group < 1:
                    continue
                a = pts[k] @ A[k][:3, :3].T + A[k][:3, 3]
                b = pts[k] @ B[k][:3, :3].T + B[k][:3, 3]
                worst = max(worst, np.linalg.norm(a - b, axis=1).max() / max(steps[i, part.group], 1e-12))
            for p, d in self_pairs:
                rel0, rel1 = np.linalg.inv(A[p]) @ A[d], np.linalg.inv(B[p]) @ B[d]
                disp = np.linalg.norm(pts[d] @ (rel0[:3, :3] - rel1[:3, :3]).T + rel0[:3, 3] - rel1[:3, 3], axis=1)
                worst = max(worst, disp.max() / max(steps[i, checker.parts[d].group], 1e-12))
    assert 0.2 < worst <= 1.0
    assert np.median(ratio) < 0.9


@pytest.mark.parametrize("name", ["ur3e", "ur5e", "ur10e"])
def test_self_pair_distance_change_is_bounded_without_joint_1(name):
    """Along random paths with large base turns, no self pair's distance (coal) changes in a
    step by more than the distal group's bound without joint 1 (step_bounds' columns 8-10,
    what the path check uses for the self class), which is then well below the full one."""
    robot = RobotModel.load(name, cutter="default")
    checker = CollisionChecker(robot)
    gm, gd = checker._class_models["self"]
    distal = [checker.parts[p.second].group for p in gm.collisionPairs]
    rng = np.random.default_rng(10)
    worst, saved = 0.0, []
    for _ in range(8):
        q0 = rng.uniform(-np.pi, np.pi, 6)
        q1 = q0 + rng.uniform(-0.6, 0.6, 6)
        q1[0] = q0[0] + rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 2.0)
        qs = np.linspace(q0, q1, 97)
        bounds = checker.step_bounds(qs)
        d = []
        for q in qs:
            pin.computeDistances(robot.model, robot.data, gm, gd, q)
            d.append([r.min_distance for r in gd.distanceResults])
        change = np.abs(np.diff(np.asarray(d), axis=0))  # (n - 1, pairs)
        allowed = bounds[:, [8 + g - 5 for g in distal]]
        worst = max(worst, float((change / np.maximum(allowed, 1e-12)).max()))
        saved.append(bounds[:, 8:].sum() / bounds[:, 5:8].sum())
    assert 0.05 < worst <= 1.0
    assert np.median(saved) < 0.8


def test_configuration_bound_path_check_agrees_with_the_constant_one(robot):
    """Both bounds are complete: the same verdict and the same first colliding step on random
    paths near a stem, and the configuration-dependent one needs fewer queries."""
    stem = Cylinder((0.0, -0.55, 0.4), (0.0, 0.0, 1.0), 0.01, 0.8, "stem")
    checker = CollisionChecker(robot, (stem, Floor(-0.05)), 0.003)
    rng = np.random.default_rng(9)
    q0 = np.radians([90, -120, 110, 10, 90, 0])
    fewer, collided = 0, 0
    for _ in range(20):
        qs = np.linspace(q0, q0 + rng.uniform(-0.8, 0.8, 6), 400)
        checker.configuration_bound = False
        const = checker.check_path(qs)
        checker.configuration_bound = True
        config = checker.check_path(qs)
        assert (config.ok, config.first_collision) == (const.ok, const.first_collision)
        fewer += config.checks < const.checks
        collided += not const.ok
    assert fewer >= 15 and 0 < collided < 20


def test_configuration_bound_without_a_cutter():
    """An arm without a cutter (no group 7) gets the configuration bound too, and the same
    verdicts as with the constant bound."""
    robot = RobotModel.load("ur5e")
    checker = CollisionChecker(robot, (Cylinder((0.0, -0.5, 0.4), (0.0, 0.0, 1.0), 0.02, 0.8), Floor(-0.05)), 0.003)
    q0 = np.radians([90, -120, 110, 10, 90, 0])
    rng = np.random.default_rng(12)
    for _ in range(5):
        qs = np.linspace(q0, q0 + rng.uniform(-0.8, 0.8, 6), 300)
        assert np.all(checker.motion_steps(qs) <= checker.motion_steps(qs, configuration=False))
        config = checker.check_path(qs)
        checker.configuration_bound = False
        const = checker.check_path(qs)
        checker.configuration_bound = True
        assert (config.ok, config.first_collision) == (const.ok, const.first_collision)


def test_distances_match_geometry(robot):
    floor = Floor(-0.05)
    checker = CollisionChecker(robot, (floor,), 0.0)
    q = np.radians([90, -120, 110, 10, 90, 0])
    d, pair = checker.min_distance(q)
    # the lowest point of the arm is above the floor by about its height minus a radius
    P = robot.joint_placements(q)[:, :3, 3]
    assert d > 0 and d < P[1:, 2].min() + 0.05 + 1e-9
    # an obstacle on the TCP collides; moving it away frees the arm
    X = robot.fk(q)
    checker2 = CollisionChecker(robot, (Sphere(tuple(X.translation), 0.02, "ball"),), 0.0)
    assert not checker2.is_free(q)
    assert checker2.tool_clearance(X)[0] < 0  # (the cutter alone, placed by the TCP pose)
    set_obstacle_pose(checker2, "ball", np.eye(3), X.translation + [0, 0, 1.0])
    assert checker2.is_free(q)
    assert checker2.tool_clearance(X)[0] > 0.5  # (its own model follows the move)


def test_path_check_is_as_safe_as_dense_sampling(robot):
    """Conservative advancement never passes a path that a dense check finds colliding, and
    uses far fewer distance queries."""
    stem = Cylinder((0.0, -0.55, 0.4), (0.0, 0.0, 1.0), 0.01, 0.8, "stem")
    checker = CollisionChecker(robot, (stem, Floor(-0.05)), 0.003)
    rng = np.random.default_rng(1)
    q0 = np.radians([90, -120, 110, 10, 90, 0])
    for _ in range(10):
        q1 = q0 + rng.uniform(-0.8, 0.8, 6)
        qs = np.linspace(q0, q1, 400)
        path = checker.check_path(qs)
        dense = min(checker.min_distance(q)[0] for q in qs)
        if path.ok:
            assert dense >= checker.min_clearance
        else:
            assert checker.min_distance(qs[path.first_collision])[0] < checker.min_clearance
        assert path.checks < 400


def test_swept_tool_clearance_is_a_lower_bound(robot):
    stem = Cylinder((0.0, -0.55, 0.4), (0.0, 0.0, 1.0), 0.006, 0.8, "stem")
    checker = CollisionChecker(robot, (stem,), 0.003)
    rng = np.random.default_rng(2)
    for _ in range(10):
        R = Transform.random(rng).rotation
        start = np.eye(4)
        start[:3, :3] = R
        start[:3, 3] = (rng.uniform(-0.1, 0.1), -0.55 + rng.uniform(-0.15, 0.15), 0.4)
        end = start.copy()
        end[:3, 3] += rng.uniform(-0.1, 0.1, 3)
        bound, _ = checker.swept_tool_clearance(start, end)
        samples = []
        for f in np.linspace(0, 1, 101):
            M = start.copy()
            M[:3, 3] = start[:3, 3] + f * (end[:3, 3] - start[:3, 3])
            samples.append(checker.tool_clearance(M)[0])
        # (GJK's tolerance: the bound's distances come from coal directly, tool_clearance's
        # through Pinocchio's geometry model, both to 1e-6 m)
        assert bound <= min(samples) + 1e-6


def _plain_swept_tool_clearance(checker, A, B, depth=6):
    """The swept bound pair by pair with no caching or skipping (the unoptimised form)."""
    delta = B[:3, 3] - A[:3, 3]
    length = float(np.linalg.norm(delta))
    v = delta / length
    objs = checker.geom_model.geometryObjects
    best, best_pair = np.inf, ""
    for part in checker._tool_and_wrist:
        for ob in checker._all_obstacles:
            if objs[part].parentJoint != 6:
                continue
            stack = [(0.0, length, *checker._tool_distance_and_slope(A, v, part, ob),
                      *checker._tool_distance_and_slope(B, v, part, ob), 0)]
            lower = np.inf
            while stack:
                a, b, fa, ga, fb, gb, lvl = stack.pop()
                if fa < checker.min_clearance or fb < checker.min_clearance or b - a < 1e-9:
                    lower = min(lower, fa, fb)
                    continue
                if ga >= 0:
                    lb, tm = fa, a
                elif gb <= 0:
                    lb, tm = fb, b
                else:
                    tm = min(max((fb - fa + ga * a - gb * b) / (ga - gb), a), b)
                    lb = fa + ga * (tm - a)
                lb = max(lb, min(fa, fb) - (b - a))
                if lb >= checker.min_clearance or lvl >= depth or tm in (a, b):
                    lower = min(lower, lb if lvl < depth else min(lb, fa, fb))
                    continue
                M = A.copy()
                M[:3, 3] = A[:3, 3] + tm * v
                fm, gm = checker._tool_distance_and_slope(M, v, part, ob)
                stack += [(a, tm, fa, ga, fm, gm, lvl + 1), (tm, b, fm, gm, fb, gb, lvl + 1)]
            if lower < best:
                best, best_pair = lower, f"{objs[part].name}-{objs[ob].name}"
    return best, best_pair


def test_swept_tool_clearance_fast_path_equals_the_plain_one(robot):
    """Cached transforms and the skipped far pairs give the same bound and pair as checking
    every pair (strokes toward a stem and truss, some passing close, some colliding)."""
    stem = Cylinder((0.0, -0.55, 0.4), (0.0, 0.0, 1.0), 0.006, 0.6, "stem")
    truss = Sphere((0.03, -0.55, 0.3), 0.06, "truss")
    checker = CollisionChecker(robot, (stem, truss, Floor(-0.05)), 0.003)
    rng = np.random.default_rng(7)
    values = []
    for _ in range(40):
        start = np.eye(4)
        start[:3, :3] = Transform.random(rng).rotation
        end = start.copy()
        end[:3, 3] = (rng.uniform(-0.06, 0.06), -0.55 + rng.uniform(-0.06, 0.06), rng.uniform(0.3, 0.5))
        start[:3, 3] = end[:3, 3] - 0.15 * start[:3, 2]
        fast = checker.swept_tool_clearance(start, end)
        plain = _plain_swept_tool_clearance(checker, start, end)
        assert fast[0] == pytest.approx(plain[0], abs=1e-12)
        assert fast[1] == plain[1]
        values.append(fast[0])
    assert min(values) < 0.003 < max(values)  # both outcomes were exercised


def test_a_stem_inside_the_open_jaws_is_a_collision(robot):
    """Nothing but the peduncle may be between the open blades: a stem there would be cut."""
    X = np.eye(4)
    X[:3, 3] = (0.0, -0.55, 0.4)
    # a 4 mm stub of thin stem at the TCP: between the blades, touching neither jaw
    stem = Cylinder((0.0, -0.55, 0.4), (0.0, 0.0, 1.0), 0.002, 0.004, "stem")  # a 4 mm stub at the TCP
    checker = CollisionChecker(robot, (stem,), 0.0)
    d, pair = checker.tool_clearance(X)
    assert d <= 0 and pair == "cutter_gap-stem"
