"""The 3D stage's handling of bad input: missing depth names the keypoint, malformed keypoints,
boxes, frames, methods and intrinsics are refused, coincident keypoints are degenerate; a pose
is never invented.

The scenes come from ``pose3d_scenes``; the fixtures ``scenes`` and ``noisy`` from ``conftest``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pose3d_scenes import erase_peduncle, err_deg

from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import InputError, NoDepthError
from perception.node_pose import DegeneratePoseError, KeypointDepthError, Pose3DInputError, Pose3DParams
from perception.pose3d import estimate_node_pose


def test_no_depth_at_a_keypoint_names_it(scenes):
    frame, kp, box, points = scenes[70.0]
    depth = frame.depth_m.copy()
    u, v = np.round(kp[3]).astype(int)
    depth[v - 6 : v + 7, u - 6 : u + 7] = 0.0
    holed = dataclasses.replace(frame, depth_m=depth)
    with pytest.raises(KeypointDepthError, match="keypoint P") as info:
        estimate_node_pose(holed, kp, box, method="paper")
    assert info.value.keypoint == "P"
    assert isinstance(info.value, NoDepthError)
    # the improved method measures the peduncle along N..P, so a hole at P alone is no obstacle
    pose = estimate_node_pose(holed, kp, box, method="improved")
    assert max(err_deg(pose, points)) < 1.0
    assert pose.keypoints[3].with_depth == 0  # and it says P itself had no depth
    # but without depth along the peduncle it refuses, naming P
    with pytest.raises(KeypointDepthError, match="keypoint P") as info:
        estimate_node_pose(erase_peduncle(frame, kp), kp, box, method="improved")
    assert info.value.keypoint == "P"


def test_nan_depth_counts_as_missing(scenes):
    frame, kp, box, _ = scenes[45.0]
    depth = frame.depth_m.copy()
    u, v = np.round(kp[0]).astype(int)
    depth[v - 20 : v + 21, u - 20 : u + 21] = np.nan
    with pytest.raises(KeypointDepthError, match="keypoint U"):
        estimate_node_pose(dataclasses.replace(frame, depth_m=depth), kp, box)


def test_all_outliers_is_an_error_not_a_pose(scenes):
    frame, kp, box, _ = scenes[45.0]
    depth = np.zeros_like(frame.depth_m)
    depth[::4, ::4] = frame.depth_m[::4, ::4]  # sparse: no point has 10 neighbours within 5 mm
    with pytest.raises(KeypointDepthError, match="outliers"):
        estimate_node_pose(dataclasses.replace(frame, depth_m=depth), kp, box, method="paper")


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda kp: kp[:3], r"shape \(4, 2\)"),
        (lambda kp: kp.reshape(8), r"shape \(4, 2\)"),
        (lambda kp: kp.astype(str), "numeric"),
        (lambda kp: kp > 0, "numeric"),
        (lambda kp: np.where(np.arange(8).reshape(4, 2) == 5, np.nan, kp), "keypoint D is not finite"),
        (lambda kp: kp + np.array([[0, 0], [0, 0], [0, 0], [1000, 0]]), "keypoint P .* outside"),
        (lambda kp: kp - np.array([[0, 500], [0, 0], [0, 0], [0, 0]]), "keypoint U .* outside"),
    ],
)
def test_bad_keypoints(scenes, change, match):
    frame, kp, box, _ = scenes[45.0]
    with pytest.raises(Pose3DInputError, match=match):
        estimate_node_pose(frame, change(kp.copy()), box)


def test_bad_box_frame_method_and_intrinsics(scenes):
    frame, kp, box, _ = scenes[45.0]
    with pytest.raises(Pose3DInputError, match="exactly one"):
        estimate_node_pose(frame, kp)
    with pytest.raises(Pose3DInputError, match="exactly one"):
        estimate_node_pose(frame, kp, box, bbox_diagonal_px=100.0)
    with pytest.raises(Pose3DInputError, match="positive"):
        estimate_node_pose(frame, kp, bbox_diagonal_px=0.0)
    with pytest.raises(Pose3DInputError, match="4 numbers"):
        estimate_node_pose(frame, kp, box[:3])
    with pytest.raises(Pose3DInputError, match="unknown 3D method"):
        estimate_node_pose(frame, kp, box, method="magic")
    with pytest.raises(Pose3DInputError, match="RGBDFrame"):
        estimate_node_pose(frame.depth_m, kp, box)
    with pytest.raises(InputError, match="fx is nan"):
        CameraIntrinsics(640, 360, float("nan"), 457.0, 319.5, 179.5)
    bad = CameraIntrinsics(640, 360, 457.0, 457.0, 319.5, 179.5)
    object.__setattr__(bad, "ppy", float("nan"))  # intrinsics corrupted after validation
    with pytest.raises(Pose3DInputError, match="ppy is nan"):
        estimate_node_pose(dataclasses.replace(frame, intrinsics=bad), kp, box)
    with pytest.raises(InputError, match="w must be"):
        Pose3DParams(w=float("nan"))


def test_coincident_keypoints_are_degenerate(scenes):
    frame, kp, box, _ = scenes[45.0]
    same = kp.copy()
    same[3] = same[1]
    with pytest.raises((DegeneratePoseError, KeypointDepthError)):
        estimate_node_pose(frame, same, box, method="paper", params=Pose3DParams(w=0.0))
