"""The held-out check: each used sample predicted from its robot pose by the refinement and by
the method it started from, each solved without that sample; the better predictor is kept,
and the jackknife over those leave-one-out solutions gives its spread."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calibration.discrepancy import Pose, Problem, pose_residuals
from calibration.handeye import (
    DEFAULT_OUTLINE_G,
    MIN_SAMPLES,
    board_from_camera,
    method_failed,
    robot_measurements,
    solve_method,
)
from calibration.noise_fit import FitState
from calibration.refine_types import HeldOutCheck, Observation, RefinedSolution
from harvest_core.camera import CameraIntrinsics
from harvest_core.transforms import Transform, rotvecs_from_rotations


def _tangent(X: Transform, Xi: Transform) -> np.ndarray:
    return np.concatenate([rotvecs_from_rotations((X.rotation.T @ Xi.rotation)[None])[0], Xi.translation - X.translation])


def _heldout_error(X, Y, M: Transform, o: Observation, Z: Transform, intr: CameraIntrinsics | None) -> float:
    """Squared error of a held-out sample predicted from its robot pose: mean squared corner
    reprojection [px^2] with images, else mean squared displacement of the board outline [mm^2]."""
    pred = Transform(X.rotation, X.translation).inverse() @ M @ Transform(Y.rotation, Y.translation)
    if intr is not None and o.points_G is not None:
        p = pred.apply(o.points_G)
        if np.any(p[:, 2] <= 0):
            return float("inf")
        return float(np.mean(np.sum((intr.project(p) - o.corners_px) ** 2, axis=1)))
    return float(np.mean(np.sum((pred.apply(DEFAULT_OUTLINE_G) - Z.apply(DEFAULT_OUTLINE_G)) ** 2, axis=1))) * 1e6


def heldout_choice(result: RefinedSolution, full: Problem, obs, used, st: FitState, initial_method: str,
                    intr: CameraIntrinsics | None, margin_se: float = 1.0) -> RefinedSolution:
    """Each used sample predicted from its robot pose by a solution from the others (the
    refinement with the noise levels kept, and ``initial_method`` rerun without the rejected samples);
    keep the one that predicts better. The criterion does not depend on the noise model: the
    RMS reprojection of the held-out corners [px] (without images, of the board outline [mm]).
    The starting method is kept when its criterion is lower by more than ``margin_se``
    standard errors of the paired difference (0: whenever it is lower); within that the two
    cannot be told apart and the refinement, the maximum-likelihood estimate, stays."""
    prob = full.subset(used)
    comps = prob.components(st.X, st.Y)
    S = sum(th * c for th, c in zip(st.theta, comps))
    W = np.linalg.inv(S)
    e, J = prob.e_and_jacobian(st.X, st.Y)
    N = np.einsum("nji,njk,nkl->il", J, W, J)
    M = robot_measurements([obs[i].X_B_T for i in used], full.mounting)
    Z = [Transform(full.R_Z[i], full.t_Z[i]) for i in used]
    unit = "px" if intr is not None and obs[used[0]].points_G is not None else "mm (board outline)"
    c_ref, c_ini, loo_ref, loo_ini = [], [], [], []
    for k in range(len(used)):
        rest = [j for j in range(len(used)) if j != k]
        try:
            Xi, _ = solve_method(initial_method, [M[j] for j in rest], [Z[j] for j in rest])
        except Exception as exc:  # an OpenCV method may fail on a subset (cv2.error, NaN)
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            continue
        if method_failed(Xi):
            continue
        Yi = board_from_camera(Xi, [M[j] for j in rest], [Z[j] for j in rest])
        # the refinement without sample k: one Gauss-Newton step from the full solution (the
        # problem is nearly linear; exact for a linear one)
        step = np.linalg.solve(N - J[k].T @ W[k] @ J[k], J[k].T @ W[k] @ e[k])
        RX, tX, RY, tY = Problem.unpack(st.X, st.Y, step)
        Xr, Yr = Pose(RX[0], tX[0]), Pose(RY[0], tY[0])
        o = obs[used[k]]
        er, ei = _heldout_error(Xr, Yr, M[k], o, Z[k], intr), _heldout_error(Xi, Yi, M[k], o, Z[k], intr)
        if not (np.isfinite(er) and np.isfinite(ei)):
            continue
        c_ref.append(er)
        c_ini.append(ei)
        loo_ref.append(_tangent(st.X, Xr))
        loo_ini.append((Xi, Yi))
    if len(c_ref) < MIN_SAMPLES:
        return result
    cr, ci = float(np.sqrt(np.mean(c_ref))), float(np.sqrt(np.mean(c_ini)))
    nl = len(c_ref)
    # the criterion's own noise: standard error of the paired difference, in the criterion's units
    d = np.asarray(c_ref) - np.asarray(c_ini)
    se = float(np.std(d, ddof=1) / np.sqrt(nl)) / max(cr + ci, 1e-300)
    jack = _jackknife_std(np.asarray(loo_ref))
    what = f"leave-one-out prediction of each sample from its robot pose, RMS {unit}"
    if cr <= ci + margin_se * se:
        within = "" if cr <= ci else (f" (higher by {cr - ci:.3g}, within {margin_se:g} standard error {se:.3g} of the "
                                      "difference: the criterion cannot tell them apart)")
        check = HeldOutCheck(cr, ci, initial_method, nl, "refined",
                             f"{what}: {cr:.4g} (refined) vs {ci:.4g} ({initial_method}, rerun without the rejected "
                             f"samples) over {nl} samples{within}: kept the refinement")
        return replace(result, heldout=check, jackknife_std_translation_mm=jack[3:] * 1e3,
                        jackknife_std_rotation_deg=np.rad2deg(jack[:3]))
    # keep the initial method on the used samples; its uncertainty by the jackknife
    Xm, _ = solve_method(initial_method, M, Z)
    Ym = board_from_camera(Xm, M, Z)
    jm = _jackknife_std(np.asarray([_tangent(Xm, a) for a, _b in loo_ini]))
    jb = _jackknife_std(np.asarray([_tangent(Ym, b) for _a, b in loo_ini]))
    t_mm, r_deg = pose_residuals(Xm, Ym, M, Z)
    check = HeldOutCheck(cr, ci, initial_method, nl, initial_method,
                         f"the refinement did not lower the {what} ({cr:.4g} refined vs {ci:.4g} {initial_method} over "
                         f"{nl} samples, more than {margin_se:g} standard error {se:.3g} apart): kept {initial_method} "
                         "(rerun without the rejected samples)")
    return replace(
        result, X_camera=Xm, X_board=Ym, method=initial_method, residual_mm=t_mm, residual_deg=r_deg,
        std_translation_mm=jm[3:] * 1e3, std_rotation_deg=np.rad2deg(jm[:3]),
        board_std_translation_mm=jb[3:] * 1e3, board_std_rotation_deg=np.rad2deg(jb[:3]), covariance=None,
        uncertainty_note=(f"1-sigma by the jackknife over {nl} leave-one-out {initial_method} solutions (the "
                          "refinement was not kept); rotation about the child frame's axes, translation in the parent frame"),
        heldout=check, jackknife_std_translation_mm=jm[3:] * 1e3, jackknife_std_rotation_deg=np.rad2deg(jm[:3]),
        robot_corrections_mm_deg=None, predicted_rms_px=None,
    )


def _jackknife_std(v: np.ndarray) -> np.ndarray:
    n = len(v)
    d = v - v.mean(axis=0)
    return np.sqrt((n - 1) / n * np.sum(d**2, axis=0))
