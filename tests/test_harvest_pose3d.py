"""``harvest pose3d``: the 3D stage on a dataset folder, with ground-truth or given keypoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pose3d_scenes import erase_peduncle, make_scene

from harvest.cli import main
from perception.dataset import DatasetWriter, NodeAnnotation


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("pose3d") / "ds"
    scenes = []
    with DatasetWriter(root) as writer:
        for i, alpha in enumerate((50.0, 80.0)):
            frame, kp, box, pts = make_scene(alpha_up_deg=alpha, noise_rel=0.002, seed=i)
            writer.add(frame, [NodeAnnotation(kp, np.full(4, 2), box, pts, "V1")])
            scenes.append((kp, box))
        frame, kp, box, pts = make_scene(alpha_up_deg=60.0)
        writer.add(erase_peduncle(frame, kp), [NodeAnnotation(kp, np.full(4, 2), box, pts, "V2")])  # no depth at P
    return root, scenes


@pytest.mark.parametrize("method", ["paper", "improved"])
def test_ground_truth_keypoints(dataset, tmp_path, method, capsys):
    root, _ = dataset
    out = tmp_path / "out.json"
    assert main(["pose3d", str(root), "--json", str(out), "--method", method]) == 3  # one node not posed
    doc = json.loads(out.read_text())
    assert doc["method"] == method and doc["summary"]["nodes"] == 3 and doc["summary"]["ok"] == 2
    ok = [n for n in doc["nodes"] if n["ok"]]
    bad = [n for n in doc["nodes"] if not n["ok"]]
    for n in ok:
        assert n["errors"]["alpha_up_deg"] < 5.0 and n["truth"]["alpha_up_deg"] in (pytest.approx(50.0),
                                                                                     pytest.approx(80.0))
        assert set(n["pose"]["keypoints_3d_C"]) == {"U", "N", "D", "P"} and "X_C_N" in n["pose"]
    assert bad[0]["keypoint"] == "P" and bad[0]["error_type"] == "KeypointDepthError"
    assert bad[0]["viewpoint"] == "V2"
    assert "2/3 nodes posed" in capsys.readouterr().out


def test_given_keypoints_most_confident_per_image(dataset, tmp_path):
    root, scenes = dataset
    kp, box = scenes[1]
    wrong = kp + 3.0
    preds = [{"image_id": 1, "category_id": 1, "keypoints": np.c_[kp, np.ones(4)].ravel().tolist(),
              "bbox": box.tolist(), "score": 0.9},
             {"image_id": 1, "category_id": 1, "keypoints": np.c_[wrong, np.ones(4)].ravel().tolist(),
              "score": 0.2}]
    pred_path = tmp_path / "pred.json"
    pred_path.write_text(json.dumps(preds))
    out = tmp_path / "out.json"
    assert main(["pose3d", str(root), "--json", str(out), "--keypoints", str(pred_path), "--method", "improved"]) == 0
    doc = json.loads(out.read_text())
    assert doc["summary"]["nodes"] == 1 and doc["nodes"][0]["score"] == 0.9 and doc["nodes"][0]["ok"]
    assert main(["pose3d", str(root), "--json", str(out), "--keypoints", str(pred_path), "--all-detections"]) == 3
    assert json.loads(out.read_text())["summary"]["nodes"] == 2


def test_bad_inputs_give_messages_not_tracebacks(dataset, tmp_path, capsys):
    root, _ = dataset
    assert main(["pose3d", str(tmp_path / "missing"), "--json", str(tmp_path / "o.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "pred.json"
    bad.write_text(json.dumps([{"image_id": 0, "keypoints": [1, 2, 3]}]))
    assert main(["pose3d", str(root), "--json", str(tmp_path / "o.json"), "--keypoints", str(bad)]) == 2
    assert "12 keypoint numbers" in capsys.readouterr().err


def test_bench_runs_on_a_few_synthetic_nodes(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "pose3d", "--nodes", "6", "--noise", "ideal", "l515", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    figs = doc["figures"]
    assert figs["nodes_per_noise"] == 6 and set(figs["by_noise"]) == {"ideal", "l515"}
    for noise in ("ideal", "l515"):
        for method in ("paper", "improved"):
            block = figs["by_noise"][noise][method]
            assert block["all"]["n"] + block["all"]["failed"] == 6
            assert set(block["w_sweep"]) == {"0.0", "0.01", "0.03", "0.05", "0.1"}
            assert set(block["by_viewpoint"]) == {"V1", "V2", "V3", "V4", "V5", "random"}
    assert figs["by_noise"]["ideal"]["improved"]["by_viewpoint"]["V1"]["mae_up_deg"] < 3.0
    # mean, median and p90; the quality flags split the improved method's views in two
    s = figs["by_noise"]["l515"]["improved"]["all"]
    assert s["median_up_deg"] <= s["p90_up_deg"] and s["mae_up_deg"] > 0
    fq = figs["by_noise"]["l515"]["improved"]["quality_flags"]
    assert fq["flagged"] + fq["unflagged"] == s["n"] and fq["over_10_deg_flagged"] <= fq["over_10_deg"]
    assert set(figs["by_noise"]["l515"]["improved"]["stem_half_replaced"]) == {"visible", "hidden"}
    assert any("l515" in name for name in doc["criteria"]) and any("20 ms" in name for name in doc["criteria"])
    assert (tmp_path / "bench_error_vs_w.png").stat().st_size > 1000
    assert (tmp_path / "bench_error_vs_viewpoint.png").stat().st_size > 1000


def test_unlabelled_keypoint_is_reported_not_guessed(tmp_path):
    frame, kp, box, pts = make_scene(alpha_up_deg=70.0)
    root = tmp_path / "ds"
    with DatasetWriter(root) as writer:
        writer.add(frame, [NodeAnnotation(kp, np.array([2, 2, 0, 2]), box, pts, "V1")])
    out = tmp_path / "out.json"
    assert main(["pose3d", str(root), "--json", str(out), "--method", "improved"]) == 3  # not posed
    node = json.loads(out.read_text())["nodes"][0]
    assert not node["ok"] and node["keypoint"] == "D" and "not labelled" in node["error"]
