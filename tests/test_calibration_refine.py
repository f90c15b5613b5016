"""The refinement: noise estimated from the data, outlier tests on both residuals, an honest
uncertainty and the held-out check. Corners are projected (no rendering) so each test is fast."""

import numpy as np
import pytest

from calibration.board import BoardConfig
from calibration.detect import estimate_board_pose
from calibration.discrepancy import measure_board
from calibration.handeye import pose_error, solve_all
from calibration.refine import refine
from calibration.refine_types import NoiseSettings, Observation
from calibration.synthetic import make_handeye_scene, perturb
from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import CalibrationError
from harvest_core.transforms import Transform, rotvec_from_rotation

INTR = CameraIntrinsics(1280, 720, 913.7, 913.9, 639.4, 361.2, "brown_conrady", (0.08, -0.15, 0.0005, -0.0003, 0.05))
BOARD = BoardConfig()
EXACT_ROBOT = NoiseSettings(robot_sigma_mm=None)


def _observations(scene, rng=None, px=0.0, robot=(0.0, 0.0), pnp=True):
    pts = BOARD.corners_G()
    obs = []
    for i, (xbt, xcg) in enumerate(zip(scene.X_B_T, scene.X_C_G)):
        uv = INTR.project(xcg.apply(pts))
        if px:
            uv = uv + rng.normal(0, px, uv.shape)
        if robot[0]:
            xbt = perturb(xbt, rng, *robot)
        pose = estimate_board_pose(pts, uv, INTR).X_C_G if pnp else xcg
        obs.append(Observation(xbt, pose, pts, uv, f"s{i}"))
    return obs


def _solve(obs, mounting, **kw):
    sols = solve_all([o.X_B_T for o in obs], [o.X_C_G for o in obs], mounting, points_G=BOARD.outline_G())
    return refine(obs, mounting, sols[0].X_camera, sols[0].X_board, initial_method=sols[0].method, intrinsics=INTR, **kw)


@pytest.mark.parametrize("mounting", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("noise", [EXACT_ROBOT, NoiseSettings()])
def test_noiseless_refinement_recovers_transform_from_a_poor_start(mounting, noise):
    scene = make_handeye_scene(mounting, BOARD, INTR, 8, np.random.default_rng(2))
    X0 = scene.X_camera @ Transform.from_rotvec([0.01, -0.02, 0.015], [0.004, -0.003, 0.005])
    Y0 = scene.X_board @ Transform.from_rotvec([-0.01, 0.01, 0.02], [0.003, 0.004, -0.002])
    r = refine(_observations(scene, pnp=False), mounting, X0, Y0, intrinsics=INTR, noise=noise)
    assert r.mode == "image" and r.method == "refined"
    dt, dr = pose_error(r.X_camera, scene.X_camera)
    assert dt < 1e-6 and dr < 1e-6
    bt, br = pose_error(r.X_board, scene.X_board)
    assert bt < 1e-6 and br < 1e-6
    assert not r.rejected and r.rms_px < 1e-6


def test_pose_mode_without_images():
    scene = make_handeye_scene("eye_in_hand", BOARD, INTR, 6, np.random.default_rng(5))
    obs = [Observation(a, b) for a, b in zip(scene.X_B_T, scene.X_C_G)]
    X0 = scene.X_camera @ Transform.from_rotvec([0.01, 0, 0], [0.002, 0, 0])
    r = refine(obs, "eye_in_hand", X0, scene.X_board, noise=NoiseSettings(robot_sigma_mm=1.0, robot_sigma_deg=0.05))
    assert r.mode == "pose" and r.reprojection_rms_px is None
    dt, dr = pose_error(r.X_camera, scene.X_camera)
    assert dt < 1e-6 and dr < 1e-6


def test_noise_levels_come_from_the_data_not_the_config():
    """Corners 0.1 px and robot 0.1 mm / 0.02 deg, starting from the config's 0.2 px and 0.03 mm / 0.01 deg."""
    rng = np.random.default_rng(21)
    scene = make_handeye_scene("eye_to_hand", BOARD, INTR, 20, rng, 35.0)
    r = _solve(_observations(scene, rng, px=0.1, robot=(1e-4, np.deg2rad(0.02))), "eye_to_hand")
    n = r.noise
    assert 0.085 < n.corner_sigma_px < 0.115
    assert 0.06 < n.robot_sigma_mm < 0.15 and 0.01 < n.robot_sigma_deg < 0.03
    assert "estimated from the data" in n.how["robot_translation"] and 0.8 < n.variance_factor < 1.25
    assert "estimated from the data" in r.uncertainty_note
    # the same with robot noise ten times larger: the estimate follows the data
    rng = np.random.default_rng(21)
    scene = make_handeye_scene("eye_to_hand", BOARD, INTR, 20, rng, 35.0)
    r2 = _solve(_observations(scene, rng, px=0.1, robot=(1e-3, np.deg2rad(0.2))), "eye_to_hand")
    assert 0.6 < r2.noise.robot_sigma_mm < 1.5 and 7 < r2.noise.robot_sigma_mm / n.robot_sigma_mm < 14


@pytest.mark.parametrize("mounting", ["eye_in_hand", "eye_to_hand"])
def test_a_wrong_pose_that_only_shifts_the_image_is_rejected_on_the_pose_residual(mounting):
    """Issue 17's missed case: 11 mm / 1.14 deg, which the image fit absorbs (a near-uniform shift)."""
    rng = np.random.default_rng(31)
    scene = make_handeye_scene(mounting, BOARD, INTR, 15, rng, 35.0)
    obs = _observations(scene, rng, px=0.05, robot=(1e-4, np.deg2rad(0.01)))
    bad = obs[7]
    axis = rng.normal(size=3)
    wrong = Transform.from_rotvec(axis / np.linalg.norm(axis) * np.deg2rad(1.14), [0.011 / np.sqrt(3)] * 3)
    obs[7] = Observation(wrong @ bad.X_B_T, bad.X_C_G, bad.points_G, bad.corners_px, bad.name)
    r = _solve(obs, mounting)
    assert [(x.name, x.kind) for x in r.rejected] == [("s7", "pose")]
    assert r.rejected[0].statistic > 10 * r.rejected[0].threshold
    assert "robot-pose consistency" in r.rejected[0].reason
    dt, dr = pose_error(r.X_camera, scene.X_camera)
    assert dt < 0.3e-3 and np.rad2deg(dr) < 0.03
    assert np.all(r.pose_statistic <= r.pose_threshold) and len(r.used) == 14


def test_a_broken_detection_is_rejected_on_the_image_residual():
    rng = np.random.default_rng(41)
    scene = make_handeye_scene("eye_in_hand", BOARD, INTR, 12, rng, 35.0)
    obs = _observations(scene, rng, px=0.05, robot=(5e-5, np.deg2rad(0.005)))
    o = obs[3]
    obs[3] = Observation(o.X_B_T, o.X_C_G, o.points_G, o.corners_px + rng.normal(0, 1.5, o.corners_px.shape), o.name)
    r = _solve(obs, "eye_in_hand")
    assert [(x.name, x.kind) for x in r.rejected] == [("s3", "image")]
    assert "image residual" in r.rejected[0].reason


def test_reported_sigma_covers_the_true_error():
    """Over 8 sets and 6 axes the true error lies within 2 sigma on about 95 % of the axes."""
    rng = np.random.default_rng(51)
    z = []
    for k in range(8):
        mounting = ("eye_in_hand", "eye_to_hand")[k % 2]
        scene = make_handeye_scene(mounting, BOARD, INTR, 15, rng, 35.0)
        r = _solve(_observations(scene, rng, px=0.1, robot=(1e-4, np.deg2rad(0.01))), mounting)
        w = rotvec_from_rotation(r.X_camera.rotation.T @ scene.X_camera.rotation)
        z.append(np.abs(w) / np.deg2rad(r.std_rotation_deg))
        z.append(np.abs(r.X_camera.translation - scene.X_camera.translation) * 1e3 / r.std_translation_mm)
    z = np.concatenate(z)
    assert 0.85 <= np.mean(z < 2) and np.mean(z < 0.5) < 0.6  # neither too small nor grossly too large
    assert 0.4 < np.mean(z**2) < 2.0


def test_held_out_check_keeps_the_starting_method_when_the_refinement_is_worse():
    """Weights that are badly wrong (estimation off; robot rotation taken as 0.5 deg and translation
    as 0.002 mm when the robot is off by 1 mm and 0.001 deg) make the refinement predict held-out
    samples worse than Park's: Park is kept, with a jackknife uncertainty."""
    rng = np.random.default_rng(61)
    scene = make_handeye_scene("eye_in_hand", BOARD, INTR, 15, rng, 35.0)
    obs = _observations(scene, rng, px=0.05, robot=(1e-3, np.deg2rad(0.001)))
    wrong_weights = NoiseSettings(robot_sigma_mm=0.002, robot_sigma_deg=0.5, estimate=False)
    sols = solve_all([o.X_B_T for o in obs], [o.X_C_G for o in obs], "eye_in_hand", methods=["park"])
    r = refine(obs, "eye_in_hand", sols[0].X_camera, sols[0].X_board, initial_method="park", intrinsics=INTR,
               noise=wrong_weights, reject_outliers=False)
    assert r.heldout is not None and r.heldout.kept == "park" and r.method == "park"
    assert r.heldout.refined > r.heldout.initial and "did not lower" in r.heldout.note
    assert r.covariance is None and "jackknife" in r.uncertainty_note
    assert np.all(r.std_translation_mm > 0)
    dt, dr = pose_error(r.X_camera, sols[0].X_camera)  # Park on the (polished) board poses
    assert dt < 1e-4 and dr < 1e-4
    # with the noise estimated the refinement wins the same check
    r2 = _solve(obs, "eye_in_hand", reject_outliers=False)
    assert r2.heldout.kept == "refined" and r2.method == "refined"


def test_too_many_disagreeing_samples_stop_the_solve():
    rng = np.random.default_rng(71)
    scene = make_handeye_scene("eye_to_hand", BOARD, INTR, 8, rng, 35.0)
    obs = _observations(scene, rng, px=0.05, robot=(5e-5, np.deg2rad(0.005)))
    for i in (1, 3, 6):
        o = obs[i]
        obs[i] = Observation(Transform.from_rotvec(rng.normal(0, 0.03, 3), rng.normal(0, 0.01, 3)) @ o.X_B_T,
                             o.X_C_G, o.points_G, o.corners_px, o.name)
    with pytest.raises(CalibrationError, match="disagree with the rest"):
        _solve(obs, "eye_to_hand")


def test_board_measurement_covariance_matches_the_scatter():
    rng = np.random.default_rng(81)
    scene = make_handeye_scene("eye_in_hand", BOARD, INTR, 1, rng)
    pts, xcg = BOARD.corners_G(), scene.X_C_G[0]
    m2 = []
    for _ in range(60):
        uv = INTR.project(xcg.apply(pts)) + rng.normal(0, 0.3, (len(pts), 2))
        m = measure_board(Observation(scene.X_B_T[0], estimate_board_pose(pts, uv, INTR).X_C_G, pts, uv), INTR)
        e = np.concatenate([rotvec_from_rotation(m.X_C_G.rotation.T @ xcg.rotation), xcg.translation - m.X_C_G.translation])
        m2.append(e @ np.linalg.solve(0.09 * m.Q, e))
        assert m.dof == 2 * len(pts) - 6
    assert 4.5 < np.mean(m2) < 7.5  # chi-square with 6 degrees of freedom
