"""Inference: ``Detector.load(weights, config).detect(image) -> list[Detection]``.

Weights come only from local files (``torch.load(..., weights_only=True)``); a missing file
or one made for another configuration raises :class:`WeightsError` naming the file.
Runs on CUDA when present, else CPU. The paper's mode (``inference.keep:
most_confident``) returns at most the single most confident detection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from core.errors import InputError
from perception.detector.config import DetectorConfig, load_detector_config
from perception.detector.detection import Detection, keep_detections, within_depth
from perception.detector.model import WeightsError, build_model, load_weights
from perception.detector.train import CONFIG, WEIGHTS


def resolve_run(weights: str | Path, config: DetectorConfig | str | Path | None = None) -> tuple[Path, DetectorConfig]:
    """A run folder, or a weights file (+ config, else the ``config.yaml`` beside it)."""
    path = Path(weights)
    if path.is_dir():
        if config is None and (path / CONFIG).exists():
            config = path / CONFIG
        path = path / WEIGHTS
    if config is None:
        beside = path.parent / CONFIG
        sidecar = path.with_suffix(".yaml")
        if sidecar.exists():
            config = sidecar
        elif beside.exists():
            config = beside
        else:
            raise WeightsError(f"no configuration for weights {path}: pass the config it was trained with "
                               f"(e.g. light) or put {CONFIG} beside it")
    cfg = config if isinstance(config, DetectorConfig) else load_detector_config(config)
    return path, cfg


class Detector:
    """A loaded Keypoint R-CNN ready to detect peduncle nodes."""

    def __init__(self, model: torch.nn.Module, config: DetectorConfig, device: torch.device,
                 source: str = "random weights"):
        self.model = model.eval().to(device)
        self.config = config
        self.device = device
        self.source = source

    @classmethod
    def load(cls, weights: str | Path, config: DetectorConfig | str | Path | None = None,
             device: str | None = None) -> Detector:
        path, cfg = resolve_run(weights, config)
        model = build_model(cfg)
        load_weights(model, path, cfg.name)
        return cls(model, cfg, torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu")), str(path))

    @classmethod
    def random(cls, config: DetectorConfig | str | Path, device: str | None = None, seed: int = 0) -> Detector:
        """Random weights (for timing only)."""
        cfg = config if isinstance(config, DetectorConfig) else load_detector_config(config)
        torch.manual_seed(seed)
        return cls(build_model(cfg), cfg, torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu")))

    def _tensor(self, image: np.ndarray) -> tuple[torch.Tensor, float]:
        """Image tensor, downscaled with cv2's area filter (as in training) when its short
        side exceeds the model's min_size, and the scale used."""
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise InputError(f"detect needs an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
        scale = 1.0
        short = self.config.model.min_size
        if min(img.shape[:2]) > short:
            import cv2

            scale = short / min(img.shape[:2])
            img = cv2.resize(img, (round(img.shape[1] * scale), round(img.shape[0] * scale)), interpolation=cv2.INTER_AREA)
        return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).to(self.device).float() / 255.0, scale

    @torch.inference_mode()
    def detect_batch(self, images: list[np.ndarray], keep: str | None = None,
                     score_threshold: float | None = None, depths: list[np.ndarray] | None = None,
                     depth_range_m: tuple[float, float] | None = None) -> list[list[Detection]]:
        """Detections per image, most confident first, chosen by ``keep``. With ``depths``
        (metres, aligned to each image) and a depth range (``depth_range_m``, else the
        configuration's ``inference.depth_range_m``), detections whose N lies outside it are
        dropped first."""
        keep = keep or self.config.inference.keep
        depth_range_m = depth_range_m or self.config.inference.depth_range_m
        if depths is not None:
            if len(depths) != len(images):
                raise InputError(f"{len(depths)} depth images for {len(images)} colour images")
            for im, dm in zip(images, depths):
                if np.shape(dm)[:2] != np.shape(im)[:2]:
                    raise InputError(f"the depth image is {np.shape(dm)[1]}x{np.shape(dm)[0]} but the colour image "
                                     f"{np.shape(im)[1]}x{np.shape(im)[0]}: align the depth to the colour image first")
        thr = self.config.inference.score_threshold if score_threshold is None else score_threshold
        prepared = [self._tensor(im) for im in images]
        outputs = self.model([t for t, _ in prepared])
        result = []
        for o, (t, _scale) in zip(outputs, prepared):
            sx = images[len(result)].shape[1] / t.shape[2]
            sy = images[len(result)].shape[0] / t.shape[1]
            scores = o["scores"].cpu().numpy()
            order = np.argsort(-scores, kind="stable")
            order = order[scores[order] >= thr]
            boxes = o["boxes"].cpu().numpy() * np.array([sx, sy, sx, sy])
            kps = o["keypoints"].cpu().numpy() * np.array([sx, sy, 1.0])
            kscores = o["keypoints_scores"].cpu().numpy()
            dets = [Detection(boxes[i], float(scores[i]), np.concatenate([kps[i, :, :2], kscores[i, :, None]], axis=1))
                    for i in order]
            h, w = images[len(result)].shape[:2]
            if depths is not None and depth_range_m is not None:
                dets = within_depth(dets, depths[len(result)], depth_range_m)
            result.append(keep_detections(dets, keep, (w, h), self.config.inference.score_threshold))
        return result

    def detect(self, image: np.ndarray, keep: str | None = None, score_threshold: float | None = None,
               depth_m: np.ndarray | None = None, depth_range_m: tuple[float, float] | None = None) -> list[Detection]:
        """Detections in one (H, W, 3) uint8 RGB image (see :meth:`detect_batch`)."""
        return self.detect_batch([image], keep, score_threshold, None if depth_m is None else [depth_m],
                                 depth_range_m)[0]
