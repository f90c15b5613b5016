"""Rendered ChArUco views with exact ground truth.

:func:`render_board` draws the board into a pinhole camera at a true pose ``X_C_G`` with
``cv2.warpPerspective`` (supersampled, so edges are anti-aliased), then blur, a lighting
gradient and sensor noise. :func:`render_view` adds what a real camera does: lens distortion
(Brown-Conrady or any model :mod:`harvest_core.camera` can deproject), defocus and motion blur, shot and
read noise, vignetting and background clutter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.board import BoardConfig, board_image
from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import InputError
from harvest_core.transforms import Transform


@dataclass(frozen=True)
class RenderOptions:
    """Image effects: blur sigma [px], noise sigma [grey levels 0-255], lighting gradient (0-1)."""

    supersample: int = 2
    blur_sigma_px: float = 0.6
    noise_sigma: float = 2.0
    lighting: float = 0.25
    background: int = 110


def render_board(
    board: BoardConfig,
    intrinsics: CameraIntrinsics,
    X_C_G: Transform,
    rng: np.random.Generator | None = None,
    options: RenderOptions = RenderOptions(),
) -> np.ndarray:
    """The board seen by a distortion-free camera at pose ``X_C_G``: (H, W, 3) uint8 BGR."""
    import cv2

    if intrinsics.model != "none" and any(abs(c) > 0 for c in intrinsics.coeffs):
        raise InputError("render_board draws a pinhole view: use intrinsics with model 'none'")
    rng = rng or np.random.default_rng(0)
    s = int(options.supersample)
    # pixels the board spans -> choose the board image resolution (about 2 source px per target px)
    centre_C = X_C_G.apply(board.center_G())
    if centre_C[2] <= 0:
        raise InputError("the board is behind the camera")
    px_per_m = 2.0 * s * max(intrinsics.fx, intrinsics.fy) / max(centre_C[2], 0.05)
    px_per_m = float(np.clip(px_per_m, 2000.0, 40000.0))
    src = board_image(board, px_per_m)
    px_per_m = src.shape[1] / board.size_m[0]
    # homography: source pixel -> board metres -> camera pixel (supersampled grid)
    S = np.array([[1 / px_per_m, 0, 0.5 / px_per_m], [0, 1 / px_per_m, 0.5 / px_per_m], [0, 0, 1.0]])
    r = X_C_G.rotation
    P = np.column_stack([r[:, 0], r[:, 1], X_C_G.translation])
    # supersampled camera: pixel centre u_s = s * (u + 0.5) - 0.5
    Ks = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1.0]]) @ intrinsics.K
    H = Ks @ P @ S
    mask = cv2.warpPerspective(np.full_like(src, 255), H, (intrinsics.width * s, intrinsics.height * s),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    warped = cv2.warpPerspective(src, H, (intrinsics.width * s, intrinsics.height * s), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    alpha = mask.astype(np.float32) / 255.0
    big = warped.astype(np.float32) * alpha + options.background * (1.0 - alpha)
    img = cv2.resize(big, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA)
    # lighting: a random linear gradient and a slight contrast change
    v, u = np.mgrid[0 : intrinsics.height, 0 : intrinsics.width].astype(np.float32)
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction) + 1e-12
    ramp = (u / intrinsics.width - 0.5) * direction[0] + (v / intrinsics.height - 0.5) * direction[1]
    gain = 1.0 + options.lighting * ramp * 2.0
    img = img * gain * rng.uniform(0.85, 1.0) + rng.uniform(0, 20)
    if options.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), options.blur_sigma_px)
    if options.noise_sigma > 0:
        img = img + rng.normal(0.0, options.noise_sigma, img.shape).astype(np.float32)
    grey = np.clip(img, 0, 255).astype(np.uint8)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)


@dataclass(frozen=True)
class CameraEffects:
    """What a real camera adds to a view, drawn per image by :func:`render_view`.

    Defocus: Gaussian sigma drawn in ``defocus_px`` [px]; motion blur: with probability
    ``motion_blur_prob`` a line kernel of ``motion_blur_px`` [px] at a random angle; shot noise
    (variance ``shot_gain`` x grey level) and read noise (``read_noise`` grey levels); vignetting
    (brightness falls by up to ``vignetting`` at the image corners); a lighting gradient;
    ``clutter`` random shapes in the background.
    """

    supersample: int = 2
    defocus_px: tuple[float, float] = (0.5, 1.2)
    motion_blur_prob: float = 0.3
    motion_blur_px: tuple[float, float] = (1.0, 3.0)
    shot_gain: float = 0.08
    read_noise: float = 1.5
    vignetting: tuple[float, float] = (0.15, 0.35)
    lighting: float = 0.25
    clutter: int = 12
    background: tuple[int, int] = (70, 150)


def _distortion_map(intrinsics: CameraIntrinsics, s: int):
    """For a supersampled output grid: the undistorted normalised coordinates of every pixel
    centre, and the pinhole canvas (K, size) that covers them."""
    key = (intrinsics, s)
    if key in _MAP_CACHE:
        return _MAP_CACHE[key]
    w, h = intrinsics.width * s, intrinsics.height * s
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    # supersampled pixel centre -> real pixel coordinate (pixel centres at integers)
    x, y = intrinsics.normalize((u + 0.5) / s - 0.5, (v + 0.5) / s - 0.5)
    f = max(intrinsics.fx, intrinsics.fy) * s
    x0, y0 = float(x.min()), float(y.min())
    cw, ch = int(np.ceil((x.max() - x0) * f)) + 4, int(np.ceil((y.max() - y0) * f)) + 4
    K = np.array([[f, 0.0, -x0 * f + 1.5], [0.0, f, -y0 * f + 1.5], [0.0, 0.0, 1.0]])
    map_x = (x * f + K[0, 2]).astype(np.float32)
    map_y = (y * f + K[1, 2]).astype(np.float32)
    if len(_MAP_CACHE) > 8:
        _MAP_CACHE.clear()
    _MAP_CACHE[key] = (K, (cw, ch), map_x, map_y)
    return _MAP_CACHE[key]


_MAP_CACHE: dict = {}
_BOARD_CACHE: dict = {}


def _board_source(board: BoardConfig, px_per_m: float) -> np.ndarray:
    """The board image at about ``px_per_m`` (at least that, in steps of 2^(1/4), cached)."""
    level = int(np.ceil(4 * np.log2(px_per_m)))
    key = (board.model_dump_json(), level)
    if key not in _BOARD_CACHE:
        if len(_BOARD_CACHE) > 16:
            _BOARD_CACHE.clear()
        _BOARD_CACHE[key] = board_image(board, 2.0 ** (level / 4))
    return _BOARD_CACHE[key]


def motion_kernel(length_px: float, angle_rad: float, samples: int = 64) -> np.ndarray:
    """A line kernel of ``length_px`` at ``angle_rad``, centred exactly on its middle pixel
    (symmetric samples splatted bilinearly; a rasterised line is off by up to half a pixel)."""
    n = int(np.ceil(length_px)) | 1
    size = n + 2
    c = (size - 1) / 2
    s = np.linspace(-0.5, 0.5, samples) * length_px
    x, y = c + s * np.cos(angle_rad), c + s * np.sin(angle_rad)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    k = np.zeros((size, size), np.float64)
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (y0 + dy, x0 + dx), w)
    return (k / k.sum()).astype(np.float32)


def render_view(
    board: BoardConfig,
    intrinsics: CameraIntrinsics,
    X_C_G: Transform,
    rng: np.random.Generator,
    effects: CameraEffects = CameraEffects(),
) -> np.ndarray:
    """The board at pose ``X_C_G`` seen through the camera's lens (any :mod:`harvest_core.camera`
    distortion model that can deproject), with the effects of :class:`CameraEffects`:
    (H, W, 3) uint8 BGR. The board is drawn into a supersampled pinhole canvas, remapped
    through the distortion, averaged down, then blurred and made noisy."""
    import cv2

    s = int(effects.supersample)
    centre_C = X_C_G.apply(board.center_G())
    if centre_C[2] <= 0:
        raise InputError("the board is behind the camera")
    K, (cw, ch), map_x, map_y = _distortion_map(intrinsics, s)
    px_per_m = float(np.clip(2.0 * K[0, 0] / max(centre_C[2], 0.05), 2000.0, 40000.0))
    src = _board_source(board, px_per_m)
    px_per_m = src.shape[1] / board.size_m[0]
    S = np.array([[1 / px_per_m, 0, 0.5 / px_per_m], [0, 1 / px_per_m, 0.5 / px_per_m], [0, 0, 1.0]])
    r = X_C_G.rotation
    H = K @ np.column_stack([r[:, 0], r[:, 1], X_C_G.translation]) @ S
    # background with clutter (the board hides what is behind it)
    lo, hi = effects.background
    canvas = np.full((ch, cw), float(rng.uniform(lo, hi)), np.float32)
    for _ in range(int(effects.clutter)):
        c = (int(rng.integers(0, cw)), int(rng.integers(0, ch)))
        grey = float(rng.uniform(20, 235))
        size = int(rng.uniform(0.02, 0.12) * cw)
        kind = rng.integers(3)
        if kind == 0:
            cv2.circle(canvas, c, size, grey, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(canvas, c, (c[0] + size, c[1] + size // 2), grey, -1, cv2.LINE_AA)
        else:
            e = (c[0] + int(rng.normal(0, size)), c[1] + int(rng.normal(0, size)))
            cv2.line(canvas, c, e, grey, max(1, size // 8), cv2.LINE_AA)
    mask = cv2.warpPerspective(np.full_like(src, 255), H, (cw, ch), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.float32) / 255.0
    warped = cv2.warpPerspective(src, H, (cw, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                 borderValue=0).astype(np.float32)
    canvas = warped * mask + canvas * (1.0 - mask)
    big = cv2.remap(canvas, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    img = cv2.resize(big, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA)
    # optics: defocus, sometimes motion blur
    sigma = float(rng.uniform(*effects.defocus_px))
    if sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if rng.random() < effects.motion_blur_prob:
        img = cv2.filter2D(img, -1, motion_kernel(float(rng.uniform(*effects.motion_blur_px)), rng.uniform(0, np.pi)))
    # lighting gradient, vignetting
    v, u = np.mgrid[0 : intrinsics.height, 0 : intrinsics.width].astype(np.float32)
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction) + 1e-12
    ramp = (u / intrinsics.width - 0.5) * direction[0] + (v / intrinsics.height - 0.5) * direction[1]
    r2 = ((u - intrinsics.ppx) / intrinsics.width) ** 2 + ((v - intrinsics.ppy) / intrinsics.height) ** 2
    vig = 1.0 - float(rng.uniform(*effects.vignetting)) * r2 / 0.5
    img = img * (1.0 + effects.lighting * ramp * 2.0) * vig * rng.uniform(0.8, 1.0) + rng.uniform(0, 15)
    # sensor: shot and read noise
    img = np.clip(img, 0, 255)
    noise = np.sqrt(effects.shot_gain * img + effects.read_noise**2)
    img = img + noise * rng.standard_normal(img.shape).astype(np.float32)
    grey = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
