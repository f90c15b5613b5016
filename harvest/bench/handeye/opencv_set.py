"""Set 1 of ``bench handeye``: OpenCV's own test distribution (calib3d
``test_calibration_hand_eye.cpp``), every OpenCV method and ours on the same trials, noiseless
and noisy. The distribution is described in :mod:`harvest.bench.handeye`."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

OPENCV = ("tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li")


def _opencv_pose(rng, th_min, th_max, t_min, t_max):
    from harvest_core.transforms import Transform

    axis = rng.uniform(-1.0, 1.0, 3)
    theta = rng.uniform(th_min, th_max) * np.sign(rng.uniform(-1.0, 1.0))
    t = rng.uniform(t_min, t_max, 3) * np.sign(rng.uniform(-1.0, 1.0, 3))
    return Transform.from_rotvec(theta * axis, t)


def _noisy(X, rng, sigma_rad, sigma_m):
    from harvest_core.transforms import Transform

    return Transform.from_rotvec(X.as_rotvec() + rng.normal(0, sigma_rad, 3), X.translation + rng.normal(0, sigma_m, 3))


def opencv_trial(rng, n_poses: int = 10, noise: bool = True, gripper_noise: bool = True):
    """One trial of OpenCV's distribution: (X_T_C true, X_B_T list, X_C_G list)."""
    d = np.pi / 180
    X_T_C = _opencv_pose(rng, 10 * d, 50 * d, 0.05, 0.5)
    X_B_G = _opencv_pose(rng, 5 * d, 85 * d, 0.5, 3.5)
    X_B_T, X_C_G = [], []
    for _ in range(n_poses):
        xbt = _opencv_pose(rng, 5 * d, 45 * d, 0.5, 1.5)
        xcg = (xbt @ X_T_C).inverse() @ X_B_G
        if noise:
            xcg = _noisy(xcg, rng, 0.002, 0.005)
            noisy_bt = _noisy(xbt, rng, 0.001, 0.001)  # drawn either way: same random stream
            if gripper_noise:
                xbt = noisy_bt
        X_B_T.append(xbt)
        X_C_G.append(xcg)
    return X_T_C, X_B_T, X_C_G


def camera_errors(X, truth) -> tuple[float, float]:
    """(rotation error [deg], translation error [mm])."""
    from calibration.handeye import pose_error

    dt, dr = pose_error(X, truth)
    return float(np.rad2deg(dr)), float(dt * 1e3)


def run_set1(n_trials: int, rng, progress: bool = True, gripper_noise: bool = True) -> dict:
    from calibration.handeye import solve_all
    from calibration.refine_types import Observation
    from calibration.solve import SolveConfig, solve_observations

    # robot-pose prior: OpenCV's gripper noise (or almost none when it never reaches the solver)
    config = SolveConfig(robot_sigma_mm=1.0 if gripper_noise else 0.01,
                         robot_sigma_deg=float(np.rad2deg(0.001 if gripper_noise else 1e-5)))
    err = {m: [] for m in (*OPENCV, "ours")}
    noiseless = {m: {"rot_rad": 0.0, "trans_m": 0.0} for m in (*OPENCV, "ours")}
    rejected = 0
    for _ in tqdm(range(n_trials), desc="set 1 (OpenCV distribution)", unit="trial", disable=not progress):
        for noise in (False, True):
            truth, X_B_T, X_C_G = opencv_trial(rng, noise=noise, gripper_noise=gripper_noise)
            sols = {s.method: s for s in solve_all(X_B_T, X_C_G, "eye_in_hand")}
            obs = [Observation(a, b) for a, b in zip(X_B_T, X_C_G)]
            out = solve_observations(obs, "eye_in_hand", config=config, camera_sigma=(0.005, 0.002))
            results = {m: sols[m].X_camera for m in OPENCV if m in sols}
            results["ours"] = out.X_camera
            for m, X in results.items():
                e = camera_errors(X, truth)
                if noise:
                    err[m].append(e)
                else:
                    nl = noiseless[m]
                    nl["rot_rad"] = max(nl["rot_rad"], np.deg2rad(e[0]))
                    nl["trans_m"] = max(nl["trans_m"], e[1] / 1e3)
            if noise:
                rejected += len(out.refined.rejected)
    return {"errors": err, "noiseless_max": noiseless, "rejected_samples": rejected}
