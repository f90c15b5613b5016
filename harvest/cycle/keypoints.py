"""Where a cycle's detections come from: the keypoint sources and the value they report.

Decides nothing about which detection is the node (that is :mod:`harvest.cycle.perceive`);
a source finds every node it can in a frame, as :class:`Candidate` values: the Keypoint
R-CNN (:class:`DetectorKeypoints`) or, in the simulator, the scene's truth
(:class:`GroundTruthKeypoints`, the benchmarks' baseline).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest_core.errors import HarvestError
from perception import KEYPOINT_NAMES


@dataclass(frozen=True)
class Candidate:
    """One node seen in an image: U, N, D, P [px], box [x, y, w, h] px, confidence."""

    keypoints_px: np.ndarray
    bbox_xywh: np.ndarray
    score: float
    source: str
    node_id: int | None = None
    """ground-truth source only: the scene's node id"""

    def to_dict(self) -> dict:
        return {"keypoints_px": dict(zip(KEYPOINT_NAMES, np.round(self.keypoints_px, 2).tolist())),
                "bbox_xywh": np.round(self.bbox_xywh, 2).tolist(), "score": float(self.score),
                "source": self.source, "node_id": self.node_id}


class DetectorKeypoints:
    """The Keypoint R-CNN (``perception.detector``)."""

    name = "detector"

    def __init__(self, detector, min_score: float = 0.5, confirm_below_score: float | None = None):
        self.detector = detector
        self.min_score = min_score
        self.confirm_below_score = confirm_below_score
        """a trusted view scored below this needs another that agrees (``keypoints.confirm_below_score``)"""
        self.depth_range_m = detector.config.inference.depth_range_m

    def describe(self) -> dict:
        """What produces the detections, for the log: weights file, configuration, inference settings."""
        cfg = self.detector.config
        return {"source": self.name, "weights": self.detector.source, "config": cfg.name,
                "inference": cfg.inference.model_dump(mode="json"), "min_score": self.min_score,
                "confirm_below_score": self.confirm_below_score}

    def find(self, frame, camera) -> list[Candidate]:
        depth = {"depth_m": frame.depth_m, "depth_filter": False} if self.detector.input_channels == 4 else {}
        dets = self.detector.detect(frame.color, keep="all", score_threshold=0.05, **depth)  # depth: a 4-channel input
        return [Candidate(d.keypoints_px, d.box_xywh, d.score, "detector") for d in dets]


class GroundTruthKeypoints:
    """Oracle: the simulated camera's truth for the last capture (benchmark baseline, tests)."""

    name = "ground_truth"
    min_score = 0.0
    confirm_below_score = None

    def find(self, frame, camera) -> list[Candidate]:
        cam = getattr(camera, "camera", camera)  # unwrap a RecordingCamera
        truth = getattr(cam, "last_truth", None)
        if truth is None:
            raise HarvestError("keypoints.source ground_truth needs the simulated camera (it has no truth)")
        gh = getattr(cam, "greenhouse", None)
        rows = gh.config.target_rows if gh is not None else [0]
        out = []
        intr = frame.intrinsics
        for a in truth:
            if a.extra.get("row", 0) not in rows:
                continue  # the oracle knows the harvest row (a detector also sees the rows behind)
            if a.visibility[1] == 0 or not np.all(intr.contains(a.keypoints_px)):
                continue  # a detector reports keypoints inside the image only
            out.append(Candidate(a.keypoints_px, a.bbox_xywh, 1.0 if a.visibility[1] == 2 else 0.6, "ground_truth",
                                 int(a.extra.get("node_id", -1))))
        return out


def describe_source(keypoints) -> dict:
    """A keypoint source's own account of itself (the detector: weights, configuration and
    inference settings), else its name."""
    describe = getattr(keypoints, "describe", None)
    return describe() if callable(describe) else {"source": keypoints.name}
