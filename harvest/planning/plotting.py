"""Plots of a cut-cycle plan: joint positions and velocities, and the arm at the cut pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_joints(plan, limits, path: str | Path) -> Path:
    """Joint positions [deg] and velocities [deg/s] over time with the segment borders and the
    velocity limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_q, ax_v) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for j in range(plan.q.shape[1]):
        ax_q.plot(plan.t, np.degrees(plan.q[:, j]), label=f"joint {j + 1}")
        line, = ax_v.plot(plan.t, np.degrees(plan.qd[:, j]))
        ax_v.axhline(np.degrees(limits.velocity[j]), color=line.get_color(), ls=":", lw=0.8)
        ax_v.axhline(-np.degrees(limits.velocity[j]), color=line.get_color(), ls=":", lw=0.8)
    start = 0.0
    for seg in plan.segments:
        for ax in (ax_q, ax_v):
            ax.axvline(start, color="0.7", lw=0.6)
        ax_q.text(start + seg.duration / 2, ax_q.get_ylim()[1], seg.name, ha="center", va="top", fontsize=8)
        start += seg.duration
    ax_q.set_ylabel("position [deg]")
    ax_v.set_ylabel("velocity [deg/s] (dotted: limits)")
    ax_v.set_xlabel("time [s]")
    ax_q.legend(ncol=6, fontsize=8, loc="lower center")
    ax_q.set_title(f"cut cycle: {plan.duration_s:.2f} s, {len(plan.t)} samples at {1 / (plan.t[1] - plan.t[0]):.0f} Hz")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_arm(robot, plan, path: str | Path) -> Path:
    """3D stick figure of the arm at the cut pose (and faintly at pre-cut and start), with the
    node's keypoints, the stem and the cutter frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 8))
    ax = fig.add_subplot(projection="3d")
    for q, alpha, label in ((plan.q[0], 0.25, "start"), (plan.cut_pose.q_pre_cut, 0.45, "pre-cut"),
                            (plan.cut_pose.q_cut, 1.0, "cut")):
        P = robot.joint_placements(q)[:, :3, 3]
        ax.plot(P[:, 0], P[:, 1], P[:, 2], "-o", alpha=alpha, lw=3 if alpha == 1 else 1.5, ms=4, label=label)
    node = plan.node
    ax.plot(*np.array([node.D, node.U]).T, color="green", lw=4, label="stem D-U")
    ax.plot(*np.array([node.N, node.P]).T, color="olive", lw=3, label="peduncle N-P")
    X = plan.cut_pose.cut
    for k, c in enumerate("rgb"):
        end = X.translation + 0.05 * X.rotation[:, k]
        ax.plot(*np.array([X.translation, end]).T, color=c, lw=2)
    pts = np.vstack([robot.joint_placements(plan.cut_pose.q_cut)[:, :3, 3], node.N[None]])
    center, span = pts.mean(axis=0), max(np.ptp(pts, axis=0).max(), 0.3) / 2 + 0.05
    ax.set_xlim(center[0] - span, center[0] + span)
    ax.set_ylim(center[1] - span, center[1] + span)
    ax.set_zlim(max(center[2] - span, -0.1), center[2] + span)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    m = plan.cut_pose.margins
    ax.set_title(f"{robot.name} at the cut (cutter axes: x red = peduncle, z blue = approach)\n"
                 f"margins: lateral {m.lateral_mm:.1f} mm, angle {m.angle_deg:.0f} deg, "
                 f"clearance {m.clearance_mm:.1f} mm")
    ax.legend(fontsize=8)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_diagnosis(planner, node, diagnosis, path: str | Path, title: str = "") -> Path:
    """Why a node was not cut: on the left the planner's model of it (the stem pieces, the
    peduncle N-P, the truss sphere, the keypoints) seen along the node's stem-peduncle plane
    normal and from the side; on the right the cut candidates per blocker
    (:class:`harvest.planning.diagnosis.Diagnosis`), the main one highlighted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from harvest.planning.cut_geometry import stem_segments

    planner.set_scene(node)
    checker = planner.checker
    stem = node.U - node.D
    stem = stem / np.linalg.norm(stem)
    out = node.P - node.N
    e1 = out - (out @ stem) * stem  # across the stem, toward the peduncle
    e1 = e1 / np.linalg.norm(e1) if np.linalg.norm(e1) > 1e-9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(stem, e1)
    views = (("in the stem-peduncle plane (stem up)", e1, stem), ("side: across the plane", normal, stem))
    fig = plt.figure(figsize=(12, 4.6))
    axes = [fig.add_subplot(1, 3, 1), fig.add_subplot(1, 3, 2), fig.add_subplot(1, 3, 3)]
    truss = None
    for k in checker._obstacle_ids:
        obj = checker.geom_model.geometryObjects[k]
        if obj.name == "truss":
            truss = (np.asarray(obj.placement.translation), float(obj.geometry.radius))
    colours = {"stem": "tab:green", "stem_below": "darkgreen"}
    for ax, (label, a, b) in zip(axes[:2], views):
        def xy(p, a=a, b=b):
            q = np.asarray(p) - node.N
            return q @ a * 1e3, q @ b * 1e3

        for name, s0, s1, r in stem_segments(checker):
            (x0, y0), (x1, y1) = xy(s0), xy(s1)
            ax.plot([x0, x1], [y0, y1], color=colours.get(name, "green"), lw=max(2.0, r * 1e3 * 0.9),
                    solid_capstyle="butt", label=f"{name} (r {r * 1e3:.0f} mm)")
        if truss is not None:
            c, r = xy(truss[0]), truss[1] * 1e3
            ax.add_patch(Circle(c, r, fill=False, color="tab:red", lw=1.5, label="truss (model)"))
        (xn, yn), (xp, yp) = xy(node.N), xy(node.P)
        ax.plot([xn, xp], [yn, yp], color="olive", lw=4, label="peduncle N-P")
        for name, p in (("U", node.U), ("N", node.N), ("D", node.D), ("P", node.P)):
            x, y = xy(p)
            ax.plot(x, y, "o", color="k", ms=4)
            ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlim(-90, 130)
        ax.set_ylim(-150, 110)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("mm")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left")
    counts = {(k.value if hasattr(k, "value") else str(k)): v for k, v in diagnosis.counts.items()}
    names = list(counts) or [diagnosis.blocker.value]
    values = [counts.get(n, 0) for n in names]
    bar_colours = ["tab:red" if n == diagnosis.blocker.value else "0.6" for n in names]
    axes[2].barh(names, values, color=bar_colours)
    axes[2].set_xlabel("cut candidates blocked")
    axes[2].set_title(f"blocked by: {diagnosis.blocker.value}", fontsize=10, color="tab:red")
    fig.suptitle(title or "why this node was not cut", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
