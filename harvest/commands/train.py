"""``harvest train CONFIG --data DIR [DIR ...] --out RUN [--init WEIGHTS]``: train (or fine-tune) the
peduncle-node detector."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Train the Keypoint R-CNN peduncle-node detector (1 class, keypoints U, N, D, P).

CONFIG is a name in configs/detector/ (paper: ResNet50-FPN as in Ci et al.; light:
EfficientNet-Lite0-FPN for a CPU; light-finetune: light with a short schedule for
fine-tuning; light-depth: light with the aligned depth as a 4th input channel, from
--init models/detector_light.pt) or a YAML path. DIR is any dataset `harvest synth`
writes, or a COCO Annotator / CVAT COCO-keypoints export; several DIRs are used together
(e.g. synthetic scenes and your own labelled images). The run folder RUN gets
config.yaml, checkpoint.pt (resume), weights.pt (inference) and metrics.jsonl.

At the start it prints what it reads: images used (with nodes, and without as hard
negatives), nodes, each keypoint's visibility counts and the image sizes.

Fine-tuning: --init WEIGHTS starts from other weights instead of ImageNet ones: the shipped
model (models/detector_light.pt, with the light config), a run's weights.pt, or `coco`:
torchvision's COCO Keypoint R-CNN weights from the torch cache (the paper's recipe, with
the paper config; never downloaded). Tensors that do not fit (a COCO model's 17-keypoint
predictor) keep their initialisation, and the run says which.

Ctrl-C or SIGTERM finishes the current iteration, saves a checkpoint there and stops (exit
130 for Ctrl-C, 143 for SIGTERM); run the same command to resume. A second one stops at
once. Running again with the same RUN resumes from its checkpoint; --no-resume starts over,
replacing RUN whole. A RUN without a checkpoint must not exist or be empty (--overwrite
replaces an earlier run folder), so two runs are never mixed; a run that fails before its
first checkpoint (an empty dataset, a bad config) leaves no RUN behind.
Uses CUDA when present. Several GPUs: torchrun --nproc-per-node=N -m harvest.cli train ...
(DistributedDataParallel; the batch size is split across processes).
"""


def register(sub) -> None:
    p = sub.add_parser("train", help="train the peduncle-node keypoint detector", description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG", help="detector config: paper, light or a YAML path")
    p.add_argument("--data", required=True, nargs="+", metavar="DIR",
                   help="training dataset folder(s) or COCO JSON file(s)")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder (created; resumed if it has a checkpoint)")
    p.add_argument("--iterations", type=int, default=None, metavar="N",
                   help="stop after N iterations in all (default: the config's train.iterations)")
    p.add_argument("--init", default=None, metavar="WEIGHTS",
                   help="start a new run from these weights: models/detector_light.pt (light), a run's weights.pt, "
                        "or coco (torchvision's COCO Keypoint R-CNN from the torch cache, for paper)")
    p.add_argument("--seed", type=int, default=None, help="override the config's train.seed")
    p.add_argument("--device", default=None, help="torch device (default: cuda if present, else cpu)")
    p.add_argument("--no-resume", action="store_true", help="start over even if RUN has a checkpoint (replaces RUN)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run folder RUN that has no checkpoint")
    p.add_argument("--half-weights", action="store_true",
                   help="store weights.pt in float16 (half the size; loads back as float32)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    import os
    from pathlib import Path

    import torch

    from harvest.cli import EXIT_INTERRUPTED, EXIT_TERMINATED
    from harvest.commands.common import OutputFolder
    from perception.detector.config import load_detector_config
    from perception.detector.train import CHECKPOINT, CONFIG, WEIGHTS, train

    cfg = load_detector_config(args.config)
    if args.seed is not None:
        cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"seed": args.seed})})
    out = Path(args.out)
    resume = not args.no_resume and (out / CHECKPOINT).exists()
    folder = None
    if not resume:  # a new run: never into another run's folder
        folder = OutputFolder(out, args.overwrite or args.no_resume, (CONFIG, CHECKPOINT, WEIGHTS), "harvest train")
        folder.check()
    main = int(os.environ.get("RANK", "0")) == 0

    def _train():
        return train(cfg, args.data, args.out, resume=resume, iterations=args.iterations, device=args.device,
                     progress=not args.no_progress, init=args.init,
                     weights_dtype=torch.float16 if args.half_weights else torch.float32)

    if folder is None or not main:
        summary = _train()
    else:
        with folder:
            try:
                summary = _train()
            finally:
                if (out / CHECKPOINT).exists():  # something to resume from: the folder stays
                    folder.keep()
    stopped = summary["stopped_by"]
    code = (EXIT_INTERRUPTED if stopped == "SIGINT" else EXIT_TERMINATED) if stopped else 0
    if not main:
        return code
    if stopped:
        print(f"stopped by {stopped} at iteration {summary['iterations']} (from {summary['start']}): checkpoint saved "
              f"in {out / CHECKPOINT}; run the same command again to resume", flush=True)
        return code
    last = summary["losses"][-10:]
    loss = f", last loss {sum(last) / len(last):.3f}" if last else ""
    print(f"trained {cfg.name} to iteration {summary['iterations']} (from {summary['start']}) in "
          f"{summary['seconds']:.0f} s{loss}; run folder {summary['run']}")
    return 0
