"""Harvest cycles on simulated rows: the share of ALL nodes cut within tolerance, why the others
were not, cut accuracy, time per stage.

A synthetic greenhouse row (>= 20 nodes; --quick: 5), a UR5e on a trolley stopping in front
of each node, an L515-like camera on the flange (eye-in-hand), the in-process SimulatedArm
running faster than real time (motion time = the streamed trajectories' duration). The row
is run twice in the same process: with the detector (when weights are given or shipped)
and with the scene's ground-truth keypoints (the baseline), so the difference is what the
detector costs. ``--rows N`` runs N rows (greenhouse seeds SEED..SEED+N-1; ``--seeds`` names
them): the figures and criteria pool their nodes, and each row's share is listed.

Headline, per keypoint source: the share of ALL the row's nodes that their own cycle cut
within tolerance (a grower counts every ripe truss). Cut within tolerance = the true peduncle
axis crosses the blade plane at least ``min_cut_from_node`` from the true N and before the
true P, and the true peduncle (its own diameter) fits the open jaws there at its true angle to
the blade (:func:`evaluate_cut`: position and angle coupled, as a tilted blade uses part of the
tolerance). A cut of a neighbour instead (the detector may pick another node of the plant)
does not count for the aimed-at node; such cuts are counted. Cut-point error = distance from
the planned cut point (TCP) to the true peduncle segment N..P [mm]; cutter angle = angle
between the blade normal and the true peduncle [deg] (the planned tilt included).

Diagnostics: plannable = the planner finds a cycle for the TRUE node from the scan pose (the
old headline's denominator); per node not cut, its cause (:mod:`harvest.planning.diagnosis`:
stem, truss, neighbour, reach, joint limit, perception): the cycle's outcome, and where the
planner failed on the estimate, what blocks the true pose (perception when the true pose plans);
the true plant's contacts: every harvested cycle's samples are checked against the true
plant around the node (the curved stems, every truss's fruits, the other peduncles,
:func:`true_scene_obstacles`), which the planner does not see. Targets whose scan views are
out of reach from the stop in front of the node are moved to another stop first
(:func:`harvest.planning.station.restation_targets`; ``--no-restation`` keeps them). Times per
harvested node: perception (capture + detection), 3D (lift + base frame), planning (cut pose +
IK + trajectory + checks), motion (the scan move from the previous drop, any second views, and
the cut cycle to the drop).

``--preset`` picks the plants (``configs/sim/``: default = stress, or paper; default: the cell
config's ``sim.scene``, else default); the tables and the JSON name it, and every figure is
also given per band of the node's true alpha_up (40-60, 60-80, 80-100, 100-120, 120-150 deg,
measured on the centrelines with U 30 mm up the stem), so that a share harvested under one
plant distribution can be re-weighted to another.

Criteria (issue 18; on the detector run when there is one, else on the baseline): >= 85 % of
ALL nodes cut within tolerance on ``default`` (>= 90 % on ``paper``), >= 92 % with ground-truth
keypoints on ``default``; no neighbour cut; <= 1 % of the cuts out of tolerance; planning + 3D
<= 50 ms (median per harvested node; wall time on a shared CPU); motion <= 4.5 s (mean per
harvested node at UR5e full speed).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from harvest.bench.common import BenchResult, Table
from harvest.bench.harvest.rows import CAUSES, _figures, _run_row, _share, _short
from harvest.bench.harvest.truth import TRUE_SCENE_RADIUS_M, evaluate_cut, true_scene_contact, true_scene_obstacles

__all__ = ["CAUSES", "HELP", "TRUE_SCENE_RADIUS_M", "add_arguments", "evaluate_cut", "run", "true_scene_contact",
           "true_scene_obstacles"]

HELP = "harvest cycles on a simulated row: share harvested, cut error, perception/planning/motion time"


def add_arguments(p) -> None:
    p.add_argument("--weights", metavar="PATH", help="detector weights (default: the cell config's, models/detector_light.pt)")
    p.add_argument("--nodes", type=int, help="nodes of the row to visit (default 25; --quick 5)")
    p.add_argument("--image-scale", type=float, default=0.5, help="camera image scale of 1280x720 (default 0.5)")
    p.add_argument("--config", default="sim", help="cell config (default sim)")
    p.add_argument("--rows", type=int, default=1,
                   help="simulated rows (greenhouse seeds SEED .. SEED+ROWS-1), pooled in the figures and "
                        "criteria, each row's share listed (default 1)")
    p.add_argument("--log-dir", metavar="DIR", default=None,
                   help="keep the cycle logs here (DIR/<source>-row<seed>.jsonl, for `harvest replay`); "
                        "default: a temporary folder, removed")
    p.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                   help="row seeds to run (instead of --seed/--rows), e.g. a development set and a held-out one")
    p.add_argument("--sources", nargs="+", choices=["detector", "ground_truth"],
                   help="keypoint sources to run (default: both, the detector when weights exist)")
    p.add_argument("--no-restation", action="store_true",
                   help="keep every target at the stop in front of its node (no other trolley stop for a node "
                        "whose scan views are out of reach)")
    from harvest.sim.presets import add_preset_argument

    add_preset_argument(p, default=None, what="the simulated rows (default: the cell config's sim.scene, else default)")


def run(args) -> BenchResult:
    from harvest.cell import _resolve, load_cell_config

    config, base = load_cell_config(args.config)
    nodes = args.nodes or (5 if args.quick else 25)
    n_rows = getattr(args, "rows", 1)
    if n_rows < 1:
        from harvest_core.errors import InputError

        raise InputError(f"--rows must be at least 1, got {n_rows}")
    from harvest.sim.presets import band_order, load_preset

    preset, _scene = load_preset(getattr(args, "preset", None) or config.sim.scene)  # checks the name early
    config = config.model_copy(update={
        "camera": config.camera.model_copy(update={"image_scale": args.image_scale}),
        "arm": config.arm.model_copy(update={"kind": "simulated", "realtime": False}),
        "sim": config.sim.model_copy(update={"scene": preset})})
    weights = args.weights or config.keypoints.weights
    wpath = _resolve(weights, base)
    sources = (["detector"] if wpath is not None and wpath.exists() else []) + ["ground_truth"]
    if getattr(args, "sources", None):
        sources = [s for s in sources if s in args.sources] or sources
    seeds = list(getattr(args, "seeds", None) or range(args.seed, args.seed + n_rows))
    n_rows = len(seeds)
    restation = not getattr(args, "no_restation", False)
    figures, all_rows, by_row, moved = {}, {}, {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        log_dir = Path(getattr(args, "log_dir", None) or tmp)
        log_dir.mkdir(parents=True, exist_ok=True)
        for src in sources:
            all_rows[src], by_row[src], moved[src] = [], {}, 0
            for seed in seeds:
                row_config = config.model_copy(update={"sim": config.sim.model_copy(
                    update={"greenhouse_seed": config.sim.greenhouse_seed + seed})})
                rows, n_moved = _run_row(row_config, base, src, weights, nodes, log_dir / f"{src}-row{seed}.jsonl",
                                         restation)
                moved[src] += n_moved
                for r in rows:
                    r["row_seed"] = seed
                all_rows[src] += rows
                by_row[src][seed] = _figures(rows)
            figures[src] = _figures(all_rows[src])
    bands = band_order(r["alpha_up_band"] for r in all_rows[sources[0]])
    by_band = {src: {b: _figures([r for r in all_rows[src] if r["alpha_up_band"] == b]) for b in bands}
               for src in sources}
    main = sources[0]
    f = figures[main]
    seed_text = (f"seed {seeds[0]}" if n_rows == 1 else f"seeds {seeds[0]}-{seeds[-1]}"
                 if seeds == list(range(seeds[0], seeds[-1] + 1)) else "seeds " + ", ".join(map(str, seeds)))
    where = f"a simulated row ({seed_text})" if n_rows == 1 else f"{n_rows} simulated rows ({seed_text})"
    table = Table(f"harvest cycles on {where}, preset {preset}, {nodes} nodes each: the share of ALL nodes cut "
                  "within the cutter's tolerance by their own cycle (headline); plannable = the planner finds a "
                  "cycle for the true pose (a diagnostic); eye-in-hand, L515 noise, "
                  f"{int(1280 * args.image_scale)}x{int(720 * args.image_scale)}",
                  ["keypoints", "cut ok / all nodes", "harvested", "out of tol", "neighbour cuts",
                   "plannable (diag.)", "cut err mm (med/max)", "angle err deg (med/max)", "plan+3D ms (med)",
                   "motion s (mean/max)"])
    for src in sources:
        g = figures[src]
        table.add(src, _share(g), g["harvested"], g["cuts_out_of_tolerance"], g["neighbour_cuts"],
                  f"{g['plannable_share_diagnostic']:.3f} ({g['reachable']})",
                  f"{g['cut_error_mm_median']:.1f}/{g['cut_error_mm_max']:.1f}",
                  f"{g['angle_error_deg_median']:.1f}/{g['angle_error_deg_max']:.1f}",
                  g["plan_plus_3d_ms_median"], f"{g['motion_s_mean']:.2f}/{g['motion_s_max']:.2f}")
    band_table = Table(f"cut within tolerance / all nodes per band of the true alpha_up (preset {preset})",
                       ["alpha_up band deg", "nodes"] + [f"{s} cut ok/all" for s in sources]
                       + ["plannable (diag.)"])
    for b in bands:
        g0 = by_band[sources[0]][b]
        band_table.add(b, g0["nodes"], *[_share(by_band[s][b]) for s in sources], g0["reachable"])
    cause_table = Table(f"what blocks the nodes not cut within tolerance (preset {preset}; per node: "
                        "the cycle's outcome, and where the planner failed, what blocks the true pose)",
                        ["cause"] + sources)
    for c in CAUSES:
        if any(figures[s]["causes_not_cut"][c] for s in sources):
            cause_table.add(c, *[figures[s]["causes_not_cut"][c] for s in sources])
    cause_table.add("total", *[figures[s]["nodes"] - figures[s]["cut_within_tolerance"] for s in sources])
    tables = [table, band_table, cause_table]
    if n_rows > 1:
        t = Table("cut within tolerance / all nodes, per row", ["row seed"] + sources)
        for seed in seeds:
            t.add(seed, *[_share(by_row[s][seed]) for s in sources])
        tables.append(t)
    per_node = Table(f"per node ({main})", ["row", "node", "alpha_up deg", "cut node", "plannable", "outcome",
                                            "cut err mm", "angle err deg", "tilt deg", "in tol", "views", "cause",
                                            "why (not cut)"])
    for r in all_rows[main]:
        per_node.add(r["row_seed"], r["node_id"], r["alpha_up_deg"], r.get("cut_node_id", "-"), r["reachable"],
                     r["outcome"], r.get("cut_error_mm", float("nan")), r.get("angle_error_deg", float("nan")),
                     r.get("planned_tilt_deg", float("nan")), r.get("within_tolerance", "-"), r["views"],
                     r["cause"] if r["cause"] != "none" else "", _short(r["cause_detail"], 70) if r["cause"] != "none"
                     else "")
    notes = [f"outcomes ({s}): {figures[s]['outcomes']}; cycles that cut a neighbour instead of their node: "
             f"{figures[s]['neighbour_cuts']}" for s in sources]
    notes += [f"planning + 3D per harvested node ({s}): median {figures[s]['plan_plus_3d_ms_median']:.1f} ms, max "
              f"{figures[s]['plan_plus_3d_ms_max']:.1f} ms (wall time on a shared CPU)" for s in sources]
    notes += [f"motion per harvested node ({s}): mean {figures[s]['motion_s_mean']:.2f} s, max "
              f"{figures[s]['motion_s_max']:.2f} s (second views included), max with one view "
              f"{figures[s]['motion_s_max_one_view']:.2f} s" for s in sources]
    notes += [f"true plant (a diagnostic the planner cannot see: its model is the estimated stem and truss; {s}): "
              f"{figures[s]['true_scene_contacts']} of {figures[s]['harvested']} harvested cycles touch a part of the "
              f"true plant within {TRUE_SCENE_RADIUS_M:.2f} m of N {figures[s]['true_scene_contacts_by_part']}"
              for s in sources]
    notes += [f"trolley stops moved for a reachable scan view (harvest.planning.station.restation_targets; {s}): "
              f"{moved[s]}" + ("" if restation else " (--no-restation)") for s in sources]
    notes += [f"cuts with a tilted blade (the wide search; {s}): {figures[s]['tilted_cuts']} of "
              f"{figures[s]['harvested']}" for s in sources]
    if "detector" not in sources:
        notes.append("only the ground-truth baseline ran (--sources); the criteria are checked on it"
                     if getattr(args, "sources", None) and wpath is not None and wpath.exists() else
                     f"no detector weights at {weights}: only the ground-truth baseline ran; the criteria are checked "
                     "on it (pass --weights PATH for the detector)")
    import os

    notes.append("load average at the end (1/5/15 min): " + "/".join(f"{x:.1f}" for x in os.getloadavg())
                 + f" on {os.cpu_count()} CPUs: the wall times above include waiting for the CPU")
    notes.insert(0, f"preset {preset}: the plants of configs/sim/{preset}.yaml" if "/" not in preset
                 else f"preset {preset}")
    result = BenchResult("harvest", {"preset": preset, "scene_config": _scene.model_dump(mode="json"),
                                     "nodes": nodes, "row_seeds": seeds, "image_scale": args.image_scale,
                                     "restation": restation, "restationed": moved,
                                     "sources": figures, "by_alpha_up_band": by_band, "by_row": by_row,
                                     "per_node": all_rows}, tables + [per_node],
                         baseline="ground-truth keypoints (the scene's truth) through the same cycle", notes=notes)
    target = 0.90 if preset == "paper" else 0.85
    result.passed = {
        f">= {target:.0%} of ALL nodes cut within the cutter's tolerance ({main}, preset {preset})":
            f["cut_within_tolerance_of_nodes"] >= target,
        "no neighbour cut (every source)": all(figures[s]["neighbour_cuts"] == 0 for s in sources),
        f"<= 1 % of the cuts out of tolerance ({main})": f["cuts_out_of_tolerance_share"] <= 0.01,
        f"planning + 3D <= 50 ms per node ({main}, median over harvested nodes)":
            bool(f["plan_plus_3d_ms_median"] <= 50.0),
        f"motion per node (scan -> cut -> drop) <= 4.5 s, UR5e full speed ({main}, mean over harvested nodes)":
            bool(f["motion_s_mean"] <= 4.5),
    }
    if "ground_truth" in figures and preset != "paper":
        result.passed[f">= 92 % of ALL nodes cut within tolerance with ground-truth keypoints (preset {preset})"] = \
            figures["ground_truth"]["cut_within_tolerance_of_nodes"] >= 0.92
    return result
