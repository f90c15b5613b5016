"""The shipped light model loads from the repository and detects on a synthetic frame."""

from pathlib import Path

import numpy as np
import pytest

from perception.dataset import Dataset
from perception.detector.infer import Detector
from perception.detector.model import WeightsError

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "detector_light.pt"


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    from harvest.sim.synth_dataset import render_dataset

    root = tmp_path_factory.mktemp("synth") / "ds"
    render_dataset(root, 1, seed=5000, progress=False)  # a seed never used in training
    return Dataset.open(root)[0]


def test_shipped_model_is_small_and_loads_with_its_config():
    assert SHIPPED.exists(), "the shipped light model is missing (see models/README.md)"
    assert SHIPPED.stat().st_size <= 30e6
    det = Detector.load(SHIPPED)  # the .yaml beside it names the configuration
    assert det.config.model.backbone == "efficientnet_lite0"


def test_shipped_model_detects_in_the_papers_mode(frame):
    det = Detector.load(SHIPPED)
    img = frame.load_color()
    top = det.detect(img, score_threshold=0.0)
    assert len(top) == 1
    every = det.detect(img, keep="all", score_threshold=0.0)
    assert every[0].score == top[0].score and [d.score for d in every] == sorted((d.score for d in every), reverse=True)
    d = top[0]
    h, w = img.shape[:2]
    assert 0 <= d.box[0] < d.box[2] <= w and 0 <= d.box[1] < d.box[3] <= h
    assert np.isfinite(d.keypoints).all()
    # keypoints come back in full-resolution pixels, near their box
    lo, hi = d.box[:2] - 0.5 * (d.box[2:] - d.box[:2]), d.box[2:] + 0.5 * (d.box[2:] - d.box[:2])
    assert ((d.keypoints_px >= lo) & (d.keypoints_px <= hi)).all()


def test_shipped_weights_do_not_fit_the_paper_config():
    with pytest.raises(WeightsError, match="detector_light.pt does not fit the detector config paper"):
        Detector.load(SHIPPED, "paper")


def test_keep_modes_choose_the_paper_s_or_the_aimed_at_detection():
    from harvest_core.errors import InputError
    from perception.detector.detection import Detection, keep_detections

    def det(x, y, score):
        kp = np.array([[x, y - 40, 1], [x, y, 1], [x, y + 40, 1], [x + 30, y, 1]], float)
        return Detection(np.array([x - 10, y - 50, x + 40, y + 50]), score, kp)

    far, centre, weak = det(100, 100, 0.95), det(630, 370, 0.7), det(640, 360, 0.3)
    dets = [far, centre, weak]  # most confident first
    wh = (1280, 720)
    assert keep_detections(dets, "most_confident", wh, 0.5) == [far]
    assert keep_detections(dets, "aimed", wh, 0.5) == [centre]  # the weak one is nearer but below threshold
    assert keep_detections(dets, "aimed", wh, 0.2) == [weak]
    assert keep_detections([weak], "aimed", wh, 0.5) == [weak]  # none confident: the most confident
    assert keep_detections(dets, "all", wh, 0.5) == dets and keep_detections([], "aimed", wh, 0.5) == []
    with pytest.raises(InputError, match="keep mode"):
        keep_detections(dets, "best", wh, 0.5)


def test_depth_range_drops_the_rows_behind_before_keep_chooses():
    from perception.detector.detection import Detection, depth_at_px, keep_detections, within_depth

    def det(x, y, score):
        kp = np.array([[x, y - 40, 1], [x, y, 1], [x, y + 40, 1], [x + 30, y, 1]], float)
        return Detection(np.array([x - 10, y - 50, x + 40, y + 50]), score, kp)

    depth = np.full((720, 1280), 0.65, np.float32)
    depth[:, 600:700] = 1.25  # a node of the row behind, seen between two plants of the harvest row
    depth[:, 1200:] = 0.0  # no depth at the far right
    depth[100:103, 300:303] = np.nan  # a few invalid pixels: the window's median ignores them
    behind, front, blind = det(640, 360, 0.98), det(300, 100, 0.8), det(1240, 300, 0.6)
    assert depth_at_px(depth, (640, 360)) == pytest.approx(1.25)
    assert depth_at_px(depth, (300, 100)) == pytest.approx(0.65)
    assert np.isnan(depth_at_px(depth, (1240, 300))) and np.isnan(depth_at_px(depth, (5000, 5000)))
    kept = within_depth([behind, front, blind], depth, (0.3, 0.9))
    assert kept == [front, blind]  # order kept; one without depth stays for the 3D stage to judge
    assert keep_detections([behind, front, blind], "aimed", (1280, 720), 0.5) == [behind]
    assert keep_detections(kept, "aimed", (1280, 720), 0.5) == [front]
    assert within_depth([behind], depth, (1.0, 1.5)) == [behind]


def test_detect_applies_the_configured_depth_range_only_with_a_depth_image(frame):
    det = Detector.load(SHIPPED)
    assert det.config.inference.depth_range_m == (0.3, 0.9)
    img, depth = frame.load_color(), frame.load_frame().depth_m
    every = [d.score for d in det.detect(img, keep="all")]
    assert every, "the shipped model finds nothing in a synthetic frame"

    def scores(**kw):
        return [d.score for d in det.detect(img, keep="all", **kw)]

    assert scores(depth_m=np.full_like(depth, 2.0)) == []  # everything is behind
    assert scores(depth_m=np.full_like(depth, 0.6)) == every
    assert scores(depth_m=np.full_like(depth, 2.0), depth_range_m=(1.5, 2.5)) == every
    assert len(scores(depth_m=depth)) <= len(every)
    from harvest_core.errors import InputError

    with pytest.raises(InputError, match="align the depth to the colour image"):
        det.detect(img, depth_m=depth[::2, ::2])


def test_a_bad_depth_range_in_the_config_is_refused(tmp_path):
    from harvest_core.errors import ConfigError
    from perception.detector.config import load_detector_config

    text = (Path(__file__).resolve().parents[1] / "configs" / "detector" / "light.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("depth_range_m: [0.3, 0.9]", "depth_range_m: [0.9, 0.3]"))
    with pytest.raises(ConfigError, match=r"depth_range_m must be \[near, far\]"):
        load_detector_config(bad)


def test_flip_merge_averages_matched_pairs_and_halves_lone_detections():
    from perception.detector.detection import Detection, merge_flipped

    def det(x, score, kscore=1.0):
        kp = np.array([[x, 60, kscore], [x, 100, kscore], [x, 140, kscore], [x + 30, 100, kscore]], float)
        return Detection(np.array([x - 10, 50, x + 40, 150]), score, kp)

    a, lone = det(100, 0.9), det(600, 0.8)
    b, other = det(104, 0.7, 3.0), det(1000, 0.6)  # b overlaps a (IoU 0.85); other overlaps nothing
    merged = merge_flipped([a, lone], [other, b])
    assert [round(d.score, 6) for d in merged] == [0.8, 0.4, 0.3]  # (0.9 + 0.7) / 2, then the halves
    pair = merged[0]
    assert np.allclose(pair.box, [92, 50, 142, 150]) and np.allclose(pair.keypoints[:, 0], [102, 102, 102, 132])
    assert np.allclose(pair.keypoints[:, 2], 2.0)  # keypoint scores are averaged too
    assert np.allclose(merged[1].box, lone.box) and np.allclose(merged[2].box, other.box)
    # a partner can be used only once; below the IoU it is no partner
    assert len(merge_flipped([a, det(101, 0.85)], [b])) == 2
    assert len(merge_flipped([a], [det(140, 0.7)])) == 2
    assert merge_flipped([], []) == [] and [d.score for d in merge_flipped([], [b])] == [0.35]


def test_flip_test_finds_the_same_nodes_and_is_mirror_symmetric(frame):
    det = Detector.load(SHIPPED)
    assert det.config.inference.flip_test  # the shipped setting
    single, flipped = det.with_inference(flip_test=False), det.with_inference(flip_test=True)
    assert single.model is det.model and not single.config.inference.flip_test
    img = frame.load_color()
    w = img.shape[1]
    one = single.detect(img, score_threshold=0.5, keep="all")
    two = flipped.detect(img, score_threshold=0.5, keep="all")
    assert one and two
    # the confident nodes of one pass are found with the flip too, at about the same keypoints
    from perception.evaluation.metrics import box_iou

    for d in one[:3]:
        ious = box_iou([d.box], [t.box for t in two])[0]
        best = two[int(np.argmax(ious))]
        assert ious.max() > 0.7
        assert np.abs(best.keypoints_px - d.keypoints_px).max() < 0.1 * d.diagonal_px
    # the mirrored image gives the mirrored detections: both passes are merged the same way
    mirror = flipped.detect(np.ascontiguousarray(img[:, ::-1]), score_threshold=0.5, keep="all")
    top, mtop = two[0], mirror[0]
    assert mtop.score == pytest.approx(top.score, abs=1e-4)
    assert np.allclose([w - mtop.box[2], mtop.box[1], w - mtop.box[0], mtop.box[3]], top.box, atol=0.5)
    assert np.allclose(w - mtop.keypoints_px[:, 0], top.keypoints_px[:, 0], atol=0.5)
    assert np.allclose(mtop.keypoints_px[:, 1], top.keypoints_px[:, 1], atol=0.5)
