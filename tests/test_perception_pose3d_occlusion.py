"""The improved 3D method where something hides the node: an occluded stem half is replaced by the
visible one, a fit on an occluder is seen through, and the peduncle is fitted only as far as it
is depth-connected to N.

The scenes come from ``pose3d_scenes``; the fixtures ``scenes`` and ``noisy`` from ``conftest``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pose3d_scenes import err_deg, make_scene, plate_over_node

from harvest_core.camera import CameraIntrinsics
from perception.node_pose import Pose3DParams
from perception.pose3d import estimate_node_pose


def test_improved_survives_an_occluded_stem_half(scenes):
    frame, kp, box, points = scenes[110.0]
    depth = frame.depth_m.copy()
    u, v = np.round(kp[2]).astype(int)  # a leaf 10 cm in front of the stem around D
    depth[v - 25 : v + 8, u - 15 : u + 16] = depth[v, u] - 0.10
    occluded = dataclasses.replace(frame, depth_m=depth)
    assert err_deg(estimate_node_pose(occluded, kp, box, method="paper"), points)[1] > 10.0  # D on the leaf
    pose = estimate_node_pose(occluded, kp, box, method="improved")
    assert max(err_deg(pose, points)) < 2.0
    assert {line.name: line.mode for line in pose.lines}["down"] == "mirrored"  # the upper stem, continued
    assert pose.suspected_occlusions() == ("D",)  # D's pixel sees the leaf, 10 cm in front
    assert pose.keypoints[2].occlusion_m == pytest.approx(0.10, abs=0.01)
    assert estimate_node_pose(frame, kp, box, method="improved").suspected_occlusions() == ()


def test_the_stem_half_that_passes_through_n_is_kept(scenes):
    frame, kp, box, points = scenes[110.0]
    depth = frame.depth_m.copy()
    u, v = np.round(kp[1]).astype(int)
    # a leaf 8 cm in front hides the whole stem above N (but not N itself)
    rows = slice(0, v - 4)
    cols = slice(u - 12, u + 13)
    depth[rows, cols] = np.where(depth[rows, cols] > 0, depth[v, u] - 0.08, 0.0)
    # and the visible lower stem is noisier than the clean leaf, so it has the smaller inlier share
    below = (slice(v + 4, None), cols)
    noise = np.random.default_rng(5).normal(0.0, 0.003, depth[below].shape)
    depth[below] = np.where(depth[below] > 0, depth[below] + noise, 0.0)
    occluded = dataclasses.replace(frame, depth_m=depth)
    pose = estimate_node_pose(occluded, kp, box, method="improved")
    assert {line.name: line.mode for line in pose.lines}["up"] == "mirrored"
    assert max(err_deg(pose, points)) < 2.0
    assert "U" in pose.suspected_occlusions()
    # without asking N's own pixel or the other band, coverage and inlier share pick the leaf
    blind = estimate_node_pose(occluded, kp, box, method="improved",
                               params=Pose3DParams(stem_choice_node=False, stem_choice_visible=False))
    assert {line.name: line.mode for line in blind.lines}["down"] == "mirrored"
    # the other band alone tells: the leaf's line, continued below N, floats in front of the
    # lower stem seen there (seen through); the visible lower half, continued up, lies behind
    # the leaf (a pixel may see an occluder in front)
    visible = estimate_node_pose(occluded, kp, box, method="improved", params=Pose3DParams(stem_choice_node=False))
    assert {line.name: line.mode for line in visible.lines}["up"] == "mirrored"
    assert max(err_deg(visible, points)) < 2.0 and not visible.stem_ambiguous


def test_a_fit_on_an_occluder_in_front_of_the_node_is_seen_through(noisy):
    frame, kp, box, points = noisy
    clean = estimate_node_pose(frame, kp, box, method="improved")
    assert clean.see_through_segments() == () and clean.seen_behind(0.005) == ()
    assert all(line.see_through < 0.05 for line in clean.lines)
    assert clean.quality_flags() == () and estimate_node_pose(frame, kp, box, method="paper").quality_flags() == ()
    # a leaf 7 cm in front covers N, the upper stem and the peduncle: the upper stem's fit
    # lands on it and the lower half, continued from it, floats in front of the stem seen there
    plate = plate_over_node(frame, kp, points, edge_px=3)
    pose = estimate_node_pose(plate, kp, box, method="improved", params=Pose3DParams(stem_choice_visible=False))
    assert np.linalg.norm(pose.point("N") - points[1]) > 0.03  # the fit is fooled ...
    assert "down" in pose.see_through_segments()  # ... and the depth image says so
    assert {line.name: line.see_through for line in pose.lines}["down"] > 0.5
    assert pose.to_dict()["quality"]["see_through_segments"] == list(pose.see_through_segments())
    assert "see_through down" in pose.quality_flags() and pose.to_dict()["quality"]["flags"] == list(pose.quality_flags())
    # keeping the visible half (the default) is not fooled: the lower stem, continued up
    kept = estimate_node_pose(plate, kp, box, method="improved")
    assert {line.name: line.mode for line in kept.lines}["up"] == "mirrored"
    assert np.linalg.norm(kept.point("N") - points[1]) < 0.01
    assert all(np.isnan(line.see_through) for line in estimate_node_pose(frame, kp, box, method="paper").lines)


def test_see_through_counts_pixels_behind_a_line_not_in_front():
    intr = CameraIntrinsics(200, 100, 200.0, 200.0, 99.5, 49.5)
    depth = np.full((100, 200), 0.6, np.float32)  # a wall 0.6 m away
    a, b = np.array([50.0, 50.0]), np.array([150.0, 50.0])
    c, d = np.array([0.0, 0.0, 0.5]), np.array([1.0, 0.0, 0.0])  # a horizontal line 0.5 m away
    from perception import estimators as est

    share, n = est.see_through(depth, intr, a, b, 0.0, c, d, 0.003, 0.015)
    assert share == 1.0 and n > 90  # the wall is seen 10 cm behind the line everywhere
    depth[:, 100:] = 0.45  # something in front of the right half: an occluder, allowed
    share, _ = est.see_through(depth, intr, a, b, 0.0, c, d, 0.003, 0.015)
    assert share == pytest.approx(0.5, abs=0.03)
    depth[50, :] = 0.0  # the axis row has no depth: the pixel beside it still counts
    assert est.see_through(depth, intr, a, b, 0.0, c, d, 0.003, 0.015, half_width_px=1.0)[0] == pytest.approx(0.5, abs=0.03)
    assert est.see_through(np.zeros_like(depth), intr, a, b, 0.0, c, d, 0.003, 0.015) == (0.0, 0)


def test_the_peduncle_is_fitted_only_as_far_as_it_is_depth_connected_to_n():
    # the peduncle leaves the stem going away from the camera; a fruit 2-3 cm in front of it
    # hides its outer half (depth close enough to pass every gate, and a line across both
    # surfaces covers more of N..P than the peduncle's own visible part)
    frame, kp, box, points = make_scene(alpha_up_deg=60.0, out_of_plane_deg=35.0, z=0.4, noise_rel=0.004, seed=5)
    depth = frame.depth_m.copy()
    vv, uu = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
    n, p = kp[1], kp[3]
    e = (p - n) / np.linalg.norm(p - n)
    along = ((uu - n[0]) * e[0] + (vv - n[1]) * e[1]) / np.linalg.norm(p - n)
    fruit = (along > 0.7) & (along < 1.6) & (np.abs((uu - n[0]) * e[1] - (vv - n[1]) * e[0]) < 14)
    depth[fruit] = points[1, 2] - 0.01 - 0.006 * along[fruit]  # 2-3 cm nearer than the peduncle, tilted
    hidden = dataclasses.replace(frame, depth_m=depth.astype(np.float32))
    no_cut = estimate_node_pose(hidden, kp, box, method="improved", params=Pose3DParams(peduncle_continuity=False))
    pose = estimate_node_pose(hidden, kp, box, method="improved")
    err = [float(np.linalg.norm(q.point("P") - points[3])) * 1e3 for q in (no_cut, pose)]
    assert {line.name: line.trimmed for line in pose.lines}["peduncle"]
    assert err[0] > 15.0 and err[1] < 3.0  # across both surfaces P lands on the fruit; cut at the step it does not
    assert max(err_deg(pose, points)) < 2.0
    # a peduncle with no step is fitted whole
    assert not {line.name: line.trimmed for line in estimate_node_pose(frame, kp, box, method="improved").lines}["peduncle"]
