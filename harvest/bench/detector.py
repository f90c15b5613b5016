"""Peduncle-node detector on a held-out synthetic test set, and its speed next to ``paper``.

Renders (or reuses, with --data) a synthetic test set from seeds never used in training
(the shipped model trained on seeds 1000, 1001 and 1002; the test set uses --test-seed, default 5000;
--quick: 30 images, else 100), runs the shipped light model and reports section 2.3's
figures, for three selections: the paper's mode (most confident detection) and ``aimed``
(the confident detection nearest the image centre) against the aimed-at node, and every
detection against every labelled node; on a depth range (the configuration's
``inference.depth_range_m``, or --depth-range) also the first two among the detections
whose N lies in it (the paper's section 4.2). Figures: AP (all-point and COCO) and F1 at IoU 0.5 / 0.75 / 0.5:0.95, PDJ
at f = 0.05 / 0.1 / 0.2 per keypoint, OKS AP, angle MAE / MRE (alpha-anno, alpha-kp,
alpha-4kp) and leaf-node false positives: on the test set's frames aimed at leaf nodes, and
on a set of --leaf-frames frames all aimed at leaf nodes (rendered from --test-seed + 1; a
test set of 100 frames has only about 7, too few to tell 2 %).

``--preset`` picks the plants of the rendered sets (``configs/sim/``: default = stress, the
plants the shipped model was trained on, or paper); the tables and the JSON name it (with
--data: the dataset's own scene config, as its info.json records it).

Timing: median inference per 1280x720 image of the light model (shipped weights) and of
``paper`` (ResNet50-FPN, random weights, detections capped at 5 since random weights
let every proposal through) in the same run, on the same images.

Where the light configuration runs the test-time flip (``inference.flip_test``, as shipped),
the same weights are also evaluated and timed in one pass in the same run: what the flip
buys and what it costs.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from harvest.bench.common import BenchResult, Table, Timer
from harvest.commands.evaluate import add_depth_arguments, depth_range
from harvest_core.errors import InputError

HELP = "detector accuracy on held-out synthetic scenes and light vs paper inference time"
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[2] / "models" / "detector_light.pt"
TRAIN_SEEDS_NOTE = ("training sets: harvest synth --seed 1000 to 1004 (450 frames each; 1003 and 1004 with "
                    "--distractor-share 0.5 and 0.3)")


def add_arguments(p) -> None:
    p.add_argument("--weights", default=str(DEFAULT_WEIGHTS), help="light weights (default: the shipped model)")
    p.add_argument("--config", default=None, help="config of --weights (default: the .yaml beside it)")
    p.add_argument("--data", default=None, help="labelled test dataset (default: render one)")
    p.add_argument("--test-seed", type=int, default=5000, help="synth seed of the test set (default 5000)")
    p.add_argument("--frames", type=int, default=None, help="test images (default 100, --quick 30)")
    p.add_argument("--cache", default="/tmp/harvest-bench-detector", help="where rendered test sets are kept")
    p.add_argument("--report", default=None, help="also write the full evaluation report here")
    p.add_argument("--keep", choices=("most_confident", "aimed"), default="aimed",
                   help="selection for the angle figures and the detailed tables (default aimed: the confident "
                        "detection nearest the image centre, as the harvest cycle chooses); the table of "
                        "selections shows the paper's mode beside it")
    p.add_argument("--leaf-frames", type=int, default=None,
                   help="frames aimed at leaf (petiole) nodes, rendered from --test-seed + 1, for the leaf "
                        "false-positive figure (default 50, --quick 10; 0: only the test set's own)")
    p.add_argument("--timing-images", type=int, default=None,
                   help="1280x720 test images to time each model on (default 15, --quick 5; the paper model "
                        "on at most 4 / 2 of them)")
    add_depth_arguments(p)
    from harvest.sim.presets import add_preset_argument

    add_preset_argument(p, what="the rendered test sets")


def _rendered(args, n: int, seed: int, distractor_share: float = 0.1):
    import hashlib
    import json

    from harvest.sim.presets import load_preset
    from harvest.sim.synth_dataset import render_dataset
    from perception.dataset import Dataset

    # the cache key includes the scene config, so a changed preset or labelling policy re-renders
    _, scene = load_preset(getattr(args, "preset", None))
    key = hashlib.sha1(json.dumps(scene.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()[:8]
    name = f"seed{seed}-n{n}-{key}" + ("" if distractor_share == 0.1 else f"-leaf{distractor_share:g}")
    root = Path(args.cache) / name
    if not (root / "annotations.json").exists():
        render_dataset(root, n, seed, distractor_share=distractor_share, overwrite=True, progress=False,
                       config=scene)
    return Dataset.open(root)


def _test_set(args, n: int):
    from perception.dataset import Dataset

    if args.data:
        ds = Dataset.open(args.data)
        return Dataset(ds.root, ds.samples[:n], ds.info)
    return _rendered(args, n, args.test_seed)


def _leaf_false_positives(detector, ds, thr: float, depth_range_m) -> dict:
    """Per selection (those the evaluation compares), the frames of ``ds`` (aimed at leaf
    nodes) whose kept detection lies on no annotated peduncle node."""
    from perception.detector.detection import keep_detections
    from perception.evaluation.figures import leaf_false_positives
    from perception.evaluation.report import depth_filtered, run_detector, selection_ways

    preds, _ = run_detector(detector, ds, score_threshold=0.05, progress=False, keep="all")
    sizes = [(s.width, s.height) for s in ds.samples]
    near = None if depth_range_m is None else depth_filtered(preds, ds.samples, depth_range_m)
    return {name: leaf_false_positives(
                ds.samples, [keep_detections(p, mode, wh, thr) for p, wh in zip(near if by_depth else preds, sizes)], thr)
            for name, mode, _truth, by_depth in selection_ways("target", near is not None)}


def _time(detector, images, repeats: int = 1) -> dict:
    timer = Timer()
    # a 4-channel model (RGB + depth) times with a depth image of the harvest row's 0.6 m
    depth = {"depth_m": np.full(images[0].shape[:2], 0.6, np.float32), "depth_filter": False} \
        if detector.input_channels == 4 else {}
    detector.detect(images[0], **depth)  # warm-up
    for _ in range(repeats):
        for img in images:
            with timer:
                detector.detect(img, **depth)
    return timer.summary_ms()


def run(args) -> BenchResult:
    import torch

    from perception.detector.config import load_detector_config
    from perception.detector.infer import Detector
    from perception.evaluation.report import evaluate_detector

    n_time = args.timing_images if args.timing_images is not None else (5 if args.quick else 15)
    if n_time < 1:
        raise InputError(f"--timing-images must be at least 1, got {n_time}")
    torch.set_num_threads(2)
    preset = "dataset " + str(args.data) if args.data else (getattr(args, "preset", None) or "default")
    n = args.frames or (30 if args.quick else 100)
    t0 = time.perf_counter()
    ds = _test_set(args, n)
    light = Detector.load(args.weights, args.config, device="cpu")
    result, _ = evaluate_detector(light, ds, args.report, keep=args.keep, progress=False,
                                  depth_range_m=depth_range(args))
    rng = result["meta"]["depth_range_m"]
    one = light.with_inference(flip_test=False) if light.config.inference.flip_test else None
    result_one = None
    if one is not None:
        result_one, _ = evaluate_detector(one, ds, None, keep=args.keep, progress=False, depth_range_m=depth_range(args))
    n_leaf = args.leaf_frames if args.leaf_frames is not None else (10 if args.quick else 50)
    leaf = leaf_ds = leaf_one = None
    if n_leaf > 0:
        leaf_ds = _rendered(args, n_leaf, args.test_seed + 1, distractor_share=1.0)
        leaf = _leaf_false_positives(light, leaf_ds, light.config.inference.score_threshold,
                                     tuple(rng) if rng else None)
        leaf_one = None if one is None else _leaf_false_positives(one, leaf_ds, light.config.inference.score_threshold,
                                                                  tuple(rng) if rng else None)
    sel = f"{args.keep}" + (f", N {rng[0]}-{rng[1]} m away" if rng else ", colour only")
    primary = next(name for name, a in result["selections"].items()
                   if a["keep"] == args.keep and a["depth_range"] == bool(rng))
    o = result["overall"]
    det, pdj, ang = o["detection"], o["pdj"], o.get("angles", {})

    # timing on 1280x720 images, both models in this run
    images = [s.load_color() for s in ds.samples[:n_time]]
    images = [img for img in images if img.shape[:2] == (720, 1280)] or [np.zeros((720, 1280, 3), np.uint8)]
    paper_cfg = load_detector_config("paper")
    paper_cfg = paper_cfg.model_copy(update={"model": paper_cfg.model.model_copy(update={"box_detections_per_img": 5})})
    paper = Detector.random(paper_cfg, device="cpu", seed=args.seed)
    t_light = _time(light, images, repeats=2)
    t_paper = _time(paper, images[: min(len(images), 2 if args.quick else 4)])
    t_one = None if one is None else _time(one, images, repeats=2)

    tables = []
    t = Table("Selections: which detection counts, against which truth",
              ["kept", "truth", "AP@0.5", "F1@0.5", "PDJ@0.2 mean", "U", "N", "D", "P", "leaf FP frames"])
    for name, a in result["selections"].items():
        p02 = a["pdj"]["0.2"]
        t.add(name, a["gt_mode"], a["detection"]["0.5"]["ap_all_point"], a["detection"]["0.5"]["f1"], p02["mean"],
              *[p02["per_keypoint"][k] for k in "UNDP"],
              f"{a['false_positives']['n_with_detection']}/{a['false_positives']['n_frames']}")
    tables.append(t)
    t = Table(f"Node detection (keep: {sel}; the aimed-at node of each frame; preset {preset})",
              ["IoU", "AP all-point", "AP COCO 101", "F1", "precision", "recall"])
    for k in ("0.5", "0.75", "0.5:0.95"):
        t.add(k, det[k]["ap_all_point"], det[k]["ap_coco101"], det[k]["f1"], det[k]["precision"], det[k]["recall"])
    tables.append(t)
    t = Table("PDJ [%] (over target nodes; missed = wrong)", ["f", "U", "N", "D", "P", "mean", "4/4 correct"])
    for f in ("0.05", "0.1", "0.2"):
        p = pdj[f]
        t.add(f, *[p["per_keypoint"][k] for k in "UNDP"], p["mean"], p["detection_wise"]["100%"])
    tables.append(t)
    if ang:
        t = Table("Angles [deg] (3D stage: paper)", ["set", "n", "MAE up", "MAE down", "MRE up %", "MRE down %"])
        for s in ("alpha_anno", "alpha_kp", "alpha_4kp"):
            a = ang[s]
            t.add(s, a["up"]["n"], a["up"]["mae_deg"], a["down"]["mae_deg"], a["up"]["mre_pct"], a["down"]["mre_pct"])
        tables.append(t)
    t = Table("By viewpoint", ["view", "images", "AP@0.5", "F1@0.5", "PDJ@0.2 mean"])
    for g, v in result["by_viewpoint"].items():
        t.add(g, v["n_images"], v["detection"]["0.5"]["ap_all_point"], v["detection"]["0.5"]["f1"], v["pdj"]["0.2"]["mean"])
    tables.append(t)
    t = Table("Inference per 1280x720 image (CPU, 2 threads)", ["model", "median ms", "p99 ms", "n"])
    t.add("light (shipped weights)", t_light["median_ms"], t_light["p99_ms"], t_light["n"])
    t.add("paper (ResNet50-FPN, random weights)", t_paper["median_ms"], t_paper["p99_ms"], t_paper["n"])
    if t_one is not None:
        t.add("light, one pass (no test-time flip)", t_one["median_ms"], t_one["p99_ms"], t_one["n"])
    tables.append(t)
    one_pass = None
    if result_one is not None:
        t = Table(f"Test-time flip against one pass (same weights, keep: {sel})",
                  ["inference", "AP@0.5", "AP@0.75", "F1@0.5", "PDJ@0.2 mean", "alpha-kp / alpha-anno down",
                   "leaf FP share", "median ms"])
        one_pass = {}
        for name, res, tm, lf in (("flip (shipped)", result, t_light, leaf), ("one pass", result_one, t_one, leaf_one)):
            d, a = res["overall"]["detection"], res["overall"].get("angles", {})
            ratio = (a["alpha_kp"]["down"]["mae_deg"] / a["alpha_anno"]["down"]["mae_deg"]) if a else float("nan")
            share = lf[primary]["rate"] if lf is not None else float("nan")
            t.add(name, d["0.5"]["ap_all_point"], d["0.75"]["ap_all_point"], d["0.5"]["f1"],
                  res["overall"]["pdj"]["0.2"]["mean"], ratio, share, tm["median_ms"])
            one_pass[name] = {"ap50": d["0.5"]["ap_all_point"], "ap75": d["0.75"]["ap_all_point"],
                              "f1_50": d["0.5"]["f1"], "pdj02_mean": res["overall"]["pdj"]["0.2"]["mean"],
                              "alpha_kp_over_anno_down": ratio, "leaf_fp_share": share, "median_ms": tm["median_ms"]}
        tables.append(t)

    if leaf is not None:
        t = Table(f"Frames aimed at leaf nodes ({len(leaf_ds)}, seed {args.test_seed + 1}): a kept detection on no "
                  "peduncle node", ["kept", "frames", "with a leaf-node detection", "share"])
        for name, a in leaf.items():
            t.add(name, a["n_frames"], a["n_with_detection"], a["rate"])
        tables.append(t)
    fp = leaf[primary] if leaf is not None else o["false_positives"]
    p02 = pdj["0.2"]
    mae_ok = bool(ang) and all(
        np.isfinite(ang["alpha_kp"][s]["mae_deg"]) and ang["alpha_kp"][s]["mae_deg"] <= 1.5 * ang["alpha_anno"][s]["mae_deg"]
        for s in ("up", "down"))
    passed = {}
    for name, a in result["selections"].items():
        q = a["pdj"]["0.2"]
        passed[f"AP@0.5 >= 0.95 ({name})"] = a["detection"]["0.5"]["ap_all_point"] >= 0.95
        passed[f"mean PDJ@0.2 >= 94 %, every keypoint >= 90 % ({name})"] = (
            q["mean"] >= 94.0 and all(q["per_keypoint"][k] >= 90.0 for k in "UNDP"))
    passed.update({
        f"alpha-kp MAE <= 1.5 x alpha-anno MAE (keep: {sel})": mae_ok,
        f"leaf-node detections in <= 2 % of distractor frames ({primary}, {fp['n_frames']} frames)":
            fp["n_frames"] > 0 and fp["rate"] <= 0.02,
        "light median <= 300 ms per 1280x720 image": t_light["median_ms"] <= 300.0,
    })
    figures = {
        "preset": preset,
        "scene_config": ds.info.get("scene_config"),
        "test_set": {"root": str(ds.root), "images": len(ds), "seed": args.test_seed if not args.data else None},
        "weights": str(args.weights),
        "evaluation": {k: v for k, v in result.items() if k != "curves"},
        "leaf_frames": None if leaf is None else {"root": str(leaf_ds.root), "seed": args.test_seed + 1,
                                                   "selections": leaf},
        "timing_ms": {"light": t_light, "paper_random_weights": t_paper,
                      "paper_over_light": t_paper["median_ms"] / t_light["median_ms"],
                      "light_one_pass": t_one},
        "flip_vs_one_pass": one_pass,
        "seconds": time.perf_counter() - t0,
    }
    notes = [f"preset {preset} (the shipped model was trained on default-preset scenes)", TRAIN_SEEDS_NOTE,
             f"distractor frames: {fp['n_frames']}, with a leaf-node detection: {fp['n_with_detection']}"]
    return BenchResult("detector", figures, tables,
                       baseline="paper config (ResNet50-FPN) timed in the same run on the same images"
                                + ("; the light weights in one pass (no test-time flip), evaluated and timed in the same run"
                                   if one is not None else ""), notes=notes,
                       passed=passed)
