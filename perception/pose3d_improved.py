"""The improved 3D method (the paper's section 4.2, described in :mod:`perception.pose3d`): depth
gates around the node, RANSAC line fits along the stem halves and the peduncle on surface-corrected
band points, the choice between disagreeing fits, and the quality figures of the result.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from harvest_core.frame import RGBDFrame
from perception import KEYPOINT_NAMES
from perception import estimators as est
from perception.node_pose import (
    D,
    KeypointDepthError,
    KeypointQuality,
    LineQuality,
    N,
    NodePose,
    P,
    Pose3DParams,
    U,
    node_frame,
)


def improved_node_pose(frame: RGBDFrame, kp: np.ndarray, diag: float, params: Pose3DParams) -> NodePose:
    """The improved method on checked keypoints ``kp`` (4, 2) [px] and box diagonal ``diag`` [px]."""
    intr = frame.intrinsics
    depth = frame.depth_m
    gate = params.gate_m
    radius = params.w * diag
    anchors = np.zeros(4)
    quality = []
    for i, name in enumerate(KEYPOINT_NAMES):
        core = est.disc_pixels(kp[i], 1.5, intr.width, intr.height)
        zc = est.depths_at(depth, core)
        pix = est.disc_pixels(kp[i], max(radius, 1.5), intr.width, intr.height)
        z = est.depths_at(depth, pix)
        anchor = float(np.median(zc[np.isfinite(zc)])) if np.isfinite(zc).any() else est.front_cluster_depth(z, gate)
        anchors[i] = np.nan if anchor is None else anchor
        ok = np.isfinite(z) & (np.abs(z - anchors[i]) <= gate)
        spread = float("nan")
        if ok.any():
            pts = intr.deproject(pix[ok].astype(float), z[ok])
            spread = float(np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1))))
        quality.append(KeypointQuality(name, len(pix), int(np.isfinite(z).sum()), int(ok.sum()), spread, anchors[i]))
    # the node's depth: the median along the stem U..N..D (robust to an occluded keypoint)
    z_stem = []
    for j in (U, D):
        half = max(params.band_fraction * params.stem_radius_m * intr.fx / 0.7, 1.0)  # ~ the stem at 0.7 m
        pix, _, _ = est.band_pixels(kp[N], kp[j], half, (0.0, 1.0), intr.width, intr.height)
        z_stem.append(est.depths_at(depth, pix))
    z_stem = np.concatenate(z_stem)
    if not np.isfinite(z_stem).any():
        raise KeypointDepthError(
            f"no valid depth along the stem between U, N and D (N at ({kp[N, 0]:.1f}, {kp[N, 1]:.1f}) px); "
            "check the depth alignment or take another view",
            keypoint="N",
        )
    z_node = float(np.nanmedian(z_stem))
    anchors = np.where(np.isfinite(anchors) & (np.abs(anchors - z_node) <= params.segment_gate_m), anchors, z_node)

    rng = np.random.default_rng(params.seed)
    rays = est.pixel_rays(intr, kp)
    fits: dict[str, est.Line3D | None] = {}
    counts: dict[str, int] = {}
    samples: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    # 1. the stem above and below N: free RANSAC lines scored by coverage
    for seg_name, j in (("up", U), ("down", D)):
        pts, t = _segment_points(frame, kp, rays, anchors, N, j, params.stem_radius_m, params.segment_start, params,
                                z_node)
        counts[seg_name] = len(pts)
        samples[seg_name] = (pts, t)
        fits[seg_name] = None
        if len(pts) >= params.min_line_points:
            fits[seg_name] = est.fit_line_ransac(pts, params.ransac_threshold_m, params.ransac_iterations, rng,
                                                 params.min_line_points, t=t)
    modes = {name: ("fit" if fits[name] is not None else "none") for name in ("up", "down")}
    ambiguous = False
    directions: dict[str, np.ndarray] = {}
    line_points: dict[str, np.ndarray] = {}
    for seg_name, j in (("up", U), ("down", D)):
        line = fits[seg_name]
        if line is not None:
            directions[seg_name] = _orient_in_image(line.point, line.direction, kp[j] - kp[N], intr)
            line_points[seg_name] = line.point
    # 2. the stem is nearly straight: a half that is missing or bends too far (an occluder
    #    took the fit) is replaced by the other half, continued through N
    if "up" in directions and "down" in directions:
        bend = np.degrees(est.angle_between(directions["up"], -directions["down"]))
        at_n = [est.closest_point_on_line_to_ray(line_points[s], directions[s], rays[N]) for s in ("up", "down")]
        gap = float(np.linalg.norm(at_n[0] - at_n[1]))  # the halves must meet at N
        if bend > params.max_stem_bend_deg or gap > params.node_miss_m:
            worse = min(("up", "down"), key=lambda s: _fit_score(fits[s], samples[s][1]))
            z_n = quality[N].depth_m
            if params.stem_choice_node and np.isfinite(z_n):
                # N's own pixel, when it sees the stem, tells which half passes through the node
                off = [abs(at_n[k][2] - params.stem_radius_m - z_n) for k in range(2)]
                if min(off) < 0.01 and max(off) > 0.02:
                    worse = "up" if off[0] > off[1] else "down"
            if params.stem_choice_visible:
                # keep the visible half: a pixel sees the stem or an occluder in front of it,
                # never a surface far behind it, so the half to keep is the one whose
                # continuation through N the other band does not see through (a half fitted to
                # an occluder in front continues in front of the stem the other band sees)
                through = {}
                for keep, jd in (("up", D), ("down", U)):
                    share, _ = est.see_through(depth, intr, kp[N], kp[jd], params.segment_start, line_points[keep],
                                               -directions[keep], params.stem_radius_m, params.see_through_m,
                                               half_width_px=params.band_fraction * params.stem_radius_m * intr.fx
                                               / anchors[N])
                    # and the other half's keypoint: its own pixel, where it has depth, sees the
                    # continued tube or something in front of it, never a surface far behind it
                    z_own = quality[jd].depth_m
                    if np.isfinite(z_own):
                        at = est.closest_point_on_line_to_ray(line_points[keep], -directions[keep], rays[jd])
                        if z_own > at[2] - params.stem_radius_m + params.see_through_m:
                            share += 1.0
                    through[keep] = share
                if abs(through["up"] - through["down"]) >= params.visible_margin:
                    worse = "down" if through["up"] < through["down"] else "up"
                ambiguous = min(through.values()) > params.max_see_through_flag
            better = "down" if worse == "up" else "up"
            directions[worse] = -directions[better]
            line_points[worse] = line_points[better]
            modes[worse] = "mirrored"
    elif "up" in directions or "down" in directions:
        better = "up" if "up" in directions else "down"
        worse = "down" if better == "up" else "up"
        directions[worse] = -directions[better]
        line_points[worse] = line_points[better]
        modes[worse] = "mirrored"
    else:
        raise KeypointDepthError(
            f"too little depth along the stem: {counts['up']} points between N and U and {counts['down']} "
            f"between N and D, and no line fits them; take another view",
            keypoint="N",
        )
    # 3. N: on the stem axis, at N's ray
    stem_at_n = [est.closest_point_on_line_to_ray(line_points[s], directions[s], rays[N])
                 for s in ("up", "down") if modes[s] == "fit"]
    n3 = np.mean(stem_at_n, axis=0)
    # 4. the peduncle: a free RANSAC line scored by coverage, or one through the stem's N
    stem_2d = kp[U] - kp[D]
    ped_2d = kp[P] - kp[N]
    sin_2d = abs(stem_2d[0] * ped_2d[1] - stem_2d[1] * ped_2d[0]) / max(
        np.linalg.norm(stem_2d) * np.linalg.norm(ped_2d), 1e-9)
    r_ped_px = params.peduncle_radius_m * intr.fx / anchors[N]
    need_px = params.stem_radius_m * intr.fx / anchors[N] + max(params.band_fraction * r_ped_px, 1.0)
    t_start = max(params.segment_start, min(need_px / max(sin_2d * np.linalg.norm(ped_2d), 1e-9), 0.6))
    pts, t = _segment_points(frame, kp, rays, anchors, N, P, params.peduncle_radius_m, t_start, params, z_node)
    trimmed, connected = False, float("nan")
    if params.peduncle_continuity and len(pts) >= params.min_line_points:
        # the peduncle leaves the stem at N: only the part of its band that is depth-connected
        # to N is the peduncle; beyond a depth step lies something else (an occluder in front
        # of the rest of it, a fruit or leaf behind), which a line fit over the whole band
        # would join to it. The band is cut at the step when the connected part can be fitted.
        reach = float(np.linalg.norm(ped_2d)) * anchors[N] / intr.fx  # N..P's length across the image [m]
        near = est.connected_from_start(t, pts[:, 2], float(n3[2]), params.continuity_start_m + t_start * reach,
                                        params.continuity_jump_m)
        connected = float(np.ptp(t[near]) / max(np.ptp(t), 1e-9)) if near.any() else 0.0
        if near.sum() >= params.min_line_points and not near.all() and connected >= 0.25:
            pts, t = pts[near], t[near]
            trimmed = True
    counts["peduncle"] = len(pts)
    samples["peduncle"] = (pts, t)
    fits["peduncle"] = None
    modes["peduncle"] = "fit"
    if len(pts) >= params.min_line_points:
        free = est.fit_line_ransac(pts, params.ransac_threshold_m, params.ransac_iterations, rng,
                                   params.min_line_points, t=t)
        fits["peduncle"] = free
        trust_free = free is not None and params.peduncle_through_n != "always"
        if params.peduncle_through_n == "better":
            through = est.fit_line_through_point_ransac(
                pts, n3, params.ransac_threshold_m, params.ransac_iterations, rng, params.min_line_points, t=t)
            if through is not None:
                c_f, _ = _fit_score(free, t)
                c_t, _ = _fit_score(through, t)
                n_f = 0 if free is None else int(free.inliers.sum())
                n_t = int(through.inliers.sum())
                use_through = c_t > c_f or (c_t == c_f and n_t >= params.through_n_share * n_f)
                z_p = quality[P].depth_m
                if params.peduncle_choice_p and free is not None and np.isfinite(z_p):
                    # P's own pixel, when it sees the peduncle, tells which line passes through it
                    off = [abs(est.closest_point_on_line_to_ray(ln.point, ln.direction, rays[P])[2]
                               - params.peduncle_radius_m - z_p) for ln in (free, through)]
                    if min(off) < 0.01 and max(off) > 0.02:
                        use_through = off[1] < off[0]
                if use_through:
                    fits["peduncle"] = through
                    modes["peduncle"] = "through_N"
            trust_free = True
        elif trust_free and params.peduncle_through_n == "fallback":
            coverage, share = _fit_score(free, t)
            miss_m = _line_distance_to_point(free, n3)
            trust_free = coverage >= 8 and share >= 0.6 and miss_m <= params.node_miss_m
        if not trust_free and params.peduncle_through_n != "never":
            through = est.fit_line_through_point_ransac(
                pts, n3, params.ransac_threshold_m, params.ransac_iterations, rng, params.min_line_points, t=t)
            if through is not None:
                fits["peduncle"] = through
                modes["peduncle"] = "through_N"
    if fits["peduncle"] is None:
        raise KeypointDepthError(
            f"keypoint P: too little depth along the peduncle N..P ({counts['peduncle']} points with depth "
            "near the node's) for a line fit; the peduncle is hidden or out of range: take another view",
            keypoint="P",
        )
    directions["peduncle"] = _orient_in_image(fits["peduncle"].point, fits["peduncle"].direction, ped_2d, intr)
    line_points["peduncle"] = fits["peduncle"].point

    lines_q = []
    for seg_name, j, tube_r, t0 in (("up", U, params.stem_radius_m, params.segment_start),
                                    ("down", D, params.stem_radius_m, params.segment_start),
                                    ("peduncle", P, params.peduncle_radius_m, t_start)):
        line = fits[seg_name]
        fitted = modes[seg_name] in ("fit", "through_N") and line is not None
        share, _ = est.see_through(depth, intr, kp[N], kp[j], t0, line_points[seg_name], directions[seg_name],
                                   tube_r, params.see_through_m,
                                   half_width_px=params.band_fraction * tube_r * intr.fx / anchors[N])
        lines_q.append(LineQuality(seg_name, counts[seg_name], int(line.inliers.sum()) if fitted else 0,
                                   line.rms_m if fitted else float("nan"), fitted, modes[seg_name], share,
                                   trimmed and seg_name == "peduncle",
                                   connected if seg_name == "peduncle" else float("nan")))
    points = np.zeros((4, 3))
    points[N] = n3
    for seg_name, j in (("up", U), ("down", D), ("peduncle", P)):
        points[j] = est.closest_point_on_line_to_ray(line_points[seg_name], directions[seg_name], rays[j])
    radii = (params.stem_radius_m, params.stem_radius_m, params.stem_radius_m, params.peduncle_radius_m)
    behind = []
    for i in range(4):
        near = est.depths_at(depth, est.disc_pixels(kp[i], max(params.band_fraction * radii[i] * intr.fx / anchors[N], 1.0),
                                                    intr.width, intr.height))
        behind.append(float(np.nanmin(near) - (points[i, 2] - radii[i])) if np.isfinite(near).any() else float("nan"))
    quality = [replace(q, occlusion_m=float(points[i, 2] - radii[i] - q.depth_m), behind_m=behind[i])
               for i, q in enumerate(quality)]
    up = est.angle_between(directions["peduncle"], directions["up"])
    down = est.angle_between(directions["peduncle"], directions["down"])
    stem_up = directions["up"] - directions["down"]
    if np.linalg.norm(stem_up) < 1e-6:
        stem_up = directions["up"]
    frame_N = node_frame(points[N], stem_up, directions["peduncle"])
    return NodePose("improved", points, up, down, frame_N, tuple(quality), tuple(lines_q), params, ambiguous)


def _line_distance_to_point(line, point: np.ndarray) -> float:
    q = point - line.point
    return float(np.linalg.norm(q - (q @ line.direction) * line.direction))


def _fit_score(line, t: np.ndarray, bins: int = 10) -> tuple[int, float]:
    """(coverage bins, inlier share) of a line fit, for choosing the better of two."""
    if line is None or len(t) == 0:
        return (-1, 0.0)
    tt = t[line.inliers]
    which = np.clip(((tt - t.min()) / max(np.ptp(t), 1e-9) * bins).astype(int), 0, bins - 1)
    return (len(np.unique(which)), float(line.inliers.mean()))


def _segment_points(frame: RGBDFrame, kp, rays, anchors, a: int, b: int, tube_r: float, t_start: float,
                    params: Pose3DParams, z_ref: float) -> tuple[np.ndarray, np.ndarray]:
    """Band pixels along keypoints a->b with depth within ``segment_gate_m`` of ``z_ref``, moved
    onto the tube axis and into the segment's interpretation plane: (points (M, 3) [m], t (M,))."""
    intr = frame.intrinsics
    r_px = max(tube_r, 1e-4) * intr.fx / (0.5 * (anchors[a] + anchors[b]))
    half = max(params.band_fraction * r_px, 1.0)
    pix, t, s = est.band_pixels(kp[a], kp[b], half, (t_start, 1.0), intr.width, intr.height)
    z = est.depths_at(frame.depth_m, pix)
    ok = np.isfinite(z) & (np.abs(z - z_ref) <= params.segment_gate_m)
    if not ok.any():
        return np.zeros((0, 3)), np.zeros(0)
    pts = intr.deproject(pix[ok].astype(float), z[ok])
    pts = est.surface_to_axis(pts, s[ok], tube_r, r_px)
    normal = est.interpretation_plane_normal(rays[a], rays[b])
    if normal is not None:  # the tube's axis projects onto the segment: it lies in this plane
        pts = est.project_to_plane(pts, normal)
    return pts, t[ok]


def _orient_in_image(point: np.ndarray, direction: np.ndarray, toward_px: np.ndarray, intr) -> np.ndarray:
    """``direction`` or its opposite, whichever moves the line's image from N toward the keypoint."""
    step = 1e-3 * direction
    a = intr.project(point)
    b = intr.project(point + step) if (point + step)[2] > 0 else a
    return direction if (b - a) @ toward_px >= 0 else -direction

