"""The one training loop of the toolkit, shared by VQUDF and the latent transformer.

A model plugs in through a :class:`TrainTask` (datasets + loss + hooks); the loop owns everything else:
device and mixed precision (:mod:`fullformer.device`), Adam with an optional cosine decay (:func:`lr_at`),
gradient clipping, DDP under ``torchrun``, checkpoints with exact resume (:mod:`fullformer.checkpoint`),
validation, the run log (log.csv) and its curves.png (:mod:`fullformer.train.runlog`), tqdm bar, step and
wall-clock budgets. Usage::

    class MyTask(TrainTask):
        kind = "gpt"
        def __init__(self, cfg):
            seed_everything(cfg.train.seed)          # before building the model: same init every run
            self.cfg, self.model = cfg, build_model(cfg.model)
        def train_dataset(self): return MyDataset(..., split="train")
        def val_dataset(self):   return MyDataset(..., split="val")  # or None
        def loss(self, model, batch):                 # batch already on the device; model may be DDP-wrapped
            out = model(batch["x"])
            return out["loss"], {"nll": out["loss"].item()}
        def config_dict(self): return config_to_dict(self.cfg)

    summary = run_training(MyTask(cfg), cfg.train, "runs/gpt", max_steps=None, resume=False, max_minutes=None)

Exact resume: data order depends only on ``(train.seed, epoch)`` (a seeded permutation per epoch, the same
one ``DistributedSampler`` uses), a checkpoint records the batches already consumed in the current epoch,
and all RNG states (python, numpy, torch, CUDA) are restored. An interrupted and resumed single-process run
therefore reproduces the uninterrupted run's loss trajectory step by step, provided the task's datasets draw
their randomness from ``(seed, epoch, index)`` (the loop calls ``dataset.set_epoch(epoch)`` when present)
and validation / hooks do not consume the global RNG.

Data-parallel (``torchrun --nproc_per_node W ...``; gloo on CPU, NCCL on GPUs): ``train.batch_size`` is per
process, so W processes train at a global batch of W x batch_size. Rank r takes every W-th item of each
epoch's permutation, DDP averages the gradients, and batch norm is synchronised over the ranks
(:func:`fullformer.device.sync_batchnorm`), so a W-process run follows a one-process run at the global batch
(measured in tests/test_ddp.py; rank-local randomness such as dropout and the codebook's data-driven init
and restarts, which draw from rank 0's encoder outputs, are the exceptions). Only rank 0 writes (log,
checkpoints, curves); validation is sharded over the ranks and its sums all-reduced; logged training metrics
are averaged over the ranks; the wall-clock budget and a non-finite loss stop every rank at the same step;
each checkpoint stores every rank's RNG state and is preceded by a check that the replicas still hold the
same parameters. ``--resume`` needs the world size the run was trained with (the data each rank has
consumed depends on it): another one is a CheckpointError before anything is written.

Run folder layout and checkpoint contents: see :mod:`fullformer.checkpoint`.
"""
from __future__ import annotations

import logging
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, Sampler
from torch.utils.data.distributed import DistributedSampler

from .. import device as devmod
from ..config import TrainConfig, save_config, settings_changes  # the train: section (lives in config.py so models/ need not import train/)
from ..fileio import write_json_atomic
from ..provenance import provenance
from ..runlock import run_lock
from .. import checkpoint as ckptmod
from .runlog import RunLog, plot_curves, round_metrics

logger = logging.getLogger(__name__)

# Train-section keys that may change between an interrupted run and its resumption (budgets, logging,
# hardware); any other config difference makes --resume refuse.
RESUME_MUTABLE_KEYS = frozenset({
    "train.max_steps", "train.max_minutes", "train.val_every", "train.val_max_batches", "train.checkpoint_every",
    "train.keep_checkpoint_every", "train.log_every", "train.progress", "train.num_workers", "train.device",
})


class TrainTask:
    """What a model must provide to :func:`run_training`. Subclass and override.

    Attributes: ``kind`` (checkpoint kind string), ``model`` (an nn.Module, built on CPU; the loop moves it),
    ``curve_keys`` (metric names plotted in curves.png besides the losses).
    """

    kind: str = "task"
    model: torch.nn.Module
    curve_keys: tuple = ()

    def train_dataset(self) -> Dataset:
        raise NotImplementedError

    def val_dataset(self) -> Optional[Dataset]:
        return None

    def collate(self, items):
        """list of dataset items -> batch (default: torch default_collate)."""
        return torch.utils.data.default_collate(items)

    def loss(self, model, batch) -> tuple[torch.Tensor, dict]:
        """(scalar loss tensor, {metric: float}). ``batch`` is on the device; ``model`` may be DDP-wrapped
        (call it, do not bypass it, so gradients are synchronised). Runs under autocast on CUDA."""
        raise NotImplementedError

    def on_train_start(self, ctx: "TrainContext") -> None:
        """Called once after the model is on its device, before the first step (not again on resume)."""

    def on_epoch_end(self, epoch: int, ctx: "TrainContext") -> dict:
        """Called when an epoch's batches are exhausted; returns metrics logged with split='epoch'."""
        return {}

    def set_epoch(self, dataset, epoch: int) -> None:
        """Per-epoch randomness of the dataset (default: ``dataset.set_epoch(epoch)`` when present)."""
        if hasattr(dataset, "set_epoch"):
            dataset.set_epoch(epoch)

    def config_dict(self) -> dict:
        return {}

    def state_dict(self) -> dict:
        """Task extras stored in the checkpoint (model buffers are already in the model state)."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


@dataclass
class TrainContext:
    """Live state handed to hooks."""

    model: torch.nn.Module            # the unwrapped model
    device: torch.device
    dist: devmod.DistInfo
    step: int = 0
    epoch: int = 0
    run_dir: Optional[Path] = None


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


class _ListSampler(Sampler):
    """Yields a fixed list of indices (the rest of an epoch's permutation)."""

    def __init__(self, indices):
        self.indices = list(indices)

    def __iter__(self):
        return iter(self.indices)

    def __len__(self):
        return len(self.indices)


def _worker_init(worker_id: int) -> None:
    # DataLoader seeds torch/python per worker from its own generator; numpy needs it done by hand.
    np.random.seed(torch.initial_seed() % 2**32)


def epoch_indices(n_items: int, seed: int, epoch: int, dist: devmod.DistInfo) -> list[int]:
    """This rank's item order for ``epoch``: a function of (seed, epoch, rank, world size) only."""
    sampler = DistributedSampler(range(n_items), num_replicas=dist.world_size, rank=dist.rank, shuffle=True,
                                 seed=seed, drop_last=False)
    sampler.set_epoch(epoch)
    return list(sampler)


def to_device(batch, device: torch.device):
    """Move every tensor in a (nested) dict/list/tuple batch to ``device``."""
    if torch.is_tensor(batch):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(v, device) for v in batch)
    return batch


def check_resume_compatible(saved: dict, current: dict, path) -> None:
    """Raise CheckpointError when configs differ outside :data:`RESUME_MUTABLE_KEYS`."""
    diff = settings_changes(saved, current, ignore=RESUME_MUTABLE_KEYS)
    if diff:
        raise ckptmod.CheckpointError(f"{path}: cannot resume, config differs from the checkpoint's "
                                      f"({', '.join(diff[:6])})")


def check_resume_world_size(ckpt: dict, world_size: int, path) -> None:
    """Raise CheckpointError when the checkpoint was written by a run with another number of processes."""
    saved = int((ckpt.get("provenance") or {}).get("world_size", 1))
    if saved != world_size:
        launch = f"torchrun --nproc_per_node {saved} (or across nodes, {saved} processes in all)" if saved > 1 \
            else "a single process (no torchrun)"
        raise ckptmod.CheckpointError(
            f"{path}: cannot resume: the run was trained by {saved} process(es), this launch has {world_size}; "
            "the data each process has consumed depends on the world size, so resume with " + launch +
            ", or start a new run folder to change it")


# --- the loop ------------------------------------------------------------------------------------------

def lr_at(cfg: TrainConfig, step: int, max_steps: int) -> float:
    """The learning rate of optimizer step ``step`` (0-based) of a run of ``max_steps``: ``cfg.lr`` throughout
    (``constant``), or a half cosine from ``cfg.lr`` at step 0 to ``cfg.lr * cfg.lr_final`` at the last step
    (``cosine``). A function of the step alone, so a resumed run follows the uninterrupted one; a run stopped
    early by its minutes budget never reaches the low end (give such runs a step budget)."""
    if cfg.lr_schedule == "constant":
        return float(cfg.lr)
    progress = min(max(step / max(max_steps - 1, 1), 0.0), 1.0)
    # a python float: the rate is stored in the optimizer's state, which checkpoints load weights-only
    return float(cfg.lr * (cfg.lr_final + (1.0 - cfg.lr_final) * 0.5 * (1.0 + math.cos(math.pi * progress))))


def _validate(task: TrainTask, model, dataset, cfg: TrainConfig, device, amp, dist: devmod.DistInfo) -> dict:
    """Mean loss and metrics over the val split (or its first ``val_max_batches`` batches' items). Under DDP
    every rank validates every W-th of those items and the sums are combined: the same numbers as one
    process (every rank must call it)."""
    n_items = len(dataset)
    if cfg.val_max_batches:
        n_items = min(n_items, cfg.val_max_batches * cfg.batch_size)
    shard = torch.utils.data.Subset(dataset, range(dist.rank, n_items, dist.world_size))
    loader = DataLoader(shard, batch_size=cfg.batch_size, shuffle=False, collate_fn=task.collate,
                        num_workers=cfg.num_workers, worker_init_fn=_worker_init,
                        generator=torch.Generator().manual_seed(cfg.seed))
    was_training = model.training
    model.eval()
    totals: dict = {}
    n = 0
    with torch.no_grad():
        for batch in loader:
            batch = to_device(batch, device)
            with devmod.autocast(device, amp):
                loss, metrics = task.loss(model, batch)
            bs = _batch_size(batch)
            for k, v in {"loss": float(loss), **metrics}.items():
                totals[k] = totals.get(k, 0.0) + float(v) * bs
            n += bs
    model.train(was_training)
    if dist.enabled:  # a rank may have had no item: merge by name
        parts = devmod.gather_objects((totals, n))
        totals, n = {}, sum(part_n for _, part_n in parts)
        for part, _ in parts:
            for k, v in part.items():
                totals[k] = totals.get(k, 0.0) + v
    return {k: v / max(n, 1) for k, v in totals.items()}


def _batch_size(batch) -> int:
    if torch.is_tensor(batch):
        return int(batch.shape[0])
    if isinstance(batch, dict):
        for v in batch.values():
            if torch.is_tensor(v):
                return int(v.shape[0])
    if isinstance(batch, (list, tuple)) and batch:
        return _batch_size(batch[0])
    return 1


def run_training(task: TrainTask, train_cfg: TrainConfig, out_dir, max_steps: int | None = None,
                 resume: bool = False, max_minutes: float | None = None) -> dict:
    """Train ``task.model`` and write the run folder ``out_dir``; returns a summary dict.

    max_steps / max_minutes override ``train_cfg`` when given. ``resume=True`` continues from
    ``out_dir/checkpoints/last.pt`` (or starts fresh if there is none); ``resume=False`` refuses an
    ``out_dir`` that already holds a checkpoint. Datasets are built (and so validated) before anything is
    written. The run folder is locked while training (:func:`fullformer.runlock.run_lock`, rank 0 only): a
    second run into it raises RunLockedError naming this one. Summary keys: run_dir, kind, steps, epochs, stopped ("max_steps" | "max_minutes"),
    final_train_loss, final_val_loss, checkpoint, device, amp, steps_per_s, peak_memory_mb, wall_s.
    """
    cfg = train_cfg
    if max_steps is not None and (isinstance(max_steps, bool) or int(max_steps) < 1):
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    if max_minutes is not None and not max_minutes > 0:
        raise ValueError(f"max_minutes must be > 0, got {max_minutes}")
    max_steps = int(cfg.max_steps if max_steps is None else max_steps)
    max_minutes = cfg.max_minutes if max_minutes is None else max_minutes
    out_dir = Path(out_dir)
    dist = devmod.init_distributed(cfg.device)
    device = devmod.select_device(cfg.device)
    amp = devmod.amp_dtype(device, cfg.amp)
    is_main = dist.is_main

    # Build (and so validate) the data before touching the run folder.
    train_set = task.train_dataset()
    if len(train_set) == 0:
        raise ValueError("the training split is empty")
    val_set = task.val_dataset()
    if val_set is not None and len(val_set) == 0:
        val_set = None

    # One writer per run folder (rank 0 under torchrun): a second run into it is refused, naming this one.
    with run_lock(out_dir, f"fullformer train {task.kind}", enabled=is_main):
        last_path = ckptmod.last_checkpoint_path(out_dir)
        if last_path.exists() and not resume:
            raise ckptmod.CheckpointError(f"{out_dir}: run folder already holds a checkpoint; pass --resume to "
                                          "continue it or choose another --out")
        ckpt = None
        if resume and last_path.exists():
            ckpt = ckptmod.load_checkpoint(last_path, map_location="cpu", kind=task.kind)
            check_resume_compatible(ckpt.get("config", {}), task.config_dict(), last_path)
            check_resume_world_size(ckpt, dist.world_size, last_path)
        elif resume:
            logger.warning("%s: no checkpoint to resume from; starting a fresh run", out_dir)

        file_handler = None
        if is_main:
            out_dir.mkdir(parents=True, exist_ok=True)
            ckptmod.checkpoint_dir(out_dir).mkdir(exist_ok=True)
            file_handler = logging.FileHandler(out_dir / "train.log")
            file_handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
            logging.getLogger("fullformer").addHandler(file_handler)
            if logging.getLogger("fullformer").level == logging.NOTSET:
                logging.getLogger("fullformer").setLevel(logging.INFO)
        try:
            return _train(task, cfg, out_dir, max_steps, max_minutes, dist, device, amp, train_set, val_set, ckpt)
        finally:
            if file_handler is not None:
                logging.getLogger("fullformer").removeHandler(file_handler)
                file_handler.close()


def _train(task, cfg, out_dir, max_steps, max_minutes, dist, device, amp, train_set, val_set, ckpt) -> dict:
    is_main = dist.is_main
    model = task.model.to(device)
    if dist.enabled:  # global-batch statistics: W processes at batch b train like one process at W x b
        n_bn = devmod.sync_batchnorm(model)
        if n_bn:
            logger.info("%d batch-norm layers synchronised over %d ranks", n_bn, dist.world_size)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                           betas=tuple(cfg.betas), weight_decay=cfg.weight_decay)
    scaler = torch.amp.GradScaler(device.type, enabled=(amp == torch.float16))
    ctx = TrainContext(model=model, device=device, dist=dist, run_dir=out_dir)
    run_log = RunLog(out_dir / "log.csv", enabled=is_main)
    step = epoch = batch_in_epoch = 0
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        if ckpt.get("optimizer"):
            opt.load_state_dict(ckpt["optimizer"])
        if ckpt.get("scaler") and scaler.is_enabled():
            scaler.load_state_dict(ckpt["scaler"])
        task.load_state_dict(ckpt.get("task_state", {}))
        ckptmod.set_rng_state(_own_rng_state(ckpt["rng"], dist))
        step, epoch, batch_in_epoch = ckpt["step"], ckpt["epoch"], ckpt["batch_in_epoch"]
        run_log.load_until(step)
        logger.info("resumed %s at step %d (epoch %d, batch %d)", ckpt["path"], step, epoch, batch_in_epoch)
    else:
        seed_everything(cfg.seed + dist.rank)
    ctx.step, ctx.epoch = step, epoch
    config = task.config_dict()
    if is_main:
        save_config(config, out_dir / "config.yaml")
    if ckpt is None:
        task.on_train_start(ctx)

    train_model = model
    if dist.enabled:
        # broadcast_buffers=False: models sync the buffers that matter themselves (the quantizer all-reduces
        # its statistics); re-broadcasting e.g. a codebook's restart buffer every step would be costly.
        train_model = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None,
                                              broadcast_buffers=False)

    saved_at = [None]  # the step last saved (the final save skips a checkpoint written at that very step)

    def save(tag_step: int):
        saved_at[0] = tag_step
        # every rank: the replicas must agree, and each rank's RNG state goes into the checkpoint
        devmod.check_replicas_agree(model, device, f"at step {step}")
        rng = None
        if dist.enabled:
            states = devmod.gather_objects(ckptmod.rng_state())
            rng = {**states[0], "ranks": states}
        if not is_main:
            return
        kw = dict(kind=task.kind, model=model, optimizer=opt, scaler=scaler, step=step, epoch=epoch,
                  batch_in_epoch=batch_in_epoch, config=config, task_state=task.state_dict(),
                  provenance=provenance(None, run_dir=str(out_dir), world_size=dist.world_size), rng=rng)
        ckptmod.save_checkpoint(ckptmod.last_checkpoint_path(out_dir), **kw)
        if cfg.keep_checkpoint_every and tag_step % cfg.keep_checkpoint_every == 0:
            ckptmod.save_checkpoint(ckptmod.step_checkpoint_path(out_dir, tag_step), **kw)

    def validate():
        if val_set is None:
            return None
        metrics = _validate(task, model, val_set, cfg, device, amp, dist)  # every rank: a shard each
        if is_main:
            run_log.add({"step": step, "epoch": epoch, "split": "val", "time_s": round(time.time() - t0, 3),
                         **round_metrics(metrics)})
            logger.info("step %d val %s", step, _fmt(metrics))
            plot_curves(run_log, out_dir / "curves.png", task.curve_keys)
        return metrics

    def train_means() -> dict:
        """The accumulated training metrics' means (over the ranks too: the global batch's)."""
        if dist.enabled:
            return devmod.mean_over_ranks({k: v / acc_n for k, v in acc.items()}, device)
        return {k: float(v) / acc_n for k, v in acc.items()}

    t0 = time.time()
    start_step = step
    deadline = t0 + 60.0 * max_minutes if max_minutes else None
    stopped = "max_steps"
    acc: dict = {}
    acc_n = 0
    last_train_loss = last_val = None
    pbar = None
    if is_main and cfg.progress:
        from tqdm.auto import tqdm

        pbar = tqdm(total=max_steps, initial=min(step, max_steps), desc=f"train {task.kind}", dynamic_ncols=True)
    model.train()
    while step < max_steps and stopped == "max_steps":
        indices = epoch_indices(len(train_set), cfg.seed, epoch, dist)
        task.set_epoch(train_set, epoch)
        rest = indices[batch_in_epoch * cfg.batch_size:]
        loader = DataLoader(train_set, batch_size=cfg.batch_size, sampler=_ListSampler(rest),
                            collate_fn=task.collate, num_workers=cfg.num_workers, worker_init_fn=_worker_init,
                            generator=torch.Generator().manual_seed(cfg.seed * 1_000_003 + epoch),
                            pin_memory=device.type == "cuda", drop_last=False)
        for batch in loader:
            batch = to_device(batch, device)
            lr = lr_at(cfg, step, max_steps)
            for group in opt.param_groups:
                group["lr"] = lr
            with devmod.autocast(device, amp):
                loss, metrics = task.loss(train_model, batch)
            if devmod.any_rank(not torch.isfinite(loss), device):  # every rank stops, none waits for the others
                raise FloatingPointError(f"non-finite loss {float(loss)} at step {step}"
                                         + (f" (on one of {dist.world_size} ranks)" if dist.enabled else ""))
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            if cfg.grad_clip and cfg.grad_clip > 0:
                scaler.unscale_(opt)
                grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                metrics = {**metrics, "grad_norm": grad_norm.detach()}
            scaler.step(opt)
            scaler.update()
            step += 1
            batch_in_epoch += 1
            ctx.step = step
            last_train_loss = float(loss.detach())
            if cfg.lr_schedule != "constant":
                metrics = {**metrics, "lr": lr}
            for k, v in {"loss": last_train_loss, **metrics}.items():
                # tensors stay on the device until a log row is written (no host sync per step)
                acc[k] = acc.get(k, 0.0) + (v.detach().float() if torch.is_tensor(v) else float(v))
            acc_n += 1
            if pbar is not None:
                pbar.update(1)
                pbar.set_postfix(loss=f"{last_train_loss:.4g}")
            if step % max(cfg.log_every, 1) == 0:
                run_log.add({"step": step, "epoch": epoch, "split": "train", "time_s": round(time.time() - t0, 3),
                             **round_metrics(train_means())})
                acc, acc_n = {}, 0
            if cfg.val_every and step % cfg.val_every == 0:
                last_val = validate() or last_val
            if cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                save(step)
            if step >= max_steps:
                break
            if deadline is not None and devmod.rank0_flag(time.time() > deadline, device):  # rank 0's clock
                stopped = "max_minutes"
                break
        else:
            ctx.epoch = epoch
            epoch_metrics = task.on_epoch_end(epoch, ctx) or {}
            if epoch_metrics:
                run_log.add({"step": step, "epoch": epoch, "split": "epoch",
                             "time_s": round(time.time() - t0, 3), **round_metrics(epoch_metrics)})
                logger.info("epoch %d end: %s", epoch, _fmt(epoch_metrics))
            epoch += 1
            batch_in_epoch = 0
            ctx.epoch = epoch
    if pbar is not None:
        pbar.close()
    if acc_n:
        run_log.add({"step": step, "epoch": epoch, "split": "train", "time_s": round(time.time() - t0, 3),
                     **round_metrics(train_means())})
    if not (cfg.val_every and step % cfg.val_every == 0 and step > start_step):
        last_val = validate() or last_val
    if saved_at[0] != step:
        save(step)
    devmod.barrier()  # every rank returns once the final checkpoint exists
    wall = time.time() - t0
    summary = {
        "run_dir": str(out_dir), "kind": task.kind, "steps": step, "epochs": epoch, "stopped": stopped,
        "final_train_loss": last_train_loss, "final_val_loss": (last_val or {}).get("loss"),
        "val_metrics": last_val, "checkpoint": str(ckptmod.last_checkpoint_path(out_dir)),
        "device": str(device), "amp": str(amp) if amp else "off", "world_size": dist.world_size,
        "steps_per_s": (step - start_step) / wall if wall > 0 else None,
        "peak_memory_mb": devmod.peak_memory_mb(device), "wall_s": wall,
    }
    if is_main:
        plot_curves(run_log, out_dir / "curves.png", task.curve_keys)
        write_json_atomic(out_dir / "summary.json", summary)
        logger.info("finished: %s", _fmt({k: v for k, v in summary.items() if isinstance(v, (int, float))}))
    return summary


def _own_rng_state(saved: dict, dist: devmod.DistInfo) -> dict:
    """This rank's RNG state from a checkpoint's ``rng`` (rank 0's when it holds no per-rank states)."""
    ranks = saved.get("ranks")
    return ranks[dist.rank] if ranks and len(ranks) == dist.world_size else saved


def _fmt(d: dict) -> str:
    return " ".join(f"{k}={v:.5g}" if isinstance(v, float) else f"{k}={v}" for k, v in d.items())


__all__ = ["TrainConfig", "TrainTask", "TrainContext", "run_training", "seed_everything", "epoch_indices",
           "to_device", "lr_at", "check_resume_compatible", "RESUME_MUTABLE_KEYS"]
