"""The synthetic greenhouse's configuration (``configs/sim/*.yaml``, ``--preset``): the rows'
layout, the plants' ranges and the annotation rules, validated with clear messages, and the
plant ranges it gives :mod:`harvest.sim.plant_generator` (:meth:`SceneConfig.plant_params`)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from harvest.sim.plant import PlantParams
from harvest_core.config import ConfigModel, load_config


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
