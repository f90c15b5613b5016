"""The report's Markdown: the headline selection beside the paper's mode, then the paper's tables
(detection, PDJ, angles) overall and per viewpoint, from the result :func:`~perception.evaluation.figures.evaluate`
returns.
"""

from __future__ import annotations

import numpy as np

from perception import KEYPOINT_NAMES


def _f(x, digits=3) -> str:
    """A figure rounded to ``digits``; "n/a" where there was nothing to measure (NaN, None)."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}"


def _pct(x, digits=1) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.{digits}f} %"


SELECTION_WORDS = {"most_confident": "the paper's mode, the most confident detection",
                   "aimed": "the confident detection nearest the image centre (the harvest cells' selection)",
                   "all": "every detection"}


def headline(result: dict) -> tuple[str, dict, str | None, dict | None]:
    """(name, figures) of the report's headline selection and of the paper's mode beside it
    (None when the headline is the paper's mode), from ``result["selections"]``."""
    sel = result.get("selections") or {}
    meta = result.get("meta", {})
    keep, by_depth = meta.get("keep"), bool(meta.get("depth_range_m"))
    name = next((n for n, a in sel.items() if a["keep"] == keep and a["depth_range"] == by_depth), None)
    paper = next((n for n, a in sel.items() if a["keep"] == "most_confident" and not a["depth_range"]), None)
    if name is None:
        return "", result["overall"], None, None
    if paper == name:
        paper = None
    return name, sel[name], paper, (sel[paper] if paper else None)


def _headline_lines(result: dict) -> list[str]:
    name, fig, paper_name, paper = headline(result)
    if not name:
        return []
    cols = [(name, fig)] + ([(paper_name, paper)] if paper is not None else [])
    L = [f"## Headline: {name}", ""]
    meta = result.get("meta", {})
    what = SELECTION_WORDS.get(meta.get("keep"), meta.get("keep", ""))
    if meta.get("depth_range_m"):
        near, far = meta["depth_range_m"]
        what += f", among those whose N lies {near}-{far} m from the camera"
    L.append(f"Kept per image: {what}" + ("; beside it the paper's mode (the most confident detection, colour "
                                          "only, as in Ci et al.)." if paper is not None else "."))
    L += ["", "| figure | " + " | ".join(n for n, _ in cols) + " |", "|---|" + "---|" * len(cols)]
    rows = [("AP@0.5 (all-point)", lambda a: _f(a["detection"]["0.5"]["ap_all_point"])),
            ("AP@0.5 (COCO, pycocotools)", lambda a: _f(a["detection"]["0.5"]["ap_coco101"])),
            ("F1@0.5", lambda a: _f(a["detection"]["0.5"]["f1"])),
            ("PDJ@0.2 mean [%]", lambda a: _f(a["pdj"]["0.2"]["mean"], 1)),
            ("OKS keypoint AP", lambda a: _f(a["coco"]["keypoints"]["ap"])),
            ("distractor frames with a leaf-node detection",
             lambda a: f"{a['false_positives']['n_with_detection']} of {a['false_positives']['n_frames']} "
                       f"({_pct(a['false_positives']['rate'])})" if a["false_positives"]["n_frames"] else "n/a")]
    for label, get in rows:
        L.append(f"| {label} | " + " | ".join(get(a) for _, a in cols) + " |")
    return L + [""]


def _truth_words(result: dict) -> str:
    used = result.get("gt_used", result.get("gt_mode"))
    if used == "target":
        return "the node each frame is aimed at (other annotated nodes ignored)"
    if used == "centre":
        return ("the annotated node nearest the image centre, taken as the one each frame is aimed at (the set "
                "marks none; other annotated nodes ignored; `--gt all` judges against every node)")
    return "every annotated node"


def markdown(result: dict, title: str = "Detector evaluation") -> str:
    o, views = result["overall"], result["by_viewpoint"]
    order = ["all"] + list(views)
    fig = {"all": o, **views}
    L = [f"# {title}", ""]
    if result.get("meta"):
        for k, v in result["meta"].items():
            L.append(f"- {k}: {v}")
        L.append("")
    meta = result.get("meta", {})
    kept = SELECTION_WORDS.get(meta.get("keep"), "")
    if meta.get("depth_range_m"):
        near, far = meta["depth_range_m"]
        kept += f", among those whose N lies {near}-{far} m from the camera (the paper's section 4.2)"
    L += [f"{o['n_images']} images, {o['n_nodes']} annotated nodes. Kept per image unless stated: {kept}; "
          f"PDJ over ground-truth nodes (a missed node counts as all keypoints missed). Ground truth: "
          + _truth_words(result) + ".", ""]
    if not result.get("labelled", True):
        L += ["**Nothing to measure:** no image of this set has a labelled node (and none is marked as aimed at "
              "something), so every figure is n/a: a detection here is neither right nor wrong. The detections "
              "are in `predictions.json` (COCO results format).", ""]
    L += _headline_lines(result)
    L += ["## Node detection (paper tables 2 and 3)", "",
          "| view | images | AP@0.5 | AP@0.75 | AP@0.5:0.95 | F1@0.5 | F1@0.75 | F1@0.5:0.95 | COCO AP@0.5 (101-pt) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for g in order:
        d = fig[g]["detection"]
        if fig[g]["n_nodes"] == 0:
            continue
        L.append(f"| {g} | {fig[g]['n_images']} | {_f(d['0.5']['ap_all_point'])} | {_f(d['0.75']['ap_all_point'])} | "
                 f"{_f(d['0.5:0.95']['ap_all_point'])} | {_f(d['0.5']['f1'])} | {_f(d['0.75']['f1'])} | "
                 f"{_f(d['0.5:0.95']['f1'])} | {_f(d['0.5']['ap_coco101'])} |")
    c = o["coco"]
    L += ["", f"pycocotools: box AP {_f(c['bbox']['ap'])}, AP50 {_f(c['bbox']['ap50'])}, AP75 {_f(c['bbox']['ap75'])}; "
          f"OKS keypoint AP {_f(c['keypoints']['ap'])}, AP50 {_f(c['keypoints']['ap50'])}, AP75 "
          f"{_f(c['keypoints']['ap75'])} (sigmas U N D P = {result['settings']['oks_sigmas']}).", ""]
    fp = o["false_positives"]
    L += [f"Distractor frames (aimed at a leaf node) with a detection on no peduncle node "
          f"(score >= {result['settings']['score_threshold']}): "
          + (f"{fp['n_with_detection']} of {fp['n_frames']} ({_pct(fp['rate'])})." if fp["n_frames"] else "n/a (none in this set)."),
          ""]
    if result.get("selections"):
        L += ["## The same detections, kept and judged other ways", "",
              "Paper's mode: the most confident detection against the aimed-at node. Aimed: the confident "
              "detection nearest the image centre against the aimed-at node. Depth range: the same, among the "
              "detections whose N lies in the depth range (section 4.2). Every detection: all kept, against "
              "every annotated node (the detector's own accuracy on everything it should find).", "",
              "| kept | truth | AP@0.5 | AP@0.75 | AP@0.5:0.95 | F1@0.5 | PDJ@0.2 mean | U | N | D | P | OKS AP | leaf FP frames |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, a in result["selections"].items():
            d, p02, fp = a["detection"], a["pdj"]["0.2"], a["false_positives"]
            L.append(f"| {name} | {a['gt_mode']} | {_f(d['0.5']['ap_all_point'])} | {_f(d['0.75']['ap_all_point'])} | "
                     f"{_f(d['0.5:0.95']['ap_all_point'])} | {_f(d['0.5']['f1'])} | {_f(p02['mean'], 1)} | "
                     + " | ".join(_f(p02['per_keypoint'][k], 1) for k in "UNDP")
                     + f" | {_f(a['coco']['keypoints']['ap'])} | "
                     + (f"{fp['n_with_detection']}/{fp['n_frames']} |" if fp["n_frames"] else "n/a |"))
        L.append("")
    L += ["## Keypoints: detection-wise PDJ (paper table 4)", "", "| f | <50% | 50% (2/4) | 75% (3/4) | 100% (4/4) |",
          "|---|---|---|---|---|"]
    for f in ("0.05", "0.1", "0.2"):
        dw = o["pdj"][f]["detection_wise"]
        L.append(f"| {f} | " + " | ".join(_f(dw[k], 1) for k in ("<50%", "50%", "75%", "100%")) + " |")
    L += ["", "## Keypoints: PDJ per keypoint [%] (paper tables 5 and 6)", "",
          "| view | f | U | N | D | P | mean |", "|---|---|---|---|---|---|---|"]
    for g in order:
        if fig[g]["n_nodes"] == 0:
            continue
        for f in ("0.05", "0.1", "0.2") if g == "all" else ("0.2",):
            p = fig[g]["pdj"][f]
            L.append(f"| {g} | {f} | " + " | ".join(_f(p["per_keypoint"][k], 1) for k in KEYPOINT_NAMES)
                     + f" | {_f(p['mean'], 1)} |")
    if "angles" in o:
        L += ["", f"## Angles (paper table 7; 3D stage: {result['settings']['pose_method']})", "",
              "| view | set | n | MAE up [deg] | MAE down [deg] | MRE up [%] | MRE down [%] | 3D failures |",
              "|---|---|---|---|---|---|---|---|"]
        for g in order:
            if "angles" not in fig[g] or fig[g]["n_nodes"] == 0:
                continue
            for s in ("alpha_anno", "alpha_kp", "alpha_4kp"):
                a = fig[g]["angles"][s]
                L.append(f"| {g} | {s} | {a['up']['n']} | {_f(a['up']['mae_deg'], 2)} | {_f(a['down']['mae_deg'], 2)} | "
                         f"{_f(a['up']['mre_pct'], 1)} | {_f(a['down']['mre_pct'], 1)} | {a['failures']} |")
    L += ["", "Pictures: `pr_curves.png`, `pdj_vs_f.png`, `angle_errors.png`, `detections.png`. Predictions in COCO "
          "results format: `predictions.json` (the kept detections: `harvest pose3d DATASET --keypoints` lifts them), "
          "`predictions_all.json` (every detection, score >= 0.05, before the selection).", ""]
    return "\n".join(L)
