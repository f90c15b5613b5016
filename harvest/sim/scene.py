"""A synthetic greenhouse: rows of procedural tomato plants, rendered with exact truth.

World frame W: z up, metres. The harvest row (row 0) runs along +x at y = 0; the camera
works from the aisle at y < 0 (``aisle_dir = -y``). Background rows stand 0.3-1.5 m behind
it (y > 0). The floor is white film at z = 0, with heating pipes in the aisle and substrate
slabs under the rows; a wall stands far behind; rays that hit nothing see a bright sky.

``Greenhouse.generate(seed)`` builds the geometry once (deterministic for a seed);
``greenhouse.render(X_W_C, intrinsics, noise, rng)`` ray-casts one RGB-D frame and returns
the ground truth of every annotated-row peduncle node whose N projects into the image
(see :mod:`harvest.sim.truth` for the U/D definition and visibility rule).
``render_dataset`` writes a dataset folder (``harvest synth``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from harvest.sim import geometry as g
from harvest.sim.depth_noise import NOISE_MODELS, apply_depth_noise
from harvest.sim.plant import IdCounter, LeafNode, PeduncleNode, Plant, PlantParams
from harvest.sim.plant_generator import make_plant
from harvest.sim.render import Lighting, RenderOutput, SceneMesh
from harvest.sim.truth import UD_MODES, annotate_node
from harvest.sim.viewpoints import ALL_VIEWPOINTS, camera_pose_for
from harvest_core.camera import CameraIntrinsics
from harvest_core.config import ConfigModel, load_config
from harvest_core.errors import DatasetError, InputError
from harvest_core.frame import RGBDFrame
from harvest_core.transforms import Transform, rotation_from_rotvec
from perception.dataset import NodeAnnotation


class SceneConfig(ConfigModel):
    """Greenhouse layout and plant ranges (``configs/sim/*.yaml``). Lengths in metres unless
    the name says mm; angles in degrees."""

    plants_in_row: int = Field(7, ge=1, le=30)
    plant_spacing_m: tuple[float, float] = (0.25, 0.40)
    background_rows_m: list[float] = Field(default_factory=lambda: [0.4, 1.3])
    """Offsets of background rows behind the harvest row [m] (each jittered by +-0.1 m)."""
    background_plants_per_row: int = Field(11, ge=0, le=40)
    target_rows: list[int] = Field(default_factory=lambda: [0])
    """Rows the camera is aimed at (0 = the harvest row)."""
    annotate_rows: list[int] | None = None
    """Rows whose peduncle nodes are annotated; ``null`` (default): every row. A node of a
    background row looks like one of the harvest row; leaving it out would teach a detector
    that what it sees is not a node. Depth tells the rows apart (the paper's section 4.2)."""
    annotate_max_distance_m: float = Field(1.5, gt=0)
    """Nodes whose N is farther from the camera are not annotated (the paper labelled the
    nodes of the row in front, 0.5-0.8 m away)."""
    annotate_min_visible: int = Field(2, ge=0, le=4)
    """In datasets (``render_dataset``), a node is annotated when its N is visible or at least
    this many of its four keypoints are, as a person labels what they can see; 0 annotates
    every node in view, hidden or not."""
    stem_diameter_mm: tuple[float, float] = (9.0, 14.0)
    peduncle_diameter_mm: tuple[float, float] = (6.0, 8.0)
    alpha_up_deg: tuple[float, float] = (40.0, 150.0)
    """Bounds of alpha_up, the angle at N between the peduncle and the stem above [deg]."""
    alpha_up_mean_deg: float | None = None
    """``null`` (default): alpha_up uniform over ``alpha_up_deg``; a number: alpha_up normal
    with this mean and ``alpha_up_sd_deg``, truncated to ``alpha_up_deg``."""
    alpha_up_sd_deg: float = Field(12.0, gt=0)
    node_bend_deg: tuple[float, float] = (0.0, 0.0)
    """The stem's bend at each truss node, away from the peduncle (uniform in this range; the
    stem directions above and below N meet at 180 minus it): alpha_up + alpha_down = 180 +
    bend. (0, 0): straight through N."""
    peduncle_length_mm: tuple[float, float] = (35.0, 75.0)
    """N to P, the bend where the peduncle becomes the rachis."""
    truss_spacing_mm: tuple[float, float] = (170.0, 280.0)
    """Height between successive trusses of a plant (one sympodial unit)."""
    leaves_between_trusses: tuple[int, int] = (1, 2)
    """Leaf nodes (leaves or cut stubs) drawn between successive trusses."""
    fruits_per_truss: tuple[int, int] = (5, 10)
    fruit_radius_mm: tuple[float, float] = (20.0, 35.0)
    leaf_stub_share: float = Field(0.6, ge=0.0, le=1.0)
    """Share of truss-zone leaf nodes that are cut stubs (jittered +-0.2 per greenhouse)."""
    ud_mode: Literal["image80", "fixed3d"] = "image80"
    ud_image_px: float = Field(80.0, gt=0)
    """``image80``: U and D project this far from N (the paper's rule for its 1280x720 L515
    images). A camera at another resolution passes its own (``render(..., ud_image_px=)``:
    the simulated camera at 640x360 uses 40 px), so the keypoints sit at the same places."""
    ud_fixed_mm: float = Field(30.0, gt=0)
    shadows: bool = True
    pipes: bool = True

    @model_validator(mode="after")
    def _ranges(self) -> SceneConfig:
        for key in ("stem_diameter_mm", "peduncle_diameter_mm", "alpha_up_deg", "node_bend_deg",
                    "peduncle_length_mm", "truss_spacing_mm", "leaves_between_trusses", "fruits_per_truss",
                    "fruit_radius_mm"):
            lo, hi = getattr(self, key)
            if lo > hi or lo < 0:
                raise ValueError(f"{key} must be [low, high] with 0 <= low <= high, got [{lo}, {hi}]")
        if self.alpha_up_mean_deg is not None and not (
                self.alpha_up_deg[0] <= self.alpha_up_mean_deg <= self.alpha_up_deg[1]):
            raise ValueError(f"alpha_up_mean_deg {self.alpha_up_mean_deg} lies outside alpha_up_deg "
                             f"{list(self.alpha_up_deg)}")
        if self.node_bend_deg[1] > 40.0:
            raise ValueError(f"node_bend_deg above 40 deg is no high-wire stem, got {list(self.node_bend_deg)}")
        if self.truss_spacing_mm[0] < 100.0:
            raise ValueError(f"truss_spacing_mm below 100 mm leaves no room between trusses, got "
                             f"{list(self.truss_spacing_mm)}")
        return self

    def annotates(self, row: int) -> bool:
        """Whether the nodes of ``row`` are annotated (``annotate_rows``)."""
        return self.annotate_rows is None or row in self.annotate_rows

    def plant_params(self) -> PlantParams:
        return replace(
            PlantParams(),
            stem_diameter_m=tuple(v / 1000 for v in self.stem_diameter_mm),
            peduncle_diameter_m=tuple(v / 1000 for v in self.peduncle_diameter_mm),
            alpha_up_deg=tuple(self.alpha_up_deg),
            alpha_up_mean_deg=self.alpha_up_mean_deg,
            alpha_up_sd_deg=self.alpha_up_sd_deg,
            node_bend_deg=tuple(self.node_bend_deg),
            peduncle_length_m=tuple(v / 1000 for v in self.peduncle_length_mm),
            truss_spacing_m=tuple(v / 1000 for v in self.truss_spacing_mm),
            leaves_between_trusses=tuple(self.leaves_between_trusses),
            fruits=tuple(self.fruits_per_truss),
            fruit_radius_m=tuple(v / 1000 for v in self.fruit_radius_mm),
            leaf_stub_share=self.leaf_stub_share,
        )


def load_scene_config(name_or_path: str | Path | None) -> SceneConfig:
    if name_or_path is None:
        return SceneConfig()
    return load_config(SceneConfig, name_or_path, "sim")


@dataclass
class Greenhouse:
    """Plants, nodes and scenery of one synthetic greenhouse (see the module docstring)."""

    seed: int
    config: SceneConfig
    plants: list[Plant]
    scenery: list[g.Part]
    extra_parts: list[g.Part] = field(default_factory=list)
    _mesh: SceneMesh | None = field(default=None, repr=False)
    _rays: dict = field(default_factory=dict, repr=False)

    # construction -------------------------------------------------------------
    @classmethod
    def generate(cls, seed: int, config: SceneConfig | None = None) -> Greenhouse:
        cfg = config or SceneConfig()
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
        prm = cfg.plant_params()
        # foliage density varies between greenhouses (de-leafing practice)
        prm = replace(prm, leaf_stub_share=float(np.clip(prm.leaf_stub_share + rng.uniform(-0.2, 0.2), 0.0, 1.0)))
        ids = IdCounter(0)
        plants: list[Plant] = []
        row_axis = np.array([1.0, 0.0, 0.0])
        ud = cfg.ud_fixed_mm / 1000
        # harvest row
        gaps = rng.uniform(*cfg.plant_spacing_m, size=cfg.plants_in_row - 1)
        xs = np.concatenate([[0.0], np.cumsum(gaps)])
        xs = xs - xs.mean() + rng.uniform(-0.05, 0.05)
        for x in xs:
            base = (x, rng.normal(0, 0.015))
            plants.append(make_plant(rng, len(plants), 0, base, np.array([0.0, -1.0, 0.0]), row_axis, prm, ids, ud))
        # background rows
        for r, off in enumerate(cfg.background_rows_m, start=1):
            y = off + rng.uniform(-0.1, 0.1)
            n = cfg.background_plants_per_row
            bx = np.linspace(-1.9, 1.9, n) + rng.uniform(-0.1, 0.1, n) if n else []
            aisle = np.array([0.0, 1.0 if r % 2 else -1.0, 0.0])
            for x in bx:
                plants.append(make_plant(rng, len(plants), r, (x, y + rng.normal(0, 0.02)), aisle, row_axis,
                                         prm, ids, ud, detail=False))
        scenery = _scenery(rng, cfg)
        return cls(int(seed), cfg, plants, scenery)

    @property
    def nodes(self) -> list[PeduncleNode]:
        return [n for p in self.plants for n in p.nodes]

    @property
    def distractors(self) -> list[LeafNode]:
        return [n for p in self.plants for n in p.leaves]

    def node(self, node_id: int) -> PeduncleNode | LeafNode:
        for n in self.nodes + self.distractors:
            if n.node_id == node_id:
                return n
        raise InputError(f"no node with id {node_id} in this greenhouse")

    @property
    def mesh(self) -> SceneMesh:
        """The merged mesh and its ray-casting scene (built on first use, then reused)."""
        if self._mesh is None:
            parts = [p for plant in self.plants for p in plant.parts] + self.scenery + self.extra_parts
            self._mesh = SceneMesh(parts)
        return self._mesh

    def add_sphere(self, center_W, radius_m: float, albedo=(0.1, 0.25, 0.05)) -> None:
        """Put an extra sphere (an ``OBSTACLE``) into the scene, e.g. to occlude a keypoint."""
        self.extra_parts.append(g.make_part(g.sphere(center_W, radius_m, resolution=16), albedo, g.OBSTACLE))
        self._mesh = None

    def leaf_nodes_in_view(self, X_W_C: Transform, intrinsics: CameraIntrinsics) -> list[dict]:
        """Leaf (petiole) nodes of the annotated rows whose N projects into the image within
        ``annotate_max_distance_m``: ``{"node_id", "N_px": [u, v], "visibility": 1|2, "has_leaflets"}``
        (2 when the first surface on the ray to N is the node's own stem or petiole)."""
        X_C_W = X_W_C.inverse()
        found = []
        for lf in self.distractors:
            if not self.config.annotates(lf.row):
                continue
            p = X_C_W.apply(lf.N)
            if p[2] <= 1e-3 or np.linalg.norm(p) > self.config.annotate_max_distance_m:
                continue
            uv = intrinsics.project(p)
            if not intrinsics.contains(uv)[0]:
                continue
            found.append((lf, uv))
        if not found:
            return []
        label, owner, _ = self.mesh.first_hit(X_W_C.translation, np.array([lf.N for lf, _ in found]))
        out = []
        for (lf, uv), lab, own in zip(found, label, owner):
            mine = (lab in (g.STEM, g.TWINE, g.CLIP) and own == lf.plant_id) or (lab == g.PETIOLE and own == lf.node_id)
            out.append({"node_id": int(lf.node_id), "N_px": [float(uv[0]), float(uv[1])],
                        "visibility": 2 if mine else 1, "has_leaflets": bool(lf.has_leaflets)})
        return out

    # rendering ----------------------------------------------------------------
    def _ray_dirs(self, intrinsics: CameraIntrinsics) -> np.ndarray:
        if intrinsics not in self._rays:
            self._rays[intrinsics] = intrinsics.ray_directions().astype(np.float32)
        return self._rays[intrinsics]

    def render_full(self, X_W_C: Transform, intrinsics: CameraIntrinsics, noise: str = "l515",
                    rng: np.random.Generator | None = None, *, ud_mode: str | None = None,
                    viewpoint: str | None = None, target_node_id: int | None = None,
                    lighting: Lighting | None = None, timestamp_s: float = 0.0,
                    ud_image_px: float | None = None) -> tuple[RGBDFrame, list[NodeAnnotation], RenderOutput]:
        """As :meth:`render`, also returning the exact per-pixel render (ideal depth, labels)."""
        if noise not in NOISE_MODELS:
            raise InputError(f"unknown noise model {noise!r}; use one of {', '.join(NOISE_MODELS)}")
        mode = ud_mode or self.config.ud_mode
        if mode not in UD_MODES:
            raise InputError(f"unknown ud_mode {mode!r}; use one of {', '.join(UD_MODES)}")
        rng = rng if rng is not None else np.random.default_rng(0)
        light = lighting or Lighting.random(rng, shadows=self.config.shadows)
        mesh = self.mesh
        out = mesh.render(X_W_C, intrinsics, light, rng, self._ray_dirs(intrinsics))
        depth = apply_depth_noise(out.depth_m, noise, intrinsics, rng, albedo=out.albedo_lum,
                                  cos_incidence=out.cos_incidence)
        frame = RGBDFrame(out.color, depth.astype(np.float32), intrinsics, timestamp_s, X_W_C)
        anns = []
        for node in self.nodes:
            if not self.config.annotates(node.row):
                continue
            ann = annotate_node(node, X_W_C, intrinsics, mesh, mode,
                                self.config.ud_image_px if ud_image_px is None else ud_image_px,
                                self.config.ud_fixed_mm / 1000, viewpoint, node.node_id == target_node_id)
            if ann is not None and ann.extra["distance_m"] <= self.config.annotate_max_distance_m:
                anns.append(ann)
        return frame, anns, out

    def render(self, X_W_C: Transform, intrinsics: CameraIntrinsics, noise: str = "l515",
               rng: np.random.Generator | None = None, **kwargs) -> tuple[RGBDFrame, list[NodeAnnotation]]:
        """One RGB-D frame seen from ``X_W_C`` and the truth of the nodes in it.

        noise: ``l515``, ``d435`` or ``ideal`` (see :mod:`harvest.sim.depth_noise`).
        rng:   drives lighting, image noise and depth noise (same state -> same frame).
        Keyword options: ``ud_mode`` (``image80``/``fixed3d``, default from the config),
        ``viewpoint`` (label stored on every annotation), ``target_node_id`` (sets
        ``is_target``), ``lighting``, ``timestamp_s``, ``ud_image_px`` (``image80``'s distance
        [px] in this image; default from the config, 80 px for 1280x720).
        Depth is Z in the camera frame [m], float32, 0 = no data.

        Truth per node (see :mod:`harvest.sim.truth`): N where the peduncle axis meets the
        stem axis, P at the peduncle's bend, U/D on the stem axis either ``image80`` (their
        projections 80 px from N's, the paper's annotation rule; default) or ``fixed3d``
        (30 mm of stem from N); 2D keypoints are their projections, visibility 2/1 by a ray
        to each 3D keypoint (own stem/peduncle first or not), 0 outside the image.
        """
        frame, anns, _ = self.render_full(X_W_C, intrinsics, noise, rng, **kwargs)
        return frame, anns


def _scenery(rng: np.random.Generator, cfg: SceneConfig) -> list[g.Part]:
    # floor: white film (most common), concrete, or black ground cover
    floor = [np.array([0.62, 0.62, 0.6]), np.array([0.33, 0.33, 0.31]), np.array([0.07, 0.07, 0.07])][
        int(rng.choice(3, p=[0.6, 0.25, 0.15]))]
    slab = np.array([0.7, 0.7, 0.68]) if rng.random() < 0.7 else np.array([0.1, 0.1, 0.1])
    parts = [
        g.make_part(g.quad((-8.0, -4.0, 0.0), (16.0, 0.0, 0.0), (0.0, 12.0, 0.0)),
                    floor * rng.uniform(0.85, 1.1), g.GROUND),
        g.make_part(g.quad((-8.0, 7.0, 0.0), (0.0, 0.0, 5.0), (16.0, 0.0, 0.0)),
                    np.array([0.55, 0.57, 0.58]) * rng.uniform(0.6, 1.1), g.WALL),
    ]
    for y in [0.0] + list(cfg.background_rows_m):
        parts.append(g.make_part(g.box((0.0, y, 0.05), (14.0, 0.22, 0.1)), slab, g.GROUND))
    if cfg.pipes:
        for y in (-0.55, -1.1):
            pts = np.array([[-8.0, y, 0.12], [8.0, y, 0.12]])
            parts.append(g.make_part(g.tube(pts, 0.0255, sides=16), (0.5, 0.5, 0.52), g.PIPE, gloss=0.6))
    return parts


# datasets ---------------------------------------------------------------------------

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
