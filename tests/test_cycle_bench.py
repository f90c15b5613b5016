"""The harvest benchmark's cut evaluation and a quick run."""

from __future__ import annotations

import argparse
import json
from types import SimpleNamespace

import numpy as np
import pytest

from harvest.bench.harvest import run
from harvest.bench.harvest.truth import evaluate_cut
from harvest.planning.cut_tolerance import CutMargins
from harvest.robot import RobotModel
from harvest_core.transforms import Transform, rotation_from_axes, rotation_from_rotvec

CUTTER = RobotModel.load("ur5e", cutter="default").cutter
MARGINS = CutMargins(lateral_mm=6.5, depth_mm=8.5, along_peduncle_mm=10.0, angle_deg=20.0, clearance_mm=10.0)
TRUE = {"N": np.zeros(3), "P": np.array([0.05, 0.0, 0.0]), "U": np.array([0, 0, 0.04]), "D": np.array([0, 0, -0.04])}


def _plan(X_B_K: Transform):
    return SimpleNamespace(cut_pose=SimpleNamespace(cut=X_B_K, margins=MARGINS))


def test_a_cut_on_the_peduncle_is_within_tolerance():
    X = Transform(rotation_from_axes(x=[1, 0, 0], z=[0, 1, 0]), [0.015, 0.0, 0.0])
    ev = evaluate_cut(_plan(X), TRUE, CUTTER)
    assert ev["within_tolerance"] and ev["cut_error_mm"] == pytest.approx(0.0, abs=1e-9)
    assert ev["along_mm"] == pytest.approx(15.0) and ev["angle_error_deg"] == pytest.approx(0.0, abs=1e-6)


def test_position_and_angle_are_coupled():
    """A tilted blade uses part of the tolerance: at 40 deg the peduncle's footprint along the
    jaw opening is 3.5 / cos + 1.5 tan = 5.8 mm, so a 5 mm offset that fits square-on does not."""
    R = rotation_from_axes(x=[1, 0, 0], z=[0, 1, 0])  # y_K = z_B: the jaw opening along z of B
    square = evaluate_cut(_plan(Transform(R, [0.015, 0.0, 0.005])), TRUE, CUTTER)
    assert square["within_tolerance"]
    tilt = rotation_from_rotvec([0, np.radians(40), 0])  # about y_B: tilts x_K toward z_B, along y_K
    tilted = evaluate_cut(_plan(Transform(tilt @ R, [0.015, 0.0, 0.005])), TRUE, CUTTER)
    assert tilted["angle_error_deg"] == pytest.approx(40.0) and not tilted["within_tolerance"]
    centred = evaluate_cut(_plan(Transform(tilt @ R, [0.015, 0.0, 0.0])), TRUE, CUTTER)
    assert centred["within_tolerance"]
    # a thicker peduncle fills more of the gap
    assert not evaluate_cut(_plan(Transform(R, [0.015, 0.0, 0.005])), TRUE, CUTTER, 11.0)["within_tolerance"]


def test_lateral_offset_tilt_and_cutting_the_stem_are_caught():
    R = rotation_from_axes(x=[1, 0, 0], z=[0, 1, 0])
    off = evaluate_cut(_plan(Transform(R, [0.015, 0.0, 0.008])), TRUE, CUTTER)  # 8 mm along the jaw opening y
    assert not off["within_tolerance"] and off["cut_error_mm"] == pytest.approx(8.0)
    tilted = evaluate_cut(_plan(Transform(rotation_from_rotvec([0, 0, np.radians(65)]) @ R, [0.015, 0, 0])), TRUE, CUTTER)
    assert not tilted["within_tolerance"] and tilted["angle_error_deg"] == pytest.approx(65.0)
    at_node = evaluate_cut(_plan(Transform(R, [0.002, 0.0, 0.0])), TRUE, CUTTER)  # 2 mm from N: the stem
    assert not at_node["within_tolerance"]


def test_quick_run_reports_the_figures_and_criteria(tmp_path):
    args = argparse.Namespace(quick=True, seed=0, weights="no-such-weights", nodes=3, image_scale=0.5, config="sim",
                              json=None, log_dir=str(tmp_path / "logs"))
    result = run(args)
    gt = result.figures["sources"]["ground_truth"]
    assert gt["nodes"] == 3 and 0 <= gt["reachable"] <= 3 and gt["harvested"] >= 1
    assert gt["plan_plus_3d_ms_median"] > 0 and gt["motion_s_median"] > 1.0
    assert any("ALL nodes" in n for n in result.passed) and any("no detector weights" in n for n in result.notes)
    rows = result.figures["per_node"]["ground_truth"]
    assert all(r["message"] for r in rows)  # every outcome says why, harvested or not
    # every node not cut within tolerance has a cause, and the causes add up
    from harvest.bench.harvest.rows import CAUSES, _cut_own_node

    assert all((r["cause"] == "none") == _cut_own_node(r) for r in rows)
    assert all(r["cause"] in CAUSES for r in rows if r["cause"] != "none")
    assert sum(gt["causes_not_cut"].values()) == gt["nodes"] - gt["cut_within_tolerance"]
    assert any(t.title.startswith("what blocks the nodes not cut") for t in result.tables)
    # harvested cycles were checked against the true plant
    assert all("true_clearance_mm" in r for r in rows if r["outcome"] == "harvested")
    from harvest.cyclelog import iter_cycles

    log = tmp_path / "logs" / "ground_truth-row0.jsonl"
    cycles = list(iter_cycles(log))
    assert len(cycles) == 3  # kept for harvest replay
    # the simulated cell drops within its crate window on the way to the next scan pose; the log
    # holds both, so a replay re-plans the same cycles (the same drop)
    assert all(c["planning"]["drop_window_mm"] == [100.0, 100.0, 50.0] for c in cycles)
    assert all(c["planning"]["q_next_deg"] is not None for c in cycles)
    from harvest.cli import main

    assert main(["replay", str(log), "--json", str(tmp_path / "replay.json")]) == 0
    replayed = [r for r in json.loads((tmp_path / "replay.json").read_text()) if r["logged_outcome"] == "harvested"]
    assert replayed and all(r["duration_s"] == pytest.approx(r["logged_duration_s"]) for r in replayed)


def test_rows_are_pooled_and_listed(tmp_path):
    args = argparse.Namespace(quick=True, seed=3, weights="no-such-weights", nodes=2, image_scale=0.5, config="sim",
                              json=None, rows=2, log_dir=str(tmp_path))
    result = run(args)
    f = result.figures
    assert f["row_seeds"] == [3, 4] and sorted(f["by_row"]["ground_truth"]) == [3, 4]
    rows = f["per_node"]["ground_truth"]
    assert [r["row_seed"] for r in rows] == [3, 3, 4, 4]
    pooled = f["sources"]["ground_truth"]
    assert pooled["nodes"] == 4
    assert pooled["reachable"] == sum(f["by_row"]["ground_truth"][s]["reachable"] for s in (3, 4))
    assert {p.name for p in tmp_path.iterdir()} == {"ground_truth-row3.jsonl", "ground_truth-row4.jsonl"}
    assert any(t.title.startswith("cut within tolerance / all nodes, per row") for t in result.tables)


def test_a_neighbour_cut_does_not_count_for_the_node_aimed_at():
    from harvest.bench.harvest.rows import _figures, _why

    def row(node, cut, ok=True, outcome="harvested"):
        return {"node_id": node, "cut_node_id": cut, "reachable": True, "outcome": outcome, "within_tolerance": ok,
                "perception_ms": 1.0, "pose3d_ms": 1.0, "plan_ms": 1.0, "motion_s": 5.0, "views": 1, "message": "",
                "cut_error_mm": 1.0, "angle_error_deg": 1.0}

    rows = [row(1, 1), row(2, 1), row(3, 3, ok=False), row(4, None, ok=None, outcome="collision")]
    f = _figures(rows)
    assert f["cut_within_tolerance_of_reachable"] == 0.25 and f["neighbour_cuts"] == 1 and f["harvested"] == 3
    assert _why(rows[0]) == "" and "cut node 1 instead" in _why(rows[1]) and "outside" in _why(rows[2])
