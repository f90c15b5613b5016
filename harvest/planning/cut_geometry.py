"""The geometry of a cut from a node's keypoints: the keypoints themselves, the cut point and
blade frame on the peduncle, and whether a stem crosses the blade plane inside the cutter (the
test that drops a plane at every rotation at once).

Input: the node's keypoints in the robot base frame B [m]: N (node), P (peduncle, where it
starts to bend), U and D (stem above and below N).

Geometry (cutter frame K as in ``configs/cutter/*.yaml``: +z approach, +x blade normal,
+y jaw opening):

* the cut point lies on N->P at ``cut_distance`` from N (default 15 mm), never past P;
* the blade plane is perpendicular to the peduncle: x_K = (P - N) / |P - N|;
* the nominal approach z_0 is the direction from the robot base to the cut point with its
  component along the peduncle removed, so the cutter comes across the peduncle from the
  side facing the robot; the stem (through N, along D->U) stays behind the blade plane,
  ``cut_distance`` away on the -x side;
* pre-cut: backed off along -z by ``approach_distance`` (150 mm); retreat: backed off along
  -z by ``retreat_distance`` (150 mm) after the cut, so the straight cut stroke starts and
  the retreat ends clear of the plant;
* where the stem crowds the blade plane (a sharp angle between peduncle and stem puts the
  stem through the plane near the cut) no rotation is free at 15 mm: the cut moves out
  along the peduncle in 5 mm steps, staying 4 mm short of P.

The stem is whatever the collision checker holds under names starting with "stem": the
planner puts one cylinder from N along N->U and one along N->D (a stem bent at the node, as
tomato stems are at every truss, is two straight pieces, not one line through U and D).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harvest.planning.errors import NodeGeometryError
from harvest.robot import CutterConfig

MIN_STEM_PEDUNCLE_ANGLE_DEG = 15.0


@dataclass(frozen=True)
class NodeKeypoints:
    """3D keypoints of a peduncle node in the robot base frame B [m]."""

    N: np.ndarray
    P: np.ndarray
    U: np.ndarray
    D: np.ndarray

    @classmethod
    def from_points(cls, N, P, U, D) -> NodeKeypoints:
        pts = {}
        for name, v in (("N", N), ("P", P), ("U", U), ("D", D)):
            arr = np.asarray(v, dtype=float)
            if arr.shape != (3,):
                raise NodeGeometryError(f"keypoint {name} must be a 3D point [m], got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise NodeGeometryError(f"keypoint {name} contains NaN or infinity ({arr.tolist()}): "
                                        "the 3D stage found no depth there; re-detect the node")
            pts[name] = arr
        return cls(**pts)

    def to_dict(self) -> dict:
        return {k: [float(x) for x in getattr(self, k)] for k in ("N", "P", "U", "D")}


def cut_frame(node: NodeKeypoints, cutter: CutterConfig, cut_distance_m: float = 0.015,
              robot_origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """(cut point [m], x_K, nominal z_K, cut distance used [m], |NP| [m]); raises on bad geometry."""
    np_vec = node.P - node.N
    length = float(np.linalg.norm(np_vec))
    min_cut = cutter.min_cut_from_node_mm / 1e3
    if length < max(min_cut, 1e-4):
        raise NodeGeometryError(f"P lies {length * 1e3:.1f} mm from N (peduncle shorter than the "
                                f"{cutter.min_cut_from_node_mm:.0f} mm the cutter must keep from the node): "
                                "the keypoints are degenerate; re-detect the node")
    x = np_vec / length
    stem = node.U - node.D
    if np.linalg.norm(node.U - node.N) < 1e-4 or np.linalg.norm(node.D - node.N) < 1e-4 or np.linalg.norm(stem) < 1e-4:
        raise NodeGeometryError("U or D lies on N: the stem direction is undefined; re-detect the node")
    for name, v in (("N->U", node.U - node.N), ("N->D", node.D - node.N)):
        ang = math.degrees(math.acos(min(1.0, abs(float(v @ x)) / float(np.linalg.norm(v)))))
        if ang < MIN_STEM_PEDUNCLE_ANGLE_DEG:
            raise NodeGeometryError(f"{name} is only {ang:.1f} deg from the peduncle N->P (need >= "
                                    f"{MIN_STEM_PEDUNCLE_ANGLE_DEG:.0f} deg): stem and peduncle are indistinct; "
                                    "re-detect the node")
    cut_d = min(cut_distance_m, length)
    if cut_d < min_cut:
        raise NodeGeometryError(f"cut distance {cut_d * 1e3:.1f} mm is closer to the node than "
                                f"{cutter.min_cut_from_node_mm:.0f} mm")
    point = node.N + cut_d * x
    h = point - np.asarray(robot_origin, float)
    h = h - (h @ x) * x
    if np.linalg.norm(h) < 1e-3:  # peduncle points straight at the robot: come across the stem instead
        h = np.cross(x, stem / np.linalg.norm(stem))
        if np.linalg.norm(h) < 1e-6:
            raise NodeGeometryError("cannot choose an approach direction (stem parallel to the peduncle)")
    z = h / np.linalg.norm(h)
    return point, x, z, cut_d, length


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (numpy's general np.cross costs ~20x more)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _rotate_about(axis: np.ndarray, v: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of v about the unit axis."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + _cross(axis, v) * s + axis * (axis @ v) * (1 - c)


def _unit_perpendicular(u: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    v = _cross(u, helper)
    return v / np.linalg.norm(v)

def _matrix(point, x, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, _cross(z, x), z, point
    return m


def _backed_off_matrix(m: np.ndarray, distance: float) -> np.ndarray:
    out = m.copy()
    out[:3, 3] = m[:3, 3] - distance * m[:3, 2]
    return out

def stem_segments(checker) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """The checker's stem obstacles (cylinders whose names start with "stem") as (name, start
    [m], end [m], radius [m]) of their axes in the base frame."""
    out = []
    for k in checker._obstacle_ids:
        obj = checker.geom_model.geometryObjects[k]
        g = obj.geometry
        if obj.name.startswith("stem") and hasattr(g, "halfLength") and hasattr(g, "radius"):
            c, a = np.asarray(obj.placement.translation), np.asarray(obj.placement.rotation)[:, 2]
            out.append((obj.name, c - g.halfLength * a, c + g.halfLength * a, float(g.radius)))
    return out


def _plate_reach(cutter) -> float:
    """Radius [m] of the disc around the TCP, in the blade plane, that the jaws, the gap and
    the throat cover at every rotation about the blade normal."""
    return min(cutter.blade_opening_mm / 2000 + cutter.jaw_width_mm / 1000, cutter.capture_depth_mm / 2000 + 0.005)


def _stem_crossing(stems, x, point, reach: float) -> str:
    """The name of a stem whose axis crosses the blade plane (normal ``x`` through ``point``)
    so close to the cut point that the cutter collides at *every* rotation about ``x``: the
    jaws, gap and throat cover a disc of radius ``reach`` around the TCP in that plane, and the
    stem's cross-section there is at least its radius wide. '' when none does. (A necessary
    condition for a collision-free cut, so no feasible cut is ever skipped.)"""
    for name, a, b, r in stems:
        fa, fb = float((a - point) @ x), float((b - point) @ x)
        if fa * fb > 0 or abs(fa - fb) < 1e-12:
            continue  # the axis does not reach the plane (or lies parallel to it)
        crossing = a + (fa / (fa - fb)) * (b - a)
        if float(np.linalg.norm(crossing - point)) < reach + r:
            return name
    return ""


def _stems_cross(stems, X: np.ndarray, P: np.ndarray, reach: float) -> np.ndarray:
    """:func:`_stem_crossing` for many blade planes at once (normals ``X``, points ``P``, (n, 3)):
    True where some stem crosses the plane inside the cutter."""
    hit = np.zeros(len(X), dtype=bool)
    for _name, a, b, r in stems:
        fa = np.einsum("ij,ij->i", a[None] - P, X)
        fb = np.einsum("ij,ij->i", b[None] - P, X)
        crosses = (fa * fb <= 0) & (np.abs(fa - fb) >= 1e-12)
        t = np.where(crosses, fa / np.where(crosses, fa - fb, 1.0), 0.0)
        crossing = a[None] + t[:, None] * (b - a)[None]
        hit |= crosses & (np.linalg.norm(crossing - P, axis=1) < reach + r)
    return hit


def _tilted_normals(node: NodeKeypoints, u: np.ndarray, tilts_deg, directions: int) -> list[tuple[float, np.ndarray]]:
    """(tilt [deg], blade normal) for every tilt of the normal away from the peduncle ``u`` by
    ``tilts_deg``, toward ``directions`` azimuths about it (the first toward the stem above:
    0 and 180 deg lie in the stem-peduncle plane)."""
    up = node.U - node.N
    e1 = up - (up @ u) * u
    n1 = float(np.linalg.norm(e1))
    e1 = e1 / n1 if n1 > 1e-9 else _unit_perpendicular(u)
    e2 = _cross(u, e1)
    out = []
    for tilt in tilts_deg:
        b = math.radians(tilt)
        for k in range(directions):
            phi = 2 * math.pi * k / directions
            w = math.cos(phi) * e1 + math.sin(phi) * e2
            out.append((float(tilt), math.cos(b) * u + math.sin(b) * w))
    return out

