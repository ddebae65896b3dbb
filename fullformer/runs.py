"""Runs: the full config of a training run (model + loss + data + train sections) and loading a run folder.

This module sits above ``models/`` (which imports only torch, :mod:`fullformer.frame` and itself) and beside
``train/``: it joins a model's architecture config with the shared :class:`fullformer.config.TrainConfig`
and turns a run folder (``RUN/checkpoints/last.pt``, layout in :mod:`fullformer.checkpoint`) back into
a model.

Values declared once: a VQUDF's ``model.input_resolution`` may be null (then it comes from the cache's voxel
resolution, :func:`resolve_input_resolution`); a GPT's ``codebook_size``, ``grid_size`` and ``block_size``
come from the token set (:func:`fill_from_tokens`), so from the VQUDF checkpoint that made it. The filled-in
values are what the run's ``config.yaml`` and checkpoint record.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

from .config import ConfigError, TrainConfig, load_config
from .models.gpt import CHECKPOINT_KIND as GPT_CHECKPOINT_KIND
from .models.gpt import GPT, GPTModelConfig
from .models.vqudf import VQUDF, DataConfig, LossConfig, ModelConfig

VQUDF_CHECKPOINT_KIND = "vqudf"


@dataclass
class VQUDFConfig:
    """A VQUDF run. Presets in ``fullformer/configs/vqudf/`` (see docs/presets.md)."""

    preset_dir: ClassVar[str] = "vqudf"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass
class GPTConfig:
    """A transformer run: ``model`` (architecture) and ``train`` (optimisation). Presets in configs/gpt/."""

    preset_dir: ClassVar[str] = "gpt"
    model: GPTModelConfig = field(default_factory=GPTModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def resolve_input_resolution(cfg: VQUDFConfig, cache_resolution: int, source: str = "the cache") -> VQUDFConfig:
    """``cfg`` with ``model.input_resolution`` taken from the cache when null; a stated value that differs
    from the cache's is a :class:`ConfigError` (the preset was written for other data)."""
    r = cfg.model.input_resolution
    if r is None:
        return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, input_resolution=int(cache_resolution)))
    if int(r) != int(cache_resolution):
        raise ConfigError(f"model.input_resolution={r}, but {source} holds {cache_resolution}^3 voxel grids "
                          "(set it to null to take the cache's, or preprocess with a matching preset)")
    return cfg


def fill_from_tokens(cfg: GPTConfig, codebook_size: int, grid_size: int, source: str = "the token set") -> GPTConfig:
    """``cfg`` with the GPT's codebook size, grid size and context length taken from the token set.

    A value the config states anyway must agree (else :class:`ConfigError` naming the key); a null
    ``block_size`` becomes K^3 + 2 ([START] + K^3 codes + room for [END])."""
    m = cfg.model
    for key, have in (("codebook_size", codebook_size), ("grid_size", grid_size)):
        stated = getattr(m, key)
        if stated is not None and int(stated) != int(have):
            raise ConfigError(f"model.{key}={stated}, but {source} has {key} {have}: the token set declares it; "
                              f"remove model.{key} from the config (or set it to {have})")
    block = m.block_size if m.block_size is not None else int(grid_size) ** 3 + 2
    try:
        model = dataclasses.replace(m, codebook_size=int(codebook_size), grid_size=int(grid_size), block_size=block)
    except ValueError as exc:
        raise ConfigError(f"model: {exc} (K={grid_size} from {source})") from None
    return dataclasses.replace(cfg, model=model)


def _model_of(ckpt: dict, config_cls, model_cls, path):
    """(untrained model, config) from a checkpoint's stored config; a config that no longer validates
    (edited file, older version) is a CheckpointError naming the file."""
    from .checkpoint import CheckpointError

    try:
        cfg = load_config(config_cls, ckpt["config"])
        return model_cls(cfg.model), cfg
    except (ConfigError, ValueError) as exc:
        raise CheckpointError(f"{path}: its config is not a valid {config_cls.__name__} ({exc})") from exc


def load_vqudf(run_dir_or_ckpt, device="cpu"):
    """A VQUDF run folder (its ``checkpoints/last.pt``) or a checkpoint path -> (model.eval(), cfg, sha256)."""
    from .checkpoint import CheckpointError, checkpoint_sha256, load_checkpoint, resolve_checkpoint

    path = resolve_checkpoint(run_dir_or_ckpt)
    ckpt = load_checkpoint(path, map_location="cpu", kind=VQUDF_CHECKPOINT_KIND)
    model, cfg = _model_of(ckpt, VQUDFConfig, VQUDF, path)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: model weights do not match its config ({exc})") from exc
    return model.to(device).eval(), cfg, checkpoint_sha256(path)


def load_gpt(run_dir, device="cpu"):
    """Load a trained transformer: ``(model.eval(), GPTConfig, checkpoint_sha256)``.

    ``run_dir``: a run folder written by ``train_transformer`` (its ``checkpoints/last.pt``) or a ``.pt`` file.
    """
    from .checkpoint import checkpoint_sha256, load_checkpoint

    ckpt = load_checkpoint(run_dir, map_location="cpu", kind=GPT_CHECKPOINT_KIND)
    model, cfg = _model_of(ckpt, GPTConfig, GPT, ckpt["path"])
    model.load_state_dict({k.removeprefix("_orig_mod."): v for k, v in ckpt["model"].items()})
    return model.to(device).eval(), cfg, checkpoint_sha256(ckpt["path"])


def cache_input_resolution(cache_dir) -> int:
    """The voxel resolution R of a preprocessing cache (its first training entry; ``check_cache`` then
    verifies every entry agrees)."""
    from .data.cache import CacheError, entry_path, load_entry, read_splits

    ids = read_splits(cache_dir).get("train") or []
    if not ids:
        raise CacheError(f"{cache_dir}: no training entries (empty or missing 'train' split)")
    return int(load_entry(entry_path(cache_dir, ids[0]), keys=("voxel_resolution",))["voxel_resolution"])


def resolve_for_cache(cfg: VQUDFConfig, cache_dir) -> VQUDFConfig:
    """``cfg`` with a null ``model.input_resolution`` taken from the cache folder ``cache_dir``; a stated
    value is left for ``train.vqudf_task.check_cache`` to compare with every entry (naming the file)."""
    from pathlib import Path

    if cfg.model.input_resolution is not None:
        return cfg
    if not Path(cache_dir).is_dir():
        from .data.cache import CacheError

        raise CacheError(f"{cache_dir}: cache folder not found")
    return resolve_input_resolution(cfg, cache_input_resolution(cache_dir), f"the cache {cache_dir}")
