"""The harvest cycle's view, trust and planning-retry decisions, end to end in the simulated cell:
a second view to confirm, an occluder or an estimate off the aim point not cut, a cut planned from an
earlier view or on another view's estimate, the square-on view, and a view without depth."""

from __future__ import annotations

import numpy as np
import pytest
from test_cycle_run import HARVESTABLE

from harvest.bench.harvest.truth import evaluate_cut
from harvest.cell import build_cell, load_cell_config
from harvest.cycle import Doubt, HarvestCycle, Outcome, State, ViewFailure
from harvest.cyclelog import CycleLog, read_log


@pytest.fixture(scope="module")
def sim_config():
    return load_cell_config("sim")


def test_confirm_view_cuts_only_after_two_agreeing_views(sim_config, tmp_path):
    config, base = sim_config
    config = config.model_copy(update={"perception": config.perception.model_copy(update={"confirm_view": True})})
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    r = HarvestCycle(cell, None).run([cell.targets[HARVESTABLE]])[0]
    trusted = [v for v in r.views if v.quality_ok]
    assert r.outcome == Outcome.HARVESTED, r.message
    assert len(r.views) >= 2 and len(trusted) >= 2
    assert np.linalg.norm(trusted[0].points_B["N"] - trusted[1].points_B["N"]) * 1e3 <= 12.0
    assert [t["state"] for t in r.transitions].count(State.SECOND_VIEW.value) >= 1
    cell.close()


def test_an_occluder_in_front_of_the_node_is_refused_or_re_viewed_not_cut(sim_config, tmp_path):
    """Row node 2 (seed 1) hides behind a leaf in its scan view (V2): the leaf's depth is
    consistent, the fit lands on it, the lower stem continued from it floats in front of the
    stem the camera sees (it sees through the fit). That view must not be cut."""
    config, base = sim_config
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=4)
    target = cell.targets[3]
    assert target.node_id == 2
    r = HarvestCycle(cell, None).run([target])[0]
    first = r.views[0]
    truth = cell.world.node_in_base(cell.world.node(2), target.X_W_B)
    assert first.points_B is not None and np.linalg.norm(first.points_B["N"] - truth["N"]) > 0.03  # fooled
    assert not first.quality_ok and Doubt.SEES_THROUGH in first.doubts  # but not trusted
    assert len(r.views) >= 2  # another view was taken
    if r.outcome == Outcome.HARVESTED:
        assert evaluate_cut(r.plan, truth, cell.robot.cutter)["within_tolerance"]
    else:
        assert r.plan is None  # refused: nothing was cut
    cell.close()


def test_an_estimate_away_from_the_aim_point_is_never_cut(sim_config, tmp_path):
    """With the aim check tightened to 1 mm every estimate is 'another row's node': the cycle
    looks again, then refuses; it never approaches."""
    config, base = sim_config
    config = config.model_copy(update={"perception": config.perception.model_copy(update={"max_aim_offset_mm": 1.0})})
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    r = HarvestCycle(cell, None).run([cell.targets[HARVESTABLE]])[0]
    assert r.outcome == Outcome.LOW_QUALITY and "another row's node" in r.message, r.message
    assert len(r.views) >= 2 and all(not v.quality_ok for v in r.views)
    states = [t["state"] for t in r.transitions]
    assert State.APPROACH.value not in states and State.CUT.value not in states
    cell.close()


def test_the_cut_is_planned_from_an_earlier_view_when_none_works_from_the_last(sim_config, tmp_path):
    """After a second view the arm stands elsewhere; when no cut cycle starts there, the
    cycle plans from the scan pose, moves back to it and cuts from there."""
    from harvest.planning.errors import CollisionError

    config, base = sim_config
    config = config.model_copy(update={"perception": config.perception.model_copy(update={"confirm_view": True})})
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    target = cell.targets[HARVESTABLE]
    real_plan = cell.planner.plan
    starts = []

    def plan_from_scan_pose_only(node, q_start, q_drop, q_next=None):
        starts.append(np.array(q_start))
        if np.abs(np.asarray(q_start) - target.q_scan).max() > 1e-3:
            raise CollisionError("no cut cycle from this pose (test)")
        return real_plan(node, q_start, q_drop, q_next)

    cell.planner.plan = plan_from_scan_pose_only
    r = HarvestCycle(cell, None).run([target])[0]
    assert r.outcome == Outcome.HARVESTED, r.message
    assert len(r.views) >= 2 and len(starts) >= 2
    assert np.abs(starts[0] - target.q_scan).max() > 1e-3  # first from where the arm stood
    assert np.allclose(r.plan.segments[0].q[0], r.views[0].q) and np.allclose(r.views[0].q, target.q_scan, atol=1e-3)
    back = [t for t in r.transitions if "no cut cycle from here" in t["text"]]
    assert back and back[0]["state"] == State.MOVE_TO_SCAN.value
    cell.close()


def test_when_no_pose_gives_a_cut_cycle_the_first_reason_is_reported(sim_config, tmp_path):
    from harvest.planning.errors import CollisionError

    config, base = sim_config
    config = config.model_copy(update={"perception": config.perception.model_copy(update={"confirm_view": True})})
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    tried = []

    def never(node, q_start, q_drop, q_next=None):
        tried.append(q_start)
        raise CollisionError(f"no cut cycle (test, try {len(tried)})")

    cell.planner.plan = never
    r = HarvestCycle(cell, None).run([cell.targets[HARVESTABLE]])[0]
    assert r.outcome == Outcome.COLLISION and "try 1" in r.message and len(tried) >= 2
    states = [t["state"] for t in r.transitions]
    assert State.APPROACH.value not in states and State.CUT.value not in states
    cell.close()


def test_a_cut_that_collides_on_one_view_s_estimate_is_planned_on_another_view_s(sim_config, tmp_path):
    """The collision model is the estimate: when the planner finds no collision-free cut on
    the trusted view's estimate, the cycle takes another view and plans on its estimate."""
    from harvest.planning.errors import CollisionError

    config, base = sim_config
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    target = cell.targets[HARVESTABLE]
    real_plan = cell.planner.plan
    planned_on = []

    def collide_on_the_first_estimate(node, q_start, q_drop, q_next=None):
        if not planned_on or np.allclose(node.N, planned_on[0]):
            planned_on.append(np.array(node.N))
            raise CollisionError("cutter_body-stem (test: the first estimate's stem)")
        planned_on.append(np.array(node.N))
        return real_plan(node, q_start, q_drop, q_next)

    cell.planner.plan = collide_on_the_first_estimate
    r = HarvestCycle(cell, None).run([target])[0]
    assert r.outcome == Outcome.HARVESTED, r.message
    trusted = [v for v in r.views if v.quality_ok]
    assert len(r.views) >= 2 and len(trusted) >= 2
    assert np.allclose(r.plan.node.N, trusted[1].points_B["N"])  # cut on the second view's estimate
    again = [t for t in r.transitions if t["text"].startswith("again on the")]
    assert again and again[0]["state"] == State.PLAN.value and "test: the first estimate" in again[0]["text"]
    states = [t["state"] for t in r.transitions]
    assert states.index(State.SECOND_VIEW.value) > states.index(State.PLAN.value)  # looked again after planning
    cell.close()


def test_when_every_view_s_estimate_collides_the_cycle_gives_up_without_approaching(sim_config, tmp_path):
    from harvest.planning.errors import CollisionError

    config, base = sim_config
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    cell.planner.plan = lambda node, q_start, q_drop, q_next=None: (_ for _ in ()).throw(CollisionError("no cut (test)"))
    r = HarvestCycle(cell, None).run([cell.targets[HARVESTABLE]])[0]
    assert r.outcome == Outcome.COLLISION and "no cut (test)" in r.message
    assert len(r.views) == config.perception.max_views and "views' estimates" in r.message
    states = [t["state"] for t in r.transitions]
    assert State.APPROACH.value not in states and State.CUT.value not in states
    cell.close()


def test_a_peduncle_out_of_the_image_plane_gets_a_square_on_view(sim_config, tmp_path):
    """With the out-of-plane limit at 1 deg every estimate is 'out of the image plane': the
    next view turns the camera about the node towards the peduncle's broadside."""
    config, base = sim_config
    config = config.model_copy(update={"perception": config.perception.model_copy(update={"max_out_of_plane_deg": 1.0, "slanted_peduncle_deg": None})})
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    r = HarvestCycle(cell, None).run([cell.targets[HARVESTABLE]])[0]
    seconds = [t["text"] for t in r.transitions if t["state"] == State.SECOND_VIEW.value]
    assert seconds and any(s.startswith("square-on") for s in seconds), seconds
    assert sum(s.startswith("square-on") for s in seconds) == 1  # once per node
    cell.close()


def test_a_view_without_depth_fails_that_view_and_two_scan_views_in_a_row_without_depth_end_the_run(
        sim_config, tmp_path):
    """A view from a new place may see nothing in range (a leaf against the lens): that view fails
    and the cycle goes on, also when it is the scan view (a bench run once ended on one). Two scan
    views in a row without depth, and none with depth between, are a camera fault: the run ends."""
    import dataclasses

    from harvest.camera.interface import require_depth
    from harvest.cycle import CycleAborted

    config, base = sim_config
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    camera, real_capture = cell.camera, cell.camera.capture
    now = {"index": -1, "n": 0}

    def on_event(index, total, name, state, text):
        if index != now["index"]:
            now.update(index=index, n=0)

    def capture():
        frame = real_capture()
        now["n"] += 1
        i, n = now["index"], now["n"]
        # cycle 0: its second view; cycle 1: its scan view; cycles 2 and 3: every view
        if (i == 0 and n == 2) or (i == 1 and n == 1) or i >= 2:
            return require_depth(dataclasses.replace(frame, depth_m=np.zeros_like(frame.depth_m)), "test camera")
        return frame

    camera.capture = capture
    hard, easy = cell.targets[HARVESTABLE], cell.targets[0]
    config = config.model_copy(update={"perception": config.perception.model_copy(update={"max_out_of_plane_deg": 1.0,
                                                                                         "slanted_peduncle_deg": None})})
    cell.config = config  # every view doubted: cycle 0 takes a second view
    with CycleLog(cell.log_path) as log:
        cycle = HarvestCycle(cell, log, on_event=on_event)
        with pytest.raises(CycleAborted) as info:
            cycle.run([hard, easy, hard, easy])
    r0, r1, r2 = cycle.results[:3]
    assert r0.views[1].failure == ViewFailure.NO_DEPTH_FRAME and r0.outcome != Outcome.CAMERA_ERROR
    assert r1.views[0].failure == ViewFailure.NO_DEPTH_FRAME and len(r1.views) >= 2  # looked again from elsewhere
    assert r1.views[1].failure is None and r1.views[1].points_B is not None and r1.outcome != Outcome.CAMERA_ERROR
    assert r2.outcome == Outcome.NO_DEPTH  # the first scan view of two in a row without depth: that cycle only
    assert all(v.failure == ViewFailure.NO_DEPTH_FRAME for v in r2.views)
    assert info.value.outcome == Outcome.CAMERA_ERROR and "2 scan views in a row without depth" in str(info.value)
    assert len(cycle.results) == 4 and read_log(cell.log_path).records[-1]["aborted"] == Outcome.CAMERA_ERROR.value
    cell.close()
