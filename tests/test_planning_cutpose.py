"""Cut poses: known geometry, the tolerance model, the rotation search, bad inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvest.planning.cut_geometry import NodeKeypoints, cut_frame, stem_segments
from harvest.planning.cut_search import CutSettings
from harvest.planning.cut_tolerance import cut_margins, footprint_angle_limit, footprint_half_widths_mm
from harvest.planning.cutpose import generate_cut_pose, iter_cut_poses
from harvest.planning.errors import NodeGeometryError, OutOfReachError
from harvest.planning.ik import IKSolver
from harvest.planning.workspace import scan_configuration
from harvest.robot import RobotModel
from harvest.robot.collision import CollisionChecker
from harvest.robot.obstacles import Cylinder, Floor
from harvest_core.errors import InputError


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("ur5e", cutter="default")


def _node(N=(0.1, -0.6, 0.35), ped=(1.0, 0.0, 0.0), length=0.04, stem=(0.0, 0.0, 1.0)):
    N = np.asarray(N, float)
    ped = np.asarray(ped, float) / np.linalg.norm(ped)
    stem = np.asarray(stem, float) / np.linalg.norm(stem)
    return NodeKeypoints.from_points(N, N + length * ped, N + 0.04 * stem, N - 0.04 * stem)


def test_cut_frame_of_a_known_node(robot):
    node = _node()
    point, x, z, cut_d, length = cut_frame(node, robot.cutter, 0.015)
    np.testing.assert_allclose(point, node.N + [0.015, 0, 0])
    np.testing.assert_allclose(x, [1, 0, 0])
    # approach: from the robot (origin) toward the cut point, across the peduncle
    expected = np.array([0.0, -0.6, 0.35]) / np.linalg.norm([0.0, -0.6, 0.35])
    np.testing.assert_allclose(z, expected, atol=1e-12)
    assert cut_d == 0.015 and length == pytest.approx(0.04)


def test_cut_pose_poses_and_joints(robot):
    node = _node()
    solver = IKSolver(robot, min_singular_value=0.01)
    checker = CollisionChecker(robot, (Cylinder(tuple(node.N), (0, 0, 1), 0.006, 0.6), Floor(-0.05)), 0.003)
    cut = generate_cut_pose(node, scan_configuration(robot), solver, checker)
    X = cut.cut
    assert X.rotation[:, 0] @ np.array([1.0, 0, 0]) == pytest.approx(1.0)      # blade normal along the peduncle
    assert abs(X.rotation[:, 2] @ np.array([1.0, 0, 0])) < 1e-12               # approach across it
    assert X.rotation[:, 2] @ X.translation > 0                                 # from the robot's side
    np.testing.assert_allclose(X.translation, node.N + [cut.cut_distance_m, 0, 0], atol=1e-12)
    # the short stroke (60 mm) where the pre-cut pose leaves the cutter 15 mm from the plant
    np.testing.assert_allclose(cut.pre_cut.translation, X.translation - 0.06 * X.rotation[:, 2], atol=1e-12)
    np.testing.assert_allclose(cut.retreat.translation, X.translation - 0.06 * X.rotation[:, 2], atol=1e-12)
    assert checker.tool_clearance(cut.pre_cut.as_matrix())[0] >= 0.015
    for q, pose in ((cut.q_cut, cut.cut), (cut.q_pre_cut, cut.pre_cut), (cut.q_retreat, cut.retreat)):
        assert robot.fk(q).distance_to(pose)[0] < 1e-6
        assert checker.is_free(q)
    assert cut.margins.clearance_mm >= 3.0
    # the chosen rotation has the lowest score among the feasible candidates
    scores = [c.score for c in cut.tried if c.feasible]
    assert cut.score == pytest.approx(min(scores), abs=1e-12)
    assert all(c.blocker is None and c.check == "feasible" for c in cut.tried if c.feasible)


def test_sharp_stem_angle_moves_the_cut_out(robot):
    """With the peduncle 45 deg from the lower stem the stem crowds the blade plane at 15 mm:
    the generator cuts further out along the peduncle, never past P."""
    down = np.array([0.0, 0.0, -1.0])
    ped = np.array([1.0, 0.0, 0.0]) + down  # 45 deg below horizontal
    node = _node(ped=ped, length=0.06)
    solver = IKSolver(robot, min_singular_value=0.01)
    checker = CollisionChecker(robot, (Cylinder(tuple(node.N), (0, 0, 1), 0.006, 0.6),), 0.003)
    cut = generate_cut_pose(node, scan_configuration(robot), solver, checker)
    assert 0.015 < cut.cut_distance_m <= 0.06
    assert checker.tool_clearance(cut.cut.as_matrix())[0] >= 0.003


def _bent_node(alpha_up_deg: float, bend_deg: float = 12.0, length: float = 0.075, N=(0.0, -0.62, 0.3)):
    """A node whose stem bends at N by ``bend_deg`` away from the peduncle (the stem above and
    below each turn by half of it), the peduncle ``alpha_up_deg`` from the stem above, toward +x."""
    N = np.asarray(N, float)
    half = math.radians(bend_deg / 2)
    up = np.array([-math.sin(half), 0.0, math.cos(half)])  # leaning away from the peduncle (+x)
    down = np.array([-math.sin(half), 0.0, -math.cos(half)])
    a = math.radians(alpha_up_deg) - half  # `up` is `half` from +z toward -x
    ped = np.array([math.sin(a), 0.0, math.cos(a)])
    return NodeKeypoints.from_points(N, N + length * ped, N + 0.045 * up, N + 0.045 * down)


def _planner_checker(robot):
    from harvest.planning.plan import Planner

    return Planner(robot)


def test_bent_node_angles():
    node = _bent_node(55.0, 12.0)

    def ang(a, b):
        return math.degrees(math.acos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
    assert ang(node.P - node.N, node.U - node.N) == pytest.approx(55.0)
    assert ang(node.P - node.N, node.D - node.N) == pytest.approx(180.0 + 12.0 - 55.0)


def test_stem_is_two_pieces_from_the_node(robot):
    """The planner's stem runs from N along N->U and along N->D: at a bent node the single line
    through U and D (the old model) lies nearer the peduncle than either piece."""
    planner = _planner_checker(robot)
    node = _bent_node(55.0, 14.0)
    planner.set_scene(node)
    segs = {name: (a, b, r) for name, a, b, r in stem_segments(planner.checker)}
    assert set(segs) == {"stem", "stem_below"}
    for name, end in (("stem", node.U), ("stem_below", node.D)):
        a, b, r = segs[name]
        axis = (b - a) / np.linalg.norm(b - a)
        toward = (end - node.N) / np.linalg.norm(end - node.N)
        assert axis @ toward == pytest.approx(1.0)
        np.testing.assert_allclose(a, node.N - r * toward, atol=1e-12)  # each starts a radius behind N


def test_wide_search_tilts_or_moves_out_where_nothing_nominal_fits(robot):
    """A sharp node (peduncle 45 deg from the stem above, bent stem): no nominal cut is free, the
    wide search finds one; it is collision-free for the cutter and the arm, within the budgets,
    and its margins account for its tilt."""
    planner = _planner_checker(robot)
    node = _bent_node(45.0, 12.0, length=0.08)
    planner.set_scene(node)
    q0 = scan_configuration(robot)
    nominal = list(iter_cut_poses(node, q0, planner.solver, planner.checker, CutSettings(wide=False)))
    assert nominal == []
    tried: list = []
    s = CutSettings()
    cut = next(iter_cut_poses(node, q0, planner.solver, planner.checker, s, tried))
    assert planner.checker.tool_clearance(cut.cut.as_matrix())[0] >= 0.003
    assert planner.checker.min_distance(cut.q_cut)[0] >= 0.003
    x = cut.cut.rotation[:, 0]
    u = (node.P - node.N) / np.linalg.norm(node.P - node.N)
    assert math.degrees(math.acos(min(1.0, abs(x @ u)))) == pytest.approx(cut.tilt_deg, abs=1e-6)
    assert cut.tilt_deg <= max(s.tilts_deg)
    assert s.cut_distance_m <= cut.cut_distance_m <= np.linalg.norm(node.P - node.N) - s.wide_keep_from_p_m + 1e-9
    if cut.tilt_deg > 0:
        assert cut.margins.angle_deg < 61.0 and cut.margins.lateral_mm <= 6.5
    # the search stayed within its budgets
    evaluated = [c for c in tried if c.tilt_deg or c.feasible]
    assert len(evaluated) <= s.wide_max_tool_checks + 200


def test_tilted_margins_couple_angle_and_position(robot):
    c = robot.cutter
    m0 = cut_margins(c, 7.0, 0.03, 0.07, 0.01, np.array([1.0, 0.0, 0.0]))
    assert m0.lateral_mm == pytest.approx(6.5) and m0.angle_deg == pytest.approx(cut_margins(c, 7.0, 0.03, 0.07, 0.01).angle_deg)
    t = math.radians(30)
    m = cut_margins(c, 7.0, 0.03, 0.07, 0.01, np.array([math.cos(t), math.sin(t), 0.0]))  # tilted toward y
    assert m.lateral_mm == pytest.approx(10 - (3.5 / math.cos(t) + 1.5 * math.tan(t)))
    assert m.depth_mm == pytest.approx((24 - 7) / 2)
    assert m.angle_deg == pytest.approx(m0.angle_deg - 30)
    hy, hz = footprint_half_widths_mm(np.array([math.cos(t), 0.0, math.sin(t)]), 7.0, 3.0)
    assert hy == pytest.approx(3.5) and hz == pytest.approx(3.5 / math.cos(t) + 1.5 * math.tan(t))


def test_upper_bounds_never_below_the_exact_tool_clearance(robot):
    """The vectorised screen only rejects poses that collide: its bound is never below coal's
    distance (to its tolerance), and it is tight where it matters (below the clearance)."""
    from harvest.robot.obstacles import Sphere

    checker = CollisionChecker(robot, (Cylinder((0.0, -0.6, 0.4), (0, 0, 1), 0.006, 0.3, "stem"),
                                       Cylinder((0.0, -0.6, 0.2), (0.2, 0, 1), 0.006, 0.3, "stem_below"),
                                       Sphere((0.05, -0.6, 0.3), 0.06, "truss"), Floor(-0.5)), 0.003)
    rng = np.random.default_rng(3)
    Ms = []
    for _ in range(400):
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        R[:, 0] *= np.sign(np.linalg.det(R))
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, np.array([0.0, -0.6, 0.3]) + rng.normal(scale=0.07, size=3)
        Ms.append(M)
    bounds, pairs = checker.tool_clearance_upper_bounds(np.array(Ms))
    exact = np.array([checker.tool_clearance(M)[0] for M in Ms])
    assert np.all(bounds >= exact - 1e-6)
    below = exact < 0.0045
    assert below.sum() > 50 and np.mean(bounds[below] < 0.0045) > 0.95
    assert all(p.split("-")[-1] in ("stem", "stem_below", "truss") for p in pairs)


def test_tolerance_model(robot):
    c = robot.cutter  # 20 mm gap, 24 mm capture depth, 3 mm blades
    m = cut_margins(c, 7.0, 0.015, 0.04, 0.01)
    assert m.lateral_mm == pytest.approx((20 - 7) / 2)
    assert m.depth_mm == pytest.approx((24 - 7) / 2)
    assert m.along_peduncle_mm == pytest.approx(min(15 - c.min_cut_from_node_mm, 40 - 15))
    # the largest tilt: brute force over angles
    angles = np.radians(np.linspace(0, 89.9, 100000))
    fits = 7.0 / np.cos(angles) + 3.0 * np.tan(angles) <= 20.0
    assert m.angle_deg == pytest.approx(np.degrees(angles[fits].max()), abs=0.01)
    assert footprint_angle_limit(25.0, 3.0, 20.0) == 0.0  # a peduncle wider than the gap cannot be cut
    assert math.degrees(footprint_angle_limit(7.0, 0.0, 20.0)) == pytest.approx(math.degrees(math.acos(7 / 20)))


def test_cut_never_past_P(robot):
    node = _node(length=0.010)
    point, _, _, cut_d, _ = cut_frame(node, robot.cutter, 0.015)
    assert cut_d == pytest.approx(0.010)
    np.testing.assert_allclose(point, node.P)


@pytest.mark.parametrize("make, match", [
    (lambda: _node(length=0.001), "P lies"),
    (lambda: _node(stem=(1.0, 0.0, 0.05)), "deg from the peduncle"),
    (lambda: NodeKeypoints.from_points([0, -0.6, 0.3], [0.04, -0.6, 0.3], [0, -0.6, 0.3], [0, -0.6, 0.26]),
     "U or D lies on N"),
])
def test_degenerate_nodes_are_refused(robot, make, match):
    with pytest.raises(NodeGeometryError, match=match):
        cut_frame(make(), robot.cutter)


def test_nan_and_shape_are_refused():
    with pytest.raises(NodeGeometryError, match="NaN"):
        NodeKeypoints.from_points([np.nan, 0, 0], [0, 0, 0], [0, 0, 1], [0, 0, -1])
    with pytest.raises(InputError):
        NodeKeypoints.from_points([0, 0], [0, 0, 0], [0, 0, 1], [0, 0, -1])


def test_node_outside_the_workspace(robot):
    solver = IKSolver(robot)
    with pytest.raises(OutOfReachError):
        generate_cut_pose(_node(N=(2.0, -2.0, 0.4)), scan_configuration(robot), solver, None, CutSettings())
