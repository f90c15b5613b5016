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
    from harvest.sim.scene import render_dataset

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
    from core.errors import InputError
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
