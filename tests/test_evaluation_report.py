"""The evaluation driver and report files on a drawn dataset."""

import json

import numpy as np
import pytest

from perception.dataset import Dataset
from perception.detector import Detection
from perception.detector.toy import write_toy_dataset
from perception.evaluation.figures import evaluate
from perception.evaluation.report import write_report


def perfect(ds, shift=0.0):
    out = []
    for s in ds:
        dets = []
        for n in s.nodes:
            x, y, w, h = n.bbox_xywh
            dets.append(Detection(np.array([x, y, x + w, y + h]), 0.9, n.keypoints_px + shift))
        out.append(dets)
    return out


def test_report_on_perfect_and_shifted_predictions(tmp_path):
    ds = Dataset.open(write_toy_dataset(tmp_path / "ds", 6, seed=1, negatives=2))
    preds = perfect(ds)
    preds[-1] = [Detection(np.array([10, 10, 60, 60]), 0.8, np.full((4, 2), 30.0))]  # on a stem-only frame
    res = evaluate(ds, preds, angles=False)
    o = res["overall"]
    assert o["detection"]["0.5"]["ap_all_point"] == 1.0  # the false positive scores below every true one
    assert o["detection"]["0.5"]["f1"] == pytest.approx(2 * (6 / 7) / (6 / 7 + 1))  # P = 6/7, R = 1
    assert o["pdj"]["0.05"]["mean"] == 100.0
    assert o["false_positives"] == {"n_frames": 2, "n_with_detection": 1, "rate": 0.5}
    assert o["coco"]["bbox"]["ap50"] > 0.99 and o["coco"]["keypoints"]["ap"] > 0.99
    assert set(res["by_viewpoint"]) <= {"V1", "V2", "V3", "V4", "V5", "distractor-only"}
    assert sum(v["n_nodes"] for v in res["by_viewpoint"].values()) == 6
    md = write_report(res, tmp_path / "rep", ds, preds)
    for name in ("report.json", "report.md", "pr_curves.png", "pdj_vs_f.png", "angle_errors.png", "detections.png"):
        assert (tmp_path / "rep" / name).stat().st_size > 0
    assert "AP@0.5" in md.read_text() and "| U | N | D | P |" in md.read_text()
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["overall"]["n_nodes"] == 6
    # keypoints 8 px off: fails PDJ@0.05 (box diagonals here are < 160 px) but passes @0.2
    shifted = evaluate(ds, perfect(ds, shift=np.array([8.0, 0.0])), angles=False)["overall"]["pdj"]
    assert shifted["0.05"]["mean"] == 0.0 and shifted["0.2"]["mean"] == 100.0


def test_target_mode_ignores_other_nodes(tmp_path):
    root = write_toy_dataset(tmp_path / "ds", 3, seed=2)
    coco = json.loads((root / "annotations.json").read_text())
    extra = dict(coco["annotations"][0])
    extra.update(id=99, bbox=[0.0, 0.0, 20.0, 20.0], is_target=False)
    for a in coco["annotations"]:
        a["is_target"] = True
    coco["annotations"].append(extra)
    (root / "annotations.json").write_text(json.dumps(coco))
    ds = Dataset.open(root)
    preds = perfect(ds)
    target = evaluate(ds, preds, angles=False)["overall"]
    assert target["n_nodes"] == 3 and target["detection"]["0.5"]["precision"] == 1.0
    every = evaluate(ds, preds, angles=False, gt_mode="all")["overall"]
    assert every["n_nodes"] == 4 and every["detection"]["0.5"]["precision"] == 1.0


def test_an_unlabelled_set_has_nothing_to_measure(tmp_path):
    """Images nobody labelled: every figure is n/a, not AP 0 and a 100 % false-positive rate."""
    root = write_toy_dataset(tmp_path / "ds", 3, seed=4)
    coco = json.loads((root / "annotations.json").read_text())
    coco["annotations"] = []
    (root / "annotations.json").write_text(json.dumps(coco))
    ds = Dataset.open(root)
    preds = [[Detection(np.array([10, 10, 60, 60]), 0.9, np.full((4, 2), 30.0))] for _ in ds]
    res = evaluate(ds, preds, angles=False)
    o = res["overall"]
    assert res["labelled"] is False and o["n_nodes"] == 0
    assert np.isnan(o["detection"]["0.5"]["ap_all_point"]) and np.isnan(o["detection"]["0.5"]["f1"])
    assert np.isnan(o["coco"]["bbox"]["ap50"]) and np.isnan(o["pdj"]["0.2"]["mean"])
    assert o["false_positives"]["n_frames"] == 0 and np.isnan(o["false_positives"]["rate"])
    assert set(res["by_viewpoint"]) != {"distractor-only"}  # unlabelled frames are not negatives
    md = write_report(res, tmp_path / "rep", ds, preds).read_text()
    assert "Nothing to measure" in md and "0.000" not in md and "100.0 %" not in md
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["overall"]["detection"]["0.5"]["f1"] is None


def test_predictions_are_coco_results_that_pycocotools_loads(tmp_path):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    root = write_toy_dataset(tmp_path / "ds", 4, seed=5, negatives=1)
    ds = Dataset.open(root)
    preds = perfect(ds)
    write_report(evaluate(ds, preds, angles=False), tmp_path / "rep", ds, preds, all_predictions=preds)
    results = json.loads((tmp_path / "rep" / "predictions.json").read_text())
    assert results == json.loads((tmp_path / "rep" / "predictions_all.json").read_text())
    assert len(results) == 4 and {r["image_id"] for r in results} == {s.image_id for s in ds if s.nodes}
    assert all(len(r["keypoints"]) == 12 and len(r["bbox"]) == 4 and r["category_id"] == 1 for r in results)
    gt = COCO(str(root / "annotations.json"))
    dt = gt.loadRes(str(tmp_path / "rep" / "predictions.json"))
    ev = COCOeval(gt, dt, "bbox")
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    assert ev.stats[1] == pytest.approx(1.0)  # perfect boxes, read back from the file


def test_without_marks_the_aimed_at_node_is_the_one_nearest_the_centre(tmp_path):
    """A CVAT-like set labelling every node and marking none: the truth for the one-per-image
    selections is the node nearest the image centre, the others are ignored (judged against
    every node, one kept detection an image could never recall them all)."""
    root = write_toy_dataset(tmp_path / "ds", 3, seed=2)
    coco = json.loads((root / "annotations.json").read_text())
    for a in list(coco["annotations"]):
        corner = dict(a, id=a["id"] + 100, bbox=[0.0, 0.0, 20.0, 20.0],
                      keypoints=[5.0, 5.0, 2, 8.0, 8.0, 2, 5.0, 15.0, 2, 15.0, 10.0, 2])
        coco["annotations"].append(corner)
    (root / "annotations.json").write_text(json.dumps(coco))
    ds = Dataset.open(root)
    assert all(len(s.nodes) == 2 for s in ds)
    preds = perfect(ds)  # a detection on each node, the corner one included
    res = evaluate(ds, preds, angles=False)
    assert res["gt_used"] == "centre" and res["overall"]["n_nodes"] == 3
    assert res["overall"]["detection"]["0.5"]["precision"] == 1.0  # the corner detections are ignored
    md = write_report(res, tmp_path / "rep").read_text()
    assert "the annotated node nearest the image centre" in md
    assert evaluate(ds, preds, angles=False, gt_mode="all")["overall"]["n_nodes"] == 6
