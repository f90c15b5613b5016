"""The 3D stage on synthetic nodes: the paper's method (baseline) vs the improved one.

The paper's alpha-anno case: ground-truth 2D keypoints and boxes, so only the 3D stage
is measured. For each greenhouse (``harvest.sim.scene.Greenhouse.generate``) several
harvest-row nodes are targeted, the viewpoint cycling V1..V5 and random
(``harvest.sim.viewpoints.camera_pose_for``); each view is ray-cast once without depth
noise and each noise model (``l515``, ``d435``, ``ideal``) is applied to that same exact
depth (``harvest.sim.depth_noise.apply_depth_noise``), so all methods and noise models see
the same frames. Only a window of ``--crop`` px around the image centre (where the camera
aims, at N) is rendered, with the full camera's intrinsics shifted accordingly: the pixels
near the node are exactly those of the full 1280x720 frame; colour is unshaded by sun
shadows (the 3D stage does not use colour).

Truth: the sim's 3D U, N, D, P on the centrelines; alpha_up = angle(NP, NU) and
alpha_down = angle(NP, ND). Nodes with a keypoint outside the image are left out
(counted); nodes with occluded keypoints are kept (figures for the all-visible subset are
given too). A node whose angles cannot be computed (no depth at a keypoint, all points
outliers, ...) counts as failed; MAE/MRE are over the nodes each method posed, and the
criterion compares both methods on the nodes both posed.

Reports per noise model and method: MAE (the mean), median and p90 and MRE of alpha_up /
alpha_down, the failed share,
the position error of N (the node frame's origin), per viewpoint and per band of the true
alpha_up (40-60, 60-80, 80-100, 100-120, 120-150 deg); the paper's w sweep (0, 0.01, 0.03, 0.05, 0.1) for both methods; time per
node (median, p99). Plots of error vs w and vs viewpoint are written next to the JSON.
The improved method's quality flags (:meth:`perception.pose3d.NodePose.quality_flags`): the
error of the flagged and the unflagged views (mean, p90, max, share over 5 deg) and how many
errors over 10 deg are flagged; where the stem halves disagreed, how often the half replaced
by the other's continuation had a visible keypoint (the visible half should be kept).
``--preset`` picks the plants (``configs/sim/``: default = stress, or paper); the tables and
the JSON name it, and give the true angles' means and harmonic means (what the paper's
MAE / MRE pairs give: 68 / 120 deg) beside the errors' MAE / MRE ratio.

Done when: improved MAE <= 0.5 x paper MAE on l515 for both angles; the 3D stage's median
time <= 20 ms per node (each method).

Here: the arguments and the run (estimate, then tables and criteria); the views are made in
:mod:`harvest.bench.pose3d.cases`, the error summaries and plots in :mod:`harvest.bench.pose3d.summary`.
"""

from __future__ import annotations

import time

import numpy as np

from harvest.bench.pose3d.cases import METHODS, NOISES, VIEW_ORDER, W_DEFAULT, W_SWEEP, node_cases
from harvest.bench.pose3d.summary import error_summary, mae_pair, write_plots

__all__ = ["HELP", "METHODS", "NOISES", "VIEW_ORDER", "W_DEFAULT", "W_SWEEP", "add_arguments", "run"]

HELP = "3D stage: paper vs improved angle errors on synthetic nodes (noise, viewpoint, w sweep)"


def add_arguments(p) -> None:
    p.add_argument("--nodes", type=int, default=None, help="synthetic nodes per noise model (default 500, quick 50)")
    p.add_argument("--views-per-greenhouse", type=int, default=10, help="target nodes per greenhouse (default 10)")
    p.add_argument("--crop", type=int, default=480, help="rendered window around the image centre [px] (default 480)")
    p.add_argument("--noise", nargs="+", choices=NOISES, default=list(NOISES), help="noise models (default all)")
    p.add_argument("--no-plots", action="store_true", help="do not write the plots")
    from harvest.sim.presets import add_preset_argument

    add_preset_argument(p)


def run(args):
    from tqdm import tqdm

    from harvest.bench.common import BenchResult, Table, Timer
    from harvest.sim.presets import alpha_up_band, band_order, harmonic_mean, load_preset
    from harvest_core.errors import HarvestError
    from perception.node_pose import Pose3DParams
    from perception.pose3d import angles_from_points, estimate_node_pose

    preset, scene = load_preset(getattr(args, "preset", None))
    n_nodes = args.nodes or (50 if args.quick else 500)
    noises = tuple(args.noise)
    params = {w: Pose3DParams(w=w) for w in W_SWEEP}
    timers = {m: Timer() for m in METHODS}
    # rows: one per (node, noise, method, w)
    rows = []
    stats: dict = {}
    t_start = time.perf_counter()
    with tqdm(total=n_nodes, desc="pose3d bench", unit="node") as pbar:
        for idx, (viewpoint, ann, frames) in enumerate(
                node_cases(n_nodes, args.views_per_greenhouse, args.seed, args.crop, noises, pbar, stats, scene)):
            up_true, down_true = np.degrees(angles_from_points(ann.keypoints_3d_C))
            all_visible = bool(np.all(ann.visibility == 2))
            for noise, frame in frames.items():
                for method in METHODS:
                    for w in W_SWEEP:
                        t0 = time.perf_counter()
                        flags, dropped = (), ""
                        try:
                            pose = estimate_node_pose(frame, ann.keypoints_px, ann.bbox_xywh, method=method,
                                                      params=params[w])
                            e_up, e_dn = abs(pose.alpha_up_deg - up_true), abs(pose.alpha_down_deg - down_true)
                            e_n = float(np.linalg.norm(pose.point("N") - ann.keypoints_3d_C[1]))
                            ok, reason = True, ""
                            flags = pose.quality_flags()
                            # a stem half replaced by the other one: was its keypoint visible (2) or hidden (1)?
                            mirrored = [ln.name for ln in pose.lines if ln.mode == "mirrored"]
                            if mirrored:
                                dropped = f"{mirrored[0]}:{int(ann.visibility[0 if mirrored[0] == 'up' else 2])}"
                        except HarvestError as exc:
                            e_up = e_dn = e_n = float("nan")
                            ok, reason = False, type(exc).__name__
                        dt = time.perf_counter() - t0
                        if w == W_DEFAULT:
                            timers[method].samples.append(dt)
                        rows.append((idx, noise, method, w, viewpoint, all_visible, ok, e_up, e_dn, up_true,
                                     down_true, reason, e_n, flags, dropped))
    elapsed = time.perf_counter() - t_start
    skipped = stats.get("skipped", {})

    def select(noise, method, w=W_DEFAULT, viewpoint=None, visible_only=False, nodes=None, band=None):
        sel = [r for r in rows if r[1] == noise and r[2] == method and r[3] == w
               and (viewpoint is None or r[4] == viewpoint) and (not visible_only or r[5])
               and (nodes is None or r[0] in nodes) and (band is None or alpha_up_band(r[9]) == band)]
        good = [r for r in sel if r[6]]
        out = error_summary([r[7] for r in good], [r[8] for r in good], [r[9] for r in good], [r[10] for r in good],
                       len(sel) - len(good))
        if good:
            e_n = np.asarray([r[12] for r in good]) * 1e3
            out.update(n_position_median_mm=float(np.median(e_n)), n_position_p90_mm=float(np.percentile(e_n, 90)))
        return out

    # the true angles of the nodes (the same nodes for every noise model and method)
    truth = {}
    for r in rows:
        truth.setdefault(r[0], (r[9], r[10]))
    t_up = np.array([v[0] for v in truth.values()])
    t_dn = np.array([v[1] for v in truth.values()])
    bands = band_order(alpha_up_band(a) for a in t_up)
    band_share = {b: float(np.mean([alpha_up_band(a) == b for a in t_up])) for b in bands}
    figures: dict = {"preset": preset, "scene_config": scene.model_dump(mode="json"),
                     "nodes_per_noise": n_nodes, "greenhouses": stats.get("greenhouses", 0),
                     "skipped_views": skipped, "elapsed_s": elapsed, "w_default": W_DEFAULT, "by_noise": {},
                     "truth_angles": {"n": len(t_up), "mean_up_deg": float(t_up.mean()) if len(t_up) else None,
                                      "mean_down_deg": float(t_dn.mean()) if len(t_dn) else None,
                                      "harmonic_mean_up_deg": harmonic_mean(t_up),
                                      "harmonic_mean_down_deg": harmonic_mean(t_dn),
                                      "alpha_up_band_share": band_share}}
    main = Table(f"3D stage, ground-truth keypoints, w = {W_DEFAULT} ({n_nodes} nodes per noise model, "
                 f"preset {preset}): angle errors [deg], mean (MAE), median and p90",
                 ["noise", "method", "posed", "failed %", "MAE up", "MAE down", "median up/down", "p90 up/down",
                  "MRE up %", "MRE down %", "MAE up (both posed)", "MAE down (both posed)", "p90 (both posed)",
                  "N err median mm", "N err p90 mm"])
    flag_table = Table("quality flags (NodePose.quality_flags: a flagged view is worth a second look, an unflagged one "
                       "should be trusted): max(alpha_up, alpha_down) error [deg] of the flagged and unflagged views",
                       ["noise", "method", "flagged", "flagged mean", "flagged share > 5 deg", "unflagged",
                        "unflagged mean", "unflagged p90", "unflagged max", "unflagged share > 5 deg",
                        "errors > 10 deg flagged"])
    stem_table = Table("stem halves that disagreed: which half was replaced by the other's continuation, by the "
                       "replaced half's keypoint (visible 2 / hidden 1), and the mean max-angle error [deg]",
                       ["noise", "method", "replaced visible half", "error", "replaced hidden half", "error"])
    vis_table = Table("All four keypoints visible (subset)", ["noise", "method", "posed", "MAE up", "MAE down"])
    view_table = Table("MAE alpha_up / alpha_down [deg] per viewpoint (w = 0.03)",
                       ["noise", "method"] + list(VIEW_ORDER))
    sweep_table = Table("w sweep: MAE up / down [deg], failed %", ["noise", "method"] + [f"w={w}" for w in W_SWEEP])
    band_table = Table(f"MAE alpha_up / alpha_down [deg] per band of the true alpha_up (preset {preset}, w = 0.03; "
                       "nodes per band in the header)",
                       ["noise", "method"] + [f"{b} deg ({sum(alpha_up_band(a) == b for a in t_up)})" for b in bands])
    truth_table = Table(f"True angles of the {len(t_up)} nodes (preset {preset}); the paper's MAE / MRE pairs give "
                        "harmonic means of 68 / 120 deg",
                        ["angle", "mean deg", "harmonic mean deg", "MAE / MRE, l515 paper method"]
                        + [f"share {b}" for b in bands])
    for noise in noises:
        both = {r[0] for r in rows if r[1] == noise and r[3] == W_DEFAULT and r[6]}
        for method in METHODS:
            other = {r[0] for r in rows if r[1] == noise and r[2] == method and r[3] == W_DEFAULT and r[6]}
            both &= other
        fig_noise = figures["by_noise"].setdefault(noise, {"both_posed_nodes": len(both)})
        for method in METHODS:
            s = select(noise, method)
            sb = select(noise, method, nodes=both)
            sv = select(noise, method, visible_only=True)
            per_view = {v: select(noise, method, viewpoint=v) for v in VIEW_ORDER}
            per_band = {b: select(noise, method, band=b) for b in bands}
            sweep = {str(w): select(noise, method, w=w) for w in W_SWEEP}
            fig_noise[method] = {"all": s, "both_posed": sb, "all_visible": sv, "by_viewpoint": per_view,
                                 "by_alpha_up_band": per_band, "w_sweep": sweep}
            band_table.add(noise, method, *[mae_pair(per_band[b]) for b in bands])
            main.add(noise, method, s["n"], 100 * s["failed_share"], s.get("mae_up_deg", np.nan),
                     s.get("mae_down_deg", np.nan),
                     f"{s.get('median_up_deg', np.nan):.2f}/{s.get('median_down_deg', np.nan):.2f}",
                     f"{s.get('p90_up_deg', np.nan):.1f}/{s.get('p90_down_deg', np.nan):.1f}",
                     s.get("mre_up_pct", np.nan), s.get("mre_down_pct", np.nan),
                     sb.get("mae_up_deg", np.nan), sb.get("mae_down_deg", np.nan),
                     f"{sb.get('p90_up_deg', np.nan):.1f}/{sb.get('p90_down_deg', np.nan):.1f}",
                     s.get("n_position_median_mm", np.nan), s.get("n_position_p90_mm", np.nan))
            good = [r for r in rows if r[1] == noise and r[2] == method and r[3] == W_DEFAULT and r[6]]
            flagged = np.array([max(r[7], r[8]) for r in good if r[13]])
            unflagged = np.array([max(r[7], r[8]) for r in good if not r[13]])
            big = [r for r in good if max(r[7], r[8]) > 10.0]
            fq = {"flagged": len(flagged), "unflagged": len(unflagged),
                  "flagged_mean_deg": float(flagged.mean()) if len(flagged) else None,
                  "flagged_share_over_5_deg": float(np.mean(flagged > 5)) if len(flagged) else None,
                  "unflagged_mean_deg": float(unflagged.mean()) if len(unflagged) else None,
                  "unflagged_p90_deg": float(np.percentile(unflagged, 90)) if len(unflagged) else None,
                  "unflagged_max_deg": float(unflagged.max()) if len(unflagged) else None,
                  "unflagged_share_over_5_deg": float(np.mean(unflagged > 5)) if len(unflagged) else None,
                  "over_10_deg": len(big), "over_10_deg_flagged": sum(bool(r[13]) for r in big),
                  "by_flag": {}}
            for r in good:
                for flag in r[13]:
                    entry = fq["by_flag"].setdefault(flag, [])
                    entry.append(max(r[7], r[8]))
            fq["by_flag"] = {k: {"n": len(v), "mean_deg": float(np.mean(v))} for k, v in sorted(fq["by_flag"].items())}
            fig_noise[method]["quality_flags"] = fq
            if method == "improved":
                flag_table.add(noise, method, fq["flagged"], fq["flagged_mean_deg"] or np.nan,
                               fq["flagged_share_over_5_deg"] if fq["flagged_share_over_5_deg"] is not None else np.nan,
                               fq["unflagged"], fq["unflagged_mean_deg"] or np.nan, fq["unflagged_p90_deg"] or np.nan,
                               fq["unflagged_max_deg"] or np.nan,
                               fq["unflagged_share_over_5_deg"] if fq["unflagged_share_over_5_deg"] is not None
                               else np.nan, f"{fq['over_10_deg_flagged']}/{fq['over_10_deg']}")
                dropped = {v: [max(r[7], r[8]) for r in good if r[14].endswith(f":{v}")] for v in (2, 1)}
                fig_noise[method]["stem_half_replaced"] = {
                    "visible": {"n": len(dropped[2]), "mean_deg": float(np.mean(dropped[2])) if dropped[2] else None},
                    "hidden": {"n": len(dropped[1]), "mean_deg": float(np.mean(dropped[1])) if dropped[1] else None}}
                stem_table.add(noise, method, len(dropped[2]), float(np.mean(dropped[2])) if dropped[2] else np.nan,
                               len(dropped[1]), float(np.mean(dropped[1])) if dropped[1] else np.nan)
            vis_table.add(noise, method, sv["n"], sv.get("mae_up_deg", np.nan), sv.get("mae_down_deg", np.nan))
            view_table.add(noise, method, *[mae_pair(per_view[v]) for v in VIEW_ORDER])
            sweep_table.add(noise, method, *[f"{mae_pair(sweep[str(w)])} ({100 * sweep[str(w)]['failed_share']:.0f}%)"
                                             for w in W_SWEEP])
    ratio = {}
    if "l515" in noises:
        s = figures["by_noise"]["l515"]["paper"]["all"]
        if s.get("n"):
            ratio = {"up": s["mae_up_deg"] / (s["mre_up_pct"] / 100), "down": s["mae_down_deg"] / (s["mre_down_pct"] / 100)}
    figures["truth_angles"]["mae_over_mre_l515_paper_deg"] = ratio or None
    for name, vals, key in (("alpha_up", t_up, "up"), ("alpha_down", t_dn, "down")):
        truth_table.add(name, float(vals.mean()) if len(vals) else np.nan, harmonic_mean(vals), ratio.get(key, np.nan),
                        *([f"{100 * band_share[b]:.0f}%" for b in bands] if key == "up" else ["" for _ in bands]))
    timing = {m: timers[m].summary_ms() for m in METHODS}
    figures["time_per_node_ms"] = timing
    time_table = Table("Time per node (w = 0.03, all noise models)", ["method", "n", "median ms", "p99 ms"])
    for m in METHODS:
        time_table.add(m, timing[m].get("n", 0), timing[m].get("median_ms", np.nan), timing[m].get("p99_ms", np.nan))

    passed = {}
    notes = [f"preset {preset}: {n_nodes} nodes per noise model from {figures['greenhouses']} greenhouses in "
             f"{elapsed:.0f} s; views left out: {skipped}"]
    if "l515" in noises:
        pb = figures["by_noise"]["l515"]["paper"]["both_posed"]
        ib = figures["by_noise"]["l515"]["improved"]["both_posed"]
        if pb["n"] and ib["n"]:
            ok_up = ib["mae_up_deg"] <= 0.5 * pb["mae_up_deg"]
            ok_dn = ib["mae_down_deg"] <= 0.5 * pb["mae_down_deg"]
            passed["improved MAE <= 0.5 x paper MAE on l515, alpha_up (the nodes both posed)"] = bool(ok_up)
            passed["improved MAE <= 0.5 x paper MAE on l515, alpha_down (the nodes both posed)"] = bool(ok_dn)
            notes.append(f"l515, nodes both methods posed ({pb['n']}): paper MAE {pb['mae_up_deg']:.2f} / "
                         f"{pb['mae_down_deg']:.2f} deg, improved {ib['mae_up_deg']:.2f} / {ib['mae_down_deg']:.2f} "
                         f"deg (ratio {ib['mae_up_deg'] / pb['mae_up_deg']:.2f} / "
                         f"{ib['mae_down_deg'] / pb['mae_down_deg']:.2f})")
    for m in METHODS:
        if timing[m].get("n"):
            passed[f"3D stage median <= 20 ms per node ({m})"] = bool(timing[m]["median_ms"] <= 20.0)
    notes.append("paper figures for comparison (field data, protractor truth): MAE 8.25 / 7.21 deg (alpha-anno)")
    if not args.no_plots and args.json:
        from pathlib import Path

        paths = write_plots(figures, noises, Path(args.json))
        figures["plots"] = [str(p) for p in paths]
        notes.append("plots: " + ", ".join(str(p) for p in paths))
    elif not args.no_plots:
        notes.append("no plots written: give --json PATH and they are written next to it")
    return BenchResult("pose3d", figures, [main, flag_table, stem_table, truth_table, band_table, vis_table, view_table,
                                           sweep_table, time_table],
                       baseline="the paper's 3D stage (Ci et al. 2.2.3: discs w*d, open3d radius outlier removal, "
                                "centroids) on the same frames and keypoints",
                       notes=notes, passed=passed)
