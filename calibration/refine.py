"""Refinement of a hand-eye solution with the noise estimated from the data, outlier tests
on both residuals, an uncertainty from the estimated noise, and a held-out check.

Unknowns: ``X`` (camera: ``X_T_C`` or ``X_B_C``) and ``Y`` (board: ``X_B_G`` or ``X_T_G``),
see :mod:`calibration.handeye`. What decides here: how much to trust each sample, which
samples disagree with the rest, how well the answer is known, and whether the refinement
is better than the method it started from.

This module decides which samples are used and assembles the result; the parts live beside it:
:mod:`calibration.refine_types` (the values in and out, importable from here too),
:mod:`calibration.discrepancy` (board poses from corners, the discrepancy model),
:mod:`calibration.noise_fit` (the weighted fit and the noise levels) and
:mod:`calibration.heldout` (the held-out check).

The model (a linearised errors-in-variables maximum likelihood):

- each image gives the board pose ``Z_i = X_C_G_i`` by PnP with covariance
  ``s_i^2 Q_i`` (``Q_i = (J^T J)^-1`` of the corner reprojection, ``s_i`` the image's own
  corner noise from its reprojection residual with ``2K - 6`` degrees of freedom);
- each robot pose is off by a rotation ``rho`` (base frame, sigma ``sigma_r`` per axis) and a
  translation ``tau`` (sigma ``sigma_t`` per axis): ``X_B_T_meas = (exp(rho) R, t + tau)``;
- the board-pose discrepancy ``e_i = (log(R_Z^T R_P), t_P - t_Z)`` with ``P_i = X^-1 M_i Y``
  has covariance ``S_i = lam s_i^2 Q_i + sigma_r^2 G_r G_r^T + sigma_t^2 G_t G_t^T`` (``G``: its
  Jacobian in the robot-pose errors; ``lam`` >= 1 scales the PnP covariance for errors the
  corners share, such as blur);
- ``(X, Y)`` minimise ``sum_i e_i^T S_i^-1 e_i`` (``scipy.optimize.least_squares``).

The robot-pose errors are marginalised, so the fit has 12 unknowns whatever the number of
samples. Noise levels ``(lam, sigma_r^2, sigma_t^2)`` are variance components estimated by
Forstner's iteration (config values are the starting point and the bounds). Without images
(``pose`` mode) the board poses get an isotropic covariance from ``camera_sigma`` scaled by
an estimated ``lam``.

Outliers, one at a time, worst first:

- pose consistency: ``T_i = e_i^T (S_i - J_i C J_i^T)^-1 e_i``, the leave-one-out test of a
  sample against the others (6 degrees of freedom), is above ``6 F(6, r; 1 - alpha)``
  (``r`` the redundancy). A wrong robot pose shows here even when it only shifts the image;
- image: an image whose corner noise ``s_i`` is above ``image_outlier_factor`` times the
  median, 3.5 robust standard deviations (median absolute deviation of ``log s``) above it and
  ``image_outlier_min_px`` (a broken detection; a merely noisier image is only weighted less).

Perturbations are on the right for rotations, ``R = R0 exp(w)``, and additive for
translations, so the rotation uncertainty of ``X_T_C`` is about the camera's own axes and the
translation one in the parent frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calibration.discrepancy import BoardMeasurement, Problem, as_pose, measure_board, pose_residuals
from calibration.errors import TooFewSamplesError
from calibration.handeye import MIN_SAMPLES, check_mounting, robot_measurements
from calibration.heldout import heldout_choice
from calibration.noise_fit import FitState, noise_uncertain_cov, outlier_threshold, trimmed_start, vce
from calibration.refine_types import (
    HeldOutCheck,
    NoiseEstimate,
    NoiseSettings,
    Observation,
    RefinedSolution,
    RejectedSample,
)
from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import CalibrationError, InputError
from harvest_core.transforms import Transform

__all__ = ["BoardMeasurement", "HeldOutCheck", "NoiseEstimate", "NoiseSettings", "Observation", "RefinedSolution",
           "RejectedSample", "measure_board", "refine"]


def refine(
    observations: Sequence[Observation],
    mounting: str,
    X0: Transform,
    Y0: Transform,
    *,
    initial_method: str = "",
    intrinsics: CameraIntrinsics | None = None,
    noise: NoiseSettings | None = None,
    reject_outliers: bool = True,
    outlier_alpha: float = 0.001,
    image_outlier_factor: float = 3.0,
    image_outlier_min_px: float = 0.5,
    max_rejected_fraction: float = 0.34,
    heldout: bool = True,
    heldout_margin_se: float = 1.0,
) -> RefinedSolution:
    """Refine ``(X, Y)`` with the noise estimated from the data; reject outlier samples one at
    a time (worst first); report the uncertainty and how it was obtained; check on held-out
    samples that the refinement beats ``initial_method`` (else keep that method's result).

    Raises :class:`CalibrationError` if more than ``max_rejected_fraction`` of the samples disagree.
    """
    check_mounting(mounting)
    noise = noise or NoiseSettings()
    obs = list(observations)
    n_all = len(obs)
    if n_all < MIN_SAMPLES:
        raise TooFewSamplesError(f"refinement needs at least {MIN_SAMPLES} samples, got {n_all}")
    if not 0 < outlier_alpha < 0.5:
        raise InputError(f"outlier_alpha must be in (0, 0.5), got {outlier_alpha}")
    image = intrinsics is not None and all(o.points_G is not None and o.corners_px is not None for o in obs)
    mode = "image" if image else "pose"
    lo_px, hi_px = noise.corner_sigma_bounds_px
    rejected: list[RejectedSample] = []
    if image:
        meas = [measure_board(o, intrinsics) for o in obs]
        s_img = np.array([m.sigma_px for m in meas])
        s_used = np.clip(s_img, lo_px, hi_px)
        A = np.stack([s**2 * m.Q for s, m in zip(s_used, meas)])
        R_Z = np.stack([m.X_C_G.rotation for m in meas])
        t_Z = np.stack([m.X_C_G.translation for m in meas])
    else:
        meas, s_img = None, None
        cam_m, cam_rad = noise.camera_sigma
        A = np.tile(np.diag([cam_rad**2] * 3 + [cam_m**2] * 3), (n_all, 1, 1))
        R_Z = np.stack([o.X_C_G.rotation for o in obs])
        t_Z = np.stack([o.X_C_G.translation for o in obs])
    robot = noise.robot_sigma_mm is not None
    full = Problem(mounting, np.stack([o.X_B_T.rotation for o in obs]), np.stack([o.X_B_T.translation for o in obs]),
                    R_Z, t_Z, A, robot)
    used = list(range(n_all))
    # image residuals: an image whose corners fit far worse than the others' (a median-based scale)
    if image and reject_outliers and n_all > MIN_SAMPLES:
        logs = np.log(np.maximum(s_img, 1e-12))
        med = float(np.median(logs))
        mad = 1.4826 * float(np.median(np.abs(logs - med)))
        limit = max(float(np.exp(med + max(np.log(image_outlier_factor), 3.5 * mad))), image_outlier_min_px)
        for i in np.argsort(-s_img):
            if s_img[i] <= limit or len(used) - 1 < MIN_SAMPLES:
                break
            used.remove(int(i))
            rejected.append(RejectedSample(int(i), obs[i].name or f"#{i}",
                                           f"image residual: corner noise {s_img[i]:.3f} px > {limit:.3f} px "
                                           f"(at least {image_outlier_factor:g}x the median {np.exp(med):.3f} px, 3.5 "
                                           f"robust standard deviations above it and {image_outlier_min_px:g} px)",
                                           "image", float(s_img[i]), limit))
    # variance components: board-pose scale, robot rotation [rad^2], robot translation [m^2]
    if mode == "image":
        theta = [1.0]
        bounds = [noise.board_pose_scale_bounds]
        names = ["board_pose_scale"]
    else:
        theta = [1.0]
        bounds = [(1e-4, 1e4)]
        names = ["board_pose_scale"]
    if robot:
        theta += [np.deg2rad(noise.robot_sigma_deg) ** 2, (noise.robot_sigma_mm * 1e-3) ** 2]
        bounds += [tuple(np.deg2rad(b) ** 2 for b in noise.robot_sigma_bounds_deg),
                   tuple((b * 1e-3) ** 2 for b in noise.robot_sigma_bounds_mm)]
        names += ["robot_rotation", "robot_translation"]
    theta = np.clip(np.asarray(theta, float), *np.asarray(bounds, float).T)
    estimate = np.full(len(theta), bool(noise.estimate))

    X, Y = X0, Y0

    n_est = int(estimate.sum())

    def run(idx, X, Y, theta, screening=False, fixed=False):
        prob = full.subset(idx)
        comps = prob.components(X, Y)
        if fixed:
            return prob, vce(prob, X, Y, theta, bounds, np.zeros_like(estimate), comps)
        st = vce(prob, X, Y, theta, bounds, estimate, comps)
        if screening:
            st = trimmed_start(prob, st, bounds, estimate, max_rejected_fraction)
        return prob, st

    def reject_worst(st, prob) -> bool:
        """Reject the worst sample if it fails the test; False when none does."""
        thr = outlier_threshold(outlier_alpha, 6 * prob.n - 12 - n_est)
        worst = int(np.argmax(st.T))
        if st.T[worst] <= thr or len(used) - 1 < MIN_SAMPLES:
            return False
        if len(rejected) + 1 > max_rejected_fraction * n_all:
            raise CalibrationError(
                f"{len(rejected) + 1} of {n_all} samples disagree with the rest (pose consistency statistic above "
                f"{thr:.1f}, or image residuals): check that each TCP pose belongs to its image, that the board "
                "did not move during collection and that the mounting and board config are right"
            )
        i = used.pop(worst)
        rejected.append(_pose_rejection(i, obs[i].name, st, worst, thr))
        return True

    if reject_outliers:
        prob, st = run(used, X, Y, theta, screening=True)
        while True:
            # worst first, tested with the robust noise levels; after each rejection they are estimated again
            prob, test = run(used, st.X, st.Y, st.theta, fixed=True)
            if reject_worst(test, prob):
                prob, st = run(used, test.X, test.Y, st.theta, screening=True)
                continue
            # none left at the robust levels: the noise from the samples kept, and the test once more
            prob, st = run(used, test.X, test.Y, st.theta)
            if not reject_worst(st, prob):
                break
            prob, st = run(used, st.X, st.Y, st.theta, screening=True)
        X, Y, theta = st.X, st.Y, st.theta
        # a rejected sample that agrees with the final model comes back (once)
        back_thr = outlier_threshold(outlier_alpha, 6 * prob.n - 12 - n_est)
        back = [r for r in rejected if r.kind == "pose" and _predicted_statistic(full, r.index, st) <= back_thr]
        if back:
            rejected = [r for r in rejected if r not in back]
            used = sorted(used + [r.index for r in back])
            prob, st = run(used, X, Y, theta)
            X, Y, theta = st.X, st.Y, st.theta
    else:
        prob, st = run(used, X, Y, theta)
        X, Y, theta = st.X, st.Y, st.theta
    pose_thr = outlier_threshold(outlier_alpha, 6 * prob.n - 12 - n_est)
    X, Y = as_pose(X).transform(), as_pose(Y).transform()
    used_t = tuple(used)
    # uncertainty: the fit's covariance with the estimated noise, averaged over the noise levels the data
    # allow, times the variance factor (1 unless a noise level is held at a bound)
    vf = st.variance_factor
    C_noise, sd_log = noise_uncertain_cov(prob, st, estimate, bounds)
    cov = C_noise * vf
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    widen = std / np.sqrt(np.maximum(np.diag(st.C) * vf, 1e-300))
    noise_est = _noise_estimate(st, names, bounds, estimate, s_img[list(used)] if image else None, vf, mode, noise)
    note = ("1-sigma from the fit's covariance with the noise estimated from the data "
            f"({_describe_noise(noise_est)}) times the variance factor {vf:.2f}"
            + f", averaged over the noise levels the data allow (their REML covariance; widens the sigmas by "
            f"{widen[:6].min():.2f}-{widen[:6].max():.2f}); rotation about the child frame's axes, translation in the "
            "parent frame")
    # residuals of the used samples
    Mi = robot_measurements([obs[i].X_B_T for i in used], mounting)
    Z_used = [Transform(full.R_Z[i], full.t_Z[i]) for i in used]
    t_mm, r_deg = pose_residuals(X, Y, Mi, Z_used)
    px = pred_px = None
    if image:
        px = np.array([meas[i].rms_px for i in used])
        pred_px = np.array([_predicted_rms(intrinsics, X, Y, m, obs[i]) for m, i in zip(Mi, used)])
    corrections = None
    if robot:
        G = prob.robot_jacobian(X, Y)
        Sd = np.diag([theta[names.index("robot_rotation")]] * 3 + [theta[names.index("robot_translation")]] * 3)
        d = np.einsum("ij,nkj,nkl,nl->ni", Sd, G, np.linalg.inv(st.S), st.e)
        corrections = np.column_stack([np.linalg.norm(d[:, 3:], axis=1) * 1e3, np.rad2deg(np.linalg.norm(d[:, :3], axis=1))])
    warnings: list[str] = []
    for k, nm in enumerate(names):
        if estimate[k] and st.red[k] < 0.5:
            warnings.append(f"the data hardly determine the {nm.replace('_', ' ')} noise (redundancy {st.red[k]:.2f}): "
                            "kept near its configured value")
    result = RefinedSolution(
        mounting=mounting, mode=mode, X_camera=X, X_board=Y, initial_method=initial_method, used=used_t,
        rejected=tuple(rejected), residual_mm=t_mm, residual_deg=r_deg, reprojection_rms_px=px,
        std_translation_mm=std[3:6] * 1e3, std_rotation_deg=np.rad2deg(std[0:3]),
        board_std_translation_mm=std[9:12] * 1e3, board_std_rotation_deg=np.rad2deg(std[6:9]),
        cost=float(0.5 * np.einsum("ni,nij,nj->", st.e, np.linalg.inv(st.S), st.e)),
        robot_corrections_mm_deg=corrections, noise=noise_est, pose_statistic=st.T, pose_threshold=pose_thr,
        predicted_rms_px=pred_px, covariance=cov, uncertainty_note=note, warnings=tuple(warnings),
    )
    if heldout and initial_method and len(used) > MIN_SAMPLES:
        result = heldout_choice(result, full, obs, used, st, initial_method, intrinsics if image else None,
                                 heldout_margin_se)
    return result



def _pose_rejection(i: int, name: str, st: FitState, k: int, thr: float) -> RejectedSample:
    e = st.e[k]
    return RejectedSample(
        i, name or f"#{i}",
        f"robot-pose consistency: statistic {st.T[k]:.1f} > {thr:.1f} (6 degrees of freedom, chi-square/F test on the "
        f"estimated noise); board pose off by {np.linalg.norm(e[3:]) * 1e3:.2f} mm, {np.rad2deg(np.linalg.norm(e[:3])):.3f} deg",
        "pose", float(st.T[k]), thr)


def _predicted_statistic(full: Problem, i: int, st: FitState) -> float:
    """Statistic of a sample outside the fit: ``e^T (S + J C J^T)^-1 e``."""
    one = full.subset([i])
    comps = one.components(st.X, st.Y)
    S = sum(th * c for th, c in zip(st.theta, comps))[0]
    e, J = one.e_and_jacobian(st.X, st.Y)
    e, J = e[0], J[0]
    return float(e @ np.linalg.solve(S + J @ st.C @ J.T, e))


def _predicted_rms(intr, X, Y, M, o: Observation) -> float:
    pred = X.inverse() @ M @ Y
    p = pred.apply(o.points_G)
    if np.any(p[:, 2] <= 0):
        return float("inf")
    err = intr.project(p) - o.corners_px
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def _noise_estimate(st: FitState, names, bounds, estimate, s_img, vf, mode, noise: NoiseSettings) -> NoiseEstimate:
    how: dict[str, str] = {}
    red = {nm: float(r) for nm, r in zip(names, st.red)}
    for k, nm in enumerate(names):
        lo, hi = bounds[k]
        if not estimate[k]:
            how[nm] = "configured (estimation off)"
        elif st.red[k] < 0.5:
            how[nm] = f"configured start (the data hardly determine it: redundancy {st.red[k]:.2f})"
        elif np.isclose(st.theta[k], lo, rtol=1e-3) or np.isclose(st.theta[k], hi, rtol=1e-3):
            how[nm] = f"estimated, at its {'lower' if np.isclose(st.theta[k], lo, rtol=1e-3) else 'upper'} bound"
        else:
            how[nm] = f"estimated from the data (variance component, redundancy {st.red[k]:.1f})"
    corner = None
    if mode == "image":
        corner = float(np.median(s_img))
        how["corner"] = (f"each image's own reprojection residual ({len(s_img)} images, median {corner:.3f} px), "
                         f"bounded to {noise.corner_sigma_bounds_px[0]:g}-{noise.corner_sigma_bounds_px[1]:g} px")
    rs_deg = rs_mm = None
    if "robot_rotation" in names:
        rs_deg = float(np.rad2deg(np.sqrt(st.theta[names.index("robot_rotation")])))
        rs_mm = float(np.sqrt(st.theta[names.index("robot_translation")]) * 1e3)
    return NoiseEstimate(corner, s_img, rs_mm, rs_deg, float(st.theta[0]), red, how, vf)


def _describe_noise(n: NoiseEstimate) -> str:
    parts = []
    if n.corner_sigma_px is not None:
        parts.append(f"corners {n.corner_sigma_px:.3f} px median per image")
    parts.append(f"board-pose scale {n.board_pose_scale:.2f}")

    if n.robot_sigma_mm is not None:
        parts.append(f"robot {n.robot_sigma_mm:.3f} mm and {n.robot_sigma_deg:.4f} deg per axis")
    return ", ".join(parts)
