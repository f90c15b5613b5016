"""The 3D stage on ray-cast scenes with known answers: both methods' angles, node frame and points,
the paper's method exactly as written, the improved method's options, the time per node, and
the numerical building blocks (RANSAC by coverage, the surface correction).

The scenes come from ``pose3d_scenes``; the fixtures ``scenes`` and ``noisy`` from ``conftest``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from pose3d_scenes import err_deg

from harvest_core.errors import InputError
from perception.node_pose import Pose3DParams
from perception.pose3d import angles_from_points, estimate_node_pose


@pytest.mark.parametrize("method,tol_deg", [("paper", 3.0), ("improved", 0.5)])
def test_both_methods_recover_known_angles(scenes, method, tol_deg):
    for alpha, (frame, kp, box, points) in scenes.items():
        up, down = np.degrees(angles_from_points(points))
        assert up == pytest.approx(alpha, abs=1e-6)
        pose = estimate_node_pose(frame, kp, box, method=method)
        e_up, e_down = err_deg(pose, points)
        assert e_up < tol_deg and e_down < tol_deg, (alpha, method, pose.alpha_up_deg, pose.alpha_down_deg)
        assert pose.alpha_up_rad == pytest.approx(np.radians(pose.alpha_up_deg))
        assert all(k.kept > 0 for k in pose.keypoints)


def test_node_frame_axes(scenes):
    frame, kp, box, points = scenes[70.0]
    u, n, d, p = points
    stem = (u - d) / np.linalg.norm(u - d)
    ped = p - n
    ped = ped - (ped @ stem) * stem
    ped /= np.linalg.norm(ped)
    for method in ("paper", "improved"):
        pose = estimate_node_pose(frame, kp, box, method=method)
        r = pose.X_C_N.rotation
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.linalg.det(r) == pytest.approx(1.0)
        assert np.allclose(pose.X_C_N.translation, pose.point("N"))
        assert np.allclose(np.cross(r[:, 2], r[:, 0]), r[:, 1])
        if method == "paper":  # built from its own 3D keypoints: Z along D->U, X along N->P
            pu, pn, pd, pp = pose.points_C
            assert r[:, 2] == pytest.approx((pu - pd) / np.linalg.norm(pu - pd))
            assert (pp - pn) @ r[:, 1] == pytest.approx(0.0, abs=1e-12) and (pp - pn) @ r[:, 0] > 0
        else:  # close to the true axes
            assert r[:, 2] @ stem > 0.999  # +Z up the stem
            assert r[:, 0] @ ped > 0.999  # +X toward the peduncle


def test_improved_puts_points_on_the_centreline(scenes):
    frame, kp, box, points = scenes[70.0]
    paper = estimate_node_pose(frame, kp, box, method="paper")
    improved = estimate_node_pose(frame, kp, box, method="improved")
    # the paper's centroids sit on the visible surface, about one radius in front of the axis
    assert paper.point("N")[2] < points[1, 2] - 0.003
    assert np.linalg.norm(improved.point("N") - points[1]) < 0.001
    assert np.linalg.norm(improved.point("P") - points[3]) < 0.002
    assert {line.name for line in improved.lines} == {"up", "down", "peduncle"}
    assert all(line.fitted and line.inliers >= 12 for line in improved.lines)


def _paper_by_hand(frame, kp, diag, w, n_min=10, r_f=0.005):
    """The paper's 2.2.3 written out with brute-force neighbour counts (no open3d)."""
    intr = frame.intrinsics
    out = []
    for u0, v0 in kp:
        r = w * diag
        vv, uu = np.mgrid[0 : intr.height, 0 : intr.width]
        if r > 0:
            mask = (uu - u0) ** 2 + (vv - v0) ** 2 <= r * r
        else:
            mask = (uu == round(u0)) & (vv == round(v0))
        mask &= frame.depth_m > 0
        pts = intr.deproject(np.column_stack([uu[mask], vv[mask]]).astype(float), frame.depth_m[mask])
        if r > 0:
            dist = np.linalg.norm(pts[:, None] - pts[None], axis=2)
            pts = pts[(dist < r_f).sum(axis=1) - 1 >= n_min]  # open3d: n_min others within r_f
        out.append(pts.mean(axis=0))
    return np.array(out)


@pytest.mark.parametrize("w", [0.0, 0.03, 0.1])
def test_paper_method_is_exactly_the_paper(noisy, w):
    frame, kp, box, _ = noisy
    diag = float(np.hypot(box[2], box[3]))
    pose = estimate_node_pose(frame, kp, bbox_diagonal_px=diag, method="paper", params=Pose3DParams(w=w))
    assert np.allclose(pose.points_C, _paper_by_hand(frame, kp, diag, w), atol=1e-9)
    expected = angles_from_points(pose.points_C)
    assert (pose.alpha_up_rad, pose.alpha_down_rad) == pytest.approx(expected)
    assert pose.lines == ()
    if w > 0:
        assert any(k.kept < k.with_depth for k in pose.keypoints) or w < 0.05  # outliers were removed


def test_improved_is_robust_to_w_and_noise(noisy):
    frame, kp, box, points = noisy
    for w in (0.0, 0.03, 0.1):
        pose = estimate_node_pose(frame, kp, box, method="improved", params=Pose3DParams(w=w))
        assert max(err_deg(pose, points)) < 3.0, w
        assert np.isfinite(pose.residual_m) and min(line.inliers for line in pose.lines) >= 10


def test_cpu_time_per_node_under_20_ms(noisy):
    """CPU time of this process (every thread), not wall time: other jobs on a loaded machine
    stretch the wall clock, not the work (`bench pose3d` reports both: median 1.6 / 6.4 ms)."""
    frame, kp, box, _ = noisy
    for method in ("paper", "improved"):
        estimate_node_pose(frame, kp, box, method=method)
        times = []
        for _ in range(7):
            t0 = time.process_time()
            estimate_node_pose(frame, kp, box, method=method)
            times.append(time.process_time() - t0)
        assert np.median(times) < 0.020, (method, times)


def test_to_dict_is_json_ready(scenes):
    import json

    frame, kp, box, _ = scenes[110.0]
    for method in ("paper", "improved"):
        doc = estimate_node_pose(frame, kp, box, method=method).to_dict()
        text = json.dumps(doc)
        assert doc["method"] == method and set(doc["keypoints_3d_C"]) == {"U", "N", "D", "P"}
        assert "X_C_N" in text and doc["quality"]["min_points"] > 0


@pytest.mark.parametrize("mode", ["fallback", "always"])
def test_peduncle_through_n_option(scenes, mode):
    frame, kp, box, points = scenes[70.0]
    pose = estimate_node_pose(frame, kp, box, method="improved", params=Pose3DParams(peduncle_through_n=mode))
    assert max(err_deg(pose, points)) < 1.0
    assert {line.name: line.mode for line in pose.lines}["peduncle"] == ("through_N" if mode == "always" else "fit")
    with pytest.raises(InputError, match="peduncle_through_n"):
        Pose3DParams(peduncle_through_n="sometimes")


def test_ransac_prefers_the_line_that_covers_the_segment():
    from perception import estimators as est

    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 200)
    tube = np.column_stack([np.zeros_like(t), 0.08 * t, 0.6 + 0.02 * t])  # the stem, along the whole segment
    keep = t < 0.7  # a leaf hides the far 30 % with many more points, on a line of its own
    leaf_t = np.repeat(np.linspace(0.7, 1.0, 150), 3)
    leaf = np.column_stack([np.zeros_like(leaf_t), 0.08 * leaf_t, 0.5 - 0.05 * leaf_t])
    pts = np.vstack([tube[keep], leaf]) + rng.normal(0, 2e-4, (keep.sum() + len(leaf), 3))
    tt = np.concatenate([t[keep], leaf_t])
    plain = est.fit_line_ransac(pts, 0.002, 64, np.random.default_rng(1), 10)
    covered = est.fit_line_ransac(pts, 0.002, 64, np.random.default_rng(1), 10, t=tt)
    true_dir = np.array([0.0, 0.08, 0.02]) / np.linalg.norm([0.0, 0.08, 0.02])
    assert abs(plain.direction @ true_dir) < 0.99  # most points: the leaf
    assert abs(covered.direction @ true_dir) > 0.9999  # most coverage: the stem
    assert est.fit_line_ransac(pts[:5], 0.002, 64, rng, 10) is None


def test_surface_points_move_back_onto_the_axis():
    from perception import estimators as est

    radius, z_axis, f = 0.006, 0.65, 900.0
    x = np.linspace(-0.9, 0.9, 19) * radius  # lateral offsets [m]
    surface = np.column_stack([x, np.zeros_like(x), z_axis - np.sqrt(radius**2 - x**2)])
    lateral_px = x * f / z_axis
    on_axis = est.surface_to_axis(surface, lateral_px, radius, radius * f / z_axis)
    assert np.abs(on_axis[:, 2] - z_axis).max() < 3e-4  # depth restored to the centreline (within ~5 %)
    assert np.allclose(est.surface_to_axis(surface, lateral_px, 0.0, 1.0), surface)
