"""The cut's tolerance model: how much position and angle error a cut leaves, from the
cutter's jaws and blade and the peduncle's diameter, for an untilted or a tilted blade.

Tolerance model (:func:`cut_margins`): the cut succeeds when the peduncle (diameter D_p)
lies inside the open jaws (gap w, capture depth c_d, blade thickness t) and the cut point
stays between ``min_cut_from_node`` and P. With a lateral position error e and a tilt
alpha of the peduncle against the blade normal, the peduncle's footprint across the gap
is ``D_p / cos(alpha) + t * tan(alpha)``; it must fit in ``w - 2 |e|``. Hence

* lateral margin (along y, no tilt)   = (w - D_p) / 2
* depth margin (along z, no tilt)     = (c_d - D_p) / 2
* along-peduncle margin (along x)     = min(cut - min_cut_from_node, |NP| - cut)
* angle margin (no position error)    = largest alpha with D_p/cos + t tan <= min(w, c_d)

Rotation about the peduncle axis itself is free (it is the sampled degree of freedom).
For a 20 mm gap and a 7 mm peduncle: 6.5 mm lateral and about 61 deg of tilt. A cut planned
with a tilted blade has used part of that: with the peduncle at ``u = (u_x, u_y, u_z)`` in K
its footprint is ``D_p / 2 * sqrt(1 + (u_y / u_x)^2) + t / 2 * |u_y / u_x|`` either side of the
axis along y (the same with u_z along z), so its margins are the gap's half width less that
(lateral), the capture depth's half less the z footprint (depth), and 61 deg less the tilt.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from harvest.robot import CutterConfig


@dataclass(frozen=True)
class CutMargins:
    """How much error the cut tolerates [mm, deg] (see the module docstring)."""

    lateral_mm: float
    depth_mm: float
    along_peduncle_mm: float
    angle_deg: float
    clearance_mm: float
    """smallest distance from arm and cutter to the obstacles at the cut pose"""

    def to_dict(self) -> dict:
        return {k: float(getattr(self, k)) for k in ("lateral_mm", "depth_mm", "along_peduncle_mm", "angle_deg",
                                                     "clearance_mm")}


@functools.lru_cache(maxsize=64)
def footprint_angle_limit(diameter: float, thickness: float, gap: float) -> float:
    """Largest tilt alpha [rad] with ``diameter / cos(alpha) + thickness * tan(alpha) <= gap``.
    (Cached: 60 bisection steps per cut pose for what is a constant of the cutter.)"""
    if diameter >= gap:
        return 0.0
    lo, hi = 0.0, math.pi / 2 - 1e-9
    for _ in range(60):
        mid = (lo + hi) / 2
        if diameter / math.cos(mid) + thickness * math.tan(mid) <= gap:
            lo = mid
        else:
            hi = mid
    return lo


def cut_margins(cutter: CutterConfig, peduncle_diameter_mm: float, cut_distance_m: float, peduncle_length_m: float,
                clearance_m: float, peduncle_in_K=None) -> CutMargins:
    """The cut's margins (module docstring); ``peduncle_in_K``: the peduncle's direction in the
    cutter frame K (default: along the blade normal, no tilt)."""
    w, cd, t, dp = cutter.blade_opening_mm, cutter.capture_depth_mm, cutter.blade_thickness_mm, peduncle_diameter_mm
    along = min(cut_distance_m * 1e3 - cutter.min_cut_from_node_mm, peduncle_length_m * 1e3 - cut_distance_m * 1e3)
    limit = math.degrees(footprint_angle_limit(dp, t, min(w, cd)))
    if peduncle_in_K is None:
        return CutMargins(lateral_mm=(w - dp) / 2, depth_mm=(cd - dp) / 2, along_peduncle_mm=along, angle_deg=limit,
                          clearance_mm=clearance_m * 1e3)
    u = np.asarray(peduncle_in_K, float) / np.linalg.norm(peduncle_in_K)
    half_y, half_z = footprint_half_widths_mm(u, dp, t)
    tilt = math.degrees(math.acos(min(1.0, abs(float(u[0])))))
    return CutMargins(lateral_mm=w / 2 - half_y, depth_mm=cd / 2 - half_z, along_peduncle_mm=along,
                      angle_deg=limit - tilt, clearance_mm=clearance_m * 1e3)


def footprint_half_widths_mm(u_K, diameter_mm: float, thickness_mm: float) -> tuple[float, float]:
    """How far [mm] a peduncle of ``diameter_mm`` whose axis runs along the unit ``u_K`` (in the
    cutter frame) reaches from its axis along y and along z where it passes through the blade
    (a plate of ``thickness_mm`` normal to x): the ellipse of the cut plus the axis's shift
    across the plate. Infinite when the peduncle lies in the blade plane."""
    ux = abs(float(u_K[0]))
    if ux < 1e-9:
        return math.inf, math.inf
    ty, tz = abs(float(u_K[1])) / ux, abs(float(u_K[2])) / ux
    r = diameter_mm / 2
    return r * math.sqrt(1 + ty * ty) + thickness_mm / 2 * ty, r * math.sqrt(1 + tz * tz) + thickness_mm / 2 * tz

