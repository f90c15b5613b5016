"""Training under ``torchrun``: the ranks' batch-norm statistics averaged after each step, a stop
that every rank agrees on, and the ranks' final weights compared by digest (:func:`weights_digest`,
the run's ``ranks.json``)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch


def weights_digest(model: torch.nn.Module) -> str:
    """SHA-256 of every tensor of the model's state (names, shapes and bytes, on the CPU)."""
    h = hashlib.sha256()
    for k, v in model.state_dict().items():
        t = v.detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()


def average_over_ranks(tensors: list[torch.Tensor]) -> None:
    """Replace each tensor by its mean over the ranks (one all-reduce)."""
    import torch.distributed as dist
    from torch._utils import _flatten_dense_tensors, _unflatten_dense_tensors

    flat = _flatten_dense_tensors(tensors)
    dist.all_reduce(flat)
    flat /= dist.get_world_size()
    for t, mean in zip(tensors, _unflatten_dense_tensors(flat, tensors)):
        t.copy_(mean)


def agree_to_stop(flag: bool, distributed: bool) -> bool:
    """Whether any rank was asked to stop (every rank stops at the same iteration)."""
    if not distributed:
        return flag
    import torch.distributed as dist

    t = torch.tensor([1.0 if flag else 0.0])
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def compare_ranks(model, path: Path | None, iteration: int) -> list[str]:
    """Gather every rank's :func:`weights_digest`; rank 0 (``path`` given: the run's
    ``ranks.json``) writes them there. Raises when they differ: DistributedDataParallel must keep
    them equal."""
    import torch.distributed as dist

    digests: list = [None] * dist.get_world_size()
    dist.all_gather_object(digests, weights_digest(model))
    same = len(set(digests)) == 1
    if path is not None:
        path.write_text(json.dumps({"world_size": len(digests), "iteration": iteration,
                                    "weights_sha256": digests, "identical": same}, indent=1))
    if not same:
        raise RuntimeError(f"the {len(digests)} ranks ended with different weights at iteration {iteration}: "
                           f"{digests} (a DistributedDataParallel bug)")
    return digests
