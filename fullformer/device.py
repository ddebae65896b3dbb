"""Devices, precision and distributed set-up are chosen here: every command turns its ``device`` setting
("auto", "cpu", "cuda", "cuda:N") into a torch device with :func:`select_device`, and its precision with
:func:`amp_dtype`. Other modules take the device they are given; some adapt *how* they compute to its type
(the Chamfer backend, EMD method, block sizes, default mesh resolution), none picks a device of its own.

CPU by default on machines without a GPU; CUDA when present. Mixed precision (bf16 where supported, else
fp16 with a grad scaler) only on CUDA.

Data-parallel training under ``torchrun`` (env ``WORLD_SIZE`` > 1): :func:`init_distributed` starts NCCL for
a CUDA run (each rank pinned to its local GPU) or gloo for a CPU run; the helpers below are the collectives
the training loop needs (a flag every rank agrees on, metrics averaged over ranks, one object per rank,
a check that the replicas still hold the same parameters). :func:`sync_batchnorm` makes batch-norm
statistics those of the global batch on any device (torch's own SyncBatchNorm runs on GPUs only), so W
processes at batch b train like one process at batch W x b.
"""
from __future__ import annotations

import atexit
import contextlib
import os
from dataclasses import dataclass

import torch
import torch.distributed as tdist
import torch.distributed.nn.functional as dist_functional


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


def init_distributed(device_preference: str = "auto") -> DistInfo:
    """Initialise torch.distributed when launched by torchrun; a no-op (world size 1) otherwise.

    device_preference: the run's device setting; a CUDA run uses NCCL (and pins this rank to GPU
    ``LOCAL_RANK``), a CPU run gloo -- also on a machine that has GPUs."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", 0))
    if not tdist.is_initialized():
        cuda = select_device(device_preference).type == "cuda"
        if cuda:
            torch.cuda.set_device(local)
        tdist.init_process_group(backend="nccl" if cuda else "gloo")
        atexit.register(_destroy_process_group)
    return DistInfo(rank=rank, world_size=world, local_rank=local)


def _destroy_process_group() -> None:
    if tdist.is_initialized():
        tdist.destroy_process_group()


def _ready() -> bool:
    return tdist.is_available() and tdist.is_initialized() and tdist.get_world_size() > 1


def any_rank(flag: bool, device: torch.device) -> bool:
    """True when ``flag`` is True on any rank (every rank must call it); ``flag`` itself without DDP."""
    if not _ready():
        return bool(flag)
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    tdist.all_reduce(t, op=tdist.ReduceOp.MAX)
    return bool(t.item() > 0)


def rank0_flag(flag: bool, device: torch.device) -> bool:
    """Rank 0's ``flag`` on every rank (every rank must call it), e.g. its wall-clock verdict."""
    if not _ready():
        return bool(flag)
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    tdist.broadcast(t, src=0)
    return bool(t.item() > 0)


def sum_over_ranks(values: dict, device: torch.device) -> dict:
    """{name: number or 0-d tensor} -> {name: float} summed over ranks (same names on every rank)."""
    names = sorted(values)
    if not names:
        return {}
    t = torch.stack([torch.as_tensor(values[k], dtype=torch.float64).to(device).reshape(()) for k in names])
    if _ready():
        tdist.all_reduce(t)
    return dict(zip(names, t.tolist()))


def mean_over_ranks(values: dict, device: torch.device) -> dict:
    """{name: number or 0-d tensor} -> {name: float} averaged over ranks (the same names on every rank)."""
    world = tdist.get_world_size() if _ready() else 1
    return {k: v / world for k, v in sum_over_ranks(values, device).items()}


def gather_objects(obj) -> list:
    """[rank 0's obj, rank 1's, ...] on every rank (pickled; for small things such as RNG states)."""
    if not _ready():
        return [obj]
    out = [None] * tdist.get_world_size()
    tdist.all_gather_object(out, obj)
    return out


def barrier() -> None:
    if _ready():
        tdist.barrier()


def check_replicas_agree(model: torch.nn.Module, device: torch.device, what: str = "") -> None:
    """Raise RuntimeError when the ranks' parameters differ (every rank must call it). DDP averages the
    gradients, so every rank applies the same update and the replicas stay bit-identical; a difference means
    some state was changed on one rank only (a rank-local update of a parameter). Compares each parameter's
    sum and sum of squares (float64) across ranks."""
    if not _ready():
        return
    names, stats = [], []
    for name, p in model.named_parameters():
        x = p.detach().double()
        names.append(name)
        stats.append(torch.stack([x.sum(), (x * x).sum()]))
    local = torch.stack(stats).to(device)
    hi, lo = local.clone(), local.clone()
    tdist.all_reduce(hi, op=tdist.ReduceOp.MAX)
    tdist.all_reduce(lo, op=tdist.ReduceOp.MIN)
    differ = [names[i] for i in torch.nonzero((hi != lo).any(dim=1)).flatten().tolist()]
    if differ:
        raise RuntimeError(f"data-parallel replicas differ{' ' + what if what else ''}: parameters "
                           f"{', '.join(differ[:5])}{' ...' if len(differ) > 5 else ''} are not the same on every "
                           "rank")


class SyncBatchNorm(torch.nn.modules.batchnorm._BatchNorm):
    """Batch norm whose training statistics are those of the global batch: per-channel sums are all-reduced
    over the ranks with an autograd-aware all-reduce (so the gradient flows through every rank's samples),
    in two passes (mean, then the mean squared deviation, as a single process computes them). Works on CPU
    with gloo and on CUDA with NCCL. Without DDP, and in eval mode, it is the plain batch norm. Same
    parameters and buffers (and state-dict keys) as the BatchNorm it replaces."""

    def _check_input_dim(self, input):
        if input.dim() < 2:
            raise ValueError(f"expected at least 2D input (got {input.dim()}D input)")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and _ready()):
            return super().forward(x)
        dims = [0] + list(range(2, x.dim()))
        shape = [1, -1] + [1] * (x.dim() - 2)
        xf = x.float()
        count = torch.tensor([xf.numel() // xf.shape[1]], dtype=xf.dtype, device=xf.device)
        total = dist_functional.all_reduce(torch.cat([xf.sum(dims), count]))
        n = total[-1]
        mean = total[:-1] / n
        centred = xf - mean.reshape(shape)
        var = dist_functional.all_reduce((centred * centred).sum(dims)) / n   # biased, as batch norm uses
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                momentum = (1.0 / float(self.num_batches_tracked)) if self.momentum is None else self.momentum
                unbiased = var * (n / (n - 1).clamp_min(1))
                self.running_mean.mul_(1 - momentum).add_(mean.detach().to(self.running_mean.dtype), alpha=momentum)
                self.running_var.mul_(1 - momentum).add_(unbiased.detach().to(self.running_var.dtype), alpha=momentum)
        y = centred * torch.rsqrt(var + self.eps).reshape(shape)
        if self.affine:
            y = y * self.weight.reshape(shape) + self.bias.reshape(shape)
        return y.to(x.dtype)


def sync_batchnorm(model: torch.nn.Module) -> int:
    """Replace every BatchNorm1d/2d/3d inside ``model`` by :class:`SyncBatchNorm` in place (parameters and
    buffers moved over, so the state dict is unchanged); returns how many were replaced."""
    replaced = 0
    for parent in list(model.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, torch.nn.modules.batchnorm._BatchNorm) and not isinstance(child, SyncBatchNorm):
                new = SyncBatchNorm(child.num_features, child.eps, child.momentum, child.affine,
                                    child.track_running_stats)
                tensors = list(child.parameters()) + list(child.buffers())
                if tensors:
                    new.to(tensors[0].device)
                new.load_state_dict(child.state_dict())
                new.train(child.training)
                setattr(parent, name, new)
                replaced += 1
    return replaced


def peak_memory_mb(device: torch.device) -> float:
    """Peak memory in MiB: CUDA allocator peak on GPU, process max RSS on CPU."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
