"""Procedural high-wire tomato plants with exact centreline geometry (world frame W, z up, m).

A plant is a slightly curved near-vertical main stem (a tube, 9-14 mm diameter) carrying
*peduncle nodes* and *leaf (petiole) nodes*:

- peduncle node: a straight 6-8 mm peduncle leaves the stem axis at N at an angle
  ``alpha_up`` (angle between the peduncle and the stem above, 40-150 deg), runs straight to
  P, where it bends at a small swelling (the knuckle), then continues as the rachis that
  carries a truss of 5-10 tomatoes on short pedicels.
- leaf node: a petiole of similar thickness leaving the stem, curving down, with pairs of
  leaflets (full leaves), or a short cut stub (de-leafed lower stem). These are the
  look-alike distractors.

The truth that the generator knows is kept in :class:`PeduncleNode` and :class:`LeafNode`:
N on the stem axis where the peduncle (petiole) axis meets it, P on the peduncle axis at the
bend, the stem centreline itself (so U and D can be taken at any distance along it) and the
radii. This module holds those types and the ranges they are drawn from (:class:`PlantParams`);
:func:`harvest.sim.plant_generator.make_plant` grows a plant from them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.sim import geometry as g


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def angle_deg(a, b) -> float:
    """Angle between two vectors [deg]."""
    a, b = _unit(a), _unit(b)
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


@dataclass(frozen=True, eq=False)
class StemCurve:
    """A stem centreline: points (M, 3) [m] ordered bottom to top, with arc length (M,) [m]."""

    points: np.ndarray
    radii: np.ndarray

    @property
    def arc(self) -> np.ndarray:
        d = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(d)])

    def point_at(self, s) -> np.ndarray:
        """Centreline point(s) at arc length ``s`` [m] from the bottom (clamped to the ends)."""
        arc = self.arc
        s = np.asarray(s, dtype=float)
        return np.stack([np.interp(s, arc, self.points[:, k]) for k in range(3)], axis=-1)

    def radius_at(self, s) -> np.ndarray:
        return np.interp(s, self.arc, self.radii)

    def tangent_at(self, s: float, ds: float = 0.01) -> np.ndarray:
        """Unit upward tangent at arc length ``s``."""
        return _unit(self.point_at(s + ds) - self.point_at(s - ds))

    def s_at_height(self, z: float) -> float:
        """Arc length where the centreline reaches height ``z`` (monotonic stems)."""
        return float(np.interp(z, self.points[:, 2], self.arc))

    @property
    def length(self) -> float:
        return float(self.arc[-1])


@dataclass(frozen=True, eq=False)
class PeduncleNode:
    """A peduncle node's truth in W [m]. U and D here are the ``fixed3d`` ones (``ud_fixed_m``
    along the stem from N); :func:`harvest.sim.truth` finds the ``image80`` ones per view."""

    node_id: int
    plant_id: int
    row: int
    N: np.ndarray
    P: np.ndarray
    U: np.ndarray
    D: np.ndarray
    stem: StemCurve
    stem_s: float
    """Arc length of N along the stem [m]."""
    stem_dir: np.ndarray
    """Unit stem tangent at N, pointing up."""
    branch_dir: np.ndarray
    """Unit direction N -> P."""
    aisle_dir: np.ndarray
    """Unit horizontal direction from the row into the aisle the cameras work from."""
    stem_radius_m: float
    peduncle_radius_m: float
    ripeness: float
    """0 green .. 1 fully red."""
    n_fruits: int
    fruit_centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    fruit_radii: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kind: str = "peduncle"

    @property
    def alpha_up_deg(self) -> float:
        return angle_deg(self.P - self.N, self.U - self.N)

    @property
    def alpha_down_deg(self) -> float:
        return angle_deg(self.P - self.N, self.D - self.N)

    @property
    def peduncle_length_m(self) -> float:
        return float(np.linalg.norm(self.P - self.N))

    def ud_fixed(self, distance_m: float) -> tuple[np.ndarray, np.ndarray]:
        """U and D at ``distance_m`` along the stem axis above and below N."""
        return self.stem.point_at(self.stem_s + distance_m), self.stem.point_at(self.stem_s - distance_m)


@dataclass(frozen=True, eq=False)
class LeafNode:
    """A leaf (petiole) node, the look-alike distractor: same fields as a peduncle node where
    they make sense; P is the petiole axis point ``P`` at a peduncle-like distance from N."""

    node_id: int
    plant_id: int
    row: int
    N: np.ndarray
    P: np.ndarray
    U: np.ndarray
    D: np.ndarray
    stem: StemCurve
    stem_s: float
    stem_dir: np.ndarray
    branch_dir: np.ndarray
    aisle_dir: np.ndarray
    stem_radius_m: float
    petiole_radius_m: float
    has_leaflets: bool
    kind: str = "leaf"


@dataclass(frozen=True)
class PlantParams:
    """Ranges for the procedural plant (lengths in metres, angles in degrees)."""

    stem_diameter_m: tuple[float, float] = (0.009, 0.014)
    stem_bottom_z: float = 0.25
    stem_top_z: tuple[float, float] = (2.3, 2.6)
    stem_wobble_m: tuple[float, float] = (0.004, 0.018)
    stem_lean_deg: float = 4.0
    truss_zone_bottom_z: tuple[float, float] = (0.75, 0.95)
    truss_zone_height_m: tuple[float, float] = (0.55, 0.85)
    truss_spacing_m: tuple[float, float] = (0.17, 0.28)
    peduncle_diameter_m: tuple[float, float] = (0.006, 0.008)
    peduncle_length_m: tuple[float, float] = (0.035, 0.075)
    alpha_up_deg: tuple[float, float] = (40.0, 150.0)
    """Bounds of alpha_up, the angle at N between the peduncle and the stem above: drawn
    uniformly between them, or (``alpha_up_mean_deg`` set) from a normal truncated to them."""
    alpha_up_mean_deg: float | None = None
    alpha_up_sd_deg: float = 12.0
    node_bend_deg: tuple[float, float] = (0.0, 0.0)
    """The stem's bend at a truss node, away from the peduncle (the sympodial zigzag):
    the angle between the stem directions above and below N, 180 minus this; (0, 0) keeps
    the stem straight through N (and draws nothing). Bends alpha_up and alpha_down up by
    half of it each, so that alpha_up + alpha_down = 180 + bend."""
    leaves_between_trusses: tuple[int, int] = (1, 2)
    peduncle_azimuth_deg: tuple[float, float] = (-15.0, 30.0)
    """Horizontal peduncle direction: from the row axis, rotated this much toward the aisle."""
    bend_deg: tuple[float, float] = (25.0, 70.0)
    rachis_length_m: tuple[float, float] = (0.12, 0.22)
    fruits: tuple[int, int] = (5, 10)
    fruit_radius_m: tuple[float, float] = (0.020, 0.035)
    leaf_stub_share: float = 0.6
    """Share of leaf nodes in the truss zone that are cut stubs (de-leafed stem)."""
    petiole_diameter_m: tuple[float, float] = (0.006, 0.009)
    leaf_length_m: tuple[float, float] = (0.25, 0.42)
    leaflet_length_m: tuple[float, float] = (0.05, 0.10)
    top_leaf_zone_m: float = 0.45
    """Above the highest truss: a leafy zone without trusses (for distractor-only frames)."""


@dataclass
class Plant:
    plant_id: int
    row: int
    stem: StemCurve
    nodes: list[PeduncleNode]
    leaves: list[LeafNode]
    parts: list[g.Part]


class IdCounter:
    def __init__(self, start: int = 0):
        self.value = start

    def next(self) -> int:
        self.value += 1
        return self.value - 1
