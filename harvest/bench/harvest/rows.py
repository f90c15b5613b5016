"""``bench harvest``'s records: one simulated row's cycles run and judged node by node (outcome,
cut accuracy against the truth, true-plant contact, what blocks a node not cut), and the
figures pooled from such records (:func:`_figures`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest.bench.harvest.truth import evaluate_cut, true_scene_contact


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
            out[i] = (False, diagnose_planning(tried, exc))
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
                   "views": len(r.views), "message": r.message, "restationed": t.restationed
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
                diag = diagnose_outcome(r.outcome.value, r.message, failure=r.failure)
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
