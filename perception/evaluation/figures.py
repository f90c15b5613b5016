"""The figures of a detector evaluation (the paper's section 2.3): which annotated nodes each image
is judged against, the detections matched to them, the angles through the 3D stage, and
:func:`evaluate`, every figure overall and per viewpoint.

Angles need the 3D stage (:func:`perception.pose3d.estimate_node_pose`) and depth:
alpha-anno lifts the annotated keypoints (with the annotated box), alpha-kp the predicted
keypoints of matched detections (with the predicted box), alpha-4kp the alpha-kp nodes
whose four keypoints are correct at PDJ@0.2. Truth is the annotation's ``alpha_up_deg`` /
``alpha_down_deg`` or, failing that, the angles of its ``keypoints_3d_C``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from perception.dataset import Dataset, Sample
from perception.detector.detection import Detection
from perception.evaluation import metrics as M

VIEWPOINTS: tuple[str, ...] = ("V1", "V2", "V3", "V4", "V5")
NEGATIVE_GROUP = "distractor-only"


def image_group(sample: Sample, labelled_set: bool = True) -> str:
    """Viewpoint of an image; distractor frames (aimed at a leaf node, or without any
    annotated node in a labelled set) form their own group."""
    if is_distractor_frame(sample, labelled_set):
        return NEGATIVE_GROUP
    return sample.extra.get("viewpoint") or (sample.nodes[0].viewpoint if sample.nodes else None) or "unknown"


def is_labelled(samples: Sequence[Sample]) -> bool:
    """Whether a set says where its nodes are: some image has an annotated node or is marked
    as aimed at something (``target_kind``, as ``harvest synth`` writes). In a set without
    either (images nobody labelled) a frame without nodes is not a negative: it is unknown."""
    return any(s.nodes or "target_kind" in s.extra for s in samples)


def true_angles(node) -> tuple[float, float]:
    """(alpha_up, alpha_down) [deg] of an annotation, NaN when unknown."""
    up, down = node.extra.get("alpha_up_deg"), node.extra.get("alpha_down_deg")
    if up is not None and down is not None:
        return float(up), float(down)
    if node.keypoints_3d_C is not None:
        from perception.pose3d import angles_from_points

        a, b = angles_from_points(node.keypoints_3d_C)
        return math.degrees(a), math.degrees(b)
    return float("nan"), float("nan")


def _pose_angles(frame, kp, box_xywh, method: str) -> tuple[float, float, str | None]:
    from harvest_core.errors import HarvestError
    from perception.pose3d import estimate_node_pose

    try:
        pose = estimate_node_pose(frame, kp, box_xywh, method=method)
    except HarvestError as exc:
        return float("nan"), float("nan"), type(exc).__name__
    return pose.alpha_up_deg, pose.alpha_down_deg, None


def angle_rows(dataset: Dataset, matches: Sequence[M.KeypointMatch], method: str = "paper",
               progress: bool = False, gts: Sequence[Sequence] | None = None) -> list[dict]:
    """One row per ground-truth node with truth, alpha-anno and alpha-kp angles [deg]."""
    from tqdm import tqdm

    rows = []
    frames: dict[int, object] = {}
    for m in tqdm(matches, desc="3D stage", unit="node", disable=not progress):
        sample = dataset.samples[m.image_index]
        node = (gts[m.image_index] if gts is not None else sample.nodes)[m.node_index]
        tu, td = true_angles(node)
        row = {"image": m.image_index, "node": m.node_index, "group": image_group(sample),
               "true_up": tu, "true_down": td, "anno_up": np.nan, "anno_down": np.nan,
               "kp_up": np.nan, "kp_down": np.nan, "all4": M.all_correct(m, 0.2), "fail_anno": None, "fail_kp": None}
        if not np.isfinite(tu) or not sample.has_depth:
            rows.append(row)
            continue
        if m.image_index not in frames:
            frames = {m.image_index: sample.load_frame()}
        frame = frames[m.image_index]
        if node.labelled.all():
            row["anno_up"], row["anno_down"], row["fail_anno"] = _pose_angles(frame, node.keypoints_px,
                                                                              node.bbox_xywh, method)
        if m.detection is not None:
            d = m.detection
            row["kp_up"], row["kp_down"], row["fail_kp"] = _pose_angles(frame, d.keypoints_px, d.box_xywh, method)
        rows.append(row)
    return rows


def angle_metrics(rows: Sequence[dict]) -> dict:
    out = {}
    for name, sel in (("alpha_anno", lambda r: True), ("alpha_kp", lambda r: True), ("alpha_4kp", lambda r: r["all4"])):
        src = "anno" if name == "alpha_anno" else "kp"
        chosen = [r for r in rows if sel(r)]
        out[name] = {
            "up": M.angle_errors([r[f"{src}_up"] for r in chosen], [r["true_up"] for r in chosen]),
            "down": M.angle_errors([r[f"{src}_down"] for r in chosen], [r["true_down"] for r in chosen]),
            "failures": sum(r[f"fail_{src}"] is not None for r in chosen),
        }
    return out


def is_distractor_frame(sample: Sample, labelled_set: bool = True) -> bool:
    """A frame aimed at a leaf (petiole) node (synthetic ``target_kind: leaf``) or, in a
    labelled set (:func:`is_labelled`), one with no peduncle node annotated."""
    return sample.extra.get("target_kind") == "leaf" or (labelled_set and not sample.nodes)


def ground_truth(sample: Sample, gt_mode: str) -> tuple[list, list]:
    """(nodes evaluated, nodes ignored) of one image.

    ``target``: when the dataset marks the node a frame is aimed at (``is_target``, as
    ``harvest synth`` does), that node is the truth, as in the paper's one-node images; the
    other annotated nodes are ignored (a detection on them is neither right nor wrong). A set
    that marks none (a CVAT export labelling every node) has its aimed-at node taken as the
    labelled one nearest the image centre (:func:`centre_node`), where a camera aimed at a node
    sees it: judging one kept detection an image against every node would cap the recall.
    ``all``: every annotated node is truth."""
    nodes = list(sample.nodes)
    if gt_mode == "target" and any("is_target" in n.extra for n in nodes):
        return [n for n in nodes if n.extra.get("is_target")], [n for n in nodes if not n.extra.get("is_target")]
    if gt_mode == "target" and len(nodes) > 1 and sample.width > 0 and sample.height > 0:
        aimed = centre_node(nodes, (sample.width, sample.height))
        return [aimed], [n for n in nodes if n is not aimed]
    return nodes, []


def centre_node(nodes: Sequence, image_wh: tuple[int, int]):
    """The node whose N (its box centre where N is not labelled) lies nearest the image centre."""
    centre = np.asarray(image_wh, float) / 2.0

    def where(n):
        if np.asarray(n.visibility)[1] > 0:
            return np.asarray(n.keypoints_px[1], float)
        x, y, w, h = n.bbox_xywh
        return np.array([x + w / 2, y + h / 2])

    return min(nodes, key=lambda n: float(np.linalg.norm(where(n) - centre)))


def _drop_ignored(dets: list[Detection], ignored: list, iou: float) -> list[Detection]:
    if not ignored or not dets:
        return dets
    ious = M.box_iou(np.array([d.box for d in dets]), M.xywh_to_xyxy(np.array([n.bbox_xywh for n in ignored])))
    return [d for d, row in zip(dets, ious) if row.max() < iou]


def leaf_false_positives(samples: Sequence[Sample], preds, score_threshold: float,
                         labelled_set: bool | None = None) -> dict:
    """Share of distractor frames where a detection (score >= threshold) is on no annotated
    peduncle node (IoU < 0.3 with every annotated box and its N more than 0.2 box diagonals
    from every annotated N): in a frame aimed at a leaf node, that is the leaf node. The rate
    is NaN (n/a) without distractor frames, as in a set nobody labelled (``labelled_set``,
    default :func:`is_labelled` of ``samples``)."""
    if labelled_set is None:
        labelled_set = is_labelled(samples)
    frames = hits = 0
    for s, dets in zip(samples, preds):
        if not is_distractor_frame(s, labelled_set):
            continue
        frames += 1
        nodes = list(s.nodes)
        for d in dets:
            if d.score < score_threshold:
                continue
            if nodes:
                iou = M.box_iou(d.box[None], M.xywh_to_xyxy(np.array([n.bbox_xywh for n in nodes]))).max()
                dist = min(np.linalg.norm(d.keypoints_px[1] - n.keypoints_px[1]) for n in nodes)
                if iou >= 0.3 or dist <= 0.2 * d.diagonal_px:
                    continue
            hits += 1
            break
    return {"n_frames": frames, "n_with_detection": hits, "rate": hits / frames if frames else float("nan")}


def _figures(samples, gts, preds, matches, rows, score_threshold: float, raw_preds=None,
             labelled_set: bool = True) -> dict:
    fig = {
        "n_images": len(samples),
        "n_nodes": sum(len(g) for g in gts),
        "detection": M.detection_metrics(gts, preds, score_threshold),
        "pdj": M.pdj_metrics(matches),
        "false_positives": leaf_false_positives(samples, raw_preds if raw_preds is not None else preds,
                                                score_threshold, labelled_set),
    }
    if rows is not None:
        fig["angles"] = angle_metrics(rows)
    return fig


def evaluate(dataset: Dataset, predictions: Sequence[Sequence[Detection]], *, angles: bool = True,
             pose_method: str = "paper", match_iou: float = 0.5, score_threshold: float = 0.5,
             gt_mode: str = "target", progress: bool = False) -> dict:
    """All figures, overall and per viewpoint, plus the curves the report plots.

    ``predictions`` should hold low-score detections too (AP needs the whole curve); F1,
    precision, recall and the distractor figure use those with score >= score_threshold.
    On a set without any labelled node (:func:`is_labelled`) every figure is n/a (NaN) and
    ``labelled`` is false."""
    samples = dataset.samples
    labelled = is_labelled(samples)
    split = [ground_truth(s, gt_mode) for s in samples]
    gts = [g for g, _ in split]
    raw = [list(p) for p in predictions]
    preds = [_drop_ignored(p, ign, match_iou) for p, (_, ign) in zip(raw, split)]
    matches = M.match_keypoints(gts, preds, match_iou)
    rows = angle_rows(dataset, matches, pose_method, progress, gts) if angles else None
    overall = _figures(samples, gts, preds, matches, rows, score_threshold, raw, labelled)
    overall["coco"] = M.coco_metrics(gts, preds, [(s.width, s.height) for s in samples])
    group_of = [image_group(s, labelled) for s in samples]
    groups = sorted(set(group_of), key=lambda g: (g not in VIEWPOINTS, g))
    by_view = {}
    for g in groups:
        idx = [i for i, s in enumerate(samples) if group_of[i] == g]
        keep = set(idx)
        sub_matches = [m for m in matches if m.image_index in keep]
        sub_rows = [r for r in rows if r["image"] in keep] if rows is not None else None
        by_view[g] = _figures([samples[i] for i in idx], [gts[i] for i in idx], [preds[i] for i in idx],
                              sub_matches, sub_rows, score_threshold, [raw[i] for i in idx], labelled)
    c50, c75 = M.detection_curve(gts, preds, 0.5), M.detection_curve(gts, preds, 0.75)
    fractions = np.linspace(0, 0.3, 31)
    marked = any("is_target" in n.extra for s in samples for n in s.nodes)
    return {
        "gt_mode": gt_mode,
        "gt_used": "all" if gt_mode != "target" else "target" if marked else "centre",
        "labelled": labelled,
        "overall": overall,
        "by_viewpoint": by_view,
        "settings": {"match_iou": match_iou, "score_threshold": score_threshold, "pose_method": pose_method,
                     "oks_sigmas": list(M.OKS_SIGMAS)},
        "curves": {
            "pr": {"0.5": {"precision": c50.precision.tolist(), "recall": c50.recall.tolist()},
                   "0.75": {"precision": c75.precision.tolist(), "recall": c75.recall.tolist()}},
            "pdj_vs_f": {"f": fractions.tolist(), **{k: v.tolist() for k, v in M.pdj_curve(matches, fractions).items()}},
            "angle_rows": rows or [],
        },
    }
