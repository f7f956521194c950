"""The training's process group: alone, or one rank of `torchrun --nproc_per_node N` (gloo on CPU, nccl on
GPUs). Every learning step asks `Dist` which rank it is, where it computes, and waits at its barrier, so the
same code runs with one process or N."""
from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

import torch
import torch.distributed as dist

from rig.learning.compute_device import DEFAULT_DEVICE, pick_device


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    started_here: bool = False

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def close(self) -> None:
        if self.started_here and dist.is_initialized():
            dist.destroy_process_group()


def setup_distributed(device: str = DEFAULT_DEVICE) -> Dist:
    """Join torchrun's process group when WORLD_SIZE > 1 (gloo on CPU, nccl on CUDA); pick this rank's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    dev = pick_device(device, local)
    use_cuda = dev.type == "cuda"
    if use_cuda:
        torch.cuda.set_device(dev)
    ctx = Dist(device=dev, local_rank=local)
    if world > 1:
        if not dist.is_initialized():
            dist.init_process_group("nccl" if use_cuda else "gloo", timeout=timedelta(minutes=60))
            ctx.started_here = True
        ctx.rank, ctx.world = dist.get_rank(), dist.get_world_size()
    return ctx
