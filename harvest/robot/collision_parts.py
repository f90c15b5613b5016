"""The robot's collision primitives: capsules around the links built from the DH geometry, the
cutter's body capsule and jaw, throat and gap boxes, and which pairs of link groups can touch."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.robot.model import RobotModel, cutter_transform
from harvest.robot.obstacles import _frame_z_to


@dataclass(frozen=True)
class Part:
    """One collision primitive on the robot: group (0 base .. 6 wrist 3, 7 cutter), joint index."""

    name: str
    group: int
    joint: int


ARM_GROUPS = ("base", "shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3", "cutter")

# self-collision pairs that can really touch (neighbours and near-neighbours always overlap
# their bounding capsules and are left out)
SELF_PAIRS = {(0, 5), (0, 6), (0, 7), (1, 5), (1, 6), (1, 7), (2, 6), (2, 7)}


def robot_parts(robot: RobotModel, placements: list) -> tuple[list, float]:
    """([(name, group, joint, coal geometry, placement in the joint's frame 4x4)], tool length [m])
    for the arm's link capsules (from ``placements``, the joint placements at the zero
    configuration: base, joints 1..6, tcp) and, when the robot has one, the cutter in the
    flange frame (joint 6). The tool length is the cutter's reach from the flange (0 without)."""
    import coal

    out = []
    d, a, _ = robot.dh
    cc = robot.config.collision
    radii = cc.radii_m
    s2, s3 = cc.shoulder_offset_m, cc.shoulder_offset_m - cc.elbow_offset_m
    o = [p[:3, 3] for p in placements[:7]]
    z = [p[:3, 2] for p in placements[:7]]
    dh3_origin = o[4] - d[3] * z[4]
    segments = [
        ("base", 0, 0, np.zeros(3), np.array([0.0, 0.0, max(d[0] - radii[0], 1e-3)]), radii[0]),
        ("shoulder", 1, 1, o[1], o[1] + s2 * z[2], radii[1]),
        ("upper_arm", 2, 2, o[2] + s2 * z[2], o[3] + s2 * z[3], radii[2]),
        ("elbow", 3, 3, o[3] + s2 * z[3], o[3] + s3 * z[3], radii[2]),
        ("forearm", 3, 3, o[3] + s3 * z[3], dh3_origin + s3 * z[4], radii[3]),
        ("wrist_1", 4, 4, dh3_origin + s3 * z[4], o[4], radii[4]),
        ("wrist_1b", 4, 4, o[4], o[5], radii[4]),
        ("wrist_2", 5, 5, o[5], o[6], radii[5]),
        ("wrist_3", 6, 6, o[6] - 0.03 * z[6], o[6], radii[6]),
    ]
    for name, group, joint, p0, p1, r in segments:
        axis = p1 - p0
        length = float(np.linalg.norm(axis))
        world = np.eye(4)
        world[:3, :3] = _frame_z_to(axis if length > 1e-9 else np.array([0.0, 0.0, 1.0]))
        world[:3, 3] = (p0 + p1) / 2
        local = np.linalg.inv(placements[joint]) @ world
        out.append((name, group, joint, coal.Capsule(r, length), local))

    # the cutter, in the flange frame (joint 6)
    tool_length = 0.0
    if robot.cutter is not None:
        c = robot.cutter
        j6_T = robot.model.frames[robot.flange_frame_id].placement.homogeneous
        body_end = c.body_length_m - c.body_radius_m
        body = np.eye(4)
        body[2, 3] = (0.01 + body_end) / 2
        out.append(("cutter_body", 7, 6, coal.Capsule(c.body_radius_m, body_end - 0.01), j6_T @ body))
        X_T_K = cutter_transform(c).as_matrix()
        z_body = c.body_length_m - X_T_K[2, 3]  # body end in K (negative)
        z_tip = c.capture_depth_mm / 2000 + 0.005
        w, jw, t = c.blade_opening_mm / 1000, c.jaw_width_mm / 1000, max(c.blade_thickness_mm / 1000, 1e-3)
        for side in (-1, 1):
            jaw = np.eye(4)
            jaw[:3, 3] = (0.0, side * (w / 2 + jw / 2), (z_tip + z_body) / 2)
            out.append((f"cutter_jaw_{'left' if side < 0 else 'right'}", 7, 6,
                        coal.Box(t, jw, z_tip - z_body), j6_T @ X_T_K @ jaw))
        throat_back = -c.capture_depth_mm / 2000 - 0.002
        if throat_back > z_body:
            throat = np.eye(4)
            throat[2, 3] = (throat_back + z_body) / 2
            out.append(("cutter_throat", 7, 6, coal.Box(t, w + 2 * jw, throat_back - z_body), j6_T @ X_T_K @ throat))
        # the open gap between the jaws: nothing but the peduncle may be inside it when the
        # blades close (a stem or fruit there would be cut), so it counts as part of the cutter
        gap = np.eye(4)
        gap[2, 3] = (z_tip + throat_back) / 2
        out.append(("cutter_gap", 7, 6, coal.Box(t, w, z_tip - throat_back), j6_T @ X_T_K @ gap))
        tool_length = float(np.linalg.norm(X_T_K[:3, 3])) + z_tip
    return out, tool_length
