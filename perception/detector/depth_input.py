"""Depth as the detector's 4th input channel (``model.input_channels: 4``, EfficientNet-Lite0 only).

The one place for the depth input's constants: the training data (:mod:`perception.detector.data`)
and inference (:mod:`perception.detector.infer`) both call :func:`normalise_depth`, and the model's
transform then centres it as it does the colour (mean :data:`DEPTH_MEAN`, std :data:`DEPTH_STD`)::

    depth_in = clip((d - 0.6 m) / 0.3 m, -2, 4)    where d > 0 and finite, else -3

so 0.3-0.9 m (the harvest row) reads -1..1, the rows behind 2..4, and a pixel without depth -3,
a value no measured depth has (0 would read as 0.6 m, the middle of the row: the sensor drops
pixels exactly at the depth jumps around thin peduncles, and the network must be able to tell
a hole from a stem). Depth is resized nearest-neighbour, centre-aligned as the bilinear colour
resize is (:func:`resize_depth`, :class:`RGBDTransform`): a pixel without depth is never blended
into its neighbours; it is mirrored with the colour image (training flip, test-time flip).

Weights of a 3-channel model start a 4-channel one through :func:`widen_stem`: the RGB
weights of the stem convolution go to its first 3 input channels and the depth weights start
at 0, so the widened model's outputs are the 3-channel model's until training moves them.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torchvision.models.detection.transform import GeneralizedRCNNTransform

from harvest_core.errors import InputError

DEPTH_CENTRE_M = 0.6
"""[m] depth that reads 0 (the middle of the harvest row's 0.3-0.9 m; no depth reads DEPTH_INVALID)."""
DEPTH_SCALE_M = 0.3
"""[m] depth per unit of the normalised channel."""
DEPTH_CLIP = (-2.0, 4.0)
"""Range of the normalised channel for measured depth: 0 to 1.8 m; farther reads as 1.8 m."""
DEPTH_INVALID = -3.0
"""The normalised channel where there is no depth: below every measured value."""
DEPTH_MEAN, DEPTH_STD = 1.3, 2.5
"""The transform's 4th ``image_mean`` / ``image_std`` entry, so that the channel the stem sees is about
zero-mean with unit spread as the colour channels are: measured on the normalised depth of 20 synthetic
frames (two `harvest synth` sets): mean 1.26, std 2.53 (17 % of pixels without depth, half the valid
ones beyond 1.8 m). Fixed once a model is trained with them."""

STEM_KEY = "backbone.body._conv_stem.weight"
"""The detector's first convolution (out, in, 3, 3): its ``in`` is the number of input channels."""
BODY_STEM_KEY = "_conv_stem.weight"
"""The same in the trunk's own state dict (the ImageNet weights of the wheel)."""

CHANNEL_WORDS = {3: "RGB", 4: "RGB + depth"}


def normalise_depth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) depth [m] (0, negative, NaN or inf: no data) -> (H, W) float32 input channel."""
    d = np.asarray(depth_m, dtype=np.float32)
    if d.ndim != 2:
        raise InputError(f"depth must be an (H, W) image of metres, got shape {d.shape}")
    out = np.full(d.shape, DEPTH_INVALID, np.float32)
    valid = np.isfinite(d) & (d > 0)
    out[valid] = np.clip((d[valid] - DEPTH_CENTRE_M) / DEPTH_SCALE_M, *DEPTH_CLIP)
    return out


def resize_depth(depth: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize to ``size_wh`` (width, height): every pixel is one of the input's,
    so a pixel without depth is never averaged with a valid one. Centre-aligned (INTER_NEAREST_EXACT),
    as the colour image's bilinear resize is: INTER_NEAREST is floor-aligned, half a source pixel off."""
    return cv2.resize(np.asarray(depth, np.float32), tuple(int(v) for v in size_wh),
                      interpolation=cv2.INTER_NEAREST_EXACT)


def stem_channels(state: dict, key: str = STEM_KEY) -> int | None:
    """Input channels of the stem convolution in a state dict (None: it has none)."""
    w = state.get(key)
    return int(w.shape[1]) if isinstance(w, torch.Tensor) and w.ndim == 4 else None


def widen_stem(weight: torch.Tensor, channels: int) -> torch.Tensor:
    """(out, c, k, k) stem weights -> (out, ``channels``, k, k): the given ones in the first c input
    channels, zeros in the others (a new input starts with no effect)."""
    if weight.ndim != 4 or weight.shape[1] > channels:
        raise InputError(f"cannot widen stem weights of shape {tuple(weight.shape)} to {channels} input channels")
    out = weight.new_zeros((weight.shape[0], channels, *weight.shape[2:]))
    out[:, : weight.shape[1]] = weight
    return out


def widen_state(state: dict, wanted: dict, key: str = STEM_KEY) -> tuple[dict, list[str]]:
    """``state`` with its stem widened where ``wanted`` (the model's state dict) takes more input
    channels; returns the new state and the widened keys ([] when nothing was)."""
    have, need = stem_channels(state, key), stem_channels(wanted, key)
    if have is None or need is None or have >= need:
        return state, []
    return {**state, key: widen_stem(state[key], need)}, [key]


class RGBDTransform(GeneralizedRCNNTransform):
    """torchvision's transform for a 4-channel input: the RGB channels (and the targets) are
    resized as torchvision does (bilinear), the depth channel to the same size nearest-neighbour.
    (At the light configs' sizes the images come already at the model's size, and both are the
    identity.) Batching pads the depth channel with :data:`DEPTH_INVALID`, not 0: the padding
    below a 640x360 image is no depth, not a wall at 0.6 m."""

    def batch_images(self, images: list[torch.Tensor], size_divisible: int = 32) -> torch.Tensor:
        batched = super().batch_images(images, size_divisible)
        if batched.shape[1] > 3:
            fill = (DEPTH_INVALID - self.image_mean[3]) / self.image_std[3]  # batching comes after normalising
            for i, image in enumerate(images):
                h, w = image.shape[-2:]
                batched[i, 3, h:, :] = fill
                batched[i, 3, :, w:] = fill
        return batched

    def resize(self, image: torch.Tensor, target: dict | None = None):
        if image.shape[0] <= 3:
            return super().resize(image, target)
        rgb, target = super().resize(image[:3], target)
        depth = torch.nn.functional.interpolate(image[None, 3:], size=rgb.shape[-2:], mode="nearest-exact")[0]
        return torch.cat([rgb, depth]), target
