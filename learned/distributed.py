"""Multi-process training with ``torch.distributed``: what :class:`learned.trainer.Trainer`
needs to run under ``torchrun``.

One process stays the default: without ``WORLD_SIZE`` (or with ``WORLD_SIZE=1``) nothing
here does anything and training is bit-for-bit the single-process run. Under

.. code-block:: bash

    torchrun --standalone --nproc-per-node 2 -m compare.cli train mapper-free-space --preset cpu --out DIR

every rank builds the same model (same seed), and the trainer:

* joins the process group from torchrun's variables (``RANK``, ``WORLD_SIZE``,
  ``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``): **gloo** on CPU, **NCCL** on GPU
  (rank ``r`` on GPU ``LOCAL_RANK``) -- :func:`init_from_env`;
* draws its batches from its own generator, ``SeedSequence(seed, spawn_key=(rank,))``
  (:func:`rank_generator`), so each rank meets its own seeded episodes; the batch size of
  a preset is per rank, the global batch is ``world_size`` times it;
* averages gradients over the ranks after every backward pass, as
  ``DistributedDataParallel`` does (:class:`GradientAllReduce`: parameters and buffers
  broadcast from rank 0 at the start, then one flat all-reduce of every gradient, a
  has-gradient flag per parameter and the loss, divided by the world size). The loops'
  loss functions close over sub-modules (encoder, synthesizer, policy) instead of one
  ``forward``, which DDP's reducer needs to see; averaging after ``backward`` is the same
  arithmetic. :func:`ddp_model` wraps a model in DDP proper for a loss that calls
  the wrapper;
* logs the global mean loss (identical on every rank), and only rank 0 writes
  TensorBoard, the progress bar, evaluations and checkpoints; a checkpoint carries every
  rank's batch-generator state, so ``--resume`` with the same number of ranks continues
  exactly.

Gradients averaged over ``W`` ranks of batch ``B`` equal the gradient of the mean loss
over the global batch ``W * B`` (the losses here are means over equal-sized local
batches), so the loss curve equals one process's with that global batch, within float
tolerance (``tests/learned/test_distributed.py``).
"""

from __future__ import annotations

import atexit
import datetime
import functools
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistContext:
    """This process's place in the process group."""

    rank: int
    """Global rank, 0..world_size-1 (rank 0 writes)."""
    world_size: int
    """Number of ranks (2 or more; one process has no context)."""
    local_rank: int
    """Rank on this machine (the GPU index under NCCL)."""
    backend: str
    """``gloo`` or ``nccl``."""

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def env_world_size() -> int:
    """``WORLD_SIZE`` from the environment (1 when unset)."""
    try:
        return max(1, int(os.environ.get("WORLD_SIZE", "1")))
    except ValueError:
        raise ValueError(f"WORLD_SIZE={os.environ['WORLD_SIZE']!r} is not an integer") from None


def init_from_env(device: str = "auto", *, timeout_s: float = 1800.0) -> DistContext | None:
    """Join the process group torchrun describes; None for one process (the default).

    ``device``: the trainer's device setting; NCCL when it resolves to CUDA (and the
    process is pinned to GPU ``LOCAL_RANK``), gloo otherwise. Idempotent."""
    if env_world_size() <= 1 and not dist.is_initialized():
        return None
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if not dist.is_initialized():
        missing = [k for k in ("RANK", "MASTER_ADDR", "MASTER_PORT") if k not in os.environ]
        if missing:
            raise RuntimeError(f"WORLD_SIZE={os.environ['WORLD_SIZE']} but {', '.join(missing)} unset: "
                               f"start multi-process training with torchrun")
        cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
        backend = "nccl" if cuda else "gloo"
        if cuda:
            torch.cuda.set_device(local)
        dist.init_process_group(backend=backend, timeout=datetime.timedelta(seconds=timeout_s))
        atexit.register(_destroy)
    if dist.get_world_size() <= 1:
        return None
    return DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=local,
                       backend=str(dist.get_backend()))


def _destroy() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def rank_generator(seed: int, rank: int = 0, world_size: int = 1) -> np.random.Generator:
    """The batch generator of ``rank``: ``SeedSequence(seed)`` for one process (the
    trainer's single-process generator), ``SeedSequence(seed, spawn_key=(rank,))`` per
    rank otherwise (independent streams, the same for a rank whatever the run)."""
    if world_size <= 1:
        return np.random.default_rng(np.random.SeedSequence(int(seed)))
    if not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} is out of range [0, {world_size})")
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(rank),)))


def generator_key(ctx: DistContext | None) -> str:
    """The key of this rank's batch generator in a checkpoint's RNG states (``batch`` for
    one process and rank 0, ``batch.rankR`` for the others)."""
    return "batch" if ctx is None or ctx.rank == 0 else f"batch.rank{ctx.rank}"


def broadcast_object(ctx: DistContext | None, obj: Any) -> Any:
    """Rank 0's ``obj`` on every rank (``obj`` itself for one process): for decisions read
    from files that rank 0 may be writing."""
    if ctx is None:
        return obj
    box = [obj if ctx.is_main else None]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def gather_objects(ctx: DistContext | None, obj: Any) -> list[Any]:
    """Every rank's ``obj`` in rank order, on every rank (``[obj]`` for one process)."""
    if ctx is None:
        return [obj]
    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out


def barrier(ctx: DistContext | None) -> None:
    if ctx is not None:
        dist.barrier()


class GradientAllReduce:
    """DistributedDataParallel's gradient averaging, applied after ``backward``.

    ``params``: what the optimizer updates (in the same order on every rank). At
    construction, rank 0's parameters and floating buffers are broadcast (the model is
    identical everywhere from then on); :meth:`sync_buffers` re-broadcasts the buffers
    (BatchNorm statistics) before a step, as DDP does before each forward. A parameter
    without a gradient on every rank keeps ``grad = None`` (so Adam skips it as in one
    process); one with a gradient on some ranks gets the average with zeros elsewhere."""

    def __init__(self, model: nn.Module, params: list[torch.Tensor], ctx: DistContext) -> None:
        self.ctx = ctx
        self.params = [p for p in params if p.requires_grad]
        self.buffers = [b for b in model.buffers() if b.is_floating_point()]
        with torch.no_grad():
            for t in [*model.parameters(), *self.buffers]:
                dist.broadcast(t.data, src=0)

    def sync_buffers(self) -> None:
        if self.buffers:
            with torch.no_grad():
                for b in self.buffers:
                    dist.broadcast(b.data, src=0)

    def all_reduce(self, loss: float) -> float:
        """Average every gradient over the ranks; returns the mean of the ranks' ``loss``."""
        if not self.params:
            t = torch.tensor([float(loss)], dtype=torch.float64)
            dist.all_reduce(t)
            return float(t[0]) / self.ctx.world_size
        dev = self.params[0].device
        dtype = functools.reduce(torch.promote_types, [p.dtype for p in self.params])
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in self.params]
        flags = torch.tensor([p.grad is not None for p in self.params], dtype=dtype, device=dev)
        flat = torch.cat([g.reshape(-1).to(dtype) for g in grads]
                         + [flags, torch.tensor([float(loss)], dtype=dtype, device=dev)])
        dist.all_reduce(flat)  # sum over ranks
        loss_sum = float(flat[-1])
        flat = flat[:-1]
        n = len(self.params)
        has = flat[-n:] > 0
        flat = flat[:-n].div_(self.ctx.world_size)
        off = 0
        for p, h in zip(self.params, has.tolist(), strict=True):
            k = p.numel()
            if h:
                g = flat[off: off + k].view_as(p).to(p.dtype)
                if p.grad is None:
                    p.grad = g.clone()
                else:
                    p.grad.copy_(g)
            else:
                p.grad = None
            off += k
        return loss_sum / self.ctx.world_size


def ddp_model(model: nn.Module, ctx: DistContext | None, **kw) -> nn.Module:
    """``DistributedDataParallel(model)`` under torchrun (the model itself for one
    process), for a loss function that calls the returned wrapper."""
    if ctx is None:
        return model
    from torch.nn.parallel import DistributedDataParallel

    dev = next(model.parameters()).device
    ids = [dev.index if dev.index is not None else ctx.local_rank] if dev.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids, **kw)


__all__ = ["DistContext", "GradientAllReduce", "barrier", "broadcast_object", "ddp_model", "env_world_size",
           "gather_objects", "generator_key", "init_from_env", "rank_generator"]
