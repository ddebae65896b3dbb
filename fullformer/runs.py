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
from pathlib import Path
from typing import Any, ClassVar


from .checkpoint import CheckpointError, checkpoint_sha256, load_checkpoint
from .config import ConfigError, TrainConfig, load_config
from .data.cache import CacheError, entry_path, load_entry, read_splits
from .models.completion import CHECKPOINT_KIND as COMPLETION_CHECKPOINT_KIND
from .models.completion import CompletionModelConfig, CompletionTransformer
from .models.gpt import CHECKPOINT_KIND as GPT_CHECKPOINT_KIND
from .models.gpt import GPT, GPTModelConfig
from .models.vqudf import VQUDF, DataConfig, LossConfig, ModelConfig
from .weights import resolve_release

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


@dataclass
class CompletionConfig:
    """A completion run: ``model`` (decoder = GPT architecture, + ``n_encoder_layer``) and ``train``.
    Presets in ``fullformer/configs/completion/``; codebook_size / grid_size / block_size come from the token
    set as for the GPT (:func:`fill_from_tokens`)."""

    preset_dir: ClassVar[str] = "completion"
    model: CompletionModelConfig = field(default_factory=CompletionModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


#: run kind (the checkpoint's ``kind``) -> (its config class, its model class)
RUN_KINDS = {
    VQUDF_CHECKPOINT_KIND: (VQUDFConfig, VQUDF),
    GPT_CHECKPOINT_KIND: (GPTConfig, GPT),
    COMPLETION_CHECKPOINT_KIND: (CompletionConfig, CompletionTransformer),
}


@dataclass(frozen=True)
class Run:
    """A trained run, loaded: ``model`` (eval mode, on the device asked for), its ``config`` (VQUDFConfig,
    GPTConfig or CompletionConfig), the checkpoint file's ``sha256`` (the identity outputs record), the task's
    ``task_state`` (e.g. a VQUDF's ``prep_config``, a transformer's ``vqudf_sha256``) and the checkpoint
    ``path``."""

    kind: str
    model: Any
    config: Any
    sha256: str
    task_state: dict
    path: Path

    @property
    def trained_sha256(self) -> str:
        """The sha256 of the checkpoint this model came from: the file's own, or for release weights
        (:mod:`fullformer.weights`) the run checkpoint they were exported from -- what token sets and the
        transformers trained on them record."""
        return self.task_state.get("released_from_sha256") or self.sha256


def load_run(run_dir_or_ckpt, kind: str, device="cpu") -> Run:
    """A run folder (its ``checkpoints/last.pt``), a ``.pt`` file or the name of a release in ``weights/``
    (:mod:`fullformer.weights`) of ``kind`` (:data:`RUN_KINDS`) -> Run.

    Raises :class:`CheckpointError` naming the file when it is missing, of another kind, unreadable, or its
    stored config or weights do not fit the model (a ``torch.compile`` prefix ``_orig_mod.`` is stripped)."""
    if kind not in RUN_KINDS:
        raise ValueError(f"run kind must be one of {sorted(RUN_KINDS)}, got {kind!r}")
    config_cls, model_cls = RUN_KINDS[kind]
    ckpt = load_checkpoint(resolve_release(run_dir_or_ckpt, kind), map_location="cpu", kind=kind)
    path = Path(ckpt["path"])
    try:
        cfg = load_config(config_cls, ckpt["config"])
        model = model_cls(cfg.model)
    except (ConfigError, ValueError) as exc:
        raise CheckpointError(f"{path}: its config is not a valid {config_cls.__name__} ({exc})") from exc
    try:
        model.load_state_dict({k.removeprefix("_orig_mod."): v for k, v in ckpt["model"].items()})
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: model weights do not match its config ({exc})") from exc
    return Run(kind=kind, model=model.to(device).eval(), config=cfg, sha256=checkpoint_sha256(path),
               task_state=dict(ckpt.get("task_state") or {}), path=path)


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


def cache_input_resolution(cache_dir) -> int:
    """The voxel resolution R of a preprocessing cache (its first training entry; ``check_cache`` then
    verifies every entry agrees)."""
    ids = read_splits(cache_dir).get("train") or []
    if not ids:
        raise CacheError(f"{cache_dir}: no training entries (empty or missing 'train' split)")
    return int(load_entry(entry_path(cache_dir, ids[0]), keys=("voxel_resolution",))["voxel_resolution"])


def resolve_for_cache(cfg: VQUDFConfig, cache_dir) -> VQUDFConfig:
    """``cfg`` with a null ``model.input_resolution`` taken from the cache folder ``cache_dir``; a stated
    value is left for ``train.vqudf_task.check_cache`` to compare with every entry (naming the file)."""
    if cfg.model.input_resolution is not None:
        return cfg
    if not Path(cache_dir).is_dir():
        raise CacheError(f"{cache_dir}: cache folder not found")
    return resolve_input_resolution(cfg, cache_input_resolution(cache_dir), f"the cache {cache_dir}")
