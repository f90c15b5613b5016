"""Inference input size on the shipped light weights (trained at 360 px short side): the
aimed selection with the depth range and every detection, one pass (no test-time flip), on
held-out synthetic frames. A cheap probe of issue 19's "input size fitted to the node sizes"
direction: no training, so it says only what the shipped weights do at another size.

    python scripts/ablate_input_size.py --frames 30 --sizes 360 432 504 --json OUT.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    import torch

    from harvest.sim.synth_dataset import render_dataset
    from perception.dataset import Dataset
    from perception.detector.infer import Detector
    from perception.detector.model import build_model
    from perception.evaluation.report import evaluate_detector
    from perception.evaluation.report_markdown import headline

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--seed", type=int, default=5000, help="synth seed of the held-out frames (5000: bench detector's)")
    p.add_argument("--sizes", type=int, nargs="+", default=[360, 432, 504], help="short sides [px]")
    p.add_argument("--cache", default="/tmp/harvest-input-size")
    p.add_argument("--json", required=True)
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    root = Path(args.cache) / f"seed{args.seed}-n{args.frames}"
    if not (root / "annotations.json").exists():
        render_dataset(root, args.frames, args.seed, overwrite=True, progress=False)
    ds = Dataset.open(root)
    base = Detector.load(ROOT / "models" / "detector_light.pt", device="cpu").with_inference(flip_test=False)
    out = {"frames": len(ds), "seed": args.seed, "weights": base.source, "sizes": {}}
    for short in args.sizes:
        cfg = base.config.model_copy(update={"model": base.config.model.model_copy(
            update={"min_size": short, "max_size": round(short * 16 / 9)})})
        model = build_model(cfg)
        model.load_state_dict(base.model.state_dict())
        t0 = time.time()
        res, _ = evaluate_detector(Detector(model, cfg, torch.device("cpu"), base.source), ds, None, keep="aimed",
                                   angles=False, progress=False)
        name, fig, _, _ = headline(res)
        every = res["selections"]["every detection"]
        out["sizes"][short] = {
            "selection": name, "ap50": fig["detection"]["0.5"]["ap_all_point"], "pdj02_mean": fig["pdj"]["0.2"]["mean"],
            "every_ap50": every["detection"]["0.5"]["ap_all_point"], "every_pdj02_mean": every["pdj"]["0.2"]["mean"],
            "median_ms": res["meta"]["median_inference_ms"], "seconds": time.time() - t0}
        print(short, out["sizes"][short], flush=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
