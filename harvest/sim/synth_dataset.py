"""Synthetic datasets (``harvest synth``): :func:`render_dataset` renders frames of
greenhouses (:class:`harvest.sim.scene.Greenhouse`) into a dataset folder, placing each camera
at a node on the aisle side and labelling the nodes a person would label (:func:`labelled`)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from harvest.sim.depth_noise import NOISE_MODELS
from harvest.sim.scene import Greenhouse
from harvest.sim.scene_config import SceneConfig
from harvest.sim.viewpoints import ALL_VIEWPOINTS, camera_pose_for
from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import DatasetError, InputError
from harvest_core.transforms import Transform, rotation_from_rotvec
from perception.dataset import NodeAnnotation


def _greenhouse_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index), 0x6E]).generate_state(1)[0])


def _pick_pose(gh: Greenhouse, target, viewpoint: str, rng: np.random.Generator,
               aim_jitter_deg: float, max_aisle_angle_deg: float = 75.0) -> Transform | None:
    """A camera pose for ``target`` that is on the aisle side and not inside geometry."""
    for _ in range(12):
        X = camera_pose_for(target, viewpoint, None, rng)
        eye = X.translation
        toward = eye - target.N
        if toward @ target.aisle_dir < np.cos(np.radians(max_aisle_angle_deg)) * np.linalg.norm(toward):
            continue
        if eye[2] < 0.15 or gh.mesh.distance_to(eye) < 0.04:
            continue
        if aim_jitter_deg > 0:
            jitter = rng.uniform(-1, 1, 2) * np.radians(aim_jitter_deg) * np.array([0.6, 1.0])
            X = X @ Transform(rotation_from_rotvec([jitter[0], jitter[1], 0.0]))
        return X
    return None


def annotated_nodes_in_view(gh: Greenhouse, X_W_C: Transform, intrinsics: CameraIntrinsics) -> list[int]:
    """Ids of the nodes that ``render`` would annotate from this pose (N in the image, near enough)."""
    X_C_W = X_W_C.inverse()
    ids = []
    for n in gh.nodes:
        if not gh.config.annotates(n.row):
            continue
        p = X_C_W.apply(n.N)
        if p[2] <= 1e-3 or np.linalg.norm(p) > gh.config.annotate_max_distance_m:
            continue
        if intrinsics.contains(intrinsics.project(p))[0]:
            ids.append(n.node_id)
    return ids


def _choose_view(gh: Greenhouse, cfg: SceneConfig, intr: CameraIntrinsics, viewpoint: str, aim_leaf: bool,
                 rng: np.random.Generator, aim_jitter_deg: float):
    """Target node and camera pose. Leaf-aimed frames prefer poses with no peduncle node in
    view (upper, truss-free leaves first), so that distractor-only frames exist."""
    if not aim_leaf:
        cands = [n for n in gh.nodes if n.row in cfg.target_rows]
        for _ in range(20):
            target = cands[int(rng.integers(len(cands)))]
            X = _pick_pose(gh, target, viewpoint, rng, aim_jitter_deg)
            if X is not None:
                return X, target
        raise InputError("could not place a camera in this greenhouse; check the scene config")
    leaves = [n for n in gh.distractors if n.row in cfg.target_rows]
    top = []
    for plant in gh.plants:
        if plant.row not in cfg.target_rows or not plant.nodes:
            continue
        z_max = max(n.N[2] for n in plant.nodes)
        top += [lf for lf in plant.leaves if lf.N[2] > z_max + 0.15]
    fallback = None
    for k in range(30):
        pool = top if (top and k % 3 != 2) else leaves
        target = pool[int(rng.integers(len(pool)))]
        X = _pick_pose(gh, target, viewpoint, rng, aim_jitter_deg)
        if X is None:
            continue
        if not annotated_nodes_in_view(gh, X, intr):
            return X, target
        fallback = fallback or (X, target)
    if fallback is None:
        raise InputError("could not place a camera at a leaf node in this greenhouse; check the scene config")
    return fallback


def labelled(ann: NodeAnnotation, min_visible: int) -> bool:
    """Whether a person would label this node: its N is visible or at least ``min_visible``
    of its keypoints are (``min_visible`` 0: every node in view)."""
    vis = np.asarray(ann.visibility)
    return min_visible == 0 or bool(vis[1] == 2) or int((vis == 2).sum()) >= min_visible


def render_dataset(out_dir: str | Path, frames: int, seed: int, noise: str = "l515",
                   viewpoints: tuple[str, ...] | list[str] = ALL_VIEWPOINTS, distractor_share: float = 0.1,
                   overwrite: bool = False, config: SceneConfig | None = None, ud_mode: str | None = None,
                   frames_per_greenhouse: int = 10, intrinsics: CameraIntrinsics | None = None,
                   aim_jitter_deg: float = 6.0, progress: bool = True, preview_frames: int = 0) -> dict:
    """Render ``frames`` frames into a dataset folder; returns a summary dict.

    Frame i is seeded from (seed, i); greenhouse k = i // frames_per_greenhouse from
    (seed, k). Viewpoints cycle through ``viewpoints`` (balanced counts). A share
    ``distractor_share`` of frames aim at a leaf (petiole) node instead of a peduncle node.
    The camera is the L515's colour stream (the D435's with ``noise="d435"``) unless
    ``intrinsics`` is given. Image extras say ``viewpoint``, ``noise``, ``seed``,
    ``distractor_only`` (aimed at a leaf and no peduncle node annotated), ``target_kind`` (``peduncle``/``leaf``),
    ``target_node_id``, ``target_N_px`` (where the aimed-at node's N projects),
    ``leaf_nodes`` (the leaf nodes in view, see ``Greenhouse.leaf_nodes_in_view``),
    ``greenhouse_seed``, ``frame_index``. The first ``preview_frames`` frames also get an
    overlay picture (boxes, skeletons, visibility, depth) in ``out_dir/preview/``.
    """
    from tqdm import tqdm

    from perception.dataset import DatasetWriter

    if frames < 1:
        raise InputError(f"--frames must be at least 1, got {frames}")
    if noise not in NOISE_MODELS:
        raise InputError(f"unknown noise model {noise!r}; use one of {', '.join(NOISE_MODELS)}")
    viewpoints = tuple(viewpoints)
    bad = [v for v in viewpoints if v not in ALL_VIEWPOINTS]
    if bad or not viewpoints:
        raise InputError(f"unknown viewpoint(s) {bad}; use some of {', '.join(ALL_VIEWPOINTS)}")
    if not 0.0 <= distractor_share <= 1.0:
        raise InputError(f"distractor share must be in [0, 1], got {distractor_share}")
    cfg = config or SceneConfig()
    if ud_mode is not None:
        cfg = cfg.model_copy(update={"ud_mode": ud_mode})
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out} is a file; give a folder for the dataset")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise DatasetError(f"{out} exists and is not empty; choose another folder or pass --overwrite")
    if intrinsics is None:  # the colour camera of the sensor whose depth noise is simulated
        intr = CameraIntrinsics.d435_color_1280x720() if noise == "d435" else CameraIntrinsics.l515_color_1280x720()
    else:
        intr = intrinsics
    info = {"generator": "harvest.sim", "seed": int(seed), "noise": noise, "ud_mode": cfg.ud_mode,
            "ud_image_px": cfg.ud_image_px, "ud_fixed_mm": cfg.ud_fixed_mm,
            "viewpoints": list(viewpoints), "distractor_share": distractor_share,
            "frames_per_greenhouse": frames_per_greenhouse, "scene_config": cfg.model_dump(mode="json")}
    t0 = time.perf_counter()
    n_ann = 0
    n_dis = 0
    vis_all: list[np.ndarray] = []
    boxes: list[np.ndarray] = []
    counts: dict[str, int] = {}
    gh: Greenhouse | None = None
    gh_index = -1
    with DatasetWriter(out, overwrite=overwrite, info=info) as writer:
        for i in tqdm(range(frames), desc="synth", unit="frame", disable=not progress):
            k = i // max(frames_per_greenhouse, 1)
            if k != gh_index:
                gh = Greenhouse.generate(_greenhouse_seed(seed, k), cfg)
                gh_index = k
            assert gh is not None
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), i, 0xF2]))
            viewpoint = viewpoints[i % len(viewpoints)]
            aim_leaf = rng.random() < distractor_share
            for _attempt in range(8):  # aimed at a peduncle node: one the camera can see
                X, target = _choose_view(gh, cfg, intr, viewpoint, aim_leaf, rng, aim_jitter_deg)
                frame, anns = gh.render(X, intr, noise, rng, viewpoint=viewpoint, target_node_id=target.node_id,
                                        timestamp_s=i / 30.0)
                anns = [a for a in anns if labelled(a, cfg.annotate_min_visible)]
                if aim_leaf or any(a.extra["is_target"] for a in anns):
                    break
            extra = {"viewpoint": viewpoint, "noise": noise, "seed": int(seed), "frame_index": i,
                     "distractor_only": bool(aim_leaf and not anns), "target_kind": target.kind,
                     "target_node_id": int(target.node_id), "greenhouse_seed": gh.seed,
                     "target_N_px": [float(v) for v in intr.project(X.inverse().apply(target.N))],
                     "leaf_nodes": gh.leaf_nodes_in_view(X, intr)}
            writer.add(frame, anns, extra)
            if i < preview_frames:
                from harvest.sim.preview import write_preview

                write_preview(out / "preview" / f"{i:06d}.png", frame, anns, extra["leaf_nodes"],
                              f"{viewpoint} {noise} aimed at {target.kind} {target.node_id}")
            n_ann += len(anns)
            n_dis += int(extra["distractor_only"])
            vis_all += [a.visibility for a in anns]
            boxes += [a.bbox_xywh[2:] for a in anns if a.extra["is_target"]]
            counts[viewpoint] = counts.get(viewpoint, 0) + 1
    elapsed = time.perf_counter() - t0
    return {"out": str(out), "frames": frames, "annotations": n_ann, "seconds": elapsed,
            "seconds_per_frame": elapsed / frames, "viewpoints": counts,
            "distractor_only_frames": n_dis,
            "visible_share_UNDP": np.mean(np.array(vis_all) == 2, axis=0).tolist() if vis_all else None,
            "target_box_median_wh_px": np.median(np.array(boxes), axis=0).tolist() if boxes else None}
