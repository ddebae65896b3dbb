"""Devices, precision and distributed set-up are chosen here: every command turns its ``device`` setting
("auto", "cpu", "cuda", "cuda:N") into a torch device with :func:`select_device`, and its precision with
:func:`amp_dtype`. Other modules take the device they are given; some adapt *how* they compute to its type
(the Chamfer backend, EMD method, block sizes, default mesh resolution), none picks a device of its own.

CPU by default on machines without a GPU; CUDA when present. Mixed precision (bf16 where supported, else
fp16 with a grad scaler) only on CUDA. Under ``torchrun`` (env ``WORLD_SIZE`` > 1) :func:`init_distributed`
starts NCCL (or gloo on CPU) and pins each rank to its local GPU.
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import torch


def select_device(preference: str = "auto") -> torch.device:
    """'auto' -> cuda if available else cpu; or an explicit 'cpu', 'cuda', 'cuda:1'."""
    if preference == "auto":
        if torch.cuda.is_available():
            local = int(os.environ.get("LOCAL_RANK", 0))
            return torch.device(f"cuda:{local}")
        return torch.device("cpu")
    dev = torch.device(preference)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device {preference!r} requested but CUDA is not available")
    return dev


def amp_dtype(device: torch.device, mode: str = "auto"):
    """The autocast dtype for ``mode`` in {'auto', 'off', 'bf16', 'fp16'}; None means full fp32."""
    if mode == "off" or device.type != "cuda":
        return None
    if mode == "bf16" or (mode == "auto" and torch.cuda.is_bf16_supported()):
        return torch.bfloat16
    return torch.float16


def autocast(device: torch.device, dtype):
    """Context manager: autocast on CUDA with ``dtype``, a no-op otherwise."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed() -> DistInfo:
    """Initialise torch.distributed when launched by torchrun; a no-op (world size 1) otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    import torch.distributed as dist

    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", 0))
    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        if torch.cuda.is_available():
            torch.cuda.set_device(local)
        dist.init_process_group(backend=backend)
    return DistInfo(rank=rank, world_size=world, local_rank=local)


def peak_memory_mb(device: torch.device) -> float:
    """Peak memory in MiB: CUDA allocator peak on GPU, process max RSS on CPU."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
