import numpy as np
import pytest

from calibration.board import BoardConfig
from calibration.detect import BoardDetector, estimate_board_pose
from calibration.errors import BoardNotFoundError
from calibration.render import render_board
from harvest_core.camera import CameraIntrinsics
from harvest_core.transforms import Transform

INTR = CameraIntrinsics(1280, 720, 913.7, 913.9, 639.4, 361.2)


def _pose(tilt, roll, depth):
    b = BoardConfig()
    R = Transform.from_rotvec(tilt).rotation @ Transform.from_rotvec([0, 0, roll]).rotation
    return Transform(R, np.array([0.02, -0.01, depth]) - R @ b.center_G())


@pytest.mark.parametrize("tilt, roll, depth", [([0.3, 0.1, 0.0], 0.4, 0.5), ([-0.2, 0.4, 0.0], 2.5, 0.7)])
def test_corners_found_to_subpixel_accuracy_and_pose_recovered(tilt, roll, depth):
    b = BoardConfig()
    X_C_G = _pose(tilt, roll, depth)
    img = render_board(b, INTR, X_C_G, np.random.default_rng(3))
    det = BoardDetector(b)
    found = det.detect(img)
    assert len(found) == b.n_corners
    truth = INTR.project(X_C_G.apply(b.corners_G()[found.ids]))
    err = np.linalg.norm(found.corners_px - truth, axis=1)
    assert err.mean() < 0.25 and err.max() < 0.6
    pose = det.pose(found, INTR)
    dt, dr = pose.X_C_G.distance_to(X_C_G)
    assert dt < 2e-3 and np.rad2deg(dr) < 0.5
    assert pose.reprojection_rms_px < 0.4


def test_pnp_handles_distortion_models_exactly():
    b = BoardConfig()
    intr = CameraIntrinsics(1280, 720, 900, 901, 640, 360, "inverse_brown_conrady", (0.1, -0.05, 0.001, -0.001, 0.0))
    X = _pose([0.3, -0.2, 0], 1.0, 0.6)
    uv = intr.project(X.apply(b.corners_G()))
    pose = estimate_board_pose(b.corners_G(), uv, intr)
    assert pose.X_C_G.almost_equal(X, atol=1e-8)
    assert pose.reprojection_rms_px < 1e-6


def test_board_not_found_says_what_to_do():
    det = BoardDetector(BoardConfig())
    with pytest.raises(BoardNotFoundError, match="in view"):
        det.detect(np.full((360, 640, 3), 128, np.uint8))


def test_wrong_dictionary_does_not_find_the_board():
    X = _pose([0.1, 0.0, 0.0], 0.0, 0.5)
    img = render_board(BoardConfig(), INTR, X, np.random.default_rng(0))
    with pytest.raises(BoardNotFoundError, match="board config matches"):
        BoardDetector(BoardConfig(dictionary="DICT_5X5_100")).detect(img)
