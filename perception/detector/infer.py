"""Inference: ``Detector.load(weights, config).detect(image) -> list[Detection]``.

Weights come only from local files (``torch.load(..., weights_only=True)``); a missing file
or one made for another configuration raises :class:`WeightsError` naming the file.
Runs on CUDA when present, else CPU. The paper's mode (``inference.keep:
most_confident``) returns at most the single most confident detection. A 4-channel model
(``model.input_channels: 4``) needs the aligned depth of every image (``depth_m``): it is its
4th input channel (resized nearest-neighbour, mirrored with the image in the test-time flip).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from harvest_core.errors import InputError
from perception.detector.config import DetectorConfig, load_detector_config
from perception.detector.depth_input import normalise_depth, resize_depth
from perception.detector.detection import Detection, keep_detections, merge_flipped, within_depth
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

    def with_inference(self, **changes) -> Detector:
        """The same model with other ``inference`` settings (e.g. ``flip_test=False``)."""
        inference = self.config.inference.model_copy(update=changes)
        return Detector(self.model, self.config.model_copy(update={"inference": inference}), self.device, self.source)

    @property
    def input_channels(self) -> int:
        """3: RGB; 4: RGB + aligned depth (``detect`` then needs ``depth_m``)."""
        return self.config.model.input_channels

    def _tensor(self, image: np.ndarray, depth_m: np.ndarray | None = None) -> torch.Tensor:
        """Image tensor, downscaled with cv2's area filter (as in training) when its short
        side exceeds the model's min_size (detections are scaled back by the shapes); a
        4-channel model's gets the normalised depth last (resized nearest-neighbour)."""
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise InputError(f"detect needs an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
        depth = None
        if self.input_channels == 4:
            if depth_m is None:
                raise InputError(f"detector {self.config.name} takes depth as a 4th input channel (model.input_channels: "
                                 "4): pass depth_m, the depth image [m] aligned to the colour image")
            depth = np.asarray(depth_m, np.float32)
        short = self.config.model.min_size
        if min(img.shape[:2]) > short:
            import cv2

            scale = short / min(img.shape[:2])
            size = (round(img.shape[1] * scale), round(img.shape[0] * scale))
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            depth = None if depth is None else resize_depth(depth, size)
        t = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).to(self.device).float() / 255.0
        if depth is None:
            return t
        return torch.cat([t, torch.from_numpy(normalise_depth(depth))[None].to(self.device)])

    @torch.inference_mode()
    def detect_batch(self, images: list[np.ndarray], keep: str | None = None,
                     score_threshold: float | None = None, depths: list[np.ndarray] | None = None,
                     depth_range_m: tuple[float, float] | None = None, *,
                     depth_filter: bool = True) -> list[list[Detection]]:
        """Detections per image, most confident first, chosen by ``keep``. With ``depths``
        (metres, aligned to each image) and a depth range (``depth_range_m``, else the
        configuration's ``inference.depth_range_m``), detections whose N lies outside it are
        dropped first (``depth_filter=False``: never; the depth is then only a 4-channel model's
        input). A 4-channel model needs ``depths`` (an :class:`InputError` without)."""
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
        tensors = [self._tensor(im, None if depths is None else depths[i]) for i, im in enumerate(images)]
        flip = self.config.inference.flip_test
        outputs = self.model(tensors)
        if flip:  # a second call (on a 2-core CPU faster than one batch of both: 170 against 196 ms); depth flips too
            outputs = list(outputs) + list(self.model([t.flip(-1) for t in tensors]))
        result = []
        for i_img, t in enumerate(tensors):
            sx = images[i_img].shape[1] / t.shape[2]
            sy = images[i_img].shape[0] / t.shape[1]
            dets = _detections(outputs[i_img], sx, sy)
            if flip:
                mirrored = _detections(outputs[len(tensors) + i_img], sx, sy, mirror_width=t.shape[2])
                dets = merge_flipped(dets, mirrored)
            dets = [d for d in dets if d.score >= thr]
            h, w = images[i_img].shape[:2]
            if depths is not None and depth_range_m is not None and depth_filter:
                dets = within_depth(dets, depths[i_img], depth_range_m)
            result.append(keep_detections(dets, keep, (w, h), self.config.inference.score_threshold))
        return result

    def detect(self, image: np.ndarray, keep: str | None = None, score_threshold: float | None = None,
               depth_m: np.ndarray | None = None, depth_range_m: tuple[float, float] | None = None, *,
               depth_filter: bool = True) -> list[Detection]:
        """Detections in one (H, W, 3) uint8 RGB image, with its aligned depth [m] ``depth_m`` for
        the depth range and a 4-channel model's input (see :meth:`detect_batch`)."""
        return self.detect_batch([image], keep, score_threshold, None if depth_m is None else [depth_m],
                                 depth_range_m, depth_filter=depth_filter)[0]


def _detections(output: dict, sx: float, sy: float, mirror_width: float | None = None) -> list[Detection]:
    """One image's torchvision output as detections in the input image's pixels, most
    confident first; ``mirror_width``: the output is of the mirrored model input that wide,
    mapped back (x -> width - x, as the training flip)."""
    scores = output["scores"].cpu().numpy()
    boxes = output["boxes"].cpu().numpy().copy()
    kps = output["keypoints"].cpu().numpy()[..., :2].copy()
    if mirror_width is not None:
        boxes[:, [0, 2]] = mirror_width - boxes[:, [2, 0]]
        kps[..., 0] = mirror_width - kps[..., 0]
    boxes *= np.array([sx, sy, sx, sy])
    kps *= np.array([sx, sy])
    kscores = output["keypoints_scores"].cpu().numpy()
    order = np.argsort(-scores, kind="stable")
    return [Detection(boxes[i], float(scores[i]), np.concatenate([kps[i], kscores[i, :, None]], axis=1)) for i in order]
