"""The dry-run / demo report: ``report.md`` + ``report.json`` + pictures, one section per node.

Pictures per node: ``cut_<i>.png`` (the image with the chosen keypoints and the cut pose's
cutter axes projected into it), and when there is a plan ``arm_<i>.png`` (the arm at the cut
pose) and ``joints_<i>.png`` (joint positions and velocities), drawn with the planning
package's plotting (:mod:`harvest.planning.plotting`).

Every node not harvested gets a diagnosis (:mod:`harvest.planning.diagnosis`): what blocks
it (stem, truss, neighbour, reach, joint limit, perception), in its section and in a table
of causes; where the planner found no cut on the estimate, the estimate is re-planned with
the cell's planning settings (as ``harvest replay`` does) to count what blocked each cut
candidate, and ``why_<i>.png`` draws the planner's model of the node (stem pieces, peduncle,
truss) and those counts.

Numbers in ``report.md`` are rounded to what they mean (by the unit in their key: 0.1 mm,
0.1 deg, 1 mm in metres, 0.01 s, 1 ms); ``report.json`` keeps them as computed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from harvest_core.serialize import to_jsonable
from perception import KEYPOINT_NAMES, SKELETON

COLORS = {"U": (255, 80, 80), "N": (255, 255, 0), "D": (80, 160, 255), "P": (255, 0, 255)}


def draw_cut(view, plan, path: str | Path, title: str = "") -> Path | None:
    """The view's image with keypoints, box and the cut pose (cutter x red = blade normal,
    y green = jaw opening, z blue = approach; 30 mm axes) projected with ``view.X_B_C``."""
    import cv2

    if view is None or view.frame is None:
        return None
    img = np.ascontiguousarray(view.frame.color.copy())
    intr = view.frame.intrinsics
    s = max(1, int(round(intr.width / 640)))
    if view.chosen is not None:
        kp = view.chosen.keypoints_px
        x, y, w, h = view.chosen.bbox_xywh
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), (255, 255, 255), s)
        for a, b in SKELETON:
            cv2.line(img, tuple(int(v) for v in kp[a - 1]), tuple(int(v) for v in kp[b - 1]), (255, 255, 255), s)
        for name, p in zip(KEYPOINT_NAMES, kp):
            cv2.circle(img, (int(p[0]), int(p[1])), 3 * s, COLORS[name], -1)
            cv2.putText(img, name, (int(p[0]) + 4 * s, int(p[1]) - 4 * s), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * s,
                        COLORS[name], s)
    if plan is not None:
        X_C_K = view.X_B_C.inverse() @ plan.cut_pose.cut
        o = X_C_K.translation
        if o[2] > 0.01:
            ends = [X_C_K.apply(0.03 * np.eye(3)[k]) for k in range(3)]
            uv0 = intr.project(o)
            for end, col in zip(ends, [(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
                uv = intr.project(end)
                cv2.arrowedLine(img, (int(uv0[0]), int(uv0[1])), (int(uv[0]), int(uv[1])), col, 2 * s, tipLength=0.25)
            cv2.circle(img, (int(uv0[0]), int(uv0[1])), 5 * s, (255, 255, 255), s)
    if title:
        (tw, th), _ = cv2.getTextSize(title[:80], cv2.FONT_HERSHEY_SIMPLEX, 0.5 * s, s)
        cv2.rectangle(img, (4 * s, 4 * s), (12 * s + tw, 10 * s + th), (0, 0, 0), -1)
        cv2.putText(img, title[:80], (8 * s, 6 * s + th), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * s, (255, 255, 255), s)
    path = Path(path)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def write_report(out_dir: str | Path, title: str, results: list, robot, limits, summary: dict,
                 intro: str = "", pictures: bool = True) -> Path:
    """Write the report for ``results`` (:class:`harvest.cycle.CycleResult`) into ``out_dir``."""
    from harvest.cycle import fit_residual_m
    from harvest.planning.plotting import plot_arm, plot_diagnosis, plot_joints

    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    lines = [f"# {title}", ""]
    if intro:
        lines += [intro, ""]
    lines += ["## Summary", "", "| | |", "|---|---|"]
    for k, v in summary.items():
        lines.append(f"| {k} | {_cell(v, k)} |")
    diagnoses = {r.index: diagnose(r) for r in results}
    causes: dict[str, int] = {}
    for d, _ in diagnoses.values():
        if d.blocker.value != "none":
            causes[d.blocker.value] = causes.get(d.blocker.value, 0) + 1
    if causes:
        lines += ["", "## Not harvested: what blocks them", "", "| blocked by | nodes |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in sorted(causes.items(), key=lambda kv: -kv[1])]
    lines += ["", "## Nodes", "",
              "| # | target | outcome | blocked by | view | score | 3D residual [mm] | cut point (B) [m] "
              "| lateral / angle margin | motion [s] | plan [ms] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    sections = []
    for r in results:
        diag, replanned = diagnoses[r.index]
        v = r.best_view
        plan = r.plan
        score = f"{v.chosen.score:.2f}" if v is not None and v.chosen is not None else "-"
        resid = f"{fit_residual_m(v.pose) * 1e3:.1f}" if v is not None and v.pose is not None else "-"
        cut = np.round(plan.cut_pose.cut.translation, 3).tolist() if plan is not None else "-"
        marg = (f"{plan.cut_pose.margins.lateral_mm:.1f} mm / {plan.cut_pose.margins.angle_deg:.0f} deg"
                if plan is not None else "-")
        motion = f"{plan.duration_s + r.timings.get('scan_motion_s', 0.0):.2f}" if plan is not None else "-"
        blocked = diag.blocker.value if diag.blocker.value != "none" else "-"
        lines.append(f"| {r.index} | {r.target.name} | {r.outcome.value} | {blocked} | {v.viewpoint if v else '-'} | "
                     f"{score} | {resid} | {cut} | {marg} | {motion} | {r.timings.get('plan_ms', 0.0):.0f} |")
        sec = [f"### {r.index}: {r.target.name} - {r.outcome.value}", "", r.message.splitlines()[0] if r.message else "", ""]
        if diag.blocker.value != "none":
            sec += [f"- diagnosis: blocked by **{diag.blocker.value}**: {diag.detail}", ""]
        if plan is not None:
            d = plan.to_dict()
            sec += [f"- cut pose: {d['cut_pose']['rotation_deg']:.0f} deg approach rotation, cut "
                    f"{d['cut_pose']['cut_distance_m'] * 1e3:.0f} mm from N; margins "
                    + ", ".join(f"{k}: {_number(k, v)}" for k, v in d["margins"].items()),
                    "- IK (deg): " + ", ".join(f"{k} {np.round(np.degrees(q), 1).tolist()}"
                                               for k, q in plan.waypoints().items()),
                    f"- trajectory: {plan.duration_s:.2f} s ("
                    + ", ".join(f"{s['name']} {s['duration_s']:.2f} s" for s in d["segments"])
                    + f"), min clearance {plan.report.min_clearance_m * 1e3:.1f} mm ({plan.report.closest_pair})", ""]
        if pictures:
            tag = f"{r.index:03d}"
            if draw_cut(v, plan, out / "images" / f"cut_{tag}.png", f"{r.target.name}: {r.outcome.value}"):
                sec.append(f"![cut pose on the image](images/cut_{tag}.png)")
            if replanned is not None:
                planner, node = replanned[0], replanned[1]
                plot_diagnosis(planner, node, diag, out / "images" / f"why_{tag}.png",
                               f"{r.target.name}: {r.outcome.value}, blocked by {diag.blocker.value}")
                sec.append(f"![what blocks the cut](images/why_{tag}.png)")
            if plan is not None:
                plot_arm(robot, plan, out / "images" / f"arm_{tag}.png")
                plot_joints(plan, limits, out / "images" / f"joints_{tag}.png")
                sec += [f"![arm at the cut](images/arm_{tag}.png)", f"![joints](images/joints_{tag}.png)"]
            sec.append("")
        sections += sec
    lines += ["", "## Details", ""] + sections
    (out / "report.md").write_text("\n".join(lines) + "\n")
    doc = {"title": title, "summary": summary, "cycles": [r.record for r in results]}
    (out / "report.json").write_text(json.dumps(to_jsonable(doc), indent=1))
    return out / "report.md"


def diagnose(result) -> tuple:
    """(Diagnosis, the re-planned record or None) for one cycle result: what blocks the node
    (:func:`harvest.planning.diagnosis.diagnose_outcome`); for the planning outcomes the best
    estimate is re-planned (:func:`harvest.planning.diagnosis.replan_record`) for the candidates'
    record."""
    from harvest.planning.diagnosis import diagnose_outcome, replan_record

    outcome = result.outcome.value
    replanned = None
    tried = None
    if outcome in ("collision", "out_of_reach", "planning_failed") and result.record:
        try:
            replanned = replan_record(result.record)
        except Exception:  # noqa: BLE001 - a record the planner cannot read still gets its outcome's diagnosis
            replanned = None
        if replanned is not None:
            tried = replanned[4]
    return diagnose_outcome(outcome, result.message, tried, getattr(result, "failure", None)), replanned


UNIT_DECIMALS = (("_mm", 1), ("_deg", 1), ("_ms", 0), ("_m", 3), ("_s", 2), ("[mm]", 1), ("[s]", 2), ("[ms]", 0))


def _number(key: str, v) -> str:
    """A float rounded to what its key's unit means (see the module docstring)."""
    if not isinstance(v, float):
        return str(v)
    for suffix, decimals in UNIT_DECIMALS:
        if str(key).endswith(suffix):
            return f"{v:.{decimals}f}"
    return f"{v:.3g}"


def _cell(v, key: str = "") -> str:
    if isinstance(v, float):
        return _number(key, v)
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_cell(x, k)}" for k, x in v.items())
    return str(v)
