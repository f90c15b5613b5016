"""Set 2 of ``bench handeye``: the sweep over rendered ChArUco sets. Each set is rendered and
detected once (or read from a cache), then solved at each noise level, clean and with one
planted wrong pose; the figures of a level over its sets, and the criteria they are judged by.
The levels and seed streams are described in :mod:`harvest.bench.handeye`."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from harvest.bench.handeye.opencv_set import OPENCV, camera_errors

MOUNTINGS = ("eye_in_hand", "eye_to_hand")
LEVELS = {
    "A": (0.03, 0.02, 0.005),
    "B": (0.05, 0.10, 0.010),
    "C": (0.10, 0.05, 0.020),
    "D": (0.20, 0.20, 0.030),
    "E": (0.50, 0.30, 0.050),
    "F": (0.50, 0.02, 0.005),
    "G": (0.03, 0.30, 0.050),
}
QUICK_LEVELS = ("B", "E")
PARTS = {"dev": 0, "heldout": 2}  # stream 1 was looked at once during development and is retired
SAMPLES_PER_SET = 15
SEED_STREAM = 1717  # the sweep's own stream: no other part of the project draws from it
WRONG_MM = (5.0, 15.0)
WRONG_DEG = (0.5, 3.0)


def sweep_intrinsics():
    from harvest_core.camera import CameraIntrinsics

    return CameraIntrinsics(1280, 720, 905.3, 905.9, 641.8, 358.4, "brown_conrady", (0.09, -0.19, 0.0006, -0.0004, 0.08))


@dataclass
class RenderedSet:
    """One rendered and detected set: the truth and, per view that was detected, the board
    points, the detected corners and the true flange pose."""

    mounting: str
    key: tuple
    X_camera: object
    X_B_T: list
    points_G: list
    corners_px: list
    detection_rms_px: list
    render_s: float


def _set_seed(seed: int, part: str, mounting: str, k: int, level: int | None = None) -> list[int]:
    key = [SEED_STREAM, int(seed), PARTS[part], MOUNTINGS.index(mounting), int(k)]
    return key + ([int(level)] if level is not None else [])


def render_set(mounting: str, part: str, k: int, seed: int, board, intr, detector, cache_dir=None) -> RenderedSet:
    """Render and detect one set (or read it from ``cache_dir``)."""
    from calibration.errors import BoardNotFoundError
    from calibration.render import CameraEffects, render_view
    from calibration.synthetic import make_handeye_scene
    from harvest_core.transforms import Transform

    key = tuple(_set_seed(seed, part, mounting, k))
    path = None
    if cache_dir:
        path = Path(cache_dir) / ("handeye_sweep_v2_" + "_".join(str(v) for v in key) + ".npz")
        if path.exists():
            d = np.load(path, allow_pickle=False)
            n = int(d["n"])
            return RenderedSet(mounting, key, Transform.from_matrix(d["X_camera"]),
                               [Transform.from_matrix(m) for m in d["X_B_T"]], [d[f"p{i}"] for i in range(n)],
                               [d[f"c{i}"] for i in range(n)], list(d["rms"]), float(d["render_s"]))
    rng = np.random.default_rng(list(key))
    t0 = time.perf_counter()
    scene = make_handeye_scene(mounting, board, intr, SAMPLES_PER_SET, rng, max_tilt_deg=35.0)
    X_B_T, pts, uv, rms = [], [], [], []
    for xbt, xcg in zip(scene.X_B_T, scene.X_C_G):
        try:
            det = detector.detect(render_view(board, intr, xcg, rng, CameraEffects()))
        except BoardNotFoundError:
            continue
        p = detector.object_points(det)
        e = det.corners_px - intr.project(xcg.apply(p))
        X_B_T.append(xbt)
        pts.append(p)
        uv.append(det.corners_px)
        rms.append(float(np.sqrt(np.mean(np.sum(e**2, axis=1)))))
    rs = RenderedSet(mounting, key, scene.X_camera, X_B_T, pts, uv, rms, time.perf_counter() - t0)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"p{i}": a for i, a in enumerate(pts)} | {f"c{i}": a for i, a in enumerate(uv)}
        np.savez(path, n=len(pts), X_camera=scene.X_camera.as_matrix(), X_B_T=np.stack([x.as_matrix() for x in X_B_T]),
                 rms=np.asarray(rms), render_s=rs.render_s, **arrays)
    return rs


def _planted(rng) -> tuple:
    """A wrong pose: (translation [m] vector, rotation vector [rad]) in the base frame."""
    d = rng.normal(size=3)
    a = rng.normal(size=3)
    t = d / np.linalg.norm(d) * rng.uniform(*WRONG_MM) * 1e-3
    w = a / np.linalg.norm(a) * np.deg2rad(rng.uniform(*WRONG_DEG))
    return t, w


def solve_level(rs: RenderedSet, level: str, seed: int, part: str, k: int, intr, board, config) -> dict:
    """Solve one set at one noise level, clean and with one planted wrong pose."""
    from calibration.detect import estimate_board_pose
    from calibration.refine_types import Observation
    from calibration.solve import solve_observations
    from calibration.synthetic import perturb
    from harvest_core.transforms import Transform, rotvec_from_rotation

    px, mm, deg = LEVELS[level]
    rng = np.random.default_rng(_set_seed(seed, part, rs.mounting, k, list(LEVELS).index(level)))
    obs = []
    for i, (xbt, p, c) in enumerate(zip(rs.X_B_T, rs.points_G, rs.corners_px)):
        uv = c + rng.normal(0.0, px, c.shape)
        pose = estimate_board_pose(p, uv, intr)
        obs.append(Observation(perturb(xbt, rng, mm * 1e-3, np.deg2rad(deg)), pose.X_C_G, p, uv, f"view{i}"))
    bad = int(rng.integers(len(obs)))
    t, w = _planted(rng)
    o = obs[bad]
    wrong_pose = Transform(Transform.from_rotvec(w).rotation @ o.X_B_T.rotation, o.X_B_T.translation + t)
    wrong = list(obs)
    wrong[bad] = Observation(wrong_pose, o.X_C_G, o.points_G, o.corners_px, o.name)
    out = {}
    for cond, data in (("clean", obs), ("wrong", wrong)):
        t0 = time.perf_counter()
        res = solve_observations(data, rs.mounting, intr, board, config)
        dt = time.perf_counter() - t0
        errs = {s.method: camera_errors(s.X_camera, rs.X_camera) for s in res.initial}
        errs["ours"] = camera_errors(res.X_camera, rs.X_camera)
        r = res.refined
        wv = rotvec_from_rotation(res.X_camera.rotation.T @ rs.X_camera.rotation)
        z = np.concatenate([np.abs(wv) / np.deg2rad(r.std_rotation_deg),
                            np.abs(res.X_camera.translation - rs.X_camera.translation) * 1e3 / r.std_translation_mm])
        rejected = [x.index for x in r.rejected]
        planted = bad if cond == "wrong" else None
        out[cond] = {
            "errors": errs, "z": z, "rejected": rejected, "n": len(data),
            "caught": None if planted is None else planted in rejected,
            "false_rejections": len([i for i in rejected if i != planted]),
            "good_samples": len(data) - (planted is not None),
            "kept": r.method, "failed": [m for m, _ in res.failed], "seconds": dt,
            "noise": {"corner_px": r.noise.corner_sigma_px, "robot_mm": r.noise.robot_sigma_mm,
                      "robot_deg": r.noise.robot_sigma_deg, "board_pose_scale": r.noise.board_pose_scale},
            "wrong_pose_mm_deg": None if planted is None else (float(np.linalg.norm(t) * 1e3), float(np.rad2deg(np.linalg.norm(w)))),
        }
    return out


def run_sweep(parts: dict[str, int], levels, seed: int, cache_dir=None, progress: bool = True) -> dict:
    """``parts``: part -> sets per mounting. Returns raw per-set results."""
    from calibration.board import BoardConfig
    from calibration.detect import BoardDetector
    from calibration.solve import SolveConfig

    board = BoardConfig()
    intr = sweep_intrinsics()
    detector = BoardDetector(board)
    config = SolveConfig()
    raw: dict = {}
    for part, n_sets in parts.items():
        for mounting in MOUNTINGS:
            sets = [render_set(mounting, part, k, seed, board, intr, detector, cache_dir)
                    for k in tqdm(range(n_sets), desc=f"rendering {part} {mounting}", unit="set", disable=not progress)]
            raw[(part, mounting, "render")] = {"seconds": [s.render_s for s in sets],
                                               "detection_rms_px": [v for s in sets for v in s.detection_rms_px],
                                               "views": [len(s.X_B_T) for s in sets]}
            for level in levels:
                res = [solve_level(s, level, seed, part, k, intr, board, config)
                       for k, s in enumerate(tqdm(sets, desc=f"solving {part} {mounting} level {level}", unit="set",
                                                  disable=not progress))]
                raw[(part, mounting, level)] = res
    return raw


def summarise_level(results: list[dict]) -> dict:
    """Figures of one (part, mounting, level) over its sets."""
    out: dict = {}
    z_all = []
    good = rejected_good = 0
    for cond in ("clean", "wrong"):
        rows = [r[cond] for r in results]
        methods = [m for m in (*OPENCV, "ours")]
        med = {}
        for m in methods:
            e = np.asarray([r["errors"][m] for r in rows if m in r["errors"]], float).reshape(-1, 2)
            med[m] = {"rot_deg": float(np.median(e[:, 0])) if len(e) else float("nan"),
                      "trans_mm": float(np.median(e[:, 1])) if len(e) else float("nan"), "n": len(e)}
        cv = {m: v for m, v in med.items() if m != "ours" and v["n"]}
        best_r = min(cv, key=lambda m: cv[m]["rot_deg"])
        best_t = min(cv, key=lambda m: cv[m]["trans_mm"])
        z = np.concatenate([r["z"] for r in rows])
        z_all.append(z)
        good += sum(r["good_samples"] for r in rows)
        rejected_good += sum(r["false_rejections"] for r in rows)
        caught = [r["caught"] for r in rows if r["caught"] is not None]
        out[cond] = {
            "median": med, "best_rot": best_r, "best_trans": best_t,
            "ratio_rot": med["ours"]["rot_deg"] / cv[best_r]["rot_deg"],
            "ratio_trans": med["ours"]["trans_mm"] / cv[best_t]["trans_mm"],
            "coverage_2sigma": float(np.mean(z < 2)), "sets": len(rows),
            "caught": int(sum(caught)) if caught else None,
            "kept_initial": int(sum(r["kept"] != "refined" for r in rows)),
            "failed_methods": sorted({m for r in rows for m in r["failed"]}),
            "median_estimated_noise": {k: float(np.median([r["noise"][k] for r in rows])) for k in rows[0]["noise"]},
            "median_seconds": float(np.median([r["seconds"] for r in rows])),
        }
    out["coverage_2sigma"] = float(np.mean(np.concatenate(z_all) < 2))
    out["false_rejection_rate"] = rejected_good / max(good, 1)
    out["good_samples"] = good
    out["catch_rate"] = (out["wrong"]["caught"] or 0) / max(out["wrong"]["sets"], 1)
    return out


def criteria(s: dict) -> dict[str, bool]:
    c, w = s["clean"], s["wrong"]
    return {
        "clean: median <= best OpenCV (rot and trans)": c["ratio_rot"] <= 1.0 and c["ratio_trans"] <= 1.0,
        "wrong pose: median <= 0.7x best OpenCV": w["ratio_rot"] <= 0.7 and w["ratio_trans"] <= 0.7,
        "caught >= 95 %": s["catch_rate"] >= 0.95,
        "false rejections <= 2 %": s["false_rejection_rate"] <= 0.02,
        "2-sigma coverage 90-98 %": 0.90 <= s["coverage_2sigma"] <= 0.98,
    }
