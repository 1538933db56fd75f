"""DD-PPO (Wijmans et al. 2020): every process steps its own envs, gradients are averaged.

Launched by ``torchrun`` (which sets RANK / WORLD_SIZE / MASTER_ADDR / MASTER_PORT), with
gloo on CPU and NCCL on GPUs. Each process collects its own rollout; before every optimiser
step the gradients are all-reduced (mean), so all processes take the same step from the same
weights (broadcast from rank 0 at start) and stay identical — `check_in_sync` verifies it.
DD-PPO's preemption of straggling rollouts is not implemented: our envs step at an even pace.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

__all__ = ["DistContext", "init_distributed"]


@dataclass
class DistContext:
    """rank / world_size of this process (0 / 1 without torchrun)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def reduce_grads(self, model: nn.Module) -> None:
        """Mean of every parameter's gradient over the processes (one flat all-reduce)."""
        if not self.enabled:
            return
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world_size
        offset = 0
        for g in grads:
            n = g.numel()
            g.copy_(flat[offset : offset + n].view_as(g))
            offset += n

    def broadcast_parameters(self, model: nn.Module) -> None:
        if self.enabled:
            for t in list(model.parameters()) + list(model.buffers()):
                dist.broadcast(t.data, 0)

    def sum(self, values: list[float]) -> list[float]:
        """Element-wise sum over the processes (episode counts, steps, ...)."""
        if not self.enabled:
            return list(values)
        t = torch.tensor(values, dtype=torch.float64)
        dist.all_reduce(t)
        return t.tolist()

    def check_in_sync(self, model: nn.Module) -> bool:
        """True when every process holds the same parameters (compared by checksum)."""
        if not self.enabled:
            return True
        with torch.no_grad():
            s = torch.stack([p.double().sum() for p in model.parameters()]).sum().reshape(1)
            s2 = (torch.stack([(p.double() ** 2).sum() for p in model.parameters()]).sum()
                  .reshape(1))  # fmt: skip
        both = torch.cat([s, s2])
        lo, hi = both.clone(), both.clone()
        dist.all_reduce(lo, op=dist.ReduceOp.MIN)
        dist.all_reduce(hi, op=dist.ReduceOp.MAX)
        return bool(torch.equal(lo, hi))

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def close(self) -> None:
        """Leave the group together: a process that tears its connections down while a peer
        is still writing (rank 0 saving the weights) makes gloo abort the peer."""
        if self.enabled and dist.is_initialized():
            dist.barrier()
            dist.destroy_process_group()


def init_distributed(device: torch.device) -> DistContext:
    """Join the process group torchrun set up (if any): gloo on CPU, NCCL on CUDA."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    backend = "nccl" if device.type == "cuda" else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return DistContext(
        rank=dist.get_rank(),
        world_size=dist.get_world_size(),
        local_rank=int(os.environ.get("LOCAL_RANK", "0")),
    )
