"""Training loop: SGD with warm-up and step decay, checkpoints, resume, a metrics file.

A run folder holds::

    RUN/config.yaml      the full configuration used (evaluate and Detector.load read it)
    RUN/checkpoint.pt    model + optimizer + iteration (resume), written every checkpoint_every
    RUN/weights.pt       model weights only (what inference loads)
    RUN/metrics.jsonl    one JSON line per log step: iteration, lr, losses, seconds
    RUN/ranks.json       under torchrun: each rank's final weights digest (they must be identical)

The dataset is read before anything is written, so a run that cannot start (an empty or
missing dataset) leaves no run folder behind; an unreadable checkpoint is named with what is
wrong with it (:func:`perception.detector.model.read_torch_file`).

Fine-tuning: ``init`` starts a new run from other weights (the shipped model, a run's
weights.pt, or ``coco``: torchvision's COCO Keypoint R-CNN from the torch cache, the paper's
recipe; :func:`perception.detector.model.init_weights`) instead of ImageNet or random weights.
A 4-channel config (``model.input_channels: 4``) reads each image's aligned depth too, and starts
from 3-channel weights with its stem widened (the depth weights at 0).

Stopping: SIGINT (Ctrl-C) or SIGTERM lets the current iteration finish, saves a checkpoint
there and returns (``stopped_by`` in the summary); the run resumes from it, with the same data
order. A second signal stops at once.

At the start the run prints what it reads (:func:`perception.detector.data.dataset_summary`).

Deterministic for a seed (data order, augmentations and torch's sampling RNG are all
seeded from it). Under ``torchrun`` (WORLD_SIZE > 1) it runs DistributedDataParallel,
NCCL on CUDA, gloo on CPU; the running statistics of a trainable batch norm are averaged over
the ranks after every step (no SyncBatchNorm: it has no CPU version). Rank 0 writes the run
folder, and at the end the ranks compare digests of their weights and buffers (``ranks.json``;
different ones are an error). Uses CUDA when present.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from harvest_core.errors import DatasetError
from perception.detector.config import DetectorConfig
from perception.detector.data import KeypointDataset, collate, dataset_summary, format_summary
from perception.detector.model import WeightsError, build_model, init_weights, load_pretrained_backbone, read_torch_file
from perception.detector.ranks import agree_to_stop, average_over_ranks, compare_ranks, weights_digest

__all__ = ["CHECKPOINT", "CONFIG", "METRICS", "RANKS", "WEIGHTS", "for_fine_tuning", "lr_factor", "save_config",
           "train", "weights_digest"]

CHECKPOINT, WEIGHTS, METRICS, CONFIG, RANKS = "checkpoint.pt", "weights.pt", "metrics.jsonl", "config.yaml", "ranks.json"


class _StopRequest:
    """SIGINT / SIGTERM handler for the training loop: the first signal asks the loop to save
    and return after the current iteration; a second one stops at once (SIGINT raises
    KeyboardInterrupt, SIGTERM terminates). Installed only in the main thread."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, announce: bool) -> None:
        self.signal: int | None = None
        self.announce = announce
        self._old: dict = {}

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame) -> None:
        if self.signal is not None:  # the second one: at once
            signal.signal(signum, signal.default_int_handler if signum == signal.SIGINT else signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.signal = signum
        if self.announce:
            print(f"\n{signal.Signals(signum).name}: saving a checkpoint after this iteration (send it again to "
                  "stop at once, without saving)", file=sys.stderr, flush=True)

    def __exit__(self, *_exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    @property
    def name(self) -> str | None:
        return signal.Signals(self.signal).name if self.signal is not None else None


def _ignore_stop_signals(_worker_id: int) -> None:
    """DataLoader workers leave SIGINT / SIGTERM to the main process: a terminal's Ctrl-C (or a
    SIGTERM to the process group) reaches them too, and a worker it killed would end the run
    before the checkpoint is saved. They end when the main process shuts the loader down, or
    dies."""
    for sig in _StopRequest.SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def for_fine_tuning(config: DetectorConfig) -> DetectorConfig:
    """The configuration of a run that starts from other weights (``init``): the trunk's batch
    norm frozen, keeping the statistics of those weights (as torchvision fine-tunes), unless the
    configuration says otherwise."""
    if config.model.frozen_batch_norm is not None:
        return config
    return config.model_copy(update={"model": config.model.model_copy(update={"frozen_batch_norm": True})})


def lr_factor(iteration: int, cfg) -> float:
    """Linear warm-up from 0.001 to 1, then x gamma at each step in lr_steps."""
    f = cfg.gamma ** sum(iteration >= s for s in cfg.lr_steps)
    if iteration < cfg.warmup_iterations:
        a = iteration / max(cfg.warmup_iterations, 1)
        f *= 0.001 * (1 - a) + a
    return f


def _seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _save(obj, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def save_config(config: DetectorConfig, path: Path) -> None:
    path.write_text(yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False))


def train(config: DetectorConfig, data: str | Path | list, out: str | Path, *, resume: bool = True,
          iterations: int | None = None, device: str | None = None, progress: bool = True,
          weights_dtype: torch.dtype = torch.float32, init: str | Path | None = None) -> dict:
    """Train ``config`` on the dataset at ``data`` (or a list of datasets) into the run folder ``out``.

    Returns a summary dict (iterations done, start, losses, seconds, run folder, ``dataset``:
    the dataset summary, ``init``: what the weights were initialised from, ``stopped_by``:
    ``SIGINT``/``SIGTERM`` when a signal stopped it, else None).
    ``iterations`` overrides ``config.train.iterations`` (a run can stop early and resume).
    ``init``: weights to start a new run from (ignored when resuming: the checkpoint has them).
    """
    tc = config.train
    total = iterations or tc.iterations
    out = Path(out)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    distributed = world > 1
    if distributed:
        import torch.distributed as dist

        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        local = int(os.environ.get("LOCAL_RANK", "0"))
        if torch.cuda.is_available():
            torch.cuda.set_device(local)
        dev = torch.device(f"cuda:{local}" if torch.cuda.is_available() else "cpu")
    else:
        dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if tc.threads:
        torch.set_num_threads(tc.threads)
    main = rank == 0

    _seed_all(tc.seed)
    dataset = KeypointDataset(data, config.augment, seed=tc.seed, short_side=config.model.min_size,
                              negatives=tc.negative_images,
                              input_channels=config.model.input_channels)  # (before anything is written: it may refuse)
    summary_data = dataset_summary(dataset)
    if main:
        print(format_summary(summary_data), flush=True)
    start = 0
    ckpt_path = out / CHECKPOINT
    ckpt = None
    fix = "delete it, or pass --no-resume to start over"
    if resume and ckpt_path.exists():
        ckpt = read_torch_file(ckpt_path, "checkpoint", fix)
        if not isinstance(ckpt, dict) or not {"model", "optimizer", "iteration"} <= set(ckpt):
            raise WeightsError(f"checkpoint {ckpt_path} is not a `harvest train` checkpoint (it needs model, "
                               f"optimizer and iteration); {fix}")
    if (init is not None and ckpt is None) or (ckpt is not None and ckpt.get("init")):
        config = for_fine_tuning(config)
    model = build_model(config)
    if ckpt is not None:
        try:
            model.load_state_dict(ckpt["model"])
        except (RuntimeError, TypeError) as exc:
            raise WeightsError(f"checkpoint {ckpt_path} does not fit the detector config {config.name} (made with "
                               f"another one?): {str(exc).splitlines()[0]}; pass the config of that run (its "
                               f"{CONFIG}), or {fix}") from None
        start = int(ckpt["iteration"])
        init_info = ckpt.get("init")
        if main:
            print(f"resuming {ckpt_path} at iteration {start}"
                  + (" (--init is used only when a run starts)" if init is not None else ""), flush=True)
    else:
        init_info = None
        if init is None:
            load_pretrained_backbone(model, config.model)
        else:  # (the file's trunk replaces an ImageNet one)
            init_info = init_weights(model, init, config.name)
            if main:
                left = init_info["not_loaded"]
                print(f"initialised from {init_info['file']}: {init_info['tensors_loaded']} of "
                      f"{init_info['tensors']} tensors ({init_info['parameters_loaded']:,} of "
                      f"{init_info['parameters']:,} parameters)"
                      + (f"; left as initialised: {', '.join(left[:8])}{' ...' if len(left) > 8 else ''}" if left
                         else "") + "; batch norm frozen" * bool(config.model.frozen_batch_norm)
                      + "; stem widened for depth (its depth weights start at 0)" * bool(init_info.get("widened")),
                      flush=True)
    model.to(dev)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=tc.lr, momentum=tc.momentum, weight_decay=tc.weight_decay)
    if ckpt is not None:
        try:
            opt.load_state_dict(ckpt["optimizer"])
        except (ValueError, KeyError, TypeError) as exc:
            raise WeightsError(f"checkpoint {ckpt_path}: its optimizer state does not fit this model ({exc}); "
                               f"{fix}") from None
    if main:
        out.mkdir(parents=True, exist_ok=True)
        save_config(config, out / CONFIG)
    train_model = model
    bn_stats: list[torch.Tensor] = []
    if distributed:
        # trainable batch norm (a trunk trained from scratch) keeps running statistics of each rank's
        # own images: averaged over the ranks after every step, so every rank holds the same model
        bn_stats = [t for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)
                    and m.track_running_stats for t in (m.running_mean, m.running_var)]
        import inspect

        ddp = torch.nn.parallel.DistributedDataParallel
        sync = "forward_sync_buffers" if "forward_sync_buffers" in inspect.signature(ddp).parameters \
            else "broadcast_buffers"  # (renamed in torch 2.9)
        train_model = ddp(model, device_ids=[dev.index] if dev.type == "cuda" else None, **{sync: not bn_stats})

    per_rank = max(tc.batch_size // world, 1)
    steps_per_epoch = max(math.ceil(len(dataset) / (per_rank * world)), 1)

    def epoch_batches(first_iteration: int):
        """Batches of (epoch, index) pairs from ``first_iteration`` on, epoch after epoch (each
        epoch shuffled by its own seed, as a fresh sampler would): one loader for the whole run,
        so its workers start once (a worker is never caught starting up by a stop signal)."""
        epoch, skip = divmod(first_iteration, steps_per_epoch)
        while True:
            if distributed:
                sampler = torch.utils.data.distributed.DistributedSampler(dataset, world, rank, shuffle=True,
                                                                          seed=tc.seed)
                sampler.set_epoch(epoch)
            else:
                g = torch.Generator().manual_seed(tc.seed * 100003 + epoch)
                sampler = torch.utils.data.RandomSampler(dataset, generator=g)
            order = list(sampler)
            chunks = [order[i:i + per_rank] for i in range(0, len(order), per_rank)]
            if len(dataset) >= per_rank and len(chunks[-1]) < per_rank:
                chunks.pop()  # drop_last, as before
            for i, chunk in enumerate(chunks):
                if i >= skip:
                    yield [(epoch, j) for j in chunk]
            epoch, skip = epoch + 1, 0

    class _Batches(torch.utils.data.Sampler):
        def __init__(self, first_iteration: int) -> None:
            self.first = first_iteration

        def __iter__(self):
            return epoch_batches(self.first)

    def batches(first_iteration: int):
        loader = torch.utils.data.DataLoader(dataset, batch_sampler=_Batches(first_iteration), collate_fn=collate,
                                             num_workers=tc.num_workers, worker_init_fn=_ignore_stop_signals)
        yield from loader

    torch.manual_seed(tc.seed + start)
    model.train()
    history: list[float] = []
    t0 = time.time()
    bar = None
    if main and progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=start, desc=f"train {config.name}", unit="it", dynamic_ncols=True)
    metrics_file = (out / METRICS).open("a") if main else None
    it = start
    stop = _StopRequest(announce=main)
    digests = None
    saved_at = start if ckpt is not None else None
    stopped_by = None
    try:
        with stop:
            source = batches(start)
            while it < total:
                try:
                    images, targets = next(source)
                except RuntimeError:  # a worker killed by another signal (its workers ignore SIGINT / SIGTERM)
                    if stop.signal is None:
                        raise
                    break
                for g in opt.param_groups:
                    g["lr"] = tc.lr * lr_factor(it, tc)
                images = [im.to(dev, non_blocking=True) for im in images]
                targets = [{k: v.to(dev) for k, v in t.items()} for t in targets]
                losses = train_model(images, targets)
                loss = sum(losses.values())
                if not torch.isfinite(loss):
                    raise DatasetError(f"training diverged at iteration {it} (loss {loss.item()}); lower train.lr")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if tc.clip_grad_norm:
                    torch.nn.utils.clip_grad_norm_(params, tc.clip_grad_norm)
                opt.step()
                if bn_stats:
                    average_over_ranks(bn_stats)
                it += 1
                history.append(loss.item())
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{np.mean(history[-10:]):.3f}", lr=f"{opt.param_groups[0]['lr']:.2g}")
                if metrics_file is not None and (it % tc.log_every == 0 or it == total):
                    row = {"iteration": it, "lr": opt.param_groups[0]["lr"], "loss": history[-1],
                           **{k: v.item() for k, v in losses.items()}, "seconds": time.time() - t0}
                    metrics_file.write(json.dumps(row) + "\n")
                    metrics_file.flush()
                stopping = agree_to_stop(stop.signal is not None, distributed)
                if main and (it % tc.checkpoint_every == 0 or it == total or stopping):
                    _checkpoint(model, opt, it, out, weights_dtype, init_info)
                    saved_at = it
                if stopping:
                    stopped_by = stop.name or "a signal to another rank"
                    break
            source.close()  # shuts the loader's workers down
            if stop.signal is not None and stopped_by is None:  # stopped before an iteration ended
                stopped_by = stop.name
                if main and saved_at != it:
                    _checkpoint(model, opt, it, out, weights_dtype, init_info)
        if distributed:
            digests = compare_ranks(model, out / RANKS if main else None, it)
    finally:
        if bar is not None:
            bar.close()
        if metrics_file is not None:
            metrics_file.close()
        if distributed:
            import torch.distributed as dist

            dist.destroy_process_group()
    return {"iterations": it, "start": start, "losses": history, "seconds": time.time() - t0, "run": str(out),
            "dataset": summary_data, "init": init_info, "stopped_by": stopped_by, "rank_digests": digests}


def _checkpoint(model, opt, iteration: int, out: Path, weights_dtype: torch.dtype, init_info=None) -> None:
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    ckpt = {"model": state, "optimizer": opt.state_dict(), "iteration": iteration}
    if init_info is not None:
        ckpt["init"] = init_info
    _save(ckpt, out / CHECKPOINT)
    _save({"model": {k: v.to(weights_dtype) if v.is_floating_point() else v for k, v in state.items()},
           "iteration": iteration}, out / WEIGHTS)
