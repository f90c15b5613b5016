"""``harvest evaluate RUN_OR_WEIGHTS --data DIR --out REPORT``: the paper's evaluation."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Run the detector on a labelled dataset and write the paper's evaluation (Ci et al.,
section 2.3) into REPORT: report.json (every figure), report.md (tables 2-7: AP and F1 at
IoU 0.5 / 0.75 / 0.5:0.95 with COCO's AP beside the paper's all-point AP, PDJ at f = 0.05,
0.1, 0.2 detection-wise and per keypoint, OKS keypoint AP, angle MAE / MRE for annotated
keypoints (alpha-anno), predicted ones (alpha-kp) and those with all four correct
(alpha-4kp), each by viewpoint V1-V5), the predictions in COCO results format
(predictions.json: the kept detections, which `harvest pose3d DATASET --keypoints` lifts to
3D and pycocotools' loadRes reads; predictions_all.json: every detection) and pictures (PR
curves, PDJ against f, angle-error histograms, a sheet of images with detections drawn).

The headline is the selection the harvest cells use (--keep aimed: the confident detection
nearest the image centre, among those in the depth range on a dataset with depth), named
as such, with the paper's mode (the most confident detection, colour only) beside it. On a
set without any labelled node there is nothing to measure: the figures are n/a.

RUN_OR_WEIGHTS is a run folder from `harvest train`, or a weights file with --config (or a
config.yaml / <name>.yaml beside it). REPORT must not exist or be empty (--overwrite replaces
an earlier report whole); a run that fails leaves no REPORT behind. Images that cannot be
read (missing, damaged, a depth image of the wrong size) are left out of the evaluation and
listed at the end (exit status 3).
"""


def add_depth_arguments(p) -> None:
    """--depth-range NEAR FAR / --colour-only (shared with ``harvest bench detector``)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--depth-range", type=float, nargs=2, metavar=("NEAR", "FAR"), default=None,
                   help="on a dataset with depth, drop detections whose N lies outside NEAR-FAR metres from the "
                        "camera before choosing (the paper's section 4.2; default: the config's "
                        "inference.depth_range_m). The report shows the colour-only selections beside it")
    g.add_argument("--colour-only", action="store_true", help="ignore depth when choosing (the paper's setting)")


def depth_range(args):
    """The ``depth_range_m`` argument of ``evaluate_detector`` that --depth-range / --colour-only ask for."""
    if args.colour_only:
        return None
    if args.depth_range is None:
        return "config"
    near, far = args.depth_range
    if not 0 <= near < far:
        from harvest_core.errors import InputError

        raise InputError(f"--depth-range needs 0 <= NEAR < FAR metres, got {near} {far}")
    return (near, far)


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="evaluate the detector on a labelled dataset (paper's metrics)",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("weights", metavar="RUN_OR_WEIGHTS", help="run folder or weights file")
    p.add_argument("--data", required=True, metavar="DIR", help="labelled dataset folder or COCO JSON")
    p.add_argument("--out", required=True, metavar="REPORT", help="report folder (created)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier report in --out whole")
    p.add_argument("--config", default=None, help="detector config for a bare weights file (paper, light, path)")
    p.add_argument("--keep", choices=("most_confident", "aimed", "all"), default="aimed",
                   help="the headline selection, the detections kept per image (default aimed: the confident one "
                        "nearest the image centre, as the harvest cells choose; most_confident: the paper's mode, "
                        "always shown beside the headline). The report compares every selection.")
    p.add_argument("--gt", choices=("target", "all"), default="target",
                   help="truth: the node each frame is aimed at (default; synthetic sets mark it, elsewhere it is the "
                        "labelled node nearest the image centre) or every node")
    p.add_argument("--score-threshold", type=float, default=None,
                   help="operating threshold for F1 and false positives (default: the config's)")
    add_depth_arguments(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--flip", dest="flip_test", action="store_true", default=None,
                   help="also run each image mirrored and merge the two passes (inference.flip_test; the default "
                        "of light and the shipped model)")
    g.add_argument("--no-flip", dest="flip_test", action="store_false",
                   help="one pass per image (the paper's setting and the default of paper)")
    p.add_argument("--pose-method", choices=("paper", "improved"), default="paper", help="3D stage for the angles")
    p.add_argument("--no-angles", action="store_true", help="skip the 3D stage (no depth needed)")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="first N images only")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from harvest.commands.common import OutputFolder, finish
    from perception.dataset import Dataset
    from perception.detector.infer import Detector
    from perception.evaluation.report import evaluate_detector

    depth = depth_range(args)
    folder = OutputFolder(args.out, args.overwrite, ("report.json", "report.md"), "harvest evaluate")
    folder.check()
    det = Detector.load(args.weights, args.config)
    if args.flip_test is not None:
        det = det.with_inference(flip_test=args.flip_test)
    ds = Dataset.open(args.data)
    if args.limit:
        ds = Dataset(ds.root, ds.samples[: args.limit], ds.info)
    ds, bad = _readable(ds, needs_depth=det.input_channels == 4)
    with folder as out:
        result, md = evaluate_detector(det, ds, out, keep=args.keep, gt_mode=args.gt,
                                       score_threshold=args.score_threshold, pose_method=args.pose_method,
                                       angles=not args.no_angles, progress=not args.no_progress,
                                       depth_range_m=depth)
    print(md.read_text())
    print(f"wrote {md.parent}/report.json, report.md and pictures")
    return finish(bad, len(ds.samples) + len(bad), "images")


def _readable(ds, needs_depth: bool = False):
    """The dataset without the images that cannot be read (or, for a detector that takes depth as an
    input, have none), and those as (file, reason)."""
    from harvest_core.errors import DatasetError, HarvestError
    from perception.dataset import Dataset

    good, bad = [], []
    for sample in ds.samples:
        if needs_depth and not sample.has_depth:
            bad.append((sample.file_name, f"{sample.file_name}: no aligned depth, and the detector takes depth as "
                                          "its 4th input channel (model.input_channels: 4)"))
            continue
        try:
            sample.load_frame() if sample.has_depth else sample.load_color()
        except HarvestError as exc:
            text = str(exc)
            bad.append((sample.file_name, text if sample.file_name in text else f"{sample.file_name}: {text}"))
        else:
            good.append(sample)
    if not good:
        raise DatasetError(f"no image of {ds.root} can be read (e.g. {bad[0][1]})" if bad
                           else f"{ds.root} holds no images")
    if bad:
        print(f"note: {len(bad)} of {len(ds.samples)} images cannot be read and are left out (listed at the end)")
    return Dataset(ds.root, good, ds.info), bad
