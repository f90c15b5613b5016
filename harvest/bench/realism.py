"""How close the synthetic images are to the published sensor and paper figures, with the gaps named.

Compares, per plant preset (``--presets``, default ``default,paper``):

- **depth noise against range**: the ``l515`` and ``d435`` models on a flat, bright target
  facing the camera at 0.5 / 0.65 / 0.8 / 1.0 m, against ``shared/reference/facts.md``
  (L515: 2.5 mm at 1 m on bright targets; D435: Z^2 * 0.08 / (f * B), 0.9 / 1.5 / 2.3 mm at
  0.5 / 0.65 / 0.8 m);
- **dark and oblique surfaces**: the L515 model's sigma and dropout at 0.65 m against albedo
  and incidence angle (published: "worse on dark / oblique plant surfaces", no number);
- **rendered scenes** (L515 noise, 1280x720, camera 0.5-0.8 m from the aimed-at node, the
  viewpoints cycling V1..V5 and random): inside the aimed-at node's box, per surface (stem,
  peduncle, fruit, leaf), the share of pixels with depth and the depth error (robust sigma
  against the exact depth, and the share off by more than 1 cm: flying pixels); the share of
  aimed-at nodes whose depth suffices for the paper's 3D stage on true keypoints (the paper:
  134 of 145 test images, 92 %);
- **colour**: per frame mean luminance, RMS contrast and mean saturation, their spread over
  the frames (5th-95th percentile over the median) against the ranges of the paper's
  augmentations (brightness 0.8-1.5, contrast 0.6-1.3, saturation 0.8-1.4: what its authors
  expected real images to vary by; no statistics of the real images are published);
- **node boxes**: the aimed-at node's box (truth: the stem U..D and the peduncle N..P, padded
  by their radii and 4 px) at 0.5-0.8 m in 1280x720 against the paper's "about 200 px high
  and 140 px wide".

Every row gives the published figure, the synthetic one and the gap in words.
"""

from __future__ import annotations

import numpy as np

from harvest.bench.common import BenchResult, Table

HELP = "realism of the synthetic images: depth noise, dropout, colour spread and node box sizes vs published figures"

RANGES_M = (0.5, 0.65, 0.8, 1.0)
D435_PUBLISHED_MM = {0.5: 0.9, 0.65: 1.5, 0.8: 2.3}
L515_PUBLISHED_MM = {1.0: 2.5}
PAPER_BOX_WH_PX = (140.0, 200.0)
PAPER_USABLE_3D = (134, 145)
AUGMENT = {"brightness": (0.8, 1.5), "contrast": (0.6, 1.3), "saturation": (0.8, 1.4)}
VIEWS = ("V1", "V2", "V3", "V4", "V5", "random")


def add_arguments(p) -> None:
    p.add_argument("--presets", default="default,paper", metavar="LIST",
                   help="plant presets to compare, comma-separated (default: default,paper)")
    p.add_argument("--frames", type=int, default=None, help="rendered frames per preset (default 36, quick 12)")
    p.add_argument("--boxes", type=int, default=None,
                   help="node views per preset for the box sizes, not rendered (default 300, quick 60)")


def _plane_stats(model: str, z_m: float, rng, albedo: float = 0.6, cos_incidence: float = 1.0) -> dict:
    from harvest.sim.depth_noise import apply_depth_noise
    from harvest_core.camera import CameraIntrinsics

    full = CameraIntrinsics.l515_color_1280x720()
    intr = CameraIntrinsics(160, 160, full.fx, full.fy, 80.0, 80.0, full.model, full.coeffs)
    depth = np.full((160, 160), z_m, np.float32)
    noisy = apply_depth_noise(depth, model, intr, rng, albedo=np.full_like(depth, albedo),
                              cos_incidence=np.full_like(depth, cos_incidence))
    inner = (slice(8, -8), slice(8, -8))  # away from the whole-pixel registration shift's empty border
    d, n = depth[inner], noisy[inner]
    valid = n > 0
    err = (n[valid] - d[valid]) * 1e3
    return {"sigma_mm": float(np.std(err)) if err.size else float("nan"), "dropout": float(1 - valid.mean())}


def _robust_sigma(x) -> float:
    x = np.asarray(x, float)
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else float("nan")


def _views(gh, rng, n: int, viewpoint_offset: int = 0):
    """(node, viewpoint, X_W_C) for up to ``n`` harvest-row targets of ``gh``."""
    from harvest.bench.pose3d.cases import camera_pose

    targets = [nd for nd in gh.nodes if nd.row in gh.config.target_rows]
    rng.shuffle(targets)
    out = []
    for k, node in enumerate(targets[:n]):
        vp = VIEWS[(k + viewpoint_offset) % len(VIEWS)]
        X = camera_pose(gh, node, vp, rng)
        if X is not None:
            out.append((node, vp, X))
    return out


def _boxes(scene, n_views: int, seed: int) -> dict:
    from harvest.sim.scene import Greenhouse
    from harvest.sim.truth import annotate_node
    from harvest_core.camera import CameraIntrinsics

    intr = CameraIntrinsics.l515_color_1280x720()
    wh, wh_v1, dist = [], [], []
    g = 0
    while len(wh) < n_views and g < 200:
        gh = Greenhouse.generate(int(np.random.SeedSequence([seed, g, 0xB0]).generate_state(1)[0]), scene)
        rng = np.random.default_rng([seed, g, 2])
        g += 1
        for node, vp, X in _views(gh, rng, 12, g):
            ann = annotate_node(node, X, intr, gh.mesh, "image80", 80.0, 0.03, vp, True)
            if ann is None or np.any(ann.visibility == 0):
                continue
            box = ann.bbox_xywh[2:]
            wh.append(box)
            dist.append(float(np.linalg.norm(X.translation - node.N)))
            if vp == "V1":
                wh_v1.append(box)
            if len(wh) >= n_views:
                break
    wh, wh_v1 = np.array(wh), np.array(wh_v1)

    def summary(a):
        if not len(a):
            return {"n": 0}
        return {"n": len(a), "median_w_px": float(np.median(a[:, 0])), "median_h_px": float(np.median(a[:, 1])),
                "iqr_w_px": [float(v) for v in np.percentile(a[:, 0], [25, 75])],
                "iqr_h_px": [float(v) for v in np.percentile(a[:, 1], [25, 75])]}

    return {"all": summary(wh), "V1": summary(wh_v1), "distance_m_median": float(np.median(dist)) if dist else None}


def _rendered(scene, n_frames: int, seed: int) -> dict:
    import cv2

    from harvest.sim import geometry as geo
    from harvest.sim.depth_noise import apply_depth_noise
    from harvest.sim.scene import Greenhouse
    from harvest_core.camera import CameraIntrinsics
    from harvest_core.errors import HarvestError
    from perception.pose3d import estimate_node_pose

    intr = CameraIntrinsics.l515_color_1280x720()
    groups = {"stem": (geo.STEM,), "peduncle": (geo.PEDUNCLE, geo.KNUCKLE), "fruit": (geo.FRUIT, geo.CALYX),
              "leaf": (geo.PETIOLE, geo.LEAFLET), "truss stem": (geo.RACHIS,)}
    per = {k: {"pixels": 0, "valid": 0, "err_mm": []} for k in groups}
    lum, contrast, sat, valid_img, posed, tried = [], [], [], [], 0, 0
    g = 0
    made = 0
    while made < n_frames and g < 100:
        gh = Greenhouse.generate(int(np.random.SeedSequence([seed, g, 0xC0]).generate_state(1)[0]), scene)
        rng = np.random.default_rng([seed, g, 3])
        g += 1
        for node, vp, X in _views(gh, rng, 6, g):
            if made >= n_frames:
                break
            frame, anns, out = gh.render_full(X, intr, "ideal", rng, viewpoint=vp, target_node_id=node.node_id)
            ann = next((a for a in anns if a.extra.get("node_id") == node.node_id), None)
            depth = apply_depth_noise(out.depth_m, "l515", intr, rng, albedo=out.albedo_lum,
                                      cos_incidence=out.cos_incidence)
            made += 1
            grey = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY).astype(np.float32)
            hsv = cv2.cvtColor(frame.color, cv2.COLOR_RGB2HSV)
            lum.append(float(grey.mean()))
            contrast.append(float(grey.std()))
            sat.append(float(hsv[..., 1].mean()))
            valid_img.append(float(np.mean(depth[out.depth_m > 0] > 0)))
            if ann is None:
                continue
            x, y, w, h = (int(round(v)) for v in ann.bbox_xywh)
            box = (slice(max(y, 0), y + h), slice(max(x, 0), x + w))
            lab, ideal, noisy = out.label[box], out.depth_m[box], depth[box]
            for name, labels in groups.items():
                m = np.isin(lab, labels) & (ideal > 0)
                per[name]["pixels"] += int(m.sum())
                ok = m & (noisy > 0)
                per[name]["valid"] += int(ok.sum())
                per[name]["err_mm"] += ((noisy[ok] - ideal[ok]) * 1e3).tolist()
            if np.all(ann.visibility > 0):
                tried += 1
                import dataclasses

                try:
                    estimate_node_pose(dataclasses.replace(frame, depth_m=depth), ann.keypoints_px, ann.bbox_xywh,
                                       method="paper")
                    posed += 1
                except HarvestError:
                    pass
    surfaces = {}
    for name, v in per.items():
        e = np.asarray(v["err_mm"])
        surfaces[name] = {"pixels": v["pixels"], "valid_share": v["valid"] / v["pixels"] if v["pixels"] else None,
                          "robust_sigma_mm": _robust_sigma(e) if e.size else None,
                          "over_10mm_share": float(np.mean(np.abs(e) > 10.0)) if e.size else None}

    def spread(v):
        v = np.asarray(v)
        med = float(np.median(v))
        return {"median": med, "p5": float(np.percentile(v, 5)), "p95": float(np.percentile(v, 95)),
                "p5_over_median": float(np.percentile(v, 5) / med), "p95_over_median": float(np.percentile(v, 95) / med)}

    return {"frames": made, "surfaces": surfaces, "image_valid_share_median": float(np.median(valid_img)),
            "posed_by_paper_3d": posed, "tried_3d": tried,
            "colour": {"brightness": spread(lum), "contrast": spread(contrast), "saturation": spread(sat)}}


def _spread_gap(p5: float, p95: float, lo: float, hi: float, slack: float = 0.05) -> str:
    """Which side of an augmentation range the frames' spread covers, in words."""
    low = "covers the low side" if p5 <= lo + slack else f"low side narrower ({p5:.2f} vs {lo})"
    high = "covers the high side" if p95 >= hi - slack else f"high side narrower ({p95:.2f} vs {hi})"
    return f"{low}; {high}"


def run(args) -> BenchResult:
    from harvest.sim.presets import load_preset

    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    scenes = {name: load_preset(name)[1] for name in presets}
    n_frames = args.frames or (12 if args.quick else 36)
    n_boxes = args.boxes or (60 if args.quick else 300)
    rng = np.random.default_rng(args.seed)
    figures: dict = {"presets": presets, "depth_vs_range": {}, "dark_oblique": {}, "by_preset": {}}
    tables = []

    t = Table("Depth noise against range: flat bright target (albedo 0.6) facing the camera",
              ["sensor", "range m", "sigma mm (synthetic)", "sigma mm (published)", "synthetic / published",
               "dropout %", "gap"])
    for model, published in (("l515", L515_PUBLISHED_MM), ("d435", D435_PUBLISHED_MM)):
        for z in RANGES_M:
            s = _plane_stats(model, z, rng)
            pub = published.get(z)
            figures["depth_vs_range"][f"{model}@{z}"] = {**s, "published_sigma_mm": pub}
            gap = ("matches" if pub and abs(s["sigma_mm"] / pub - 1) < 0.15 else
                   "off by more than 15 %" if pub else
                   "no published figure at this range (the model scales linearly)" if model == "l515" else
                   "beyond the published ranges")
            t.add(model, z, s["sigma_mm"], pub if pub else "-", s["sigma_mm"] / pub if pub else np.nan,
                  100 * s["dropout"], gap)
    tables.append(t)

    t = Table("Dark and oblique surfaces: the L515 model at 0.65 m (published: worse, no number)",
              ["albedo", "incidence deg", "sigma mm", "x bright frontal", "dropout %"])
    ref = None
    for albedo in (0.6, 0.25, 0.1, 0.05):
        for inc in (0.0, 60.0, 75.0, 85.0):
            s = _plane_stats("l515", 0.65, rng, albedo, float(np.cos(np.radians(inc))))
            ref = ref or s["sigma_mm"]
            figures["dark_oblique"][f"{albedo}@{inc:.0f}"] = s
            t.add(albedo, inc, s["sigma_mm"], s["sigma_mm"] / ref, 100 * s["dropout"])
    tables.append(t)

    surf = Table("Rendered scenes, L515 noise, inside the aimed-at node's box (0.5-0.8 m, 1280x720)",
                 ["preset", "surface", "pixels", "with depth %", "robust sigma mm", "off > 10 mm %"])
    usable = Table("Aimed-at nodes whose depth suffices for the paper's 3D stage (true keypoints, w = 0.03)",
                   ["preset", "posed / tried", "share", "paper (field)", "gap"])
    colour = Table("Colour spread over the frames (5th-95th percentile / median) against the paper's augmentation "
                   "ranges (the variation its authors expected; no real-image statistics are published)",
                   ["preset", "statistic", "median", "p5 / median", "p95 / median", "paper's augmentation", "gap"])
    boxes = Table(f"Aimed-at node boxes at 0.5-0.8 m, 1280x720 (paper: about {PAPER_BOX_WH_PX[1]:.0f} px high, "
                  f"{PAPER_BOX_WH_PX[0]:.0f} px wide)",
                  ["preset", "views", "n", "median w px", "median h px", "w IQR", "h IQR", "w / paper", "h / paper"])
    for name, scene in scenes.items():
        r = _rendered(scene, n_frames, args.seed)
        b = _boxes(scene, n_boxes, args.seed)
        figures["by_preset"][name] = {"rendered": r, "boxes": b, "scene_config": scene.model_dump(mode="json")}
        for sname, s in r["surfaces"].items():
            surf.add(name, sname, s["pixels"], 100 * s["valid_share"] if s["valid_share"] is not None else np.nan,
                     s["robust_sigma_mm"] if s["robust_sigma_mm"] is not None else np.nan,
                     100 * s["over_10mm_share"] if s["over_10mm_share"] is not None else np.nan)
        share = r["posed_by_paper_3d"] / max(r["tried_3d"], 1)
        paper_share = PAPER_USABLE_3D[0] / PAPER_USABLE_3D[1]
        usable.add(name, f"{r['posed_by_paper_3d']}/{r['tried_3d']}", share,
                   f"{PAPER_USABLE_3D[0]}/{PAPER_USABLE_3D[1]} = {paper_share:.3f}",
                   "synthetic depth is more complete" if share > paper_share + 0.03 else
                   "synthetic depth is less complete" if share < paper_share - 0.03 else "matches")
        for stat, (lo, hi) in AUGMENT.items():
            c = r["colour"][stat]
            colour.add(name, stat, c["median"], c["p5_over_median"], c["p95_over_median"], f"{lo}-{hi}",
                       _spread_gap(c["p5_over_median"], c["p95_over_median"], lo, hi))
        for views, s in (("all", b["all"]), ("V1", b["V1"])):
            if not s["n"]:
                continue
            boxes.add(name, views, s["n"], s["median_w_px"], s["median_h_px"],
                      "{:.0f}-{:.0f}".format(*s["iqr_w_px"]), "{:.0f}-{:.0f}".format(*s["iqr_h_px"]),
                      s["median_w_px"] / PAPER_BOX_WH_PX[0], s["median_h_px"] / PAPER_BOX_WH_PX[1])
    tables += [surf, usable, colour, boxes]
    notes = [
        "published figures: shared/reference/facts.md (sensor) and the paper (boxes, usable 3D share, augmentations)",
        "not compared, no published figure: the L515's dark/oblique factors and dropout rates, flying-pixel "
        "rates, and any colour statistic of real greenhouse images",
        "the paper's boxes were drawn by people; the synthetic ones are the truth's (U..D and N..P plus radii "
        "and 4 px), so part of a size gap is the labelling margin",
    ]
    return BenchResult("realism", figures, tables,
                       baseline="published figures (facts.md: L515 and D435 depth noise; the paper: node boxes, "
                                "share of test images usable in 3D, augmentation ranges)", notes=notes)
