"""The harvest cycle on the SimulatedArm: a harvested node, arm faults mid-cycle, kill -9, Ctrl-C and SIGTERM.

(How the cycle views, trusts and re-plans, end to end: test_cycle_run_views.py.)
"""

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
from harvest.bench.harvest.truth import evaluate_cut
from harvest.cell import build_cell, load_cell_config
from harvest.cycle import CycleAborted, HarvestCycle, Outcome, State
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


START_BUDGET_S = 300.0
"""How long a `harvest run` child may take to write its first records: alone it takes 3-5 s
(imports, the scene, two cycles); a soak beside busy processes and other jobs saw over 60 s.
Only a precondition waits this long: the behaviour under test is asserted after it."""


def _wait_for_records(proc, log: Path, n_lines: int) -> None:
    """Wait until ``log`` holds ``n_lines`` lines; fail clearly if the child ends or takes too long."""
    deadline = time.monotonic() + START_BUDGET_S
    while not (log.exists() and log.read_bytes().count(b"\n") >= n_lines):
        assert proc.poll() is None, f"`harvest run` ended (code {proc.returncode}) before writing {n_lines} lines"
        assert time.monotonic() < deadline, f"`harvest run` wrote no {n_lines} lines in {START_BUDGET_S:.0f} s"
        time.sleep(0.02)


def test_kill_9_during_a_run_leaves_a_readable_log(tmp_path):
    log = tmp_path / "cycles.jsonl"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "harvest", "run", "--config", "sim", "--keypoints", "ground_truth",
                             "--nodes", "12", "--log", str(log), "--quiet"], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for_records(proc, log, 3)  # run_start + 2 cycles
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


def _sigint_as_at_a_terminal() -> None:
    """The child's SIGINT at its default: a suite started as a background job of a script has it ignored,
    and the child would inherit that (see the fixture ctrl_c_reaches_python)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize(("sig", "code", "name"), [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM")],
                         ids=["ctrl_c", "sigterm"])
def test_ctrl_c_or_sigterm_stops_the_arm_and_ends_the_run(tmp_path, sig, code, name):
    log = tmp_path / "cycles.jsonl"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "harvest", "run", "--config", "sim", "--keypoints", "ground_truth",
                             "--nodes", "25", "--log", str(log)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            preexec_fn=_sigint_as_at_a_terminal)  # however the suite itself was started
    try:
        _wait_for_records(proc, log, 2)  # run_start + 1 cycle
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, out.decode()
    assert f"stopped by {name}: the arm was stopped".encode() in out and b"Traceback" not in out
    contents = read_log(log)
    records = contents.records
    assert contents.damaged_lines == []
    assert records[-1]["kind"] == "run_end" and records[-1]["aborted"] == "interrupted"
    assert records[-1]["message"] == f"stopped by {name}: the arm was stopped"
    # the signal lands inside a cycle (logged as interrupted) or, rarely, between two cycles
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


def test_a_fixed_camera_never_cuts_a_view_scored_below_confirm_below_score(tmp_path):
    """keypoints.confirm_below_score on a fixed camera: no second view can confirm a less confident
    detection, so the node is left (LOW_QUALITY, nothing planned), and the message says which rule and why."""
    config, base = load_cell_config("sim-eye-to-hand")
    config = config.model_copy(update={
        "sim": config.sim.model_copy(update={"first_node": 8}),  # node 34, cut with the fixed camera
        "keypoints": config.keypoints.model_copy(update={"confirm_below_score": 1.0})})  # every detection below
    cell = build_cell(config, base, log_path=tmp_path / "cycles.jsonl", keypoint_source="detector", nodes=1)
    try:
        with CycleLog(cell.log_path) as log:
            r = HarvestCycle(cell, log).run()[0]
    finally:
        cell.close()
    assert r.outcome == Outcome.LOW_QUALITY and r.plan is None, r.message
    assert r.message.startswith("keypoints.confirm_below_score: confidence 0.") and " < 1: " in r.message, r.message
    assert r.message.endswith("no second view confirmed it (a fixed camera has one view)"), r.message


def test_a_cycle_with_the_shipped_detector_logs_what_detected(sim_config, tmp_path):
    """The real detector in the cycle (no ground truth): the run_start line names its weights and
    inference settings, so a logged run can be judged and reproduced later."""
    config, base = sim_config
    config = config.model_copy(update={"keypoints": config.keypoints.model_copy(update={"confirm_below_score": 0.85})})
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
    assert src["confirm_below_score"] == 0.85  # the configured key reaches the log
    view = records[1]["views"][0]
    assert view["detections"] and all(d["source"] == "detector" for d in view["detections"])
    # the detector finds this node as the ground truth does, and the cut lands on its true peduncle
    r = results[0]
    assert r.outcome == Outcome.HARVESTED, r.message
    true_B = cell.world.node_in_base(cell.world.node(cell.targets[HARVESTABLE].node_id), cell.targets[HARVESTABLE].X_W_B)
    assert evaluate_cut(r.plan, true_B, cell.robot.cutter)["within_tolerance"]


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
