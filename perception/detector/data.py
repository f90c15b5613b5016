"""COCO-keypoint datasets as torch training data, with the paper's augmentations.

Reads any folder :meth:`perception.dataset.Dataset.open` reads (our synthetic sets, COCO
Annotator and CVAT exports). Images are kept when at least one node has a labelled
keypoint (COCO visibility > 0), as in the paper; torchvision's reference loader would drop
every image with fewer than 10 visible keypoints, i.e. all of ours. With ``negatives``,
images without any annotated node (our distractor-only frames, aimed at leaf nodes) are
kept too, as hard negatives: every proposal on them is background. Horizontal flip mirrors x and keeps
U, N, D, P in place (the identity flip map: they have no left/right twins).

With ``input_channels=4`` (``model.input_channels: 4``) each image gets its aligned depth as a 4th
channel (:func:`perception.detector.depth_input.normalise_depth`): resized nearest-neighbour,
flipped with the colour, and never touched by the colour augmentations.

Augmentation is drawn from ``numpy.random.default_rng([seed, epoch, index])``, so a run is
repeatable and the same on resume and with any number of loader workers.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from harvest_core.errors import DatasetError
from perception.dataset import Dataset, Sample
from perception.detector.config import AugmentConfig
from perception.detector.depth_input import normalise_depth, resize_depth

# ImageNet PCA of RGB on [0, 1] pixels (AlexNet's "lighting" noise, as in detectron2)
_EIGVAL = np.array([0.2175, 0.0188, 0.0045])
_EIGVEC = np.array([[-0.5675, 0.7192, 0.4009], [-0.5808, -0.0045, -0.8140], [-0.5836, -0.6948, 0.4203]])
FLIP_MAP: tuple[int, ...] = (0, 1, 2, 3)
"""Keypoint index after a horizontal flip: U, N, D, P stay themselves."""


def keep_sample(sample: Sample) -> bool:
    """An image is used for training when some node has at least one labelled keypoint."""
    return any((np.asarray(n.visibility) > 0).any() for n in sample.nodes)


def is_negative(sample: Sample) -> bool:
    """An image without any annotated node: all it shows is background (hard negatives)."""
    return not sample.nodes


def target_of(sample: Sample) -> dict[str, np.ndarray]:
    """Boxes [x1 y1 x2 y2] px, labels (1) and keypoints (n, 4, 3) [x, y, visibility]."""
    nodes = [n for n in sample.nodes if (np.asarray(n.visibility) > 0).any()]
    boxes = np.zeros((len(nodes), 4), np.float32)
    kps = np.zeros((len(nodes), 4, 3), np.float32)
    for i, n in enumerate(nodes):
        x, y, w, h = n.bbox_xywh
        boxes[i] = [x, y, x + max(w, 1.0), y + max(h, 1.0)]
        kps[i, :, :2] = n.keypoints_px
        kps[i, :, 2] = n.visibility
    return {"boxes": boxes, "labels": np.ones(len(nodes), np.int64), "keypoints": kps}


def _gray(img: np.ndarray) -> np.ndarray:
    return img @ np.array([0.299, 0.587, 0.114])


def augment(img: np.ndarray, target: dict, cfg: AugmentConfig, rng: np.random.Generator):
    """Colour jitter (brightness, contrast, saturation in random order), PCA lighting and
    horizontal flip. ``img``: (H, W, 3) float32 RGB in [0, 1], or (H, W, 4) with the normalised
    depth last: the colour changes touch RGB only, the flip all channels. Returns new arrays."""
    extra = img[..., 3:].copy()  # depth (or nothing): not a colour
    img = img[..., :3].copy()
    ops = ["brightness", "contrast", "saturation"]
    rng.shuffle(ops)
    for op in ops:
        lo, hi = getattr(cfg, op)
        a = rng.uniform(lo, hi)
        if op == "brightness":
            img = img * a
        elif op == "contrast":
            img = (img - _gray(img).mean()) * a + _gray(img).mean()
        else:
            g = _gray(img)[..., None]
            img = (img - g) * a + g
    if cfg.lighting_std > 0:
        img = img + (_EIGVEC @ (rng.normal(0, cfg.lighting_std, 3) * _EIGVAL))[None, None, :]
    img = np.concatenate([np.clip(img, 0, 1).astype(np.float32), extra.astype(np.float32)], axis=-1)
    target = {k: v.copy() for k, v in target.items()}
    if rng.random() < cfg.hflip:
        w = img.shape[1]
        img = img[:, ::-1].copy()
        b = target["boxes"]
        target["boxes"] = np.stack([w - b[:, 2], b[:, 1], w - b[:, 0], b[:, 3]], axis=1)
        k = target["keypoints"][:, list(FLIP_MAP)]
        k[..., 0] = np.where(k[..., 2] > 0, w - k[..., 0], 0)
        target["keypoints"] = k
    return img, target


class KeypointDataset(torch.utils.data.Dataset):
    """Training view of a dataset: (image tensor (3, H, W) in [0, 1], target dict); with
    ``input_channels=4``, (4, H, W): the normalised aligned depth last."""

    def __init__(self, dataset: Dataset | str | Path | list, augment_cfg: AugmentConfig | None = None,
                 seed: int = 0, short_side: int | None = None, negatives: bool = False, input_channels: int = 3):
        """``dataset``: one dataset (folder, COCO JSON or an open :class:`Dataset`) or a list
        of them, used together. ``negatives``: also keep the images without any annotated
        node (:func:`is_negative`). ``input_channels``: 3 (RGB) or 4 (RGB + depth: every image
        used needs its depth, else a :class:`DatasetError` names the dataset)."""
        if input_channels not in (3, 4):
            raise DatasetError(f"input_channels must be 3 (RGB) or 4 (RGB + depth), got {input_channels}")
        self.input_channels = input_channels
        self.samples = []
        self.sources: list[dict] = []
        """Per dataset: its folder, images in all, images used with nodes and without (negatives)."""
        for d in dataset if isinstance(dataset, (list, tuple)) else [dataset]:
            ds = d if isinstance(d, Dataset) else Dataset.open(d)
            kept = [s for s in ds.samples if keep_sample(s)]
            if not kept:
                raise DatasetError(
                    f"dataset {ds.root} has no image with a labelled peduncle-node keypoint "
                    f"({len(ds.samples)} images, {ds.num_nodes} nodes); nothing to train on")
            self.samples += kept
            negs = [s for s in ds.samples if is_negative(s)] if negatives else []
            self.samples += negs
            blind = [s for s in kept + negs if not (s.has_depth and s.camera_file)]  # depth and its scale
            if input_channels == 4 and blind:
                raise DatasetError(
                    f"dataset {ds.root}: the detector config takes depth as a 4th input channel (model.input_channels: "
                    f"4) but {len(blind)} of its {len(kept) + len(negs)} images used have no aligned depth, or no "
                    f"camera file with its depth scale (e.g. {blind[0].file_name}; annotation-only exports such as CVAT's carry none): give datasets with "
                    "depth (harvest synth writes it), or train a 3-channel config")
            self.sources.append({"root": str(ds.root), "images": len(ds.samples), "with_nodes": len(kept),
                                 "negatives": len(negs)})
        self.augment_cfg = augment_cfg
        self.seed = seed
        self.epoch = 0
        self.short_side = short_side
        """Downscale images (and targets) whose short side is longer than this before
        augmenting: the model resizes to its ``min_size`` anyway, so this only saves time."""

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index):
        """Image ``index`` as a tensor and its target; ``index`` may be an (epoch, index) pair,
        the epoch seeding the augmentation (else :attr:`epoch`)."""
        epoch, index = index if isinstance(index, tuple) else (self.epoch, index)
        sample = self.samples[index]
        img = sample.load_color()
        depth = None
        if self.input_channels == 4:
            depth = sample.load_depth_m()
            if depth.shape != img.shape[:2]:
                raise DatasetError(f"{sample.root}: depth image {sample.depth_file} is {depth.shape[1]}x{depth.shape[0]} "
                                   f"but colour image {sample.file_name} {img.shape[1]}x{img.shape[0]}: not aligned")
        target = target_of(sample)
        if self.short_side and min(img.shape[:2]) > self.short_side:
            scale = self.short_side / min(img.shape[:2])
            h, w = round(img.shape[0] * scale), round(img.shape[1] * scale)
            sx, sy = w / img.shape[1], h / img.shape[0]
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
            if depth is not None:
                depth = resize_depth(depth, (w, h))  # nearest: no pixel without depth blended in
            target["boxes"] = target["boxes"] * np.array([sx, sy, sx, sy], np.float32)
            target["keypoints"][..., 0] *= sx
            target["keypoints"][..., 1] *= sy
        img = img.astype(np.float32) / 255.0
        if depth is not None:
            img = np.concatenate([img, normalise_depth(depth)[..., None]], axis=-1)
        if self.augment_cfg is not None:
            img, target = augment(img, target, self.augment_cfg, np.random.default_rng([self.seed, epoch, index]))
        tensor = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))
        return tensor, {k: torch.from_numpy(v) for k, v in target.items()}


VISIBILITY_NAMES = {2: "visible", 1: "occluded", 0: "not labelled"}


def dataset_summary(data: KeypointDataset) -> dict:
    """What a training run reads: per dataset and in all, the images (in the set, used with
    nodes, used as negatives), the nodes trained on (those with a labelled keypoint), each
    keypoint's visibility counts (COCO: 2 visible, 1 occluded, 0 not labelled) and the image
    sizes (as the annotations give them; ``0x0`` when they do not)."""
    from collections import Counter

    from perception import KEYPOINT_NAMES

    vis = {k: {name: 0 for name in VISIBILITY_NAMES.values()} for k in KEYPOINT_NAMES}
    sizes: Counter = Counter()
    nodes = 0
    for sample in data.samples:
        sizes[f"{sample.width}x{sample.height}"] += 1
        for n in sample.nodes:
            v = np.asarray(n.visibility)
            if not (v > 0).any():
                continue
            nodes += 1
            for k, value in zip(KEYPOINT_NAMES, v):
                vis[k][VISIBILITY_NAMES.get(int(value), "not labelled")] += 1
    src = data.sources
    return {"datasets": src, "images": sum(s["images"] for s in src),
            "used_with_nodes": sum(s["with_nodes"] for s in src), "used_negatives": sum(s["negatives"] for s in src),
            "nodes": nodes, "keypoint_visibility": vis, "image_sizes": dict(sizes.most_common())}


def format_summary(summary: dict) -> str:
    """The dataset summary a training run prints at its start."""
    s = summary
    used = s["used_with_nodes"] + s["used_negatives"]
    left = s["images"] - used
    lines = [f"dataset: {len(s['datasets'])} folder{'s' if len(s['datasets']) > 1 else ''}, {used:,} of {s['images']:,} "
             f"images used ({s['used_with_nodes']:,} with nodes"
             + (f", {s['used_negatives']:,} without as hard negatives" if s["used_negatives"] else "")
             + f"; {left:,} without a labelled node left out), {s['nodes']:,} nodes"]
    if len(s["datasets"]) > 1:
        for d in s["datasets"]:
            lines.append(f"  {d['root']}: {d['images']:,} images, {d['with_nodes']:,} with nodes"
                         + (f", {d['negatives']:,} negatives" if d["negatives"] else ""))
    lines.append("  keypoints (visible / occluded / not labelled): " + ", ".join(
        f"{k} {v['visible']:,} / {v['occluded']:,} / {v['not labelled']:,}" for k, v in s["keypoint_visibility"].items()))
    lines.append("  image sizes: " + ", ".join(f"{wh} ({n:,})" for wh, n in s["image_sizes"].items()))
    return "\n".join(lines)


def collate(batch):
    return [b[0] for b in batch], [b[1] for b in batch]
