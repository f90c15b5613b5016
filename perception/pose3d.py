"""The 3D stage: 2D keypoints U, N, D, P + aligned depth -> peduncle-node pose in C.

Two methods, selected by name:

``paper`` (the reference, Ci et al. section 2.2.3, nothing added)
    Each keypoint becomes a disc of radius ``r = w * d`` px (``d`` the box diagonal,
    ``w = 0.03``); the disc pixels with depth are deprojected; open3d's radius outlier
    removal (``remove_radius_outlier(nb_points=n_min, radius=r_f)``, which keeps points
    with at least ``n_min = 10`` other points within ``r_f = 5 mm``) drops the rest; the
    centroid of what remains is the 3D keypoint. ``w = 0`` uses the single pixel at the
    keypoint and no outlier removal. ``alpha_up = angle(NP, NU)``,
    ``alpha_down = angle(NP, ND)`` (Eq. 9).

``improved`` (what the paper's section 4.2 suggests)
    1. Depth gates instead of fixed discs: the node's depth is the median depth along the
       stem band U..N..D; band pixels further than ``segment_gate_m`` from it (background
       rows, near occluders) are ignored, and each keypoint's own depth (the median at its
       pixel, gated by ``gate_m``) is reported as a quality figure.
    2. Robust line fits instead of centroids: pixels in a band about each tube's expected
       width along the upper stem (N..U), the lower stem (N..D) and the peduncle (N..P,
       minus the part that overlaps the stem in the image) are deprojected and fitted with
       a RANSAC 3D line scored by how much of the segment it covers (an occluder covers
       only part of it), then refitted by least squares; the angles come from the fitted
       directions. The stem halves must be nearly collinear and meet at N; a half that does
       not (or has no depth) is replaced by the other half continued through N (the half
       kept is the one N's own depth agrees with, else the one covering more). The
       peduncle line may be constrained through the stem's N when that fits as well.
    3. Surface correction: the camera sees a tube's front surface, up to one radius in
       front of its centreline (where the ground truth is), so each band point moves back
       along its ray by ``sqrt(R^2 - x^2)`` (``x`` its lateral offset from the axis), then
       onto the plane through the camera centre and the 2D segment (where a line seen as
       that segment must lie), so the fit only has to find the depth profile.
    4. Depth continuity along the peduncle: it leaves the stem at N, so only the part of its
       band that is depth-connected to N (no median step > 8 mm walking out from N) is
       fitted when a step cuts it; beyond the step lies an occluder or another surface.
    3D keypoints are the points of the fitted lines closest to each keypoint's ray (N on
    the stem). ``NodePose.lines`` says how each segment was obtained.
    Free-space figures (used by the harvest cycle to refuse a view): a pixel on a tube sees
    the tube or something in front of it, never a surface far behind it, so
    ``LineQuality.see_through`` (share of a segment's pixels seen > 15 mm behind the fitted
    tube) and ``KeypointQuality.behind_m`` show a fit that lies on an occluder.

Bad input raises :class:`Pose3DInputError` (an ``InputError``) and missing depth raises
:class:`KeypointDepthError` (a ``NoDepthError``), both naming the keypoint; a pose is never
invented.

The values (parameters, the pose and its quality figures, the errors) live in
:mod:`perception.node_pose` and the improved method in :mod:`perception.pose3d_improved`; all
are importable from here. The paper's method is here.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from harvest_core.errors import InputError
from harvest_core.frame import RGBDFrame
from perception import KEYPOINT_NAMES
from perception import estimators as est
from perception.node_pose import (
    D,
    DegeneratePoseError,
    KeypointDepthError,
    KeypointQuality,
    LineQuality,
    N,
    NodePose,
    P,
    Pose3DInputError,
    Pose3DParams,
    U,
    node_angles,
    node_frame,
)
from perception.pose3d_improved import improved_node_pose

__all__ = ["METHODS", "DegeneratePoseError", "KeypointDepthError", "KeypointQuality", "LineQuality", "Method",
           "NodePose", "Pose3DInputError", "Pose3DParams", "angles_from_points", "estimate_node_pose"]

Method = Literal["paper", "improved"]
METHODS: tuple[str, ...] = ("paper", "improved")


# API --------------------------------------------------------------------------------
def estimate_node_pose(
    frame: RGBDFrame,
    keypoints_px,
    bbox_xywh=None,
    *,
    bbox_diagonal_px: float | None = None,
    method: Method = "paper",
    params: Pose3DParams | None = None,
) -> NodePose:
    """Lift keypoints U, N, D, P (4, 2) [px] to a node pose in C.

    Give the box as ``bbox_xywh`` ([x, y, w, h] px) or its diagonal ``bbox_diagonal_px``;
    it sets the disc radius ``w * d``. ``method`` is ``"paper"`` or ``"improved"``.
    Raises :class:`Pose3DInputError`, :class:`KeypointDepthError` or
    :class:`DegeneratePoseError`; never returns an invented pose.
    """
    params = params or Pose3DParams()
    if method not in METHODS:
        raise Pose3DInputError(f"unknown 3D method {method!r}; use one of {', '.join(METHODS)}")
    kp = _check_inputs(frame, keypoints_px)
    diag = _box_diagonal(bbox_xywh, bbox_diagonal_px)
    if method == "paper":
        return _paper(frame, kp, diag, params)
    return improved_node_pose(frame, kp, diag, params)


def _check_inputs(frame, keypoints_px) -> np.ndarray:
    if not isinstance(frame, RGBDFrame):
        raise Pose3DInputError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
    intr = frame.intrinsics
    for name in ("fx", "fy", "ppx", "ppy"):
        value = getattr(intr, name)
        if not np.isfinite(value):
            raise Pose3DInputError(f"camera intrinsics: {name} is {value}; recalibrate or fix the camera file")
    if not np.all(np.isfinite(intr.coeffs)):
        raise Pose3DInputError(f"camera intrinsics: distortion coefficients contain NaN: {intr.coeffs}")
    if intr.model == "modified_brown_conrady":
        raise Pose3DInputError("intrinsics use the forward-only modified_brown_conrady model: cannot deproject")
    kp = np.asarray(keypoints_px)
    if kp.dtype.kind not in "iuf":
        raise Pose3DInputError(f"keypoints must be a numeric (4, 2) array of pixels, got dtype {kp.dtype}")
    if kp.shape != (4, 2):
        raise Pose3DInputError(f"keypoints must have shape (4, 2) for U, N, D, P as (u, v) px, got {kp.shape}")
    kp = kp.astype(float)
    for i, name in enumerate(KEYPOINT_NAMES):
        if not np.all(np.isfinite(kp[i])):
            raise Pose3DInputError(f"keypoint {name} is not finite: {kp[i].tolist()}", keypoint=name)
        if not intr.contains(kp[i])[0]:
            raise Pose3DInputError(
                f"keypoint {name} at ({kp[i, 0]:.1f}, {kp[i, 1]:.1f}) px lies outside the "
                f"{intr.width}x{intr.height} image; check the detector output or the image size",
                keypoint=name,
            )
    return kp


def _box_diagonal(bbox_xywh, bbox_diagonal_px) -> float:
    if (bbox_xywh is None) == (bbox_diagonal_px is None):
        raise Pose3DInputError("give exactly one of bbox_xywh ([x, y, w, h] px) or bbox_diagonal_px")
    if bbox_xywh is not None:
        box = np.asarray(bbox_xywh)
        if box.dtype.kind not in "iuf" or box.shape != (4,):
            raise Pose3DInputError(f"bbox_xywh must be 4 numbers [x, y, w, h] px, got {box.dtype} {box.shape}")
        if not np.all(np.isfinite(box)) or np.any(box[2:] < 0):
            raise Pose3DInputError(f"bbox_xywh must be finite with w, h >= 0, got {box.tolist()}")
        diag = float(np.hypot(box[2], box[3]))
    else:
        diag = float(bbox_diagonal_px)  # type: ignore[arg-type]
    if not np.isfinite(diag) or diag <= 0:
        raise Pose3DInputError(f"box diagonal must be a positive number of pixels, got {diag}")
    return diag



# the paper -----------------------------------------------------------------------------
def _paper(frame: RGBDFrame, kp: np.ndarray, diag: float, params: Pose3DParams) -> NodePose:
    intr = frame.intrinsics
    radius = params.w * diag
    points = np.zeros((4, 3))
    quality = []
    for i, name in enumerate(KEYPOINT_NAMES):
        pix = est.disc_pixels(kp[i], radius, intr.width, intr.height)
        z = est.depths_at(frame.depth_m, pix)
        ok = np.isfinite(z)
        if not ok.any():
            raise KeypointDepthError(
                f"no valid depth at keypoint {name} ({kp[i, 0]:.1f}, {kp[i, 1]:.1f}) px: none of the "
                f"{len(pix)} pixels within {radius:.1f} px has depth; try a larger w, check the depth "
                "alignment, or take another view",
                keypoint=name,
            )
        pts = intr.deproject(pix[ok].astype(float), z[ok])
        if radius > 0:
            kept = est.radius_outlier_filter(pts, params.n_min, params.r_f_m)
            if len(kept) == 0:
                raise KeypointDepthError(
                    f"keypoint {name}: all {len(pts)} points of its disc are outliers (fewer than "
                    f"{params.n_min} neighbours within {params.r_f_m * 1e3:.1f} mm); the depth there is "
                    "too sparse or noisy; use a larger w or another view",
                    keypoint=name,
                )
            pts = pts[kept]
        c = pts.mean(axis=0)
        points[i] = c
        spread = float(np.sqrt(np.mean(np.sum((pts - c) ** 2, axis=1))))
        quality.append(KeypointQuality(name, len(pix), int(ok.sum()), len(pts), spread))
    up, down = node_angles(points[N], points[U] - points[N], points[D] - points[N], points[P] - points[N])
    frame_N = node_frame(points[N], points[U] - points[D], points[P] - points[N])
    return NodePose("paper", points, up, down, frame_N, tuple(quality), (), params)



def angles_from_points(points_C) -> tuple[float, float]:
    """alpha_up, alpha_down [rad] from 3D U, N, D, P (4, 3), as the paper's Eq. 9."""
    p = np.asarray(points_C, dtype=float)
    if p.shape != (4, 3):
        raise InputError(f"points must be (4, 3) for U, N, D, P, got {p.shape}")
    return node_angles(p[N], p[U] - p[N], p[D] - p[N], p[P] - p[N])


