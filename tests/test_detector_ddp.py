"""DistributedDataParallel for real: `torchrun --nproc_per_node 2` with gloo on the CPU, two
iterations on tiny drawn images; the ranks must end with identical weights and buffers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from test_detector_train import tiny_config

from perception.detector.config import load_detector_config
from perception.detector.model import build_model, read_torch_file
from perception.detector.ranks import weights_digest
from perception.detector.toy import write_toy_dataset
from perception.detector.train import CHECKPOINT, RANKS, save_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_torchrun_two_ranks_on_gloo_end_with_identical_weights(tmp_path):
    # trainable batch norm (no ImageNet trunk): the case where ranks drift apart unless their
    # running statistics are kept together; 1 image a rank and step, 1 thread a rank
    cfg = tiny_config(2)
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"batch_size": 2, "threads": 1})})
    save_config(cfg, tmp_path / "tiny.yaml")
    data = write_toy_dataset(tmp_path / "ds", 4, seed=0)
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "harvest.cli", "train", str(tmp_path / "tiny.yaml"), "--data", str(data), "--out", str(run),
           "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ranks = json.loads((run / RANKS).read_text())
    assert ranks["world_size"] == 2 and ranks["iteration"] == 2
    a, b = ranks["weights_sha256"]
    assert a == b and ranks["identical"] is True
    # the digest is that of the weights rank 0 saved, and training moved them from the start
    model = build_model(load_detector_config(run / "config.yaml"))
    model.load_state_dict(read_torch_file(run / CHECKPOINT)["model"])
    assert weights_digest(model) == a
    assert proc.stdout.count("dataset: 1 folder") == 1  # rank 0 alone prints
    torch.manual_seed(cfg.train.seed)  # the run's own start (train seeds torch, then builds the model)
    assert weights_digest(build_model(cfg)) != a
