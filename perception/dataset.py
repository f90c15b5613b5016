"""The dataset format on disk: COCO keypoints + colour PNG + 16-bit depth PNG + camera JSON.

Layout of a dataset folder::

    DATASET/
      annotations.json      COCO keypoints (category ``peduncle_node``, keypoints U N D P)
      color/000000.png      8-bit RGB
      depth/000000.png      16-bit, depth [m] = value * depth_scale_m (0 = no data)
      camera/000000.json    {"intrinsics": {...}, "depth_scale_m": 0.00025,
                             "X_W_C": {...} (optional camera pose), "timestamp_s": ...}

COCO fields used: ``images[i]`` has ``id``, ``file_name`` (relative to the folder),
``width``, ``height`` and our extras ``depth_file`` and ``camera_file``; annotations have
``image_id``, ``category_id``, ``bbox`` [x, y, w, h] px, ``area``, ``iscrowd``,
``num_keypoints`` and ``keypoints`` [u, v, visibility] x 4 with COCO's visibility (0 not
labelled, 1 labelled but occluded, 2 visible). Ground truth that a synthetic scene knows
goes in optional extras: ``keypoints_3d_C`` (4 x [x, y, z] m in the camera frame),
``viewpoint`` (V1..V5 or ``random``), ``alpha_up_deg``, ``alpha_down_deg``.
Frames without a peduncle node (distractor-only) are images with no annotation.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import DatasetError, InputError
from harvest_core.frame import RGBDFrame, depth_from_raw, depth_to_raw
from harvest_core.transforms import Transform
from perception import ANNOTATIONS_FILE, CATEGORY_NAME, KEYPOINT_NAMES, coco_categories

DEFAULT_DEPTH_SCALE_M = 0.00025  # the L515's depth unit: 0.25 mm, range up to 16.4 m
FORMAT_VERSION = 1


@dataclass(frozen=True)
class NodeAnnotation:
    """One peduncle node in one image.

    keypoints_px: (4, 2) pixel coordinates of U, N, D, P.
    visibility:   (4,) COCO visibility (0 not labelled, 1 occluded, 2 visible).
    bbox_xywh:    (4,) box [x, y, w, h] px.
    keypoints_3d_C: (4, 3) [m] in the camera frame, when known (synthetic truth).
    """

    keypoints_px: np.ndarray
    visibility: np.ndarray
    bbox_xywh: np.ndarray
    keypoints_3d_C: np.ndarray | None = None
    viewpoint: str | None = None
    extra: dict = field(default_factory=dict)
    id: int = 0

    def __post_init__(self) -> None:
        kp = np.asarray(self.keypoints_px, dtype=float)
        vis = np.asarray(self.visibility, dtype=int)
        box = np.asarray(self.bbox_xywh, dtype=float)
        if kp.shape != (len(KEYPOINT_NAMES), 2):
            raise InputError(f"keypoints_px must be (4, 2) for U, N, D, P, got {kp.shape}")
        if vis.shape != (len(KEYPOINT_NAMES),) or not np.isin(vis, (0, 1, 2)).all():
            raise InputError(f"visibility must be 4 values in {{0, 1, 2}}, got {vis.tolist()}")
        if box.shape != (4,) or np.any(box[2:] < 0):
            raise InputError(f"bbox_xywh must be [x, y, w, h] with w, h >= 0, got {box.tolist()}")
        object.__setattr__(self, "keypoints_px", kp)
        object.__setattr__(self, "visibility", vis)
        object.__setattr__(self, "bbox_xywh", box)
        if self.keypoints_3d_C is not None:
            k3 = np.asarray(self.keypoints_3d_C, dtype=float)
            if k3.shape != (len(KEYPOINT_NAMES), 3):
                raise InputError(f"keypoints_3d_C must be (4, 3), got {k3.shape}")
            object.__setattr__(self, "keypoints_3d_C", k3)

    @property
    def bbox_diagonal_px(self) -> float:
        return float(np.hypot(self.bbox_xywh[2], self.bbox_xywh[3]))

    @property
    def labelled(self) -> np.ndarray:
        return self.visibility > 0

    def to_coco(self, image_id: int, ann_id: int) -> dict:
        kps: list[float] = []
        for (u, v), vis in zip(self.keypoints_px, self.visibility):
            kps += [float(u), float(v), int(vis)] if vis > 0 else [0.0, 0.0, 0]
        out = {
            "id": ann_id,
            "image_id": image_id,
            "category_id": 1,
            "bbox": [float(x) for x in self.bbox_xywh],
            "area": float(self.bbox_xywh[2] * self.bbox_xywh[3]),
            "iscrowd": 0,
            "num_keypoints": int((self.visibility > 0).sum()),
            "keypoints": kps,
        }
        if self.keypoints_3d_C is not None:
            out["keypoints_3d_C"] = [[float(c) for c in p] for p in self.keypoints_3d_C]
        if self.viewpoint is not None:
            out["viewpoint"] = self.viewpoint
        out.update(self.extra)
        return out


_COCO_ANN_KEYS = {"id", "image_id", "category_id", "bbox", "area", "iscrowd", "num_keypoints",
                  "keypoints", "keypoints_3d_C", "viewpoint", "segmentation"}


@dataclass(frozen=True)
class Sample:
    """One image of a dataset with its annotations; loads pixels on demand."""

    root: Path
    image_id: int
    file_name: str
    width: int
    height: int
    nodes: tuple[NodeAnnotation, ...]
    depth_file: str | None = None
    camera_file: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def color_path(self) -> Path:
        return self.root / self.file_name

    def load_color(self) -> np.ndarray:
        img = cv2.imread(str(self.color_path), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"cannot read colour image {self.color_path} (missing or not an image)")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def load_camera(self) -> dict:
        if self.camera_file is None:
            raise DatasetError(f"image {self.file_name} has no camera file (no intrinsics, no depth scale)")
        path = self.root / self.camera_file
        try:
            return json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetError(f"camera file {path} is unreadable: {exc}") from exc

    @property
    def has_depth(self) -> bool:
        return self.depth_file is not None

    def load_frame(self) -> RGBDFrame:
        """Colour, depth [m], intrinsics and camera pose (when known) as an RGBDFrame."""
        color = self.load_color()
        cam = self._camera_for_depth("the 3D stage")
        try:
            intr = CameraIntrinsics.from_dict(cam["intrinsics"])
        except (KeyError, InputError) as exc:
            raise DatasetError(f"camera file {self.root / self.camera_file} is invalid: {exc}") from exc
        pose = Transform.from_dict(cam["X_W_C"]) if cam.get("X_W_C") else None
        return RGBDFrame(color, self._read_depth_m(cam), intr, float(cam.get("timestamp_s", 0.0)), pose)

    def load_depth_m(self, needed_by: str = "the detector's depth channel") -> np.ndarray:
        """The aligned depth image alone, (H, W) float32 [m] (0 = no data)."""
        return self._read_depth_m(self._camera_for_depth(needed_by))

    def _camera_for_depth(self, needed_by: str) -> dict:
        if self.depth_file is None:
            raise DatasetError(
                f"image {self.file_name} has no depth; {needed_by} needs aligned depth "
                "(annotation-only exports such as CVAT's carry none)"
            )
        return self.load_camera()

    def _read_depth_m(self, cam: dict) -> np.ndarray:
        try:
            scale = float(cam["depth_scale_m"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"camera file {self.root / self.camera_file} is invalid: {exc}") from exc
        raw = cv2.imread(str(self.root / self.depth_file), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise DatasetError(f"cannot read depth image {self.root / self.depth_file}")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise DatasetError(f"depth image {self.depth_file} must be single-channel 16-bit, got {raw.dtype} {raw.shape}")
        return depth_from_raw(raw, scale)


class Dataset:
    """A labelled image set. ``Dataset.open(path)`` reads our format and COCO exports."""

    def __init__(self, root: Path, samples: list[Sample], info: dict | None = None):
        self.root = root
        self.samples = samples
        self.info = info or {}

    @classmethod
    def open(cls, path: str | Path) -> Dataset:
        """Open ``path`` (a folder or an annotation file) in any layout
        :func:`perception.dataset_import.read_any` reads: ours, COCO Annotator, CVAT."""
        from perception.dataset_import import read_any

        root, coco, source = read_any(Path(path))
        return cls.from_coco(root, coco, source)

    @classmethod
    def from_coco(cls, root: Path, coco: dict, source: str) -> Dataset:
        """Build from a COCO keypoints dict whose file names are relative to ``root``."""
        for key in ("images", "annotations", "categories"):
            if key not in coco:
                raise DatasetError(f"{source} is not COCO keypoints: no '{key}' list")
        cat_id, order = _find_category(coco["categories"], source)
        by_image: dict[int, list[NodeAnnotation]] = {}
        for ann in coco["annotations"]:
            if ann.get("category_id") != cat_id:
                continue
            try:
                node = _node_from_coco(ann, order)
            except (InputError, KeyError, TypeError, ValueError) as exc:
                raise DatasetError(f"{source}: annotation {ann.get('id')} is malformed: {exc}") from exc
            by_image.setdefault(int(ann["image_id"]), []).append(node)
        samples = []
        for img in coco["images"]:
            extra = {k: v for k, v in img.items()
                     if k not in {"id", "file_name", "width", "height", "depth_file", "camera_file"}}
            samples.append(
                Sample(root, int(img["id"]), img["file_name"], int(img.get("width", 0)), int(img.get("height", 0)),
                       tuple(by_image.get(int(img["id"]), [])), img.get("depth_file"), img.get("camera_file"), extra)
            )
        return cls(root, samples, coco.get("info", {}))

    def __len__(self) -> int:
        return len(self.samples)

    def __iter__(self) -> Iterator[Sample]:
        return iter(self.samples)

    def __getitem__(self, i: int) -> Sample:
        return self.samples[i]

    @property
    def num_nodes(self) -> int:
        return sum(len(s.nodes) for s in self.samples)


def _find_category(categories: list[dict], source: str) -> tuple[int, list[int]]:
    """Category id and the index of U, N, D, P in that category's keypoint list."""
    wanted = [n.upper() for n in KEYPOINT_NAMES]
    candidates = []
    for cat in categories:
        names = [str(k).strip().upper() for k in cat.get("keypoints", [])]
        if all(w in names for w in wanted):
            candidates.append((cat.get("name") == CATEGORY_NAME, cat["id"], [names.index(w) for w in wanted]))
    if not candidates:
        found = {c.get("name"): c.get("keypoints") for c in categories}
        raise DatasetError(
            f"{source}: no category has the keypoints U, N, D, P (found {found}); "
            f"name the category '{CATEGORY_NAME}' with keypoints ['U', 'N', 'D', 'P']"
        )
    candidates.sort(key=lambda c: not c[0])
    return candidates[0][1], candidates[0][2]


def _node_from_coco(ann: dict, order: list[int]) -> NodeAnnotation:
    flat = np.asarray(ann["keypoints"], dtype=float).reshape(-1, 3)
    kp = flat[order]
    vis = kp[:, 2].astype(int)
    bbox = ann.get("bbox")
    if not bbox or len(bbox) != 4:
        labelled = kp[vis > 0, :2]
        if len(labelled) == 0:
            raise InputError("no bbox and no labelled keypoint")
        lo, hi = labelled.min(axis=0), labelled.max(axis=0)
        bbox = [lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]]
    k3 = ann.get("keypoints_3d_C")
    extra = {k: v for k, v in ann.items() if k not in _COCO_ANN_KEYS}
    return NodeAnnotation(kp[:, :2], vis, np.asarray(bbox, dtype=float),
                          None if k3 is None else np.asarray(k3, dtype=float),
                          ann.get("viewpoint"), extra, int(ann.get("id", 0)))


class DatasetWriter:
    """Writes a dataset folder frame by frame; ``close()`` (or the ``with`` block) writes the JSON."""

    def __init__(self, root: str | Path, depth_scale_m: float = DEFAULT_DEPTH_SCALE_M,
                 overwrite: bool = False, info: dict | None = None):
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            if not overwrite:
                raise DatasetError(f"{self.root} exists and is not empty; choose another folder or pass overwrite")
            if not (self.root / ANNOTATIONS_FILE).exists():
                raise DatasetError(f"refusing to overwrite {self.root}: it is not a dataset folder (no {ANNOTATIONS_FILE})")
            shutil.rmtree(self.root)
        for sub in ("color", "depth", "camera"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.depth_scale_m = depth_scale_m
        self.info = {"format_version": FORMAT_VERSION, "depth_scale_m": depth_scale_m, **(info or {})}
        self._images: list[dict] = []
        self._annotations: list[dict] = []

    def add(self, frame: RGBDFrame, nodes: list[NodeAnnotation] | tuple[NodeAnnotation, ...] = (),
            image_extra: dict | None = None) -> int:
        image_id = len(self._images)
        stem = f"{image_id:06d}"
        color_name, depth_name, cam_name = f"color/{stem}.png", f"depth/{stem}.png", f"camera/{stem}.json"
        if not cv2.imwrite(str(self.root / color_name), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR)):
            raise DatasetError(f"cannot write {self.root / color_name}")
        cv2.imwrite(str(self.root / depth_name), depth_to_raw(frame.depth_m, self.depth_scale_m))
        cam = {"intrinsics": frame.intrinsics.to_dict(), "depth_scale_m": self.depth_scale_m,
               "timestamp_s": frame.timestamp_s}
        if frame.X_W_C is not None:
            cam["X_W_C"] = frame.X_W_C.to_dict()
        (self.root / cam_name).write_text(json.dumps(cam, indent=1))
        h, w = frame.shape
        self._images.append({"id": image_id, "file_name": color_name, "width": w, "height": h,
                             "depth_file": depth_name, "camera_file": cam_name, **(image_extra or {})})
        for node in nodes:
            self._annotations.append(node.to_coco(image_id, len(self._annotations) + 1))
        return image_id

    def close(self) -> Path:
        coco = {"info": self.info, "images": self._images, "annotations": self._annotations,
                "categories": coco_categories()}
        path = self.root / ANNOTATIONS_FILE
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(coco))
        tmp.replace(path)
        return path

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, *_exc) -> None:
        if exc_type is None:
            self.close()
