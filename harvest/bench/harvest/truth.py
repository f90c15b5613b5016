"""``bench harvest``'s judges of a plan against the simulator's truth: whether its cut lies
within the cutter's tolerance of the true peduncle (:func:`evaluate_cut`), and how close its
samples come to the true plant around the node, which the planner does not see
(:func:`true_scene_contact`)."""

from __future__ import annotations

import numpy as np


def evaluate_cut(plan, true_B: dict, cutter, peduncle_diameter_mm: float | None = None) -> dict:
    """Cut accuracy of ``plan`` against the true node keypoints in B (see :mod:`harvest.bench.harvest`).

    Within tolerance: the true peduncle axis crosses the blade plane at least
    ``min_cut_from_node`` from the true N and before the true P, and the true peduncle (of
    ``peduncle_diameter_mm``, default the planner's 7 mm) fits the open jaws there: its
    footprint at its true angle to the blade (:func:`harvest.planning.cutpose.footprint_half_widths_mm`)
    plus the crossing's offset stays inside the gap's half width along y and the capture
    depth's half along z. (A tilted blade uses part of the tolerance: the footprint grows with
    the angle, so the test couples position and angle, as the cutter does.)"""
    from harvest.planning.cut_tolerance import footprint_angle_limit, footprint_half_widths_mm

    X_K_B = plan.cut_pose.cut.inverse()
    N, P = X_K_B.apply(true_B["N"]), X_K_B.apply(true_B["P"])
    d = P - N
    length = float(np.linalg.norm(d))
    u = d / length
    angle = float(np.degrees(np.arccos(min(1.0, abs(u[0])))))
    # nearest point of the segment to the TCP (origin of K)
    t = float(np.clip(-N @ d / (d @ d), 0.0, 1.0))
    err_mm = float(np.linalg.norm(N + t * d)) * 1e3
    dp = 7.0 if peduncle_diameter_mm is None else peduncle_diameter_mm
    inside = False
    lat = dep = along = float("nan")
    if abs(d[0]) > 1e-9:
        s = -N[0] / d[0]
        c = N + s * d
        lat, dep, along = abs(c[1]) * 1e3, abs(c[2]) * 1e3, s * length * 1e3
        half_y, half_z = footprint_half_widths_mm(u, dp, cutter.blade_thickness_mm)
        limit = np.degrees(footprint_angle_limit(dp, cutter.blade_thickness_mm,
                                                 min(cutter.blade_opening_mm, cutter.capture_depth_mm)))
        inside = (lat + half_y <= cutter.blade_opening_mm / 2 and dep + half_z <= cutter.capture_depth_mm / 2
                  and angle <= limit and cutter.min_cut_from_node_mm <= along <= length * 1e3)
    return {"cut_error_mm": err_mm, "angle_error_deg": angle, "lateral_mm": lat, "depth_mm": dep,
            "along_mm": along, "within_tolerance": bool(inside)}


TRUE_SCENE_RADIUS_M = 0.35
"""the true plant parts within this distance of the node's N are checked against a plan"""


def true_scene_obstacles(greenhouse, node, X_W_B) -> tuple:
    """The true plant around ``node`` in the base frame B, as collision shapes: the stem of its
    plant (pieces of its curved centreline), the stems of the other plants of the row, every
    truss's fruits (spheres of each fruit's largest radius) and the other nodes' peduncles, all
    within :data:`TRUE_SCENE_RADIUS_M` of N. Names: ``true_stem``, ``true_truss`` (this node's
    fruits), ``neighbour_stem``, ``neighbour_truss``, ``neighbour_peduncle``. (The node's own
    peduncle is what the cutter's gap holds: it is left out.)"""
    from harvest.robot.obstacles import Cylinder, Sphere

    X_B_W = X_W_B.inverse()
    N_W = np.asarray(node.N, float)
    near = TRUE_SCENE_RADIUS_M
    out = []
    for plant in greenhouse.plants:
        pts = plant.stem.points
        keep = np.linalg.norm(pts - N_W, axis=1) <= near
        if keep.any():
            name = "true_stem" if plant.plant_id == node.plant_id else "neighbour_stem"
            idx = np.flatnonzero(keep)
            for a in range(idx[0], idx[-1], 2):
                b = min(a + 2, idx[-1])
                if b <= a:
                    continue
                p0, p1 = X_B_W.apply(pts[a]), X_B_W.apply(pts[b])
                r = float(np.max(plant.stem.radii[a:b + 1]))
                axis = p1 - p0
                length = float(np.linalg.norm(axis))
                out.append(Cylinder(tuple((p0 + p1) / 2), tuple(axis / length), r, length + r, name))
        for other in plant.nodes:
            own = other.node_id == node.node_id
            for c, r in zip(other.fruit_centers, other.fruit_radii):
                if np.linalg.norm(c - N_W) - r <= near:
                    out.append(Sphere(tuple(X_B_W.apply(c)), float(r), "true_truss" if own else "neighbour_truss"))
            if not own and np.linalg.norm(other.N - N_W) <= near:
                p0, p1 = X_B_W.apply(other.N), X_B_W.apply(other.P)
                axis = p1 - p0
                out.append(Cylinder(tuple((p0 + p1) / 2), tuple(axis / np.linalg.norm(axis)),
                                    float(other.peduncle_radius_m), float(np.linalg.norm(axis)),
                                    "neighbour_peduncle"))
    return tuple(out)


def true_scene_contact(plan, robot, greenhouse, node, X_W_B) -> dict:
    """How close the planned cycle's samples come to the true plant around ``node`` (see
    :func:`true_scene_obstacles`): the smallest distance [mm] over every sample (complete
    between samples by conservative advancement, as the planner's own check), the part it is
    to, and whether it touches (distance <= 0)."""
    from harvest.robot.collision import CollisionChecker

    obstacles = true_scene_obstacles(greenhouse, node, X_W_B)
    if not obstacles:
        return {"true_clearance_mm": float("inf"), "true_closest": "", "true_contact": False}
    checker = CollisionChecker(robot, obstacles, 0.0)
    # only the robot-obstacle pairs: the planner checked self-collision
    path = checker.check_path(plan.q)
    pair = path.closest_pair
    what = pair.split("-", 1)[1] if "-" in pair else pair
    if not path.ok:  # the first contact: its distance is <= 0
        return {"true_clearance_mm": min(0.0, path.min_distance_m * 1e3), "true_closest": what, "true_contact": True,
                "true_contact_part": pair}
    return {"true_clearance_mm": path.min_distance_m * 1e3, "true_closest": what, "true_contact": False}
