"""The 3D stage on ray-cast scenes with known answers, and its handling of bad input."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import open3d as o3d
import pytest

from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import InputError, NoDepthError
from harvest_core.frame import RGBDFrame
from harvest_core.transforms import rotation_from_axes
from perception.node_pose import DegeneratePoseError, KeypointDepthError, Pose3DInputError, Pose3DParams
from perception.pose3d import angles_from_points, estimate_node_pose

INTR = CameraIntrinsics(640, 360, 457.0, 457.0, 319.5, 179.5)


def _tube(a, b, r):
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = np.linalg.norm(b - a)
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=r, height=length, resolution=64, split=4)
    z = (b - a) / length
    mesh.rotate(rotation_from_axes(z=z, x=np.cross(z, [1.0, 0.3, 0.2])), center=(0, 0, 0))
    mesh.translate((a + b) / 2)
    return mesh


def make_scene(alpha_up_deg=60.0, out_of_plane_deg=20.0, tilt_deg=10.0, z=0.65, stem_r=0.006, ped_r=0.0035,
               background_z=1.2, noise_rel=0.0, seed=0, intr=INTR):
    """A stem tube, a peduncle tube leaving it at ``alpha_up_deg`` and a background wall.

    Returns (frame, keypoints (4, 2) px, box xywh px, 3D U N D P on the centrelines [m]).
    """
    t = np.radians(tilt_deg)
    up = np.array([0.0, -np.cos(t), -np.sin(t)])  # stem up in C (image up), leaning toward the camera
    n = np.array([0.0, 0.0, z])
    side = np.array([1.0, 0.0, 0.0]) - up[0] * up
    side /= np.linalg.norm(side)
    third = np.cross(up, side)
    a, o = np.radians(alpha_up_deg), np.radians(out_of_plane_deg)
    ped = np.cos(a) * up + np.sin(a) * (np.cos(o) * side + np.sin(o) * third)
    points = np.stack([n + 0.05 * up, n, n - 0.05 * up, n + 0.03 * ped])
    scene = o3d.t.geometry.RaycastingScene()
    wall = o3d.geometry.TriangleMesh.create_box(3, 3, 0.01).translate((-1.5, -1.5, background_z))
    for mesh in (_tube(n - 0.2 * up, n + 0.2 * up, stem_r), _tube(n, n + 0.045 * ped, ped_r), wall):
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    rays = intr.ray_directions().reshape(-1, 3)
    rays6 = np.concatenate([np.zeros_like(rays), rays], axis=1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays6))["t_hit"].numpy().reshape(intr.height, intr.width)
    depth = np.where(np.isfinite(t_hit), t_hit, 0.0)  # unit-Z rays: t is the depth
    if noise_rel:
        rng = np.random.default_rng(seed)
        depth = np.where(depth > 0, depth + rng.normal(0.0, noise_rel, depth.shape) * depth**2, 0.0)
    frame = RGBDFrame(np.zeros((intr.height, intr.width, 3), np.uint8), depth.astype(np.float32), intr)
    kp = intr.project(points)
    lo, hi = kp.min(axis=0) - 15, kp.max(axis=0) + 15
    return frame, kp, np.r_[lo, hi - lo], points


def erase_peduncle(frame, kp, half_width_px=9.0):
    """The frame with no depth around P and along the whole peduncle N..P beyond the stem."""
    vv, uu = np.mgrid[0 : frame.shape[0], 0 : frame.shape[1]]
    n, p = kp[1], kp[3]
    e = (p - n) / np.linalg.norm(p - n)
    du, dv = uu - n[0], vv - n[1]
    along = (du * e[0] + dv * e[1]) / np.linalg.norm(p - n)
    across = np.abs(du * e[1] - dv * e[0])
    hole = (along > 0.15) & (along < 1.3) & (across < half_width_px)
    depth = np.where(hole, 0.0, frame.depth_m).astype(np.float32)
    return dataclasses.replace(frame, depth_m=depth)


@pytest.fixture(scope="module")
def scenes():
    return {a: make_scene(alpha_up_deg=a) for a in (45.0, 70.0, 110.0)}


@pytest.fixture(scope="module")
def noisy():
    return make_scene(alpha_up_deg=65.0, noise_rel=0.004, seed=3)


def _err_deg(pose, points):
    up, down = np.degrees(angles_from_points(points))
    return abs(pose.alpha_up_deg - up), abs(pose.alpha_down_deg - down)


@pytest.mark.parametrize("method,tol_deg", [("paper", 3.0), ("improved", 0.5)])
def test_both_methods_recover_known_angles(scenes, method, tol_deg):
    for alpha, (frame, kp, box, points) in scenes.items():
        up, down = np.degrees(angles_from_points(points))
        assert up == pytest.approx(alpha, abs=1e-6)
        pose = estimate_node_pose(frame, kp, box, method=method)
        e_up, e_down = _err_deg(pose, points)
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
        assert max(_err_deg(pose, points)) < 3.0, w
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


# bad input ---------------------------------------------------------------------------------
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
    assert max(_err_deg(pose, points)) < 1.0
    assert pose.keypoints[3].with_depth == 0  # and it says P itself had no depth
    # but without depth along the peduncle it refuses, naming P
    with pytest.raises(KeypointDepthError, match="keypoint P") as info:
        estimate_node_pose(erase_peduncle(frame, kp), kp, box, method="improved")
    assert info.value.keypoint == "P"


def test_improved_survives_an_occluded_stem_half(scenes):
    frame, kp, box, points = scenes[110.0]
    depth = frame.depth_m.copy()
    u, v = np.round(kp[2]).astype(int)  # a leaf 10 cm in front of the stem around D
    depth[v - 25 : v + 8, u - 15 : u + 16] = depth[v, u] - 0.10
    occluded = dataclasses.replace(frame, depth_m=depth)
    assert _err_deg(estimate_node_pose(occluded, kp, box, method="paper"), points)[1] > 10.0  # D on the leaf
    pose = estimate_node_pose(occluded, kp, box, method="improved")
    assert max(_err_deg(pose, points)) < 2.0
    assert {line.name: line.mode for line in pose.lines}["down"] == "mirrored"  # the upper stem, continued
    assert pose.suspected_occlusions() == ("D",)  # D's pixel sees the leaf, 10 cm in front
    assert pose.keypoints[2].occlusion_m == pytest.approx(0.10, abs=0.01)
    assert estimate_node_pose(frame, kp, box, method="improved").suspected_occlusions() == ()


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
    assert max(_err_deg(pose, points)) < 1.0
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
    assert max(_err_deg(pose, points)) < 2.0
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
    assert max(_err_deg(visible, points)) < 2.0 and not visible.stem_ambiguous


def _plate_over_node(frame, kp, points, edge_px, dz=0.07):
    """A broad occluder (a leaf) ``dz`` in front of the node covering the image above N + edge_px."""
    depth = frame.depth_m.copy()
    vv, uu = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
    m = (vv < kp[1, 1] + edge_px) & (np.abs(uu - kp[1, 0]) < 60)
    depth[m] = points[1, 2] - dz + 0.0002 * (vv[m] - kp[1, 1])  # a slightly tilted surface
    return dataclasses.replace(frame, depth_m=depth.astype(np.float32))


def test_a_fit_on_an_occluder_in_front_of_the_node_is_seen_through(noisy):
    frame, kp, box, points = noisy
    clean = estimate_node_pose(frame, kp, box, method="improved")
    assert clean.see_through_segments() == () and clean.seen_behind(0.005) == ()
    assert all(line.see_through < 0.05 for line in clean.lines)
    assert clean.quality_flags() == () and estimate_node_pose(frame, kp, box, method="paper").quality_flags() == ()
    # a leaf 7 cm in front covers N, the upper stem and the peduncle: the upper stem's fit
    # lands on it and the lower half, continued from it, floats in front of the stem seen there
    plate = _plate_over_node(frame, kp, points, edge_px=3)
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
    assert max(_err_deg(pose, points)) < 2.0
    # a peduncle with no step is fitted whole
    assert not {line.name: line.trimmed for line in estimate_node_pose(frame, kp, box, method="improved").lines}["peduncle"]
