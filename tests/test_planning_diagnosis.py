"""What blocks a node: the categories read from the planner's record, and the trolley stops."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.planning.diagnosis import (
    Blocker,
    CutCandidate,
    PlanFailure,
    candidate_counts,
    diagnose_outcome,
    diagnose_planning,
)
from harvest.planning.station import find_station, shifted_station, station_offsets
from harvest.planning.verdicts import Check
from harvest_core.transforms import Transform


def _c(text, check, error="CollisionError", obstacle="", count=1, deg=0.0):
    return CutCandidate(deg, text, check, error, obstacle=obstacle, count=count)


TRIED = [_c("collision (cutter_body-truss, -2 mm) at 15 mm", Check.CUTTER_COLLISION, obstacle="truss"),
         _c("OutOfReachError at 15 mm", Check.NO_IK, "OutOfReachError", deg=30.0),
         _c("collision (cutter_jaws-stem) x 40 candidates of the wide search", Check.SCREENED, obstacle="stem", count=40),
         _c("collision (cutter_body-truss) x 7 candidates of the wide search", Check.SCREENED, obstacle="truss", count=7),
         _c("ok score 1.234 at 15 mm", Check.FEASIBLE, "")]


def test_counts_and_the_main_blocker():
    assert candidate_counts(TRIED) == {Blocker.TRUSS: 8, Blocker.REACH: 1, Blocker.STEM: 40}
    # an error that sums up the candidates: their counts decide
    summary = PlanFailure(Blocker.TRUSS, Check.NO_CUT_COLLISION, "CollisionError")
    d = diagnose_planning(TRIED, "no collision-free approach to the node at [0, -0.6, 0.3] m (4 candidates: ...)", summary)
    assert d.blocker == Blocker.STEM and "stem 40" in d.detail
    assert d.detail.startswith("no collision-free approach to the node at [0, -0.6, 0.3] m; candidates blocked by")
    # a failure that names its cause decides (a trajectory that collided with the truss)
    hit = PlanFailure(Blocker.TRUSS, Check.COLLISION, "CollisionError")
    assert diagnose_planning(TRIED, "the cut cycle collides: drop sample 12 ...", hit).blocker == Blocker.TRUSS
    # out of reach only when nothing else blocked
    reach = PlanFailure(Blocker.REACH, Check.NO_CUT_REACH, "OutOfReachError")
    assert diagnose_planning([TRIED[1]], "node at [2, 0, 0] m is out of reach for every approach",
                             reach).blocker == Blocker.REACH


def test_the_message_text_decides_nothing():
    """The same sentence with other typed facts gives their blocker; a sentence without them
    names nothing (the candidates decide, else reach) however it is worded."""
    text = "the cut cycle collides: drop sample 12 (t=0.1 s into it): forearm-truss closer than 3.0 mm"
    assert diagnose_planning([], text, PlanFailure(Blocker.STEM, Check.COLLISION)).blocker == Blocker.STEM
    assert diagnose_planning([], text).blocker == Blocker.REACH
    assert diagnose_planning(TRIED, text).blocker == Blocker.STEM  # (the counts)
    assert diagnose_planning([], "", PlanFailure(Blocker.JOINT_LIMIT, Check.LIMIT)).blocker == Blocker.JOINT_LIMIT


def test_cycle_outcomes():
    assert diagnose_outcome("harvested", "cut at ...").blocker == Blocker.NONE
    assert diagnose_outcome("low_quality", "perception not trusted").blocker == Blocker.PERCEPTION
    assert diagnose_outcome("no_node", "no node seen").blocker == Blocker.PERCEPTION
    assert diagnose_outcome("no_scan_pose", "node 3: no preferred viewpoint").blocker == Blocker.REACH
    stem = PlanFailure(Blocker.STEM, None, "CollisionError")
    assert diagnose_outcome("collision", "no collision-free approach ... e.g. +0 deg: collision (cutter_body-stem, "
                            "1 mm)", failure=stem).blocker == Blocker.STEM
    assert diagnose_outcome("protective_stop", "the arm stopped").blocker == Blocker.OTHER


def test_station_offsets_nearest_first_and_the_first_that_passes():
    offs = station_offsets()
    assert offs[0] == (0.0, 0.0) and len(offs) == len(set(offs))
    cost = [abs(a) + 2 * abs(z) for a, z in offs]
    assert cost == sorted(cost)
    X = Transform(np.eye(3), [1.0, -0.65, 0.6])
    moved = shifted_station(X, (1.0, 0.0, 0.0), 0.2, -0.1)
    np.testing.assert_allclose(moved.translation, [1.2, -0.65, 0.5])
    # the first stop at least 0.15 m along the row passes
    found = find_station(X, lambda Xs: "ok" if Xs.translation[0] - 1.0 >= 0.15 else None)
    assert found is not None
    station, got = found
    assert got == "ok" and station.along_row_m == pytest.approx(0.2) and station.lift_m == 0.0 and station.shifted
    assert find_station(X, lambda Xs: None) is None
    assert not find_station(X, lambda Xs: 1)[0].shifted


def test_restation_gives_unreachable_scan_targets_another_stop():
    """On the paper plants of row 0 (greenhouse seed 1) three nodes have no reachable scan view
    from the stop in front of them; another stop along the row gives each one, from which the
    true node also plans."""
    from harvest.cell import build_cell, load_cell_config
    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.station import restation_targets

    config, base = load_cell_config("sim")
    config = config.model_copy(update={"sim": config.sim.model_copy(update={"scene": "paper", "greenhouse_seed": 1})})
    cell = build_cell(config, base, keypoint_source="ground_truth", nodes=25, preflight=False)
    try:
        missing = [t for t in cell.targets if t.q_scan is None]
        assert len(missing) >= 2
        moved = restation_targets(cell.targets, cell.world, cell.planner.solver, cell.q_home, cell.config.perception)
        assert [t.node_id for t in moved] == [t.node_id for t in cell.targets]
        for old, new in zip(cell.targets, moved):
            if old.q_scan is not None:
                assert new is old
                continue
            assert new.q_scan is not None and "along the row" in new.note and new.restationed
            shift = new.X_W_B.translation - old.X_W_B.translation
            assert abs(shift[1]) < 1e-12 and 0 < np.linalg.norm(shift) <= 0.3 + 0.2 + 1e-9  # along the row, lifted
            true_B = cell.world.node_in_base(cell.world.node(new.node_id), new.X_W_B)
            node = NodeKeypoints.from_points(true_B["N"], true_B["P"], true_B["U"], true_B["D"])
            cell.planner.plan(node, new.q_scan, cell.q_drop)
    finally:
        cell.close()


def test_report_says_what_blocks_a_node_with_a_picture(tmp_path):
    """A logged cycle that found no collision-free cut on its estimate (a peduncle 20 deg from
    the stem below, 12 mm long: the stem is in the blade plane at every distance): the report
    re-plans it, names the blocker in the node's section and the table of causes, and draws it."""
    from types import SimpleNamespace

    from harvest.cycle import CycleResult, Outcome
    from harvest.planning.workspace import SCAN_DEG
    from harvest.report import write_report
    from harvest.robot import RobotModel

    N = np.array([0.0, -0.62, 0.30])
    down = np.array([0.0, 0.0, -1.0])
    ped = np.array([np.sin(np.radians(20)), -0.0, -np.cos(np.radians(20))])
    kp = {"N": N, "P": N + 0.012 * ped, "U": N - 0.045 * down, "D": N + 0.045 * down}
    record = {"views": [{"keypoints_B": {k: v.tolist() for k, v in kp.items()}, "q_deg": list(SCAN_DEG),
                         "quality_ok": True}],
              "planning": {"robot": "ur5e", "cutter": "default", "speed_fraction": 1.0, "floor_z_m": -0.6,
                           "cut_distance_mm": 15.0, "q_drop_deg": [135.0, -120.0, 110.0, 10.0, 90.0, 0.0]}}
    res = CycleResult(0, SimpleNamespace(name="node 7"), Outcome.COLLISION, "no collision-free approach to the node",
                      [], None, {"plan_ms": 3.0}, [], record)
    ok = CycleResult(1, SimpleNamespace(name="node 8"), Outcome.LOW_QUALITY, "perception not trusted after 4 views",
                     [], None, {}, [], {})
    robot = RobotModel.load("ur5e", cutter="default")
    md = write_report(tmp_path / "rep", "test", [res, ok], robot, robot.joint_limits, {"nodes": 2}).read_text()
    assert "## Not harvested: what blocks them" in md and "| stem | 1 |" in md and "| perception | 1 |" in md
    assert "blocked by **stem**" in md and "blocked by **perception**" in md
    assert (tmp_path / "rep" / "images" / "why_000.png").stat().st_size > 10_000
    assert "images/why_000.png" in md and "why_001" not in md  # no estimate to draw for a perception failure


def test_cut_station_finds_a_stop_from_which_the_cut_plans():
    """A node 0.95 m to the side along the row is out of reach from this stop; a stop shifted
    along the row toward it plans the cut (the node expressed in that stop's base frame)."""
    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.plan import Planner, PlanSettings
    from harvest.planning.station import cut_station
    from harvest.planning.workspace import drop_configuration, scan_configuration
    from harvest.robot import RobotModel

    robot = RobotModel.load("ur5e", cutter="default")
    planner = Planner(robot, PlanSettings(floor_z_m=-0.6))
    # the stop's base frame B: the row along x of W, B turned pi about z (facing the row, as the sim's stops)
    X_W_B = Transform(np.diag([-1.0, -1.0, 1.0]), [0.0, -0.65, 0.6])
    N_W = np.array([-0.95, 0.0, 0.9])
    ped = np.array([0.0, -0.5, 0.25])
    ped = ped / np.linalg.norm(ped)
    X_B_W = X_W_B.inverse()
    pts = {"N": N_W, "P": N_W + 0.05 * ped, "U": N_W + [0, 0, 0.04], "D": N_W - [0, 0, 0.04]}
    node_B = NodeKeypoints.from_points(*(X_B_W.apply(pts[k]) for k in ("N", "P", "U", "D")))
    q0, qd = scan_configuration(robot), drop_configuration(robot)
    from harvest_core.errors import PlanningError

    with pytest.raises(PlanningError):
        planner.plan(node_B, q0, qd)
    found = cut_station(planner, node_B, X_W_B, q0, qd)
    assert found is not None
    station, plan = found
    assert station.along_row_m < 0 and station.shifted  # toward the node (-x of W)
    np.testing.assert_allclose(station.X_W_B.apply(plan.node.N), N_W, atol=1e-9)  # the same node in W
