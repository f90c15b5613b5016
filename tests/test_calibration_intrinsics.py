import numpy as np
import pytest

from calibration.board import BoardConfig
from calibration.errors import TooFewSamplesError
from calibration.intrinsics import calibrate_intrinsics_from_images
from calibration.render import render_board
from calibration.synthetic import make_handeye_scene
from harvest_core.camera import CameraIntrinsics


def test_intrinsics_from_rendered_views():
    intr = CameraIntrinsics(640, 360, 470.0, 468.0, 322.0, 178.0)
    board = BoardConfig()
    rng = np.random.default_rng(3)
    scene = make_handeye_scene("eye_to_hand", board, intr, 10, rng, max_tilt_deg=45)
    images = [render_board(board, intr, x, rng) for x in scene.X_C_G]
    res = calibrate_intrinsics_from_images(images, board)
    got = res.intrinsics
    assert res.n_views == 10 and res.rms_px < 0.3
    assert got.model == "brown_conrady"
    assert abs(got.fx - 470) / 470 < 0.02 and abs(got.fy - 468) / 468 < 0.02
    assert abs(got.ppx - 322) < 6 and abs(got.ppy - 178) < 6


def test_too_few_views():
    board = BoardConfig()
    with pytest.raises(TooFewSamplesError, match="at least 4"):
        calibrate_intrinsics_from_images([np.full((360, 640, 3), 128, np.uint8)] * 5, board)
