"""A synthetic greenhouse: rows of procedural tomato plants, rendered with exact truth.

World frame W: z up, metres. The harvest row (row 0) runs along +x at y = 0; the camera
works from the aisle at y < 0 (``aisle_dir = -y``). Background rows stand 0.3-1.5 m behind
it (y > 0). The floor is white film at z = 0, with heating pipes in the aisle and substrate
slabs under the rows; a wall stands far behind; rays that hit nothing see a bright sky.

``Greenhouse.generate(seed)`` builds the geometry once (deterministic for a seed);
``greenhouse.render(X_W_C, intrinsics, noise, rng)`` ray-casts one RGB-D frame and returns
the ground truth of every annotated-row peduncle node whose N projects into the image
(see :mod:`harvest.sim.truth` for the U/D definition and visibility rule).
Its configuration is :class:`harvest.sim.scene_config.SceneConfig`;
:func:`harvest.sim.synth_dataset.render_dataset` writes a dataset folder (``harvest synth``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from harvest.sim import geometry as g
from harvest.sim.depth_noise import NOISE_MODELS, apply_depth_noise
from harvest.sim.plant import IdCounter, LeafNode, PeduncleNode, Plant
from harvest.sim.plant_generator import make_plant
from harvest.sim.render import Lighting, RenderOutput, SceneMesh
from harvest.sim.scene_config import SceneConfig
from harvest.sim.truth import UD_MODES, annotate_node
from harvest_core.camera import CameraIntrinsics
from harvest_core.errors import InputError
from harvest_core.frame import RGBDFrame
from harvest_core.transforms import Transform
from perception.dataset import NodeAnnotation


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
