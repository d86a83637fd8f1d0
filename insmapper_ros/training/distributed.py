"""torchrun / DistributedDataParallel helpers (one process by default).

Launch several processes with ``torchrun --nproc_per_node G -m insmapper_ros.cli train ...``:
torchrun sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` and the rendezvous variables, and
:func:`init_distributed` joins the group with NCCL on CUDA and gloo on CPU. Without those
variables everything runs in one process and no process group is created.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

from insmapper_ros.devices import DEVICES
from insmapper_ros.errors import ConfigError


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits.

    Attributes:
        rank: global rank (0 in a single process).
        world_size: number of processes (1 in a single process).
        local_rank: rank on this machine (selects the GPU).
        device: the device this process trains on.
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device('cpu')

    @property
    def is_main(self) -> bool:
        """True on rank 0 (writes logs and checkpoints)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """True when a process group is in use."""
        return self.world_size > 1


def _device(name: str, local_rank: int) -> torch.device:
    if name == 'auto':
        name = 'cuda' if torch.cuda.is_available() else 'cpu'
    if name == 'cuda':
        if not torch.cuda.is_available():
            raise ConfigError("device = 'cuda' but CUDA is not available")
        return torch.device('cuda', local_rank % torch.cuda.device_count())
    if name != 'cpu':
        raise ConfigError(f'device = {name!r} is not one of {list(DEVICES)}')
    return torch.device('cpu')


def init_distributed(device: str = 'auto') -> DistInfo:
    """Join the torchrun process group when ``WORLD_SIZE`` > 1, else a single process.

    Args:
        device: ``auto``, ``cpu`` or ``cuda``; under DDP each rank takes GPU ``LOCAL_RANK``.

    Raises:
        ConfigError: for an unknown device or CUDA asked for but missing.
    """
    world_size = int(os.environ.get('WORLD_SIZE', '1'))
    rank = int(os.environ.get('RANK', '0'))
    local_rank = int(os.environ.get('LOCAL_RANK', '0'))
    dev = _device(device, local_rank)
    if world_size > 1 and not dist.is_initialized():
        if dev.type == 'cuda':
            torch.cuda.set_device(dev)
        dist.init_process_group('nccl' if dev.type == 'cuda' else 'gloo', rank=rank,
                                world_size=world_size)
    return DistInfo(rank, world_size, local_rank, dev)


def wrap_model(model: nn.Module, info: DistInfo) -> nn.Module:
    """The model moved to its device, wrapped in DDP under a process group."""
    model = model.to(info.device)
    if not info.distributed:
        return model
    ids = [info.device.index] if info.device.type == 'cuda' else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids)


def unwrap(model: nn.Module) -> nn.Module:
    """The bare model inside a DDP wrapper (or the model itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def barrier(info: DistInfo) -> None:
    """Wait for every rank (no-op in a single process)."""
    if info.distributed:
        dist.barrier()


def cleanup(info: DistInfo) -> None:
    """Leave the process group, if one was joined."""
    if info.distributed and dist.is_initialized():
        dist.destroy_process_group()
