"""Growing one procedural plant (:func:`make_plant`): the stem, its trusses (peduncle, knuckle,
rachis, fruits, calyces), the leaf nodes (cut stubs and full leaves), the twine and the stem
clips, as mesh parts with the truth of each node (:mod:`harvest.sim.plant`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from harvest.sim import geometry as g
from harvest.sim.plant import IdCounter, LeafNode, PeduncleNode, Plant, PlantParams, StemCurve, _unit


def ripeness_color(ripeness: float, rng: np.random.Generator) -> np.ndarray:
    """Linear-RGB albedo of a tomato: green -> breaker -> orange -> red, with slight variation."""
    stops = np.array([
        [0.16, 0.32, 0.06],  # mature green
        [0.40, 0.42, 0.10],  # breaker
        [0.62, 0.28, 0.04],  # orange
        [0.55, 0.05, 0.03],  # red
    ])
    x = np.clip(ripeness, 0.0, 1.0) * (len(stops) - 1)
    i = min(int(x), len(stops) - 2)
    c = stops[i] * (1 - (x - i)) + stops[i + 1] * (x - i)
    return np.clip(c * rng.uniform(0.85, 1.15) * rng.uniform(0.93, 1.07, 3), 0.0, 1.0)


def _green(rng, base=(0.10, 0.22, 0.05), spread=0.15) -> np.ndarray:
    b = np.asarray(base) * rng.uniform(1 - spread, 1 + spread)
    return np.clip(b * rng.uniform(0.9, 1.1, 3), 0.0, 1.0)


def make_stem(rng: np.random.Generator, base_xy, prm: PlantParams, z_bottom: float | None = None) -> StemCurve:
    z0 = prm.stem_bottom_z if z_bottom is None else z_bottom
    z1 = rng.uniform(*prm.stem_top_z)
    z = np.arange(z0, z1, 0.012)
    lean = np.radians(rng.uniform(0, prm.stem_lean_deg))
    lean_az = rng.uniform(0, 2 * np.pi)
    amp = rng.uniform(*prm.stem_wobble_m, size=2)
    lam = rng.uniform(0.5, 1.4, size=2)
    ph = rng.uniform(0, 2 * np.pi, size=2)
    zc = z - z0
    x = base_xy[0] + np.tan(lean) * np.cos(lean_az) * zc + amp[0] * np.sin(2 * np.pi * zc / lam[0] + ph[0])
    y = base_xy[1] + np.tan(lean) * np.sin(lean_az) * zc + amp[1] * np.sin(2 * np.pi * zc / lam[1] + ph[1])
    pts = np.column_stack([x, y, z])
    r0 = rng.uniform(*prm.stem_diameter_m) / 2
    radii = r0 * (1.08 - 0.2 * (z - z0) / (z1 - z0))
    return StemCurve(pts, radii)


def _branch_direction(stem_dir, azimuth_dir, alpha_deg) -> np.ndarray:
    """Unit direction at ``alpha_deg`` from the stem tangent, leaning toward ``azimuth_dir``."""
    h = azimuth_dir - (azimuth_dir @ stem_dir) * stem_dir
    h = _unit(h)
    a = np.radians(alpha_deg)
    return _unit(np.cos(a) * stem_dir + np.sin(a) * h)


def _hanging_curve(start, direction, length, gravity: float, n: int = 12) -> np.ndarray:
    """Points of a curve leaving ``start`` along ``direction``, bending down under gravity."""
    pts = [np.asarray(start, float)]
    d = _unit(direction)
    step = length / (n - 1)
    for _ in range(n - 1):
        d = _unit(d + np.array([0.0, 0.0, -gravity]) * step / max(length, 1e-6) * 3.0)
        pts.append(pts[-1] + d * step)
    return np.array(pts)


def make_plant(rng: np.random.Generator, plant_id: int, row: int, base_xy, aisle_dir, row_axis,
               prm: PlantParams, ids: IdCounter, ud_fixed_m: float = 0.03,
               detail: bool = True) -> Plant:
    """One plant: stem, peduncle nodes with trusses, leaf nodes (stubs and full leaves)."""
    aisle_dir = _unit(aisle_dir)
    row_axis = _unit(row_axis)
    stem = make_stem(rng, base_xy, prm)
    stem_color = _green(rng, (0.16, 0.26, 0.08), 0.12)
    sides = 14 if detail else 8
    parts: list[g.Part] = [g.make_part(g.tube(stem.points, stem.radii, sides=sides), stem_color, g.STEM, plant_id)]
    nodes: list[PeduncleNode] = []
    leaves: list[LeafNode] = []

    zb = rng.uniform(*prm.truss_zone_bottom_z)
    zt = zb + rng.uniform(*prm.truss_zone_height_m)
    truss_z = []
    z = zb
    while z <= zt:
        truss_z.append(z)
        z += rng.uniform(*prm.truss_spacing_m)
    z_top_stem = stem.points[-1, 2]
    # leaves: between trusses and in the top zone
    leaf_z = []
    for a, b in zip(truss_z[:-1], truss_z[1:]):
        for _ in range(rng.integers(prm.leaves_between_trusses[0], prm.leaves_between_trusses[1] + 1)):
            leaf_z.append((rng.uniform(a + 0.04, b - 0.04), rng.random() < prm.leaf_stub_share))
    leaf_z.append((truss_z[0] - rng.uniform(0.05, 0.12), True))
    ztop0 = truss_z[-1] + 0.12
    zl = ztop0
    while zl < min(z_top_stem - 0.1, truss_z[-1] + prm.top_leaf_zone_m + 0.4):
        leaf_z.append((zl, False))
        zl += rng.uniform(0.08, 0.16)

    n_trusses = len(truss_z)
    bent = prm.node_bend_deg[1] > 0
    for k, zn in enumerate(truss_z):
        s_n = stem.s_at_height(zn)
        N = stem.point_at(s_n)
        t = stem.tangent_at(s_n)
        r_stem = float(stem.radius_at(s_n))
        side = 1.0 if rng.random() < 0.5 else -1.0
        az = np.radians(rng.uniform(*prm.peduncle_azimuth_deg))
        horiz = np.cos(az) * side * row_axis + np.sin(az) * aisle_dir
        alpha = _draw_alpha_up(rng, prm)
        if bent:  # the stem bends at N away from the peduncle; alpha_up is measured to the stem above
            bend = rng.uniform(*prm.node_bend_deg)
            gap = min([abs(zn - z2) for z2 in truss_z if z2 != zn] or [0.2])
            toward = horiz - (horiz @ t) * t  # N bulges toward the peduncle, U and D lie back from it
            stem = _bend_stem(stem, zn, np.array([toward[0], toward[1], 0.0]), bend, min(0.085, 0.5 * gap))
            s_n = stem.s_at_height(zn)
            N = stem.point_at(s_n)
            t = stem.tangent_at(s_n)
            r_stem = float(stem.radius_at(s_n))
            alpha -= bend / 2
        d = _branch_direction(t, horiz, alpha)
        L = rng.uniform(*prm.peduncle_length_m)
        P = N + L * d
        r_ped = rng.uniform(*prm.peduncle_diameter_m) / 2
        ripeness = float(np.clip(1.0 - k / max(n_trusses - 1, 1) + rng.normal(0, 0.15), 0.0, 1.0))
        node_id = ids.next()
        ped_color = _green(rng, (0.20, 0.30, 0.09), 0.12)
        ped_pts = np.linspace(N, P, 6)
        parts.append(g.make_part(g.tube(ped_pts, r_ped, sides=10 if detail else 6, caps=False), ped_color,
                                 g.PEDUNCLE, node_id))
        parts.append(g.make_part(g.sphere(P, r_ped * 1.25, resolution=6), ped_color * 0.95, g.KNUCKLE, node_id))
        # rachis: bends at P, away from the stem and down
        horiz_d = d - (d @ np.array([0, 0, 1.0])) * np.array([0, 0, 1.0])
        horiz_d = _unit(horiz_d) if np.linalg.norm(horiz_d) > 1e-6 else horiz
        bend = np.radians(rng.uniform(*prm.bend_deg))
        # rotate d toward straight down by the bend angle, but keep some outward run
        down = np.array([0.0, 0.0, -1.0])
        d2 = _unit(np.cos(bend) * d + np.sin(bend) * _unit(down - (down @ d) * d + 1e-9 * horiz_d))
        d2 = _unit(d2 + 0.3 * horiz_d)
        rl = rng.uniform(*prm.rachis_length_m)
        rachis = _hanging_curve(P, d2, rl, gravity=rng.uniform(0.3, 1.0), n=10)
        r_rach = r_ped * 0.8
        rach_parts = [g.make_part(g.tube(rachis, np.linspace(r_rach, r_rach * 0.6, len(rachis)),
                                         sides=8 if detail else 5), ped_color, g.RACHIS, node_id)]
        nf = int(rng.integers(prm.fruits[0], prm.fruits[1] + 1))
        fr_base = rng.uniform(*prm.fruit_radius_m)
        arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(rachis, axis=0), axis=1))])
        centers, radii = [], []
        fruit_parts = []
        calyx_parts = []
        perp = _unit(np.cross(d2, np.array([0, 0, 1.0])) + 1e-9)
        for f in range(nf):
            sf = arc[-1] * (0.3 + 0.7 * f / max(nf - 1, 1))
            q = np.array([np.interp(sf, arc, rachis[:, c]) for c in range(3)])
            rad = fr_base * rng.uniform(0.85, 1.1) * (1.0 - 0.15 * f / max(nf - 1, 1))
            sgn = 1.0 if f % 2 == 0 else -1.0
            out = _unit(sgn * perp * rng.uniform(0.6, 1.0) + np.array([0, 0, -0.6]) + rng.normal(0, 0.2, 3))
            ped_len = rng.uniform(0.012, 0.022)
            top = q + out * ped_len
            flat = rng.uniform(0.82, 0.95)
            c = top + np.array([0, 0, -rad * flat]) + out * rad * 0.6
            # keep fruits of one truss from merging too much
            for c2, r2 in zip(centers, radii):
                dv = c - c2
                dist = np.linalg.norm(dv)
                if dist < 0.85 * (rad + r2):
                    c = c2 + _unit(dv + 1e-6 * out) * 0.85 * (rad + r2)
            # and clear of the main stem (push horizontally away from its axis)
            if stem.points[0, 2] < c[2] < stem.points[-1, 2]:
                axis_pt = stem.point_at(stem.s_at_height(c[2]))
                off = c - axis_pt
                off[2] = 0.0
                clear = rad + float(stem.radius_at(stem.s_at_height(c[2]))) + 0.003
                if np.linalg.norm(off) < clear:
                    dirn = _unit(off + 1e-6 * horiz_d) if np.linalg.norm(off) > 1e-9 else horiz_d
                    c = axis_pt + np.array([dirn[0], dirn[1], 0.0]) / max(np.linalg.norm(dirn[:2]), 1e-9) * clear
                    c[2] = axis_pt[2]
            top = c + np.array([0, 0, rad * flat * 0.9])
            centers.append(c)
            radii.append(rad)
            tilt = g.any_perpendicular(np.array([0, 0, 1.0])) * rng.normal(0, 0.15)
            rot = _rotvec(tilt + np.array([0, 0, rng.uniform(0, 2 * np.pi)]))
            col = ripeness_color(float(np.clip(ripeness + rng.normal(0, 0.08), 0, 1)), rng)
            fruit_parts.append(g.make_part(
                g.ellipsoid(c, (rad, rad, rad * flat), rot, resolution=10 if detail else 6,
                            lobes=int(rng.integers(4, 7)), lobe_amplitude=rng.uniform(0.0, 0.04),
                            phase=rng.uniform(0, 6.3)), col, g.FRUIT, node_id, gloss=rng.uniform(0.5, 1.0)))
            rach_parts.append(g.make_part(g.tube(np.linspace(q, top, 3), 0.0016, sides=5, caps=False),
                                          ped_color, g.RACHIS, node_id))
            calyx_top = c + np.array([0, 0, rad * flat * 0.97])
            calyx_parts.append(g.make_part(
                g.ellipsoid(calyx_top, (rad * 0.38, rad * 0.38, rad * 0.07), rot, resolution=6,
                            lobes=5, lobe_amplitude=0.45, phase=rng.uniform(0, 6.3)),
                _green(rng, (0.08, 0.18, 0.04)), g.CALYX, node_id))
        parts.append(g.merge_parts(rach_parts))
        parts.append(g.merge_parts(fruit_parts))
        parts.append(g.merge_parts(calyx_parts))
        U, D = stem.point_at(s_n + ud_fixed_m), stem.point_at(s_n - ud_fixed_m)
        nodes.append(PeduncleNode(node_id, plant_id, row, N, P, U, D, stem, s_n, t, d, aisle_dir, r_stem, r_ped,
                                  ripeness, nf, np.array(centers), np.array(radii)))

    if bent:  # the nodes and the stem's tube on the stem with every node's bend
        parts[0] = g.make_part(g.tube(stem.points, stem.radii, sides=sides), stem_color, g.STEM, plant_id)
        nodes = [replace(n, stem=stem) for n in nodes]
    for zl, stub in leaf_z:
        if zl < stem.points[0, 2] + 0.05 or zl > z_top_stem - 0.05:
            continue
        s_n = stem.s_at_height(zl)
        N = stem.point_at(s_n)
        t = stem.tangent_at(s_n)
        az = rng.uniform(0, 2 * np.pi)
        horiz = np.cos(az) * row_axis + np.sin(az) * aisle_dir
        if not stub and rng.random() < 0.6:  # leaves are trained into the aisles
            horiz = _unit(0.5 * horiz + aisle_dir * (1 if rng.random() < 0.5 else -1))
        alpha = rng.uniform(35, 80) if not stub else rng.uniform(40, 110)
        d = _branch_direction(t, horiz, alpha)
        r_pet = rng.uniform(*prm.petiole_diameter_m) / 2
        node_id = ids.next()
        color = _green(rng, (0.15, 0.27, 0.08), 0.12)
        if stub:
            L = rng.uniform(0.025, 0.07)
            pts = np.linspace(N, N + L * d, 5)
            parts.append(g.make_part(g.tube(pts, np.linspace(r_pet, r_pet * 0.9, 5), sides=10 if detail else 6),
                                     color, g.PETIOLE, node_id))
            P = N + min(L, 0.05) * d
        else:
            L = rng.uniform(*prm.leaf_length_m)
            pts = _hanging_curve(N, d, L, gravity=rng.uniform(0.5, 1.4), n=14)
            parts.append(g.make_part(g.tube(pts, np.linspace(r_pet, r_pet * 0.4, len(pts)),
                                            sides=8 if detail else 5), color, g.PETIOLE, node_id))
            arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            P = np.array([np.interp(0.05, arc, pts[:, c]) for c in range(3)])
            leaflet_parts = []
            n_pairs = int(rng.integers(2, 5))
            leaf_col = _green(rng, (0.07, 0.17, 0.04), 0.2)
            for k in range(n_pairs + 1):
                sa = arc[-1] * (0.3 + 0.7 * k / n_pairs)
                q = np.array([np.interp(sa, arc, pts[:, c]) for c in range(3)])
                i = min(int(np.searchsorted(arc, sa)), len(pts) - 1)
                tang = _unit(pts[min(i + 1, len(pts) - 1)] - pts[max(i - 1, 0)])
                across = _unit(np.cross(tang, np.array([0, 0, 1.0])) + 1e-9)
                for sgn in ((1.0, -1.0) if k < n_pairs else (0.0,)):
                    ax = _unit(tang * (1.0 if sgn == 0 else 0.5) + sgn * across + rng.normal(0, 0.15, 3))
                    ll = rng.uniform(*prm.leaflet_length_m) * (1.2 if sgn == 0 else 1.0)
                    leaflet_parts.append(g.make_part(
                        g.leaflet(q, ax, np.cross(np.array([0, 0, 1.0]), ax) + 1e-9, ll, ll * rng.uniform(0.4, 0.6),
                                  droop=rng.uniform(0.05, 0.35), cup=rng.uniform(0.0, 0.15),
                                  nu=11 if detail else 4, nv=5 if detail else 3,
                                  serration=rng.uniform(0.1, 0.25) if detail else 0.0),
                        np.clip(leaf_col * rng.uniform(0.85, 1.15), 0, 1), g.LEAFLET, node_id))
            parts.append(g.merge_parts(leaflet_parts))
        U, D = stem.point_at(s_n + ud_fixed_m), stem.point_at(s_n - ud_fixed_m)
        leaves.append(LeafNode(node_id, plant_id, row, N, P, U, D, stem, s_n, t, _unit(P - N), aisle_dir,
                               float(stem.radius_at(s_n)), r_pet, not stub))
    parts += _twine_and_clips(rng, stem, [n.N[2] for n in nodes] + [lf.N[2] for lf in leaves], plant_id, detail)
    return Plant(plant_id, row, stem, nodes, leaves, parts)


def _draw_alpha_up(rng: np.random.Generator, prm: PlantParams) -> float:
    """alpha_up [deg]: uniform over ``prm.alpha_up_deg``, or normal (``alpha_up_mean_deg``,
    ``alpha_up_sd_deg``) truncated to it (redrawn until inside)."""
    lo, hi = prm.alpha_up_deg
    if prm.alpha_up_mean_deg is None:
        return rng.uniform(lo, hi)
    for _ in range(1000):
        a = rng.normal(prm.alpha_up_mean_deg, prm.alpha_up_sd_deg)
        if lo <= a <= hi:
            return float(a)
    return float(np.clip(prm.alpha_up_mean_deg, lo, hi))


def _bend_stem(stem: StemCurve, z_node: float, toward_xy, bend_deg: float, half_width_m: float) -> StemCurve:
    """The stem with a kink of ``bend_deg`` at height ``z_node``: the centreline within
    ``half_width_m`` (vertically) of it is pushed toward ``toward_xy`` (horizontal) as a tent
    whose apex is N, so the stem above and below N each turn by half the bend. A vertex is
    put at the apex (the nearest one moved there, or a new one)."""
    pts, radii = stem.points.copy(), stem.radii.copy()
    z = pts[:, 2]
    apex = np.array([np.interp(z_node, z, pts[:, c]) for c in range(3)])
    j = int(np.argmin(np.abs(z - z_node)))
    if abs(z[j] - z_node) < 0.003:
        pts[j] = apex
    else:
        i = int(np.searchsorted(z, z_node))
        pts = np.insert(pts, i, apex, axis=0)
        radii = np.insert(radii, i, np.interp(z_node, z, radii))
    u = np.asarray(toward_xy, float)
    u = u / np.linalg.norm(u)
    height = half_width_m * np.tan(np.radians(bend_deg) / 2)
    w = np.clip(1.0 - np.abs(pts[:, 2] - z_node) / half_width_m, 0.0, 1.0)
    return StemCurve(pts + height * w[:, None] * u[None, :], radii)


def _twine_and_clips(rng: np.random.Generator, stem: StemCurve, node_z: list[float], plant_id: int,
                     detail: bool) -> list[g.Part]:
    """The support twine winding loosely around the stem up to the crop wire, and stem clips."""
    parts = []
    r_tw = rng.uniform(0.0008, 0.0013)
    pitch = rng.uniform(0.25, 0.45)
    phase = rng.uniform(0, 2 * np.pi)
    z0, z1 = stem.points[0, 2], stem.points[-1, 2]
    z = np.arange(z0, z1, 0.01)
    s = np.interp(z, stem.points[:, 2], stem.arc)
    ang = 2 * np.pi * (z - z0) / pitch + phase
    off = (stem.radius_at(s) + r_tw * 0.8)[:, None] * np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(z)])
    pts = stem.point_at(s) + off
    top = pts[-1]
    pts = np.vstack([pts, top + np.array([0.0, 0.0, 3.3 - top[2]])])
    color = np.array([0.75, 0.74, 0.68]) if rng.random() < 0.7 else np.array([0.08, 0.08, 0.08])
    parts.append(g.make_part(g.tube(pts, r_tw, sides=6 if detail else 4, caps=False), color * rng.uniform(0.85, 1.1),
                             g.TWINE, plant_id))
    clip_color = [np.array([0.8, 0.8, 0.75]), np.array([0.7, 0.6, 0.1]), np.array([0.15, 0.3, 0.6])][int(rng.integers(3))]
    zc = z0 + rng.uniform(0.15, 0.35)
    clips = []
    while zc < z1 - 0.1:
        if all(abs(zc - zn) > 0.05 for zn in node_z):
            sc = stem.s_at_height(zc)
            c = stem.point_at(sc)
            t = stem.tangent_at(sc)
            n1 = g.any_perpendicular(t)
            n2 = np.cross(t, n1)
            rr = float(stem.radius_at(sc)) + 0.0025
            th = np.linspace(0, 2 * np.pi, 13)
            ring = c + rr * (np.cos(th)[:, None] * n1 + np.sin(th)[:, None] * n2)
            clips.append(g.make_part(g.tube(ring, 0.0018, sides=5, caps=False), clip_color, g.CLIP, plant_id, gloss=0.3))
        zc += rng.uniform(0.3, 0.5)
    if clips:
        parts.append(g.merge_parts(clips))
    return parts


def _rotvec(w) -> np.ndarray:
    from harvest_core.transforms import rotation_from_rotvec

    return rotation_from_rotvec(w)
