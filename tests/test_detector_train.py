"""A few iterations of the light model on drawn images: the loss falls, runs resume."""

import json

import numpy as np
import pytest
import torch

from perception.detector.config import load_detector_config
from perception.detector.infer import Detector
from perception.detector.toy import write_toy_dataset
from perception.detector.train import lr_factor, train


def tiny_config(iterations=6):
    cfg = load_detector_config("light")
    off = {"hflip": 0.0, "brightness": (1.0, 1.0), "contrast": (1.0, 1.0), "saturation": (1.0, 1.0),
           "lighting_std": 0.0}
    return cfg.model_copy(update={
        "name": "tiny",
        "model": cfg.model.model_copy(update={"min_size": 128, "max_size": 192, "pretrained_backbone": None}),
        "augment": cfg.augment.model_copy(update=off),
        "train": cfg.train.model_copy(update={"batch_size": 4, "iterations": iterations, "warmup_iterations": 0,
                                              "lr": 0.01, "num_workers": 0, "log_every": 1,
                                              "checkpoint_every": 3, "threads": None}),
    })


def test_lr_schedule():
    cfg = load_detector_config("paper").train
    assert lr_factor(0, cfg) == pytest.approx(0.001)
    assert lr_factor(cfg.warmup_iterations, cfg) == 1.0
    assert lr_factor(19999, cfg) == 1.0 and lr_factor(20000, cfg) == pytest.approx(0.1)


def test_training_loss_falls_and_run_resumes(tmp_path):
    torch.set_num_threads(2)
    data = write_toy_dataset(tmp_path / "ds", 4, seed=0)
    cfg = tiny_config(6)
    run = tmp_path / "run"
    first = train(cfg, data, run, progress=False)
    losses = first["losses"]
    assert len(losses) == 6
    assert np.mean(losses[-2:]) < 0.8 * np.mean(losses[:2]), losses
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert {"loss_keypoint", "loss_box_reg", "lr"} <= set(rows[0])
    # resume: continues at 6, not from scratch
    more = train(cfg, data, run, iterations=7, progress=False)
    assert more["start"] == 6 and more["iterations"] == 7
    # the run folder is loadable for inference and returns (4, 3) keypoints
    det = Detector.load(run)
    assert det.config.name == "tiny"
    image = (np.random.default_rng(0).random((120, 160, 3)) * 255).astype(np.uint8)
    for d in det.detect(image, keep="all", score_threshold=0.0):
        assert d.keypoints.shape == (4, 3) and d.box.shape == (4,)


def test_training_is_deterministic(tmp_path):
    torch.set_num_threads(2)
    data = write_toy_dataset(tmp_path / "ds", 4, seed=0)
    a = train(tiny_config(2), data, tmp_path / "a", progress=False)
    b = train(tiny_config(2), data, tmp_path / "b", progress=False)
    assert a["losses"] == pytest.approx(b["losses"], rel=1e-5)


def test_training_takes_negative_images(tmp_path):
    """Hard negatives (images without any node) go through the Keypoint R-CNN losses."""
    torch.set_num_threads(2)
    data = write_toy_dataset(tmp_path / "ds", 2, seed=3, negatives=2)
    cfg = tiny_config(2)
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"negative_images": True})})
    out = train(cfg, data, tmp_path / "run", progress=False)
    assert len(out["losses"]) == 2 and np.all(np.isfinite(out["losses"]))
