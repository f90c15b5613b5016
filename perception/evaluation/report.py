"""Evaluate detections on a labelled dataset and write the paper-style report.

``evaluate(dataset, predictions)`` computes every figure of section 2.3 overall and per
viewpoint (V1..V5, as the paper's tables 3, 6 and 7); ``write_report(result, out)`` writes
``report.json``, ``report.md``, the predictions in COCO results format (``predictions.json``:
the kept detections; ``predictions_all.json``: every detection before the selection) and the
pictures ``pr_curves.png``, ``pdj_vs_f.png``, ``angle_errors.png`` and ``detections.png``.

The headline is the selection the harvest cells use (``aimed``: the confident detection
nearest the image centre, among those in the depth range when there is depth), named as
such; the paper's mode (the most confident detection, colour only) stands beside it. A set
without any labelled node has nothing to measure: its figures are n/a, not 0.

The figures are computed in :mod:`perception.evaluation.figures` and the Markdown is written by
:mod:`perception.evaluation.report_markdown`; their names are importable from here too.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from harvest_core.serialize import to_jsonable
from perception import KEYPOINT_NAMES
from perception.dataset import Dataset, Sample
from perception.detector.detection import Detection, keep_detections, within_depth
from perception.evaluation import metrics as M
from perception.evaluation.figures import (
    NEGATIVE_GROUP,
    VIEWPOINTS,
    angle_metrics,
    angle_rows,
    centre_node,
    evaluate,
    ground_truth,
    image_group,
    is_distractor_frame,
    is_labelled,
    leaf_false_positives,
    true_angles,
)
from perception.evaluation.report_markdown import SELECTION_WORDS, headline, markdown

__all__ = ["NEGATIVE_GROUP", "SELECTION_WORDS", "VIEWPOINTS", "angle_metrics", "angle_rows", "centre_node",
           "coco_results", "contact_sheet", "depth_filtered", "evaluate", "evaluate_detector", "ground_truth",
           "headline", "image_group", "is_distractor_frame", "is_labelled", "leaf_false_positives", "markdown",
           "run_detector", "selection_ways", "true_angles", "write_report"]


def run_detector(detector, dataset: Dataset, score_threshold: float | None = None, progress: bool = True,
                 keep: str | None = None) -> tuple[list[list[Detection]], list[float]]:
    """Detections for every image and the seconds each took; a 4-channel detector (RGB + depth)
    gets each sample's aligned depth as its input (the depth range stays the report's to apply)."""
    import time

    from tqdm import tqdm

    preds, times = [], []
    with_depth = getattr(detector, "input_channels", 3) == 4
    for sample in tqdm(dataset.samples, desc="detect", unit="img", disable=not progress):
        img = sample.load_color()
        depth = {"depth_m": sample.load_depth_m(), "depth_filter": False} if with_depth else {}
        t0 = time.perf_counter()
        preds.append(detector.detect(img, keep=keep, score_threshold=score_threshold, **depth))
        times.append(time.perf_counter() - t0)
    return preds, times


def _plots(result: dict, out: Path, dataset: Dataset | None, predictions) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cur = result["curves"]
    fig, ax = plt.subplots(figsize=(5, 4))
    for t, c in cur["pr"].items():
        ax.plot([0] + c["recall"], [1] + c["precision"], label=f"IoU {t}")
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1.02), ylim=(0, 1.02), title="Precision-recall (boxes)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "pr_curves.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 4))
    for k in KEYPOINT_NAMES:
        ax.plot(cur["pdj_vs_f"]["f"], cur["pdj_vs_f"][k], label=k)
    for f in M.PDJ_FRACTIONS:
        ax.axvline(f, color="0.8", lw=0.8)
    ax.set(xlabel="f (fraction of predicted box diagonal)", ylabel="PDJ [%]", ylim=(0, 101), title="PDJ against f")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "pdj_vs_f.png", dpi=100)
    plt.close(fig)

    rows = cur["angle_rows"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, side in zip(axes, ("up", "down")):
        for src, label in (("anno", "alpha-anno"), ("kp", "alpha-kp")):
            e = [abs(r[f"{src}_{side}"] - r[f"true_{side}"]) for r in rows
                 if np.isfinite(r[f"{src}_{side}"]) and np.isfinite(r[f"true_{side}"])]
            if e:
                ax.hist(e, bins=20, range=(0, max(30, max(e))), alpha=0.6, label=f"{label} (n={len(e)})")
        ax.set(xlabel=f"|alpha_{side} error| [deg]", ylabel="nodes", title=f"alpha_{side}")
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        else:
            ax.text(0.5, 0.5, "no angles (no depth or 3D truth)", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(out / "angle_errors.png", dpi=100)
    plt.close(fig)

    if dataset is not None and predictions is not None:
        contact_sheet(dataset, predictions, out / "detections.png")


def contact_sheet(dataset: Dataset, predictions, path: Path, n: int = 12, cols: int = 4, tile_w: int = 400) -> None:
    """A grid of images with truth (green) and detections (magenta box, coloured keypoints)."""
    import cv2

    colours = [(255, 255, 0), (255, 0, 0), (0, 128, 255), (255, 0, 255)]  # U N D P
    idx = np.linspace(0, len(dataset) - 1, min(n, len(dataset))).round().astype(int) if len(dataset) else []
    tiles = []
    for i in idx:
        s = dataset.samples[i]
        img = s.load_color().copy()
        for node in s.nodes:
            x, y, w, h = node.bbox_xywh
            cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), (0, 255, 0), 2)
            for (u, v), vis in zip(node.keypoints_px, node.visibility):
                if vis:
                    cv2.circle(img, (int(u), int(v)), 5, (0, 255, 0), 2)
        for d in predictions[i]:
            b = d.box.astype(int)
            cv2.rectangle(img, (b[0], b[1]), (b[2], b[3]), (255, 0, 255), 2)
            cv2.putText(img, f"{d.score:.2f}", (b[0], max(b[1] - 4, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 0, 255), 2)
            for (u, v, _), col in zip(d.keypoints, colours):
                cv2.circle(img, (int(u), int(v)), 4, col, -1)
        scale = tile_w / img.shape[1]
        tiles.append(cv2.resize(img, (tile_w, int(img.shape[0] * scale))))
    if not tiles:
        return
    th = max(t.shape[0] for t in tiles)
    rows = []
    for r in range(0, len(tiles), cols):
        row = [np.pad(t, ((0, th - t.shape[0]), (0, 0), (0, 0))) for t in tiles[r:r + cols]]
        row += [np.zeros((th, tile_w, 3), np.uint8)] * (cols - len(row))
        rows.append(np.concatenate(row, axis=1))
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))


def coco_results(samples: Sequence[Sample], predictions: Sequence[Sequence[Detection]]) -> list[dict]:
    """Detections in COCO results format: one ``{"image_id", "category_id": 1, "bbox": [x, y, w, h],
    "score", "keypoints": [u, v, score] for U, N, D, P}`` per detection, the image id being the
    dataset's (pycocotools' ``COCO.loadRes`` and ``harvest pose3d --keypoints`` read it; the
    keypoint score is torchvision's heatmap logit)."""
    out = []
    for sample, dets in zip(samples, predictions):
        for d in dets:
            kp = np.asarray(d.keypoints, dtype=float)
            out.append({"image_id": int(sample.image_id), "category_id": 1,
                        "bbox": [round(float(v), 2) for v in d.box_xywh], "score": round(float(d.score), 5),
                        "keypoints": [round(float(v), 3) for v in kp.reshape(-1)]})
    return out


def write_report(result: dict, out: str | Path, dataset: Dataset | None = None, predictions=None,
                 title: str = "Detector evaluation", all_predictions=None) -> Path:
    """report.json + report.md + pictures into ``out``, and with ``dataset``, ``predictions``
    (the kept detections) as ``predictions.json`` and ``all_predictions`` (every detection) as
    ``predictions_all.json``, both in COCO results format (:func:`coco_results`); returns the
    Markdown path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(to_jsonable(result), indent=1))
    if dataset is not None:
        for name, preds in (("predictions.json", predictions), ("predictions_all.json", all_predictions)):
            if preds is not None:
                (out / name).write_text(json.dumps(coco_results(dataset.samples, preds)))
    md = out / "report.md"
    md.write_text(markdown(result, title))
    _plots(result, out, dataset, predictions)
    return md


def depth_filtered(preds: list[list[Detection]], samples: Sequence[Sample],
                   depth_range_m: tuple[float, float]) -> list[list[Detection]]:
    """Each image's detections whose N lies within ``depth_range_m`` of the camera (its
    sample's aligned depth; :func:`~perception.detector.detection.within_depth`)."""
    return [within_depth(p, s.load_frame().depth_m, depth_range_m) for p, s in zip(preds, samples)]


def selection_ways(gt_mode: str, with_depth: bool) -> list[tuple[str, str, str, bool]]:
    """The selections a report compares, as (name, keep mode, truth, among the depth-filtered
    detections): the paper's mode and ``aimed`` against ``gt_mode`` (with the depth range
    too when ``with_depth``), and every detection against every annotated node."""
    ways = [("paper's mode (most confident)", "most_confident", gt_mode, False),
            ("aimed (nearest the centre)", "aimed", gt_mode, False)]
    if with_depth:
        ways += [("paper's mode, depth range", "most_confident", gt_mode, True),
                 ("aimed, depth range", "aimed", gt_mode, True)]
    return ways + [("every detection", "all", "all", False)]


def evaluate_detector(detector, dataset: Dataset, out: str | Path | None, *, keep: str | None = "aimed",
                      gt_mode: str = "target", score_threshold: float | None = None, pose_method: str = "paper",
                      angles: bool = True, progress: bool = True, title: str | None = None,
                      depth_range_m: tuple[float, float] | None | str = "config") -> tuple[dict, Path | None]:
    """Detect on every image (low-score detections kept for the PR curves), evaluate and,
    when ``out`` is given, write the report. Returns (result, report.md path or None).

    ``keep`` is the headline selection: ``aimed`` by default, as the harvest cells choose (None:
    the configuration's ``inference.keep``); every other selection is in ``result["selections"]``.

    ``depth_range_m`` (default: the configuration's ``inference.depth_range_m``; None: colour
    only): on a dataset with depth, detections whose N lies outside it are dropped before
    ``keep`` chooses (the paper's section 4.2); the report shows both."""
    thr = detector.config.inference.score_threshold if score_threshold is None else score_threshold
    keep = keep or detector.config.inference.keep
    if isinstance(depth_range_m, str):
        depth_range_m = detector.config.inference.depth_range_m
    if depth_range_m is not None and not all(s.has_depth for s in dataset.samples):
        depth_range_m = None  # a colour-only dataset: the paper's setting
    preds_all, times = run_detector(detector, dataset, score_threshold=0.05, progress=progress, keep="all")
    sizes = [(s.width, s.height) for s in dataset.samples]
    near = None if depth_range_m is None else depth_filtered(preds_all, dataset.samples, depth_range_m)
    preds = [keep_detections(p, keep, wh, thr) for p, wh in zip(preds_all if near is None else near, sizes)]
    result = evaluate(dataset, preds, angles=angles and all(s.has_depth for s in dataset.samples),
                      pose_method=pose_method, score_threshold=thr, gt_mode=gt_mode, progress=progress)
    result["selections"] = {}
    for name, mode, truth, by_depth in selection_ways(gt_mode, near is not None):
        if (mode, truth, by_depth) == (keep, gt_mode, near is not None):
            o = result["overall"]  # the selection evaluated above
        else:
            chosen = [keep_detections(p, mode, wh, thr) for p, wh in zip(near if by_depth else preds_all, sizes)]
            o = evaluate(dataset, chosen, angles=False, score_threshold=thr, gt_mode=truth)["overall"]
        result["selections"][name] = {"keep": mode, "gt_mode": truth, "depth_range": by_depth,
                                      **{k: o[k] for k in ("detection", "pdj", "coco", "false_positives")}}
    result["meta"] = {"detector": detector.config.name, "weights": detector.source, "dataset": str(dataset.root),
                      "keep": keep, "depth_range_m": None if depth_range_m is None else list(depth_range_m),
                      "flip_test": bool(detector.config.inference.flip_test),
                      "median_inference_ms": float(np.median(times) * 1e3) if times else None}
    if out is None:
        return result, None
    md = write_report(result, out, dataset, preds, title or f"Detector evaluation: {detector.config.name}",
                      all_predictions=preds_all)
    return result, md
