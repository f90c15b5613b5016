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

import numpy as np

from harvest.bench.common import BenchResult, Table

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


def evaluate_cut(plan, true_B: dict, cutter, peduncle_diameter_mm: float | None = None) -> dict:
    """Cut accuracy of ``plan`` against the true node keypoints in B (see the module docstring).

    Within tolerance: the true peduncle axis crosses the blade plane at least
    ``min_cut_from_node`` from the true N and before the true P, and the true peduncle (of
    ``peduncle_diameter_mm``, default the planner's 7 mm) fits the open jaws there: its
    footprint at its true angle to the blade (:func:`harvest.planning.cutpose.footprint_half_widths_mm`)
    plus the crossing's offset stays inside the gap's half width along y and the capture
    depth's half along z. (A tilted blade uses part of the tolerance: the footprint grows with
    the angle, so the test couples position and angle, as the cutter does.)"""
    from harvest.planning.cut_tolerance import footprint_angle_limit, footprint_half_widths_mm

    X_K_B = plan.cut_pose.cut.inverse()
    N, P = X_K_B.apply(true_B["N"]), X_K_B.apply(true_B["P"])
    d = P - N
    length = float(np.linalg.norm(d))
    u = d / length
    angle = float(np.degrees(np.arccos(min(1.0, abs(u[0])))))
    # nearest point of the segment to the TCP (origin of K)
    t = float(np.clip(-N @ d / (d @ d), 0.0, 1.0))
    err_mm = float(np.linalg.norm(N + t * d)) * 1e3
    dp = 7.0 if peduncle_diameter_mm is None else peduncle_diameter_mm
    inside = False
    lat = dep = along = float("nan")
    if abs(d[0]) > 1e-9:
        s = -N[0] / d[0]
        c = N + s * d
        lat, dep, along = abs(c[1]) * 1e3, abs(c[2]) * 1e3, s * length * 1e3
        half_y, half_z = footprint_half_widths_mm(u, dp, cutter.blade_thickness_mm)
        limit = np.degrees(footprint_angle_limit(dp, cutter.blade_thickness_mm,
                                                 min(cutter.blade_opening_mm, cutter.capture_depth_mm)))
        inside = (lat + half_y <= cutter.blade_opening_mm / 2 and dep + half_z <= cutter.capture_depth_mm / 2
                  and angle <= limit and cutter.min_cut_from_node_mm <= along <= length * 1e3)
    return {"cut_error_mm": err_mm, "angle_error_deg": angle, "lateral_mm": lat, "depth_mm": dep,
            "along_mm": along, "within_tolerance": bool(inside)}


TRUE_SCENE_RADIUS_M = 0.35
"""the true plant parts within this distance of the node's N are checked against a plan"""


def true_scene_obstacles(greenhouse, node, X_W_B) -> tuple:
    """The true plant around ``node`` in the base frame B, as collision shapes: the stem of its
    plant (pieces of its curved centreline), the stems of the other plants of the row, every
    truss's fruits (spheres of each fruit's largest radius) and the other nodes' peduncles, all
    within :data:`TRUE_SCENE_RADIUS_M` of N. Names: ``true_stem``, ``true_truss`` (this node's
    fruits), ``neighbour_stem``, ``neighbour_truss``, ``neighbour_peduncle``. (The node's own
    peduncle is what the cutter's gap holds: it is left out.)"""
    from harvest.robot.obstacles import Cylinder, Sphere

    X_B_W = X_W_B.inverse()
    N_W = np.asarray(node.N, float)
    near = TRUE_SCENE_RADIUS_M
    out = []
    for plant in greenhouse.plants:
        pts = plant.stem.points
        keep = np.linalg.norm(pts - N_W, axis=1) <= near
        if keep.any():
            name = "true_stem" if plant.plant_id == node.plant_id else "neighbour_stem"
            idx = np.flatnonzero(keep)
            for a in range(idx[0], idx[-1], 2):
                b = min(a + 2, idx[-1])
                if b <= a:
                    continue
                p0, p1 = X_B_W.apply(pts[a]), X_B_W.apply(pts[b])
                r = float(np.max(plant.stem.radii[a:b + 1]))
                axis = p1 - p0
                length = float(np.linalg.norm(axis))
                out.append(Cylinder(tuple((p0 + p1) / 2), tuple(axis / length), r, length + r, name))
        for other in plant.nodes:
            own = other.node_id == node.node_id
            for c, r in zip(other.fruit_centers, other.fruit_radii):
                if np.linalg.norm(c - N_W) - r <= near:
                    out.append(Sphere(tuple(X_B_W.apply(c)), float(r), "true_truss" if own else "neighbour_truss"))
            if not own and np.linalg.norm(other.N - N_W) <= near:
                p0, p1 = X_B_W.apply(other.N), X_B_W.apply(other.P)
                axis = p1 - p0
                out.append(Cylinder(tuple((p0 + p1) / 2), tuple(axis / np.linalg.norm(axis)),
                                    float(other.peduncle_radius_m), float(np.linalg.norm(axis)),
                                    "neighbour_peduncle"))
    return tuple(out)


def true_scene_contact(plan, robot, greenhouse, node, X_W_B) -> dict:
    """How close the planned cycle's samples come to the true plant around ``node`` (see
    :func:`true_scene_obstacles`): the smallest distance [mm] over every sample (complete
    between samples by conservative advancement, as the planner's own check), the part it is
    to, and whether it touches (distance <= 0)."""
    from harvest.robot.collision import CollisionChecker

    obstacles = true_scene_obstacles(greenhouse, node, X_W_B)
    if not obstacles:
        return {"true_clearance_mm": float("inf"), "true_closest": "", "true_contact": False}
    checker = CollisionChecker(robot, obstacles, 0.0)
    # only the robot-obstacle pairs: the planner checked self-collision
    path = checker.check_path(plan.q)
    pair = path.closest_pair
    what = pair.split("-", 1)[1] if "-" in pair else pair
    if not path.ok:  # the first contact: its distance is <= 0
        return {"true_clearance_mm": min(0.0, path.min_distance_m * 1e3), "true_closest": what, "true_contact": True,
                "true_contact_part": pair}
    return {"true_clearance_mm": path.min_distance_m * 1e3, "true_closest": what, "true_contact": False}


def _reachable(cell) -> dict:
    """Target index -> (plannable, diagnosis or None): whether the planner finds a cycle for the
    TRUE node from the scan pose, and what blocks it where not."""
    from harvest.planning.cut_geometry import NodeKeypoints
    from harvest.planning.cutpose import iter_cut_poses
    from harvest.planning.diagnosis import Blocker, Diagnosis, diagnose_planning
    from harvest_core.errors import PlanningError

    out = {}
    for i, t in enumerate(cell.targets):
        if t.q_scan is None:
            out[i] = (False, Diagnosis(Blocker.REACH, f"no scan view reachable: {t.note}"))
            continue
        true_B = cell.world.node_in_base(cell.world.node(t.node_id), t.X_W_B)
        node = NodeKeypoints.from_points(true_B["N"], true_B["P"], true_B["U"], true_B["D"])
        try:
            cell.planner.plan(node, t.q_scan, cell.q_drop)
            out[i] = (True, None)
        except PlanningError as exc:
            tried: list = []
            try:  # the candidates' record (the error message summarises it)
                cell.planner.set_scene(node)
                for _ in iter_cut_poses(node, t.q_scan, cell.planner.solver, cell.planner.checker,
                                        cell.planner.settings.cut, tried):
                    pass
            except PlanningError:
                pass
            out[i] = (False, diagnose_planning(tried, str(exc)))
    return out


def _run_row(config, base, source: str, weights, nodes: int, log_path: Path, restation: bool = True):
    from harvest.cell import build_cell
    from harvest.cycle import HarvestCycle
    from harvest.cyclelog import CycleLog
    from harvest.planning.diagnosis import Blocker, Diagnosis, diagnose_outcome
    from harvest.sim.presets import alpha_up_band
    from harvest.simworld import row_nodes

    cell = build_cell(config, base, log_path=log_path, keypoint_source=source, weights=weights,
                      nodes=nodes)
    try:
        moved = 0
        if restation:
            from harvest.planning.station import restation_targets

            before = [t.q_scan is None for t in cell.targets]
            cell.targets = restation_targets(cell.targets, cell.world, cell.planner.solver, cell.q_home,
                                             cell.config.perception)
            moved = sum(b and t.q_scan is not None for b, t in zip(before, cell.targets))
        reach = _reachable(cell)
        with CycleLog(cell.log_path) as log:
            results = HarvestCycle(cell, log).run()
        rows = []
        for r in results:
            t = r.target
            node_t = cell.world.node(t.node_id)
            alpha_up = float(node_t.alpha_up_deg)
            plannable, true_diag = reach.get(r.index, (False, None))
            row = {"node_id": t.node_id, "alpha_up_deg": alpha_up, "alpha_up_band": alpha_up_band(alpha_up),
                   "reachable": plannable, "outcome": r.outcome.value,
                   "perception_ms": r.timings["perception_ms"], "pose3d_ms": r.timings["pose3d_ms"],
                   "plan_ms": r.timings["plan_ms"], "motion_s": r.timings["motion_s"],
                   "views": len(r.views), "message": r.message, "restationed": bool(t.note.startswith("no preferred"))
                   and t.q_scan is not None}
            if r.plan is not None:
                # against the true node nearest to the one that was planned for (the detector
                # may pick a neighbour of the node the scan aimed at: that one is then cut)
                X_B_W = t.X_W_B.inverse()
                N_est = r.plan.node.N
                node = min(row_nodes(cell.world.greenhouse), key=lambda n: np.linalg.norm(X_B_W.apply(n.N) - N_est))
                true_B = cell.world.node_in_base(node, t.X_W_B)
                row.update(evaluate_cut(r.plan, true_B, cell.robot.cutter, 2e3 * node.peduncle_radius_m))
                row["cut_node_id"] = node.node_id
                row["planned_tilt_deg"] = float(r.plan.cut_pose.tilt_deg)
                row["cut_distance_mm"] = float(r.plan.cut_pose.cut_distance_m * 1e3)
                row.update(true_scene_contact(r.plan, cell.robot, cell.world.greenhouse, node, t.X_W_B))
            # what blocks a node not cut within tolerance
            if _cut_own_node(row):
                diag = Diagnosis(Blocker.NONE, "")
            elif r.outcome.value == "harvested":
                diag = Diagnosis(Blocker.PERCEPTION, "cut a neighbour instead" if row.get("cut_node_id") != t.node_id
                                 else "cut outside the cutter's tolerance (the estimate was off)")
            else:
                diag = diagnose_outcome(r.outcome.value, r.message)
                if diag.blocker not in (Blocker.PERCEPTION, Blocker.OTHER) and r.outcome.value != "no_scan_pose":
                    if plannable:  # the estimate plans as blocked, the truth does not
                        diag = Diagnosis(Blocker.PERCEPTION, f"the estimate plans as blocked ({diag.blocker.value}), "
                                         "the true pose does not: " + diag.detail)
                    elif true_diag is not None:
                        diag = true_diag
            row["cause"] = diag.blocker.value
            row["cause_detail"] = diag.detail
            rows.append(row)
        return rows, moved
    finally:
        cell.close()


def _short(text: str, n: int = 90) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[: n - 3] + "..."


def _cut_own_node(r: dict) -> bool:
    """The node's own cycle cut it within tolerance (a cut of a neighbour instead, another
    node of the plant and perhaps unripe, does not count for it)."""
    return r["outcome"] == "harvested" and bool(r.get("within_tolerance")) and r.get("cut_node_id") == r["node_id"]


def _why(r: dict) -> str:
    """Why a node does not count as cut (empty when it does)."""
    if r["outcome"] != "harvested":
        return _short(r.get("message", ""))
    if r.get("cut_node_id") != r["node_id"]:
        return f"cut node {r.get('cut_node_id')} instead (a neighbour)"
    return "" if _cut_own_node(r) else "cut outside the cutter's tolerance"


CAUSES = ("stem", "truss", "neighbour", "reach", "joint_limit", "perception", "other")


def _figures(rows: list[dict]) -> dict:
    reach = [r for r in rows if r["reachable"]]
    done = [r for r in rows if r["outcome"] == "harvested"]
    ok = [r for r in rows if _cut_own_node(r)]
    out_of_tol = [r for r in done if not r.get("within_tolerance")]
    neighbours = [r for r in done if r.get("cut_node_id") != r["node_id"]]

    def med(key: str, rs: list) -> float:
        return float(np.median([r[key] for r in rs])) if rs else float("nan")

    def mx(key: str, rs: list) -> float:
        return float(np.max([r[key] for r in rs])) if rs else float("nan")

    stage = [r["pose3d_ms"] + r["plan_ms"] for r in done]
    causes = {c: sum(r.get("cause") == c for r in rows) for c in CAUSES}
    return {"nodes": len(rows), "cut_within_tolerance": len(ok),
            "cut_within_tolerance_of_nodes": len(ok) / max(1, len(rows)),
            "reachable": len(reach), "plannable_share_diagnostic": len(reach) / max(1, len(rows)),
            "harvested": len(done), "harvested_share": len(done) / max(1, len(rows)),
            "cut_within_tolerance_of_reachable": sum(_cut_own_node(r) for r in reach) / max(1, len(reach)),
            "cuts_out_of_tolerance": len(out_of_tol), "cuts_out_of_tolerance_share": len(out_of_tol) / max(1, len(done)),
            "neighbour_cuts": len(neighbours),
            "true_scene_contacts": sum(bool(r.get("true_contact")) for r in done),
            "true_scene_contacts_by_part": {k: sum(r.get("true_closest") == k for r in done if r.get("true_contact"))
                                            for k in sorted({r.get("true_closest") for r in done
                                                             if r.get("true_contact")})},
            "tilted_cuts": sum(r.get("planned_tilt_deg", 0.0) > 0 for r in done),
            "restationed": sum(bool(r.get("restationed")) for r in rows),
            "causes_not_cut": causes,
            "cut_error_mm_median": med("cut_error_mm", done), "cut_error_mm_max": mx("cut_error_mm", done),
            "angle_error_deg_median": med("angle_error_deg", done), "angle_error_deg_max": mx("angle_error_deg", done),
            "perception_ms_median": med("perception_ms", done), "pose3d_ms_median": med("pose3d_ms", done),
            "plan_ms_median": med("plan_ms", done),
            "plan_plus_3d_ms_median": float(np.median(stage)) if stage else float("nan"),
            "plan_plus_3d_ms_max": float(np.max(stage)) if stage else float("nan"),
            "motion_s_median": med("motion_s", done), "motion_s_max": mx("motion_s", done),
            "motion_s_mean": float(np.mean([r["motion_s"] for r in done])) if done else float("nan"),
            "motion_s_max_one_view": mx("motion_s", [r for r in done if r["views"] == 1]),
            "outcomes": {o: sum(r["outcome"] == o for r in rows) for o in sorted({r["outcome"] for r in rows})}}


def _share(g: dict) -> str:
    return f"{g['cut_within_tolerance_of_nodes']:.3f} ({g['cut_within_tolerance']}/{g['nodes']})"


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
