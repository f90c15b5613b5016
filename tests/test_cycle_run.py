"""The harvest cycle on the SimulatedArm: a harvested node, arm faults mid-cycle, kill -9."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harvest.arm.simulated import Fault, SimulatedArm
from harvest.bench.harvest import evaluate_cut
from harvest.cell import build_cell, load_cell_config
from harvest.cycle import CycleAborted, Doubt, HarvestCycle, Outcome, State, ViewFailure
from harvest.cyclelog import CycleLog, read_log

REPO = Path(__file__).resolve().parents[1]
HARVESTABLE = 1  # the second target of the sim row (seed 1) is cut with ground-truth keypoints


@pytest.fixture(scope="module")
def sim_config():
    return load_cell_config("sim")


def _cell(sim_config, tmp_path, arm=None):
    config, base = sim_config
    return build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2,
                      arm=arm)


def test_a_cycle_harvests_a_node(sim_config, tmp_path):
    arm = SimulatedArm("ur5e")
    cell = _cell(sim_config, tmp_path, arm)
    target = cell.targets[HARVESTABLE]
    with CycleLog(cell.log_path) as log:
        results = HarvestCycle(cell, log).run([target])
    r = results[0]
    assert r.outcome == Outcome.HARVESTED, r.message
    # the cut lands on the true peduncle, within the cutter's tolerance
    true_B = cell.world.node_in_base(cell.world.node(target.node_id), target.X_W_B)
    ev = evaluate_cut(r.plan, true_B, cell.robot.cutter)
    assert ev["within_tolerance"] and ev["cut_error_mm"] < 8.0, ev
    # states in the documented order, cutter closed then opened, arm at the drop pose
    states = [t["state"] for t in r.transitions]
    order = [s.value for s in (State.MOVE_TO_SCAN, State.CAPTURE, State.DETECT, State.LIFT_3D, State.TO_BASE,
                               State.PLAN, State.APPROACH, State.CUT, State.RETREAT, State.DROP, State.DONE)]
    assert [s for s in states if s in order] == order
    assert "setStandardDigitalOut" in arm.commands and arm.digital_outputs == 0
    assert r.timings["motion_s"] > r.plan.duration_s > 1.0
    log_records = read_log(cell.log_path).records
    assert [x["kind"] for x in log_records] == ["run_start", "cycle", "run_end"]
    cyc = log_records[1]
    assert cyc["outcome"] == "harvested" and cyc["plan"]["duration_s"] == pytest.approx(r.plan.duration_s)
    assert cyc["views"][0]["keypoints_B"]["N"] and cyc["timings"]["plan_ms"] > 0
    cell.close()


@pytest.mark.parametrize("fault, outcome", [(Fault.PROTECTIVE_STOP, Outcome.PROTECTIVE_STOP),
                                            (Fault.EMERGENCY_STOP, Outcome.EMERGENCY_STOP),
                                            (Fault.CONNECTION_LOST, Outcome.CONNECTION_LOST)])
def test_a_fault_mid_cycle_stops_the_arm_and_keeps_the_log(sim_config, tmp_path, fault, outcome):
    arm = SimulatedArm("ur5e")
    cell = _cell(sim_config, tmp_path, arm)

    def on_event(index, total, name, state, text):
        if state == State.APPROACH.value:
            arm.inject_fault(fault, after_s=0.3)  # 0.3 s into the approach

    with CycleLog(cell.log_path) as log:
        cycle = HarvestCycle(cell, log, on_event)
        with pytest.raises(CycleAborted) as info:
            cycle.run([cell.targets[HARVESTABLE], cell.targets[0]])
    assert info.value.outcome == outcome
    assert outcome.value.replace("_", " ") in str(info.value) and "approach" in str(info.value)
    assert not arm.robot.moving and np.abs(arm.robot.qd).max() < 1e-6  # the arm is stopped
    contents = read_log(cell.log_path)
    assert contents.damaged_lines == []
    kinds = [x["kind"] for x in contents.records]
    assert kinds == ["run_start", "cycle", "run_end"]  # the second target never started
    assert contents.records[1]["outcome"] == outcome.value
    assert contents.records[1]["transitions"][-1]["state"] == State.STOPPED.value
    assert contents.records[2]["aborted"] == outcome.value
    cell.close()


def test_kill_9_during_a_run_leaves_a_readable_log(tmp_path):
    log = tmp_path / "cycles.jsonl"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "harvest", "run", "--config", "sim", "--keypoints", "ground_truth",
                             "--nodes", "12", "--log", str(log), "--quiet"], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if log.exists() and log.read_bytes().count(b"\n") >= 3:  # run_start + 2 cycles
                break
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    contents = read_log(log)
    assert len(contents.records) >= 3
    assert contents.records[0]["kind"] == "run_start"
    assert all(r["kind"] == "cycle" and "outcome" in r for r in contents.records[1:])
    assert contents.damaged_lines in ([], [len(log.read_bytes().split(b"\n"))])  # at most a cut-short last line


def test_ctrl_c_stops_the_arm_and_ends_the_run(tmp_path):
    log = tmp_path / "cycles.jsonl"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "harvest", "run", "--config", "sim", "--keypoints", "ground_truth",
                             "--nodes", "25", "--log", str(log)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (log.exists() and log.read_bytes().count(b"\n") >= 2):
            time.sleep(0.01)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out.decode()
    assert b"stopped by Ctrl-C: the arm was stopped" in out and b"Traceback" not in out
    contents = read_log(log)
    records = contents.records
    assert contents.damaged_lines == []
    assert records[-1]["kind"] == "run_end" and records[-1]["aborted"] == "interrupted"
    # Ctrl-C lands inside a cycle (logged as interrupted) or, rarely, between two cycles
    assert records[-2]["kind"] == "cycle" and len(records) < 25 + 2


def test_a_transient_arm_error_backs_out_and_the_run_goes_on(sim_config, tmp_path):
    arm = SimulatedArm("ur5e", timeout_s=0.2)
    cell = _cell(sim_config, tmp_path, arm)
    fired = []

    def on_event(index, total, name, state, text):
        if state == State.CUT.value and not fired:
            fired.append(True)
            arm.inject_fault(Fault.SLOW_RESPONSE, delay_s=1.0)  # the next call times out
        if state == State.SAFE_RETREAT.value:
            arm.clear_slow_response()  # the network recovers

    with CycleLog(cell.log_path) as log:
        results = HarvestCycle(cell, log, on_event).run([cell.targets[HARVESTABLE], cell.targets[0]])
    assert results[0].outcome == Outcome.ARM_ERROR
    assert "backed out of the plant and went home" in results[0].message
    states = [t["state"] for t in results[0].transitions]
    assert states[-3:] == ["cut", "safe_retreat", "done"]
    assert len(results) == 2 and results[1].outcome != Outcome.ARM_ERROR  # the next node ran
    assert read_log(cell.log_path).records[-1]["aborted"] is None


def test_eye_to_hand_cell_harvests_with_the_fixed_camera(tmp_path):
    config, base = load_cell_config("sim-eye-to-hand")
    config = config.model_copy(update={"sim": config.sim.model_copy(update={"first_node": 8})})  # node 34
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=1)
    assert cell.calibration.mounting == "eye_to_hand"
    with CycleLog(cell.log_path) as log:
        r = HarvestCycle(cell, log).run()[0]
    assert r.outcome == Outcome.HARVESTED, r.message
    # the camera pose does not depend on the arm: the calibration's X_B_C
    assert r.views[0].X_B_C.almost_equal(cell.calibration.X_B_C)
    true_B = cell.world.node_in_base(cell.world.node(r.target.node_id), r.target.X_W_B)
    assert evaluate_cut(r.plan, true_B, cell.robot.cutter)["within_tolerance"]
    cell.close()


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

    def plan_from_scan_pose_only(node, q_start, q_drop):
        starts.append(np.array(q_start))
        if np.abs(np.asarray(q_start) - target.q_scan).max() > 1e-3:
            raise CollisionError("no cut cycle from this pose (test)")
        return real_plan(node, q_start, q_drop)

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

    def never(node, q_start, q_drop):
        tried.append(q_start)
        raise CollisionError(f"no cut cycle (test, try {len(tried)})")

    cell.planner.plan = never
    r = HarvestCycle(cell, None).run([cell.targets[HARVESTABLE]])[0]
    assert r.outcome == Outcome.COLLISION and "try 1" in r.message and len(tried) >= 2
    states = [t["state"] for t in r.transitions]
    assert State.APPROACH.value not in states and State.CUT.value not in states
    cell.close()


def test_a_cycle_with_the_shipped_detector_logs_what_detected(sim_config, tmp_path):
    """The real detector in the cycle (no ground truth): the run_start line names its weights and
    inference settings, so a logged run can be judged and reproduced later."""
    config, base = sim_config
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="detector", nodes=2,
                      arm=SimulatedArm("ur5e"))
    try:
        with CycleLog(cell.log_path) as log:
            results = HarvestCycle(cell, log).run([cell.targets[HARVESTABLE]])
    finally:
        cell.close()
    records = read_log(cell.log_path).records
    src = records[0]["keypoint_source"]
    assert src["source"] == "detector" and src["weights"].endswith("detector_light.pt") and src["config"] == "light"
    assert src["inference"]["flip_test"] is True and src["inference"]["depth_range_m"] == [0.3, 0.9]
    view = records[1]["views"][0]
    assert view["detections"] and all(d["source"] == "detector" for d in view["detections"])
    # the detector finds this node as the ground truth does, and the cut lands on its true peduncle
    r = results[0]
    assert r.outcome == Outcome.HARVESTED, r.message
    true_B = cell.world.node_in_base(cell.world.node(cell.targets[HARVESTABLE].node_id), cell.targets[HARVESTABLE].X_W_B)
    assert evaluate_cut(r.plan, true_B, cell.robot.cutter)["within_tolerance"]


def test_a_cut_that_collides_on_one_view_s_estimate_is_planned_on_another_view_s(sim_config, tmp_path):
    """The collision model is the estimate: when the planner finds no collision-free cut on
    the trusted view's estimate, the cycle takes another view and plans on its estimate."""
    from harvest.planning.errors import CollisionError

    config, base = sim_config
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    target = cell.targets[HARVESTABLE]
    real_plan = cell.planner.plan
    planned_on = []

    def collide_on_the_first_estimate(node, q_start, q_drop):
        if not planned_on or np.allclose(node.N, planned_on[0]):
            planned_on.append(np.array(node.N))
            raise CollisionError("cutter_body-stem (test: the first estimate's stem)")
        planned_on.append(np.array(node.N))
        return real_plan(node, q_start, q_drop)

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
    cell.planner.plan = lambda node, q_start, q_drop: (_ for _ in ()).throw(CollisionError("no cut (test)"))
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


def test_a_later_view_without_depth_fails_that_view_and_a_scan_view_without_depth_ends_the_run(sim_config, tmp_path):
    """A second view from a new place may see nothing in range (inside the foliage): that view
    fails and the cycle goes on; a scan view without depth is a camera fault and ends the run."""
    import dataclasses

    from harvest.cycle import CycleAborted

    config, base = sim_config
    config = config.model_copy(update={"perception": config.perception.model_copy(update={"max_out_of_plane_deg": 1.0, "slanted_peduncle_deg": None})})
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=2)
    camera, real_capture, captures = cell.camera, cell.camera.capture, []
    config_views = config.perception.max_views

    def capture():
        frame = real_capture()
        captures.append(len(captures))
        if len(captures) == 2 or len(captures) > config_views:  # the first node's second view; the second node's scan
            from harvest.camera.interface import require_depth

            return require_depth(dataclasses.replace(frame, depth_m=np.zeros_like(frame.depth_m)), "test camera")
        return frame

    camera.capture = capture
    with CycleLog(cell.log_path) as log:
        cycle = HarvestCycle(cell, log)
        with pytest.raises(CycleAborted) as info:
            cycle.run([cell.targets[HARVESTABLE], cell.targets[0]])
    first = cycle.results[0]
    assert first.outcome != Outcome.CAMERA_ERROR and len(first.views) == config_views, first.message
    assert first.views[1].failure == ViewFailure.NO_DEPTH_FRAME and first.views[1].frame is None
    assert info.value.outcome == Outcome.CAMERA_ERROR and "valid depth" in str(info.value)
    assert read_log(cell.log_path).records[-1]["aborted"] == Outcome.CAMERA_ERROR.value
    cell.close()


def test_a_plan_passes_the_arm_s_own_finite_difference_check_at_its_seams(sim_config, tmp_path):
    """Row 11 node 95 (a bench cycle): entered at the through speed, the cut stroke's first
    samples differed a little in velocity from the approach's last, and the finite-difference
    acceleration across the seam (what the arm checks before streaming) was 11.8 rad/s^2 on
    joint 0, over its 10.5 limit: the arm refused. The planner checks the seams the same way."""
    from harvest.arm.interface import check_trajectory
    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.cycle_plan import concatenate

    config, base = sim_config
    config = config.model_copy(update={"sim": config.sim.model_copy(update={"greenhouse_seed": 12})})
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="ground_truth", nodes=25)
    target = next(t for t in cell.targets if t.node_id == 95)
    cell.world.set_station(target.X_W_B)
    node = NodeKeypoints.from_points([-0.00138, -0.64884, 0.30038], [0.03396, -0.63315, 0.32913],
                                     [-0.00250, -0.64549, 0.34734], [0.00064, -0.65143, 0.25782])
    start = np.array([0.13581, -2.16915, 1.72233, -0.85737, -0.74109, 1.21620])  # a view's pose
    plan = cell.planner.plan(node, start, cell.q_drop)
    segs = {s.name: s for s in plan.segments}
    for names in (["approach", "cut"], ["retreat", "drop"]):  # streamed as one each (the cycle)
        check_trajectory(concatenate([segs[n] for n in names])[1], 0.002, cell.robot.joint_limits)
    cell.close()
