"""The synthetic views of ``bench pose3d``: harvest-row nodes of generated greenhouses, each seen
from a viewpoint cycling V1..V5 and random, rendered once without depth noise and given each noise
model's depth, with the ground-truth keypoints and boxes; and what each is estimated with.
"""

from __future__ import annotations

import numpy as np

NOISES = ("l515", "d435", "ideal")
METHODS = ("paper", "improved")
W_SWEEP = (0.0, 0.01, 0.03, 0.05, 0.1)
W_DEFAULT = 0.03
VIEW_ORDER = ("V1", "V2", "V3", "V4", "V5", "random")


def crop_intrinsics(full, size: int):
    from harvest_core.camera import CameraIntrinsics

    w, h = min(size, full.width), min(size, full.height)
    u0, v0 = (full.width - w) // 2, (full.height - h) // 2
    return CameraIntrinsics(w, h, full.fx, full.fy, full.ppx - u0, full.ppy - v0, full.model, full.coeffs)


def camera_pose(gh, node, viewpoint, rng):
    """A pose for ``viewpoint`` on the aisle side, not inside geometry (None after 12 tries)."""
    from harvest.sim.viewpoints import camera_pose_for

    for _ in range(12):
        X = camera_pose_for(node, viewpoint, None, rng)
        eye = X.translation
        toward = eye - node.N
        if toward @ node.aisle_dir < 0.1 * np.linalg.norm(toward):
            continue
        if eye[2] < 0.15 or gh.mesh.distance_to(eye) < 0.04:
            continue
        return X
    return None


def node_cases(n_nodes: int, per_gh: int, seed: int, crop: int, noises, pbar, stats: dict, scene=None):
    """Yield (viewpoint, annotation, {noise: frame}) for ``n_nodes`` target nodes."""
    import dataclasses

    from harvest.sim.depth_noise import apply_depth_noise
    from harvest.sim.render import Lighting
    from harvest.sim.scene import Greenhouse
    from harvest_core.camera import CameraIntrinsics

    intr = crop_intrinsics(CameraIntrinsics.l515_color_1280x720(), crop)
    made, g = 0, 0
    skipped = stats.setdefault("skipped", {"no_pose": 0, "not_in_view": 0, "keypoint_outside": 0})
    while made < n_nodes:
        gh_seed = int(np.random.SeedSequence([seed, g, 0x3D]).generate_state(1)[0])
        g += 1
        stats["greenhouses"] = g
        gh = Greenhouse.generate(gh_seed, scene)
        rng = np.random.default_rng([seed, g, 1])
        targets = [n for n in gh.nodes if n.row in gh.config.target_rows]
        rng.shuffle(targets)
        for node in targets[:per_gh]:
            if made >= n_nodes:
                break
            viewpoint = VIEW_ORDER[made % len(VIEW_ORDER)]
            X = camera_pose(gh, node, viewpoint, rng)
            if X is None:
                skipped["no_pose"] += 1
                continue
            frame, anns, out = gh.render_full(X, intr, "ideal", rng, viewpoint=viewpoint,
                                              target_node_id=node.node_id,
                                              lighting=Lighting.random(rng, shadows=False))
            ann = next((a for a in anns if a.extra.get("node_id") == node.node_id), None)
            if ann is None:
                skipped["not_in_view"] += 1
                continue
            if np.any(ann.visibility == 0):
                skipped["keypoint_outside"] += 1
                continue
            frames = {}
            for noise in noises:
                if noise == "ideal":
                    frames[noise] = frame
                else:
                    depth = apply_depth_noise(out.depth_m, noise, intr, rng, albedo=out.albedo_lum,
                                              cos_incidence=out.cos_incidence)
                    frames[noise] = dataclasses.replace(frame, depth_m=depth.astype(np.float32))
            made += 1
            pbar.update(1)
            yield viewpoint, ann, frames
