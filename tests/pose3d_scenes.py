"""Ray-cast scenes with known answers for the 3D stage's tests (and the cycle's): a stem tube, a
peduncle tube leaving it and a background wall, seen by a pinhole camera; ways to spoil their depth
(no peduncle, a plate in front of the node); and the angle errors of an estimate against the truth.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d

from harvest_core.camera import CameraIntrinsics
from harvest_core.frame import RGBDFrame
from harvest_core.transforms import rotation_from_axes
from perception.pose3d import angles_from_points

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


def plate_over_node(frame, kp, points, edge_px, dz=0.07):
    """A broad occluder (a leaf) ``dz`` in front of the node covering the image above N + edge_px."""
    depth = frame.depth_m.copy()
    vv, uu = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
    m = (vv < kp[1, 1] + edge_px) & (np.abs(uu - kp[1, 0]) < 60)
    depth[m] = points[1, 2] - dz + 0.0002 * (vv[m] - kp[1, 1])  # a slightly tilted surface
    return dataclasses.replace(frame, depth_m=depth.astype(np.float32))


def err_deg(pose, points):
    """|alpha_up|, |alpha_down| errors [deg] of ``pose`` against the true 3D U, N, D, P ``points``."""
    up, down = np.degrees(angles_from_points(points))
    return abs(pose.alpha_up_deg - up), abs(pose.alpha_down_deg - down)
