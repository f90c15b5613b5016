"""The renders the hand-eye sweep is measured on: lens distortion drawn right, blur centred."""

import numpy as np
import pytest

from calibration.board import BoardConfig
from calibration.detect import BoardDetector
from calibration.render import CameraEffects, motion_kernel, render_view
from calibration.synthetic import make_handeye_scene
from harvest_core.camera import CameraIntrinsics

INTR = CameraIntrinsics(1280, 720, 905.3, 905.9, 641.8, 358.4, "brown_conrady", (0.09, -0.19, 0.0006, -0.0004, 0.08))


@pytest.mark.parametrize("length", [1.0, 1.7, 2.0, 3.0])
def test_motion_kernel_is_centred_and_normalised(length):
    for angle in np.linspace(0, np.pi, 9):
        k = motion_kernel(length, angle)
        c = (k.shape[0] - 1) / 2
        y, x = np.mgrid[0 : k.shape[0], 0 : k.shape[1]]
        assert abs(k.sum() - 1) < 1e-6
        assert abs((k * x).sum() - c) < 1e-5 and abs((k * y).sum() - c) < 1e-5


def test_rendered_views_through_a_distorting_lens_detect_at_the_true_projections():
    board = BoardConfig()
    rng = np.random.default_rng(5)
    scene = make_handeye_scene("eye_to_hand", board, INTR, 3, rng, 35.0)
    det = BoardDetector(board)
    # the worst case of the sweep's effects on every view: defocus 1.2 px and a 3 px motion blur
    effects = CameraEffects(defocus_px=(1.2, 1.2), motion_blur_prob=1.0, motion_blur_px=(3.0, 3.0))
    for x in scene.X_C_G:
        img = render_view(board, INTR, x, rng, effects)
        assert img.shape == (720, 1280, 3) and img.dtype == np.uint8
        d = det.detect(img)
        e = d.corners_px - INTR.project(x.apply(det.object_points(d)))  # distorted projections
        assert np.sqrt(np.mean(np.sum(e**2, axis=1))) < 0.15
        assert np.linalg.norm(e.mean(axis=0)) < 0.06  # no shift of the whole image
    # without the distortion in the projection the corners would be pixels off near the edges
    flat = CameraIntrinsics(1280, 720, 905.3, 905.9, 641.8, 358.4)
    e_flat = d.corners_px - flat.project(x.apply(det.object_points(d)))
    assert np.abs(e_flat).max() > 1.0
