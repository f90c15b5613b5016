"""``harvest synth --out DIR --frames N --seed S``: render a synthetic RGB-D dataset."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Render synthetic greenhouse frames (procedural high-wire tomato plants, open3d ray casting
on the CPU) with exact ground truth into a dataset folder: COCO keypoints (U, N, D, P with
visibility, boxes, 3D keypoints in the camera frame, alpha_up / alpha_down, viewpoint),
colour PNGs, 16-bit depth PNGs (0.25 mm units) and per-frame camera JSON with the pose.

U and D: --ud-mode image80 (default, the paper's rule) puts them on the stem axis where its
projection is 80 px from N's; fixed3d puts them 30 mm along the stem from N.
The same --seed gives the same dataset.
"""


def register(sub) -> None:
    p = sub.add_parser("synth", help="render a synthetic RGB-D dataset with exact ground truth",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, metavar="DIR", help="dataset folder to create (must be empty or absent)")
    p.add_argument("--frames", type=int, default=20, metavar="N", help="number of frames (default 20)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--noise", choices=("l515", "d435", "ideal"), default="l515",
                   help="depth noise model (default l515)")
    p.add_argument("--viewpoints", default="V1,V2,V3,V4,V5,random", metavar="LIST",
                   help="comma-separated viewpoints to cycle through: V1..V5, random (default all)")
    p.add_argument("--ud-mode", choices=("image80", "fixed3d"), default=None,
                   help="definition of U and D (default from the scene config: image80)")
    p.add_argument("--distractor-share", type=float, default=0.1, metavar="F",
                   help="share of frames aimed at leaf (petiole) nodes instead of peduncle nodes (default 0.1)")
    p.add_argument("--frames-per-scene", type=int, default=10, metavar="K",
                   help="frames rendered in each generated greenhouse before a new one (default 10)")
    p.add_argument("--config", "--preset", dest="config", default=None, metavar="NAME|PATH",
                   help="scene config / plant preset: a name in configs/sim/ (default, stress = default's scenes, "
                        "paper, sparse) or a YAML path (default: the built-in default)")
    p.add_argument("--preview", type=int, default=0, metavar="K",
                   help="also draw the first K frames with their truth into DIR/preview/ (default 0)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from harvest.sim.scene_config import load_scene_config
    from harvest.sim.synth_dataset import render_dataset
    from harvest_core.errors import InputError

    viewpoints = [v.strip() for v in args.viewpoints.split(",") if v.strip()]
    if args.frames_per_scene < 1:
        raise InputError(f"--frames-per-scene must be at least 1, got {args.frames_per_scene}")
    cfg = load_scene_config(args.config)
    summary = render_dataset(args.out, args.frames, args.seed, noise=args.noise, viewpoints=viewpoints,
                             distractor_share=args.distractor_share, overwrite=args.overwrite, config=cfg,
                             ud_mode=args.ud_mode, frames_per_greenhouse=args.frames_per_scene,
                             progress=not args.no_progress, preview_frames=args.preview)
    print(f"wrote {summary['frames']} frames with {summary['annotations']} node annotations to {summary['out']} "
          f"({summary['distractor_only_frames']} distractor-only frames) "
          f"in {summary['seconds']:.1f} s ({summary['seconds_per_frame']:.2f} s/frame)")
    if summary["visible_share_UNDP"] is not None:
        vis = " ".join(f"{k} {100 * v:.0f}%" for k, v in zip("UNDP", summary["visible_share_UNDP"]))
        print(f"keypoints visible (not occluded, in image): {vis}")
    if summary["target_box_median_wh_px"] is not None:
        w, h = summary["target_box_median_wh_px"]
        print(f"aimed-at node box, median: {w:.0f} x {h:.0f} px")
    return 0
