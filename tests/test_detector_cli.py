"""`harvest evaluate` and `harvest bench detector` on a small held-out synthetic set."""

from __future__ import annotations

import json

import pytest

from harvest.cli import main


@pytest.fixture(scope="module")
def testset(tmp_path_factory):
    from harvest.sim.synth_dataset import render_dataset

    root = tmp_path_factory.mktemp("synth") / "test"
    render_dataset(root, 3, seed=5003, progress=False)  # a seed never used in training
    return root


def test_evaluate_writes_the_report_with_every_selection(testset, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["evaluate", "models/detector_light.pt", "--data", str(testset), "--out", str(out),
                 "--no-angles", "--no-progress"]) == 0
    result = json.loads((out / "report.json").read_text())
    assert result["meta"]["keep"] == "aimed"  # the headline is the cells' selection by default
    sel = result["selections"]
    assert result["meta"]["depth_range_m"] == [0.3, 0.9]  # the configuration's, on a dataset with depth
    assert result["meta"]["flip_test"] is True  # the shipped model's inference setting, stated in the report
    assert [(s["keep"], s["depth_range"]) for s in sel.values()] == [
        ("most_confident", False), ("aimed", False), ("most_confident", True), ("aimed", True), ("all", False)]
    assert [s["gt_mode"] for s in sel.values()] == ["target"] * 4 + ["all"]
    # judged against the aimed-at node, one detection per image at most
    n_targets = sum(1 for img in json.loads((testset / "annotations.json").read_text())["annotations"] if img["is_target"])
    assert result["overall"]["n_nodes"] == n_targets == 3
    md = (out / "report.md").read_text()
    assert "kept and judged other ways" in md and "aimed (nearest the centre)" in md
    for pic in ("pr_curves.png", "pdj_vs_f.png", "detections.png"):
        assert (out / pic).stat().st_size > 1000
    assert "0.3-0.9 m from the camera" in md
    # the headline names its selection, the paper's mode beside it
    head = md.split("## Headline: ")[1].split("\n## ")[0]
    assert head.startswith("aimed, depth range") and "| figure | aimed, depth range | paper's mode (most confident) |" in head
    sel_head, sel_paper = sel["aimed, depth range"], sel["paper's mode (most confident)"]
    ap = f"| AP@0.5 (all-point) | {sel_head['detection']['0.5']['ap_all_point']:.3f} | "
    assert ap + f"{sel_paper['detection']['0.5']['ap_all_point']:.3f} |" in head


def test_evaluate_predictions_load_in_pycocotools_and_pose3d(testset, tmp_path, capsys):
    """predictions.json is COCO results: pycocotools' loadRes reads it against the dataset's own
    annotations, and `harvest pose3d --keypoints` lifts the kept detections to 3D."""
    from pycocotools.coco import COCO

    out = tmp_path / "report"
    assert main(["evaluate", "models/detector_light.pt", "--data", str(testset), "--out", str(out),
                 "--no-angles", "--no-progress", "--no-flip"]) == 0
    gt = COCO(str(testset / "annotations.json"))
    kept = gt.loadRes(str(out / "predictions.json"))
    every = gt.loadRes(str(out / "predictions_all.json"))
    assert 1 <= len(kept.getAnnIds()) <= 3 < len(every.getAnnIds())  # at most one kept per image
    assert main(["pose3d", str(testset), "--keypoints", str(out / "predictions.json"), "--json",
                 str(tmp_path / "pose3d.json")]) in (0, 3)
    doc = json.loads((tmp_path / "pose3d.json").read_text())
    assert len(doc["nodes"]) == len(kept.getAnnIds()) and {n["source"] for n in doc["nodes"]} == {"predicted"}
    assert any(n["ok"] for n in doc["nodes"])


def test_evaluate_colour_only_and_a_bad_depth_range(testset, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["evaluate", "models/detector_light.pt", "--data", str(testset), "--out", str(out), "--colour-only",
                 "--no-angles", "--no-progress", "--no-flip"]) == 0
    result = json.loads((out / "report.json").read_text())
    assert result["meta"]["depth_range_m"] is None and len(result["selections"]) == 3
    assert result["meta"]["flip_test"] is False  # --no-flip: one pass, whatever the config says
    assert main(["evaluate", "models/detector_light.pt", "--data", str(testset), "--out", str(out),
                 "--depth-range", "0.9", "0.3", "--no-progress"]) != 0
    assert "--depth-range needs 0 <= NEAR < FAR" in capsys.readouterr().err


@pytest.mark.slow
def test_bench_detector_quick_judges_each_selection(testset, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "detector", "--quick", "--data", str(testset), "--leaf-frames", "2", "--timing-images",
                 "1", "--cache", str(tmp_path / "cache"), "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["figures"]["test_set"]["images"] == 3
    passed = figures["criteria"]
    assert {"AP@0.5 >= 0.95 (paper's mode (most confident))", "AP@0.5 >= 0.95 (aimed (nearest the centre))",
            "light median <= 300 ms per 1280x720 image"} <= set(passed)
    leaf = figures["figures"]["leaf_frames"]
    assert leaf["seed"] == 5001 and set(leaf["selections"]) == set(figures["figures"]["evaluation"]["selections"])
    assert all(a["n_frames"] == 2 for a in leaf["selections"].values())  # every frame is aimed at a leaf node
    assert any(k.startswith("leaf-node detections") and "aimed, depth range, 2 frames" in k for k in passed)
    t = figures["figures"]["timing_ms"]
    assert t["light"]["n"] == 2 and t["paper_random_weights"]["n"] == 1  # --timing-images 1: one image, light twice
    assert t["paper_over_light"] > 1.0  # ResNet50-FPN at 800 px is slower than the light model
    # the shipped test-time flip is measured against one pass of the same weights
    flip = figures["figures"]["flip_vs_one_pass"]
    assert set(flip) == {"flip (shipped)", "one pass"}
    assert flip["flip (shipped)"]["ap50"] == figures["figures"]["evaluation"]["overall"]["detection"]["0.5"]["ap_all_point"]
    assert t["light_one_pass"]["n"] == t["light"]["n"]  # timed on the same images
    out = capsys.readouterr().out
    assert "Selections" in out and "Test-time flip against one pass" in out
