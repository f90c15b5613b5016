"""Hand-eye calibration accuracy: every OpenCV method and ours, on two kinds of data.

Set 1, OpenCV's own test distribution (calib3d ``test_calibration_hand_eye.cpp``): per
trial 10 poses; camera-in-gripper 10-50 deg / 0.05-0.5 m, target-in-base 5-85 deg /
0.5-3.5 m, gripper-in-base 5-45 deg / 0.5-1.5 m (angles times OpenCV's unnormalised random
axis, random signs); noise sigma 0.002 rad + 5 mm on target-in-camera and 0.001 rad + 1 mm
on gripper-in-base (both applied; in OpenCV's C++ the gripper noise is written to a copy
and never reaches the solver). 100 trials (--quick: 10). There are no images, so our
refinement weighs board poses and robot poses (noise levels estimated from the data, the
true ones as the start). A noiseless pass checks that every method recovers the transform.

Set 2, the sweep: rendered ChArUco sets made independently of the solver's defaults. Its
own seed stream; a 1280x720 camera with Brown-Conrady distortion (k1 0.09, k2 -0.19,
p1 0.0006, p2 -0.0004, k3 0.08) that the solver is given; renders with lens distortion,
defocus (Gaussian sigma 0.5-1.2 px), motion blur on 30 % of the images (1-3 px), shot and read
noise, vignetting, a lighting gradient and background clutter (calibration.render.render_view);
board detected with cv2.aruco.CharucoDetector (each set rendered and detected once per run,
then reused by every level). 15 samples a set, both mountings. Per level, Gaussian noise is
added to the detected corners and to the robot poses (per axis, base frame):

    level  corners px  robot mm  robot deg
    A      0.03        0.02      0.005
    B      0.05        0.10      0.010   (the noise of issue 17's independent sets)
    C      0.10        0.05      0.020
    D      0.20        0.20      0.030
    E      0.50        0.30      0.050
    F      0.50        0.02      0.005   (corners dominate)
    G      0.03        0.30      0.050   (robot dominates)

Each level is solved clean and with one planted wrong pose (5-15 mm, 0.5-3 deg, random
sample and direction) on the same noise draws. The solver runs with the shipped
configs/calibration/solve.yaml defaults (0.2 px, 0.03 mm, 0.01 deg as starting values).
Sets come in two parts from separate seed streams: ``dev`` (looked at while the solver was
built) and ``heldout`` (no setting was chosen on it); the criteria are judged on
``heldout`` when it runs (else on ``dev``). --quick: levels B and E, 3 dev sets per mounting.

Errors: rotation angle of X_est^-1 X_true [deg] and translation distance [mm] of the camera
transform (X_T_C eye-in-hand, X_B_C eye-to-hand). Baseline: the best OpenCV method (lowest
median, per error) in the same run on the same sets. Coverage: the share of the 6 axes
(rotation about the camera axes, translation in the parent frame) whose true error is within
twice the reported 1-sigma. Caught: wrong-pose sets whose planted sample was rejected;
false rejections: good samples rejected, over all good samples of the level.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from harvest.bench.common import BenchResult, Table

HELP = "hand-eye accuracy of every OpenCV method vs ours (OpenCV's test distribution, a rendered noise sweep)"

OPENCV = ("tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li")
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


def add_arguments(p) -> None:
    p.add_argument("--trials", type=int, default=None, help="set-1 trials (default 100, --quick 10)")
    p.add_argument("--sets", type=int, default=None,
                   help="sweep sets per mounting in the held-out part (default 30, --quick 0)")
    p.add_argument("--dev-sets", type=int, default=None, help="sweep sets per mounting in the dev part (default 10, "
                   "--quick 3)")
    p.add_argument("--levels", default=None, help=f"comma-separated sweep levels (default all: {','.join(LEVELS)}; "
                   f"--quick {','.join(QUICK_LEVELS)})")
    p.add_argument("--opencv-exact", action="store_true",
                   help="set 1 exactly as OpenCV's C++ test runs: the gripper-in-base noise never reaches the solver")
    p.add_argument("--cache-dir", default=None,
                   help="keep the detected corners of rendered sets here between runs (same seed, same renders)")


# ----------------------------------------------------------------------------- set 1
def _opencv_pose(rng, th_min, th_max, t_min, t_max):
    from harvest_core.transforms import Transform

    axis = rng.uniform(-1.0, 1.0, 3)
    theta = rng.uniform(th_min, th_max) * np.sign(rng.uniform(-1.0, 1.0))
    t = rng.uniform(t_min, t_max, 3) * np.sign(rng.uniform(-1.0, 1.0, 3))
    return Transform.from_rotvec(theta * axis, t)


def _noisy(X, rng, sigma_rad, sigma_m):
    from harvest_core.transforms import Transform

    return Transform.from_rotvec(X.as_rotvec() + rng.normal(0, sigma_rad, 3), X.translation + rng.normal(0, sigma_m, 3))


def opencv_trial(rng, n_poses: int = 10, noise: bool = True, gripper_noise: bool = True):
    """One trial of OpenCV's distribution: (X_T_C true, X_B_T list, X_C_G list)."""
    d = np.pi / 180
    X_T_C = _opencv_pose(rng, 10 * d, 50 * d, 0.05, 0.5)
    X_B_G = _opencv_pose(rng, 5 * d, 85 * d, 0.5, 3.5)
    X_B_T, X_C_G = [], []
    for _ in range(n_poses):
        xbt = _opencv_pose(rng, 5 * d, 45 * d, 0.5, 1.5)
        xcg = (xbt @ X_T_C).inverse() @ X_B_G
        if noise:
            xcg = _noisy(xcg, rng, 0.002, 0.005)
            noisy_bt = _noisy(xbt, rng, 0.001, 0.001)  # drawn either way: same random stream
            if gripper_noise:
                xbt = noisy_bt
        X_B_T.append(xbt)
        X_C_G.append(xcg)
    return X_T_C, X_B_T, X_C_G


def _errors(X, truth) -> tuple[float, float]:
    """(rotation error [deg], translation error [mm])."""
    from calibration.handeye import pose_error

    dt, dr = pose_error(X, truth)
    return float(np.rad2deg(dr)), float(dt * 1e3)


def run_set1(n_trials: int, rng, progress: bool = True, gripper_noise: bool = True) -> dict:
    from calibration.handeye import solve_all
    from calibration.refine_types import Observation
    from calibration.solve import SolveConfig, solve_observations

    # robot-pose prior: OpenCV's gripper noise (or almost none when it never reaches the solver)
    config = SolveConfig(robot_sigma_mm=1.0 if gripper_noise else 0.01,
                         robot_sigma_deg=float(np.rad2deg(0.001 if gripper_noise else 1e-5)))
    err = {m: [] for m in (*OPENCV, "ours")}
    noiseless = {m: {"rot_rad": 0.0, "trans_m": 0.0} for m in (*OPENCV, "ours")}
    rejected = 0
    for _ in tqdm(range(n_trials), desc="set 1 (OpenCV distribution)", unit="trial", disable=not progress):
        for noise in (False, True):
            truth, X_B_T, X_C_G = opencv_trial(rng, noise=noise, gripper_noise=gripper_noise)
            sols = {s.method: s for s in solve_all(X_B_T, X_C_G, "eye_in_hand")}
            obs = [Observation(a, b) for a, b in zip(X_B_T, X_C_G)]
            out = solve_observations(obs, "eye_in_hand", config=config, camera_sigma=(0.005, 0.002))
            results = {m: sols[m].X_camera for m in OPENCV if m in sols}
            results["ours"] = out.X_camera
            for m, X in results.items():
                e = _errors(X, truth)
                if noise:
                    err[m].append(e)
                else:
                    nl = noiseless[m]
                    nl["rot_rad"] = max(nl["rot_rad"], np.deg2rad(e[0]))
                    nl["trans_m"] = max(nl["trans_m"], e[1] / 1e3)
            if noise:
                rejected += len(out.refined.rejected)
    return {"errors": err, "noiseless_max": noiseless, "rejected_samples": rejected}


# ----------------------------------------------------------------------------- set 2: the sweep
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
        errs = {s.method: _errors(s.X_camera, rs.X_camera) for s in res.initial}
        errs["ours"] = _errors(res.X_camera, rs.X_camera)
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


def _criteria(s: dict) -> dict[str, bool]:
    c, w = s["clean"], s["wrong"]
    return {
        "clean: median <= best OpenCV (rot and trans)": c["ratio_rot"] <= 1.0 and c["ratio_trans"] <= 1.0,
        "wrong pose: median <= 0.7x best OpenCV": w["ratio_rot"] <= 0.7 and w["ratio_trans"] <= 0.7,
        "caught >= 95 %": s["catch_rate"] >= 0.95,
        "false rejections <= 2 %": s["false_rejection_rate"] <= 0.02,
        "2-sigma coverage 90-98 %": 0.90 <= s["coverage_2sigma"] <= 0.98,
    }


# ----------------------------------------------------------------------------- report
def _stats(pairs) -> dict:
    a = np.asarray(pairs, float).reshape(-1, 2)
    return {"rot_deg": {"median": float(np.median(a[:, 0])), "mean": float(a[:, 0].mean()), "max": float(a[:, 0].max())},
            "trans_mm": {"median": float(np.median(a[:, 1])), "mean": float(a[:, 1].mean()), "max": float(a[:, 1].max())},
            "n": len(a)}


def _table(title, stats) -> Table:
    t = Table(title, ["method", "rot med deg", "rot mean", "rot max", "trans med mm", "trans mean", "trans max"])
    for m, s in stats.items():
        t.add(m, s["rot_deg"]["median"], s["rot_deg"]["mean"], s["rot_deg"]["max"],
              s["trans_mm"]["median"], s["trans_mm"]["mean"], s["trans_mm"]["max"])
    return t


def _best(stats, key, stat="median") -> tuple[str, float]:
    m = min((m for m in stats if m != "ours"), key=lambda m: stats[m][key][stat])
    return m, stats[m][key][stat]


def _fmt2(r: float, t: float) -> str:
    return f"{r:.4f}/{t:.3f}"


def sweep_tables(summary: dict, part: str, levels) -> list[Table]:
    """Per mounting: every method's median (rot deg / trans mm), ours, ratios, coverage, catch, false rejections."""
    tables = []
    for mounting in MOUNTINGS:
        cols = ["level", "set", *OPENCV, "ours", "x best", "2-sig cov", "caught", "false rej", "kept start"]
        t = Table(f"sweep ({part} sets), {mounting}: median rotation deg / translation mm of X_camera", cols)
        for level in levels:
            s = summary.get((part, mounting, level))
            if s is None:
                continue
            for cond in ("clean", "wrong"):
                c = s[cond]
                med = c["median"]
                cells = [_fmt2(med[m]["rot_deg"], med[m]["trans_mm"]) if med[m]["n"] else "could not run" for m in OPENCV]
                caught = f"{c['caught']}/{c['sets']}" if c["caught"] is not None else "-"
                t.add(level, cond, *cells, _fmt2(med["ours"]["rot_deg"], med["ours"]["trans_mm"]),
                      f"{c['ratio_rot']:.2f}/{c['ratio_trans']:.2f}", f"{c['coverage_2sigma']:.1%}", caught,
                      f"{s['false_rejection_rate']:.1%}" if cond == "clean" else "", c["kept_initial"])
        tables.append(t)
    return tables


def run(args) -> BenchResult:
    rng = np.random.default_rng(args.seed)
    quick = bool(args.quick)
    n_trials = args.trials if args.trials is not None else (10 if quick else 100)
    n_sets = args.sets if args.sets is not None else (0 if quick else 30)
    n_dev = args.dev_sets if getattr(args, "dev_sets", None) is not None else (3 if quick else 10)
    level_arg = getattr(args, "levels", None)
    levels = tuple(level_arg.split(",")) if level_arg else (QUICK_LEVELS if quick else tuple(LEVELS))
    unknown = [v for v in levels if v not in LEVELS]
    if unknown:
        from harvest_core.errors import InputError

        raise InputError(f"unknown sweep levels {unknown}; choose from {', '.join(LEVELS)}")
    exact = bool(getattr(args, "opencv_exact", False))
    figures, tables, passed, notes = {}, [], {}, []

    t0 = time.perf_counter()
    if n_trials:
        s1 = run_set1(n_trials, rng, gripper_noise=not exact)
        st1 = {m: _stats(v) for m, v in s1["errors"].items()}
        figures["set1_opencv_distribution"] = {"trials": n_trials, "stats": st1,
                                               "noiseless_max_error": s1["noiseless_max"],
                                               "rejected_samples": s1["rejected_samples"],
                                               "gripper_noise_applied": not exact}
        which = "camera noise only, as OpenCV's C++ runs" if exact else "camera and gripper noise"
        tables.append(_table(f"set 1: OpenCV's test distribution ({n_trials} trials x 10 poses, {which})", st1))
        ok1 = True
        for key in ("rot_deg", "trans_mm"):
            for stat in ("median", "mean", "max"):
                bm, bv = _best(st1, key, stat)
                ok1 &= st1["ours"][key][stat] <= bv
                notes.append(f"set 1 {key} {stat}: ours {st1['ours'][key][stat]:.4g} vs best OpenCV ({bm}) {bv:.4g}")
        passed["set 1: ours never worse than the best OpenCV method (median, mean and max; rotation and translation)"] = ok1
        worst = max(max(v.values()) for v in s1["noiseless_max"].values())
        passed[f"set 1 noiseless: every method and ours recover the transform (worst {worst:.1e} rad or m <= 1e-8, "
               "OpenCV's own tolerance)"] = worst <= 1e-8
        notes.append(f"set 1: {s1['rejected_samples']} samples rejected over {n_trials} noisy trials (no outliers there)")
    figures["set1_seconds"] = time.perf_counter() - t0

    parts = {p: n for p, n in (("dev", n_dev), ("heldout", n_sets)) if n > 0}
    t0 = time.perf_counter()
    raw = run_sweep(parts, levels, args.seed, getattr(args, "cache_dir", None))
    summary = {k: summarise_level(v) for k, v in raw.items() if k[2] != "render"}
    sweep = {"levels": {v: dict(zip(("corner_px", "robot_mm", "robot_deg"), LEVELS[v])) for v in levels},
             "sets_per_mounting": parts, "samples_per_set": SAMPLES_PER_SET,
             "wrong_pose": {"mm": WRONG_MM, "deg": WRONG_DEG}, "intrinsics": sweep_intrinsics().to_dict(),
             "seconds": time.perf_counter() - t0, "results": {}}
    for (part, mounting, what), v in raw.items():
        if what == "render":
            sweep["results"].setdefault(part, {}).setdefault(mounting, {})["render"] = {
                "median_seconds_per_set": float(np.median(v["seconds"])) if v["seconds"] else None,
                "detection_rms_px": {"median": float(np.median(v["detection_rms_px"])),
                                     "p90": float(np.percentile(v["detection_rms_px"], 90))},
                "views_detected": int(sum(v["views"])), "views": SAMPLES_PER_SET * len(v["views"])}
    for (part, mounting, level), s in summary.items():
        sweep["results"].setdefault(part, {}).setdefault(mounting, {})[level] = s
    figures["sweep"] = sweep
    for part in parts:
        tables += sweep_tables(summary, part, levels)
    judged = "heldout" if "heldout" in parts else next(iter(parts), None)
    if judged:
        few = f" ({parts[judged]} sets per mounting: indicative only)" if parts[judged] < 10 else ""
        for mounting in MOUNTINGS:
            for level in levels:
                for name, ok in _criteria(summary[(judged, mounting, level)]).items():
                    passed[f"sweep {judged} {mounting} level {level}: {name}{few}"] = ok
        r = sweep["results"][judged]
        for mounting in MOUNTINGS:
            d = r[mounting]["render"]["detection_rms_px"]
            notes.append(f"sweep {judged} {mounting}: detected corners {d['median']:.3f} px RMS from the true projections "
                         f"(median; 90th percentile {d['p90']:.3f}) before the level's noise is added")
    return BenchResult(
        name="handeye", figures=figures, tables=tables,
        baseline="the best OpenCV method (lowest median per error) in the same run, on the same data",
        notes=notes, passed=passed,
    )
