"""Data-parallel training of the diffusion policy under ``torchrun`` (DDP).

    torchrun --nproc-per-node 2 -m policy.diffusion.train --data STORE --variant f2f_ap ...

is the same command as a single process: :func:`setup` reads torchrun's environment
(``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``/``PORT``) and joins the process
group (``nccl`` on CUDA, ``gloo`` on CPU); without it, it returns the single-process context
and nothing changes. Under DDP::

    rank r: samples drawn with seed S + r ─▶ loss ─▶ backward ─▶ gradients averaged over
    ranks (DDP's all-reduce) ─▶ the same optimiser step on every rank ─▶ identical weights

``--batch-size`` is per rank (the global batch is world_size × batch). Rank 0 alone prepares
what is cached on disk (the stem, the Flow2Future cache; the others wait, then read it),
writes the training state, the log and the checkpoint, and shows progress. At the end
:func:`check_replicas` compares every rank's weights with rank 0's and raises if they
drifted apart.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

RANK_SEED_STRIDE = 1_000_003
"""Rank r draws its samples with seed S + r·stride (rank 0: S, the single-process run)."""


class DistributedError(RuntimeError):
    """A process group that cannot be joined or replicas that drifted apart."""


@dataclass(frozen=True, kw_only=True)
class DistContext:
    """Where this process stands in the group.

    Attributes:
        rank: this process's rank (0 single-process).
        world_size: processes in all (1 single-process).
        local_rank: rank on this node (the CUDA device index).
        backend: ``gloo``, ``nccl`` or None (single process).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.rank < self.world_size or not 0 <= self.local_rank < self.world_size:
            raise DistributedError(
                f"rank {self.rank} / local rank {self.local_rank} outside world size "
                f"{self.world_size}"
            )

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    def seed(self, seed: int) -> int:
        """The sampling seed of this rank (``seed`` itself on rank 0)."""
        return int(seed) + RANK_SEED_STRIDE * self.rank


def setup() -> DistContext:
    """Join torchrun's process group if this process was started by it (``WORLD_SIZE`` > 1).

    Raises:
        DistributedError: torchrun's variables are malformed.
    """
    try:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", "0"))
    except ValueError as e:
        raise DistributedError(f"bad torchrun environment: {e}") from None
    if world <= 1:
        return DistContext()
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(local)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return DistContext(rank=rank, world_size=world, local_rank=local, backend=backend)


class _Loss(torch.nn.Module):
    """``model.loss`` as a forward, so that DDP sees the call and reduces its gradients."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: dict, gen: torch.Generator) -> dict:
        return self.model.loss(batch, gen)


def loss_fn(model: torch.nn.Module, ctx: DistContext) -> Callable:
    """``model.loss`` single-process, or the same through DDP (gradients averaged)."""
    if not ctx.enabled:
        return model.loss
    from torch.nn.parallel import DistributedDataParallel

    dev = [ctx.local_rank] if ctx.backend == "nccl" else None
    # every trainable parameter takes part in every loss (the frozen stem does not train;
    # the projectors exist only where λ > 0), so no search for unused ones
    return DistributedDataParallel(_Loss(model), device_ids=dev)


def wait_for_main(ctx: DistContext) -> None:
    """Before a block that writes caches: every rank but 0 waits until rank 0 has run it
    (and called :func:`release`), then runs it itself, reading what rank 0 wrote."""
    if ctx.enabled and not ctx.is_main:
        dist.barrier()


def release(ctx: DistContext) -> None:
    """After that block: rank 0 lets the others in."""
    if ctx.enabled and ctx.is_main:
        dist.barrier()


def reseed_after_resume(
    ctx: DistContext, seed: int, step: int, gen: torch.Generator, rng: np.random.Generator
) -> None:
    """A resumed state holds rank 0's generators; give every other rank a stream of its own
    (from the seed, its rank and the step), so the ranks do not draw the same samples."""
    if ctx.enabled and not ctx.is_main:
        gen.manual_seed(ctx.seed(seed) + step)
        rng.bit_generator.state = np.random.default_rng([ctx.seed(seed), step]).bit_generator.state


def weights_digest(model: torch.nn.Module) -> str:
    """sha256 of the model's parameters and buffers, in state-dict order."""
    h = hashlib.sha256()
    for k, v in model.state_dict().items():
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def check_replicas(ctx: DistContext, *models: torch.nn.Module) -> str:
    """Raise :class:`DistributedError` unless every rank holds rank 0's weights of
    ``models``; returns their digest (hex)."""
    d = hashlib.sha256("".join(weights_digest(m) for m in models).encode()).hexdigest()
    if not ctx.enabled:
        return d
    mine = torch.tensor(list(bytes.fromhex(d)), dtype=torch.uint8)
    if ctx.backend == "nccl":
        mine = mine.cuda()
    got = [torch.zeros_like(mine) for _ in range(ctx.world_size)]
    dist.all_gather(got, mine)
    hexes = [bytes(g.cpu().tolist()).hex()[:12] for g in got]
    if len(set(hexes)) != 1:
        raise DistributedError(f"replicas drifted apart: weight digests by rank {hexes}")
    return d


def barrier(ctx: DistContext) -> None:
    """Wait for every rank (nothing single-process)."""
    if ctx.enabled:
        dist.barrier()


def teardown(ctx: DistContext) -> None:
    """Leave the process group."""
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()


__all__ = [
    "RANK_SEED_STRIDE",
    "DistContext",
    "DistributedError",
    "barrier",
    "check_replicas",
    "loss_fn",
    "release",
    "reseed_after_resume",
    "setup",
    "teardown",
    "wait_for_main",
    "weights_digest",
]
