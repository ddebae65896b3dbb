"""Training VQUDF with the shared loop: the task (datasets, loss, codebook-usage hooks) and `train_vqudf`.

Data: ``fullformer.data.udf_dataset.UDFDataset`` over a preprocessing cache (``CACHE/<id>.npz`` +
``splits.json``); every step draws ``data.n_points`` query points per shape from the cached boundary samples
(``data.sigma_fractions``) and uniform queries in the box (``data.uniform_fraction``). The cache is checked
before training starts (readable entries, voxel resolution == model input resolution).

Validation also runs the far-field check (:mod:`fullformer.farfield`) on ``data.val_far_points`` cached
uniform queries per val shape: ``far_false_rate`` and ``far_false_share`` in the run log and the curves.
"""
from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import torch

from ..config import ConfigError, check_run_budget, config_to_dict, load_config
from ..data.cache import CacheError, entry_path, load_entry, packed_length, read_splits
from ..data.udf_dataset import UDFDataset
from ..farfield import FAR_KEYS, far_field_counts, rates_from_counts
from ..models.vqudf import VQUDF, udf_loss
from ..runs import VQUDFConfig, resolve_for_cache
from .loop import TrainTask, run_training, seed_everything

logger = logging.getLogger(__name__)


def check_cache(cache_dir, input_resolution: int, splits=("train", "val")) -> dict:
    """Validate the entries of ``splits`` before training; returns {split: [ids]} and raises CacheError
    naming the file for a missing/unreadable entry, a wrong voxel resolution or an empty train split."""
    cache_dir = Path(cache_dir)
    if not cache_dir.is_dir():
        raise CacheError(f"{cache_dir}: cache folder not found")
    ids = read_splits(cache_dir)
    if not ids.get("train"):
        raise CacheError(f"{cache_dir}: no training entries (empty or missing 'train' split)")
    for split in splits:
        for model_id in ids.get(split, []):
            path = entry_path(cache_dir, model_id)
            head = load_entry(path, keys=("voxel_resolution", "voxels_packed", "boundary_udf", "preset"))
            r = int(head["voxel_resolution"])
            if r != input_resolution:
                raise CacheError(f"{path}: voxel resolution {r}, but the model expects {input_resolution} "
                                 "(preprocess with a matching preset or set model.input_resolution)")
            if head["voxels_packed"].shape[0] != packed_length(r):
                raise CacheError(f"{path}: voxels_packed has {head['voxels_packed'].shape[0]} bytes for R={r}")
    return ids


class VQUDFTask(TrainTask):
    """VQUDF on a UDF cache. Logged metrics: udf_loss, vq_loss, perplexity, batch_usage, restarted; in
    validation also far_false_rate, far_false_share (per-batch rates, averaged over the val batches); per epoch:
    codebook_usage (fraction of codes used over the epoch), codes_used, perplexity."""

    kind = "vqudf"
    curve_keys = ("udf_loss", "vq_loss", "perplexity", "codebook_usage") + FAR_KEYS

    def __init__(self, cfg: VQUDFConfig, cache_dir):
        cfg = resolve_for_cache(cfg, cache_dir)  # model.input_resolution: null -> the cache's (declared once)
        self.cfg, self.cache_dir = cfg, Path(cache_dir)
        self.split_ids = check_cache(self.cache_dir, cfg.model.input_resolution)
        first = load_entry(entry_path(self.cache_dir, self.split_ids["train"][0]), keys=("preset", "meta_json"))
        self.prep_preset = str(first["preset"])
        # the preprocessing parameters, so `reconstruct` can treat a raw mesh like the training data
        self.prep_config = json.loads(str(first["meta_json"])).get("preset")
        seed_everything(cfg.train.seed)  # same initial weights on every run with this seed
        self.model = VQUDF(cfg.model)

    def _dataset(self, split: str, n_points: int, seed: int, n_far_points: int = 0):
        d = self.cfg.data
        return UDFDataset(self.cache_dir, split=split, n_points=n_points, seed=seed,
                          sigma_fractions=d.sigma_fractions, uniform_fraction=d.uniform_fraction,
                          n_far_points=n_far_points, input_points=self.model.uses_input_points)

    def train_dataset(self):
        return self._dataset("train", self.cfg.data.n_points, self.cfg.train.seed)

    def val_dataset(self):
        if not self.split_ids.get("val"):
            return None
        return self._dataset("val", self.cfg.data.val_n_points, self.cfg.train.seed + 1,
                             n_far_points=self.cfg.data.val_far_points)

    def loss(self, model, batch):
        out = model(batch["voxels"], batch["points"], batch.get("input_points"))
        rec = udf_loss(out["udf"], batch["udf"], self.cfg.loss)
        loss = rec + self.cfg.loss.vq_weight * out["vq_loss"]
        s = out["stats"]
        # tensors: the loop converts them when it writes a log row (no host sync per step)
        metrics = {"udf_loss": rec.detach(), "vq_loss": out["vq_loss"].detach(),
                   "perplexity": s["perplexity"], "batch_usage": s["batch_usage"], "restarted": s["restarted"]}
        if "far_points" in batch:  # validation batches only (val_dataset adds them)
            with torch.no_grad():
                far_pred = getattr(model, "module", model).udf(out["z_q"], batch["far_points"])
            metrics.update(rates_from_counts(far_field_counts(far_pred, batch["far_udf"])))
        return loss, metrics

    def on_epoch_end(self, epoch, ctx):
        q = getattr(ctx.model, "module", ctx.model).quantizer
        usage = q.usage()
        q.reset_usage()
        return usage

    def config_dict(self) -> dict:
        return config_to_dict(self.cfg)

    def state_dict(self) -> dict:
        # what reconstruct needs to preprocess a raw mesh the way the training data was preprocessed
        return {"prep_preset": self.prep_preset, "prep_config": self.prep_config, "cache_dir": str(self.cache_dir)}


def resolve_config(config, overrides=None, run_dir=None) -> VQUDFConfig:
    """A VQUDFConfig, preset name, YAML path or dict (+ dotted overrides) -> VQUDFConfig. ``config=None``
    with a ``run_dir`` reuses ``RUN/config.yaml`` (resuming)."""
    if isinstance(config, VQUDFConfig):
        config = config_to_dict(config)
    if config is None:
        if run_dir is None or not (Path(run_dir) / "config.yaml").exists():
            raise ConfigError("no config given (and no RUN/config.yaml to resume from)")
        config = Path(run_dir) / "config.yaml"
    return load_config(VQUDFConfig, config, overrides)


def train_vqudf(config, cache_dir, out_dir, max_steps=None, resume=False, max_minutes=None,
                overrides=None) -> dict:
    """Train VQUDF on ``cache_dir`` into the run folder ``out_dir`` (layout: fullformer.checkpoint).

    config: preset name ('cpu-small', 'paper'), YAML path, dict or VQUDFConfig; overrides: ["a.b=v", ...].
    The config and the cache are validated before anything is written. Returns the loop's summary dict
    plus ``codebook_usage`` (of the last finished epoch, when any).
    """
    cfg = resolve_config(config, overrides, run_dir=out_dir if resume else None)
    cfg.train.check_device()
    check_run_budget(max_steps, max_minutes)
    task = VQUDFTask(cfg, cache_dir)
    summary = run_training(task, cfg.train, out_dir, max_steps=max_steps, resume=resume, max_minutes=max_minutes)
    summary["config"] = dataclasses.asdict(task.cfg)
    return summary
