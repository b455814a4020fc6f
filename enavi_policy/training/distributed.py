"""Training on several processes: torchrun's DDP world (NCCL on GPUs, gloo on the CPU), or one process.

``torchrun --nproc-per-node N -m enavi_policy.training.train ...`` starts N processes; each calls
:func:`start_processes`, trains on its share of every global batch and sums its statistics with
:func:`all_sum`, so N processes follow the same optimisation as one.
"""

from __future__ import annotations

import dataclasses
import os

import torch
import torch.distributed as dist

from enavi_policy.errors import PolicyError

__all__ = ["TrainingProcess", "all_sum", "start_processes"]


@dataclasses.dataclass(frozen=True)
class TrainingProcess:
    """This process's place among the training processes (one, or torchrun's DDP world)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """Whether this is the process that logs and writes (rank 0)."""
        return self.rank == 0


def start_processes(device_spec: str) -> tuple[TrainingProcess, torch.device]:
    """Join torchrun's process group when there is one (NCCL on GPUs, gloo on the CPU); pick the device."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    cuda = device_spec.startswith("cuda") or (device_spec == "auto" and torch.cuda.is_available())
    if device_spec.startswith("cuda") and not torch.cuda.is_available():
        msg = f"device={device_spec!r}: CUDA is not available on this machine"
        raise PolicyError(msg)
    if world_size > 1:
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if cuda else "gloo")
        process = TrainingProcess(dist.get_rank(), dist.get_world_size(), local_rank)
        device = torch.device(f"cuda:{local_rank}") if cuda else torch.device("cpu")
    else:
        process = TrainingProcess()
        device = torch.device(device_spec if device_spec.startswith("cuda") else "cuda" if cuda else "cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return process, device


def all_sum(values: torch.Tensor, process: TrainingProcess) -> torch.Tensor:
    """``values`` summed over every process (the values themselves with one process)."""
    if process.world_size > 1:
        values = values.clone()
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values
