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

# set 1 is in opencv_set, set 2 (render, solve, summarise, criteria) in sweep; the tables and the run are here
import time

import numpy as np

from harvest.bench.common import BenchResult, Table
from harvest.bench.handeye.opencv_set import OPENCV, opencv_trial, run_set1
from harvest.bench.handeye.sweep import (
    LEVELS,
    MOUNTINGS,
    PARTS,
    QUICK_LEVELS,
    SAMPLES_PER_SET,
    SEED_STREAM,
    WRONG_DEG,
    WRONG_MM,
    RenderedSet,
    criteria,
    render_set,
    run_sweep,
    solve_level,
    summarise_level,
    sweep_intrinsics,
)

__all__ = ["HELP", "LEVELS", "MOUNTINGS", "OPENCV", "PARTS", "QUICK_LEVELS", "SAMPLES_PER_SET", "SEED_STREAM",
           "WRONG_DEG", "WRONG_MM", "RenderedSet", "add_arguments", "opencv_trial", "render_set", "run", "run_set1",
           "run_sweep", "solve_level", "summarise_level", "sweep_intrinsics", "sweep_tables"]

HELP = "hand-eye accuracy of every OpenCV method vs ours (OpenCV's test distribution, a rendered noise sweep)"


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
                for name, ok in criteria(summary[(judged, mounting, level)]).items():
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
