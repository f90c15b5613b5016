"""``harvest pose3d DATASET --json OUT``: run the 3D stage on a dataset folder."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Lift the 2D keypoints U, N, D, P of every peduncle node in a dataset to 3D and write the
per-node angles alpha_up / alpha_down, the node pose X_C_N and quality figures as JSON.

Keypoints are the dataset's ground truth, or predictions given with --keypoints in COCO
results format (a list of {"image_id", "keypoints": [u, v, score] x 4 in U N D P order,
"score", optional "bbox"}); by default only the most confident prediction per image is
used, as in the paper. When the dataset holds 3D ground truth (keypoints_3d_C, as
`harvest synth` writes), errors against it are written too. Nodes whose pose cannot be
computed (no depth at a keypoint, an unreadable depth file, ...) are listed with the reason,
and the run goes on; none is invented.

Exit status: 0 every node posed, 2 bad input (nothing written), 3 some nodes not posed (listed
at the end).

Example:
  harvest pose3d data/synth --json out/pose3d.json --method improved
"""


def register(sub) -> None:
    p = sub.add_parser("pose3d", help="3D node poses from 2D keypoints and depth (writes JSON)",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", metavar="DATASET", help="dataset folder (or annotation file) with depth")
    p.add_argument("--json", metavar="OUT", required=True, help="write the per-node results here")
    p.add_argument("--method", choices=("paper", "improved"), default="paper",
                   help="the paper's 3D stage (default) or the improved one")
    p.add_argument("--keypoints", metavar="PRED.json", help="predicted keypoints (COCO results) instead of ground truth")
    p.add_argument("--all-detections", action="store_true",
                   help="with --keypoints: use every prediction, not only the most confident per image")
    p.add_argument("--w", type=float, default=0.03, help="disc radius as a fraction of the box diagonal (0.03)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    import numpy as np
    from tqdm import tqdm

    from harvest.commands.common import finish
    from harvest_core.errors import DatasetError, HarvestError, PerceptionError
    from perception.dataset import Dataset
    from perception.node_pose import Pose3DParams
    from perception.pose3d import angles_from_points, estimate_node_pose

    ds = Dataset.open(args.dataset)
    params = Pose3DParams(w=args.w)
    predictions = _read_predictions(Path(args.keypoints), args.all_detections) if args.keypoints else None
    records = []
    n_images_without_depth = 0
    for sample in tqdm(ds, desc=f"pose3d ({args.method})", unit="image"):
        if predictions is not None:
            inputs = [("predicted", p["keypoints"], p["bbox"], p["score"], None)
                      for p in predictions.get(sample.image_id, [])]
        else:
            inputs = [("ground_truth", node.keypoints_px, node.bbox_xywh, None, node) for node in sample.nodes]
        if not inputs:
            continue
        if not sample.has_depth:
            n_images_without_depth += 1
            for source, *_ in inputs:
                records.append({"image_id": sample.image_id, "file_name": sample.file_name, "source": source,
                                "ok": False, "error": "image has no depth", "error_type": "DatasetError"})
            continue
        try:
            frame = sample.load_frame()
        except HarvestError as exc:  # a damaged or wrong-size file: this image's nodes fail, the run goes on
            text = str(exc)
            text = text if sample.file_name in text else f"{sample.file_name}: {text}"
            for source, *_ in inputs:
                records.append({"image_id": sample.image_id, "file_name": sample.file_name, "source": source,
                                "ok": False, "error": text, "error_type": type(exc).__name__})
            continue
        for source, kp, box, score, gt_node in inputs:
            truth_node = gt_node if gt_node is not None else _match(sample.nodes, kp)
            rec = {"image_id": sample.image_id, "file_name": sample.file_name, "source": source}
            if score is not None:
                rec["score"] = float(score)
            if truth_node is not None:
                rec["node_id"] = truth_node.id
                if truth_node.viewpoint:
                    rec["viewpoint"] = truth_node.viewpoint
            if gt_node is not None and np.any(gt_node.visibility == 0):
                missing = [n for n, v in zip("UNDP", gt_node.visibility) if v == 0]
                rec.update(ok=False, error=f"keypoint {missing[0]} is not labelled (visibility 0, e.g. outside "
                           "the image); the 3D stage needs all of U, N, D, P", error_type="NotLabelled",
                           keypoint=missing[0])
                records.append(rec)
                continue
            try:
                pose = estimate_node_pose(frame, kp, box, method=args.method, params=params)
            except (PerceptionError, HarvestError) as exc:
                rec.update(ok=False, error=str(exc), error_type=type(exc).__name__,
                           keypoint=getattr(exc, "keypoint", None))
                records.append(rec)
                continue
            rec.update(ok=True, pose=pose.to_dict())
            if truth_node is not None and truth_node.keypoints_3d_C is not None:
                up, down = np.degrees(angles_from_points(truth_node.keypoints_3d_C))
                rec["truth"] = {"alpha_up_deg": float(up), "alpha_down_deg": float(down)}
                rec["errors"] = {
                    "alpha_up_deg": abs(pose.alpha_up_deg - up),
                    "alpha_down_deg": abs(pose.alpha_down_deg - down),
                    "position_m": {n: float(np.linalg.norm(a - b)) for n, a, b in
                                   zip("UNDP", pose.points_C, truth_node.keypoints_3d_C)},
                }
            records.append(rec)
    if not records:
        raise DatasetError(f"{args.dataset}: no nodes to process (no annotations"
                           f"{' and no matching predictions' if predictions is not None else ''})")
    ok = [r for r in records if r["ok"]]
    errs = [r["errors"] for r in ok if "errors" in r]
    summary = {"nodes": len(records), "ok": len(ok), "failed": len(records) - len(ok),
               "images_without_depth": n_images_without_depth}
    if errs:
        for key in ("alpha_up_deg", "alpha_down_deg"):
            summary[f"mae_{key}"] = float(np.mean([e[key] for e in errs]))
        summary["median_position_error_N_m"] = float(np.median([e["position_m"]["N"] for e in errs]))
    doc = {"dataset": str(args.dataset), "method": args.method, "keypoints": args.keypoints or "ground truth",
           "params": params.__dict__, "summary": summary, "nodes": records}
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1))
    line = f"{summary['ok']}/{summary['nodes']} nodes posed ({args.method})"
    if errs:
        line += f"; MAE alpha_up {summary['mae_alpha_up_deg']:.2f} deg, alpha_down {summary['mae_alpha_down_deg']:.2f} deg"
    print(f"{line}; wrote {out}")
    return finish([(f"{r['file_name']}" + (f" node {r['node_id']}" if r.get("node_id") is not None else ""),
                    r["error"]) for r in records if not r["ok"]], len(records), "nodes")


def _match(nodes, kp):
    """The ground-truth node whose N is nearest the given keypoints' N (within 50 px)."""
    import numpy as np

    best, best_d = None, 50.0
    for node in nodes:
        d = float(np.linalg.norm(node.keypoints_px[1] - np.asarray(kp, dtype=float)[1]))
        if d < best_d:
            best, best_d = node, d
    return best


def _read_predictions(path, all_detections: bool) -> dict:
    """COCO keypoint results -> {image_id: [{"keypoints" (4, 2), "bbox", "score"}]}."""
    import json

    import numpy as np

    from harvest_core.errors import DatasetError

    try:
        results = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"cannot read predictions {path}: {exc}") from exc
    if not isinstance(results, list):
        raise DatasetError(f"{path} is not COCO results: expected a list of detections, got {type(results).__name__}")
    by_image: dict[int, list[dict]] = {}
    for i, det in enumerate(results):
        try:
            flat = np.asarray(det["keypoints"], dtype=float).reshape(4, 3)
            image_id = int(det["image_id"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(
                f"{path}: detection {i} needs image_id and 12 keypoint numbers (u, v, score for U N D P): {exc}"
            ) from exc
        kp = flat[:, :2]
        box = det.get("bbox")
        if not box or len(box) != 4:
            lo, hi = kp.min(axis=0), kp.max(axis=0)
            box = [lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]]
        by_image.setdefault(image_id, []).append(
            {"keypoints": kp, "bbox": np.asarray(box, dtype=float), "score": float(det.get("score", 1.0))})
    if not all_detections:
        by_image = {k: [max(v, key=lambda d: d["score"])] for k, v in by_image.items()}
    return by_image
