"""VQUDF: voxels -> IF-Net features -> K^3 grid -> vector quantization -> implicit UDF decoder.

Shapes and units (frame units throughout, see :mod:`fullformer.frame`)::

    voxels   (B, R, R, R) float {0, 1}  input occupancy, indexed [ix, iy, iz]
    z_e      (B, C, K, K, K)            encoder output: the kept IF-Net volumes, each trilinearly resampled
                                        to the K^3 node grid (align_corners=True), concatenated, then a
                                        1x1x1 conv to the code dim C
    indices  (B, K, K, K) long          code per grid node; row-major flattening gives the token sequence
    z_q      (B, C, K, K, K)            quantized grid (codebook vectors)
    points   (B, M, 3)                  query points; udf (B, M) >= 0

Grid node (i, j, k) sits at ``fullformer.frame.grid_node_coords(K)[[i, j, k]]``.

Loss (:func:`udf_loss`): the paper's squared UDF error, with predictions and targets clamped at 0.1 as NDF
(configurable: l2 | l1, clamp, mean | sum over points), plus ``vq_weight * vq_loss``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..train.loop import TrainConfig
from .decoder import NDF_OFFSET_GRID_UNITS, ImplicitUDFDecoder
from .ifnet import ALL_SCALES, NDF_CHANNELS, IFNetEncoder
from .quantizer import VectorQuantizer

RESAMPLE_MODES = ("trilinear", "area")


@dataclass
class EncoderConfig:
    channels: list[int] = field(default_factory=lambda: list(NDF_CHANNELS))  # conv_in + 5 stages
    scales: list[int] = field(default_factory=lambda: list(ALL_SCALES))      # 0 = input ... 6 = last stage
    resample: str = "trilinear"  # trilinear (paper) | area (average-pool when shrinking: less aliasing)


@dataclass
class QuantizerConfig:
    codebook_size: int = 8192
    code_dim: int = 512
    beta: float = 0.25            # commitment weight, on the encoder term
    init: str = "kmeans"          # kmeans | data | random (random = taming's uniform init)
    kmeans_iters: int = 10
    ema: bool = False             # EMA codebook updates instead of the codebook loss
    ema_decay: float = 0.99
    restart_dead: bool = True     # restart codes unused for restart_every steps from recent encoder outputs
    restart_every: int = 20
    dead_threshold: float = 1.0
    buffer_size: int = 16384      # recent encoder outputs kept as restart candidates
    l2_normalize: bool = False


@dataclass
class DecoderConfig:
    hidden: list[int] = field(default_factory=lambda: [512, 256, 256])
    offset_grid_units: float = NDF_OFFSET_GRID_UNITS
    use_point_coords: bool = True
    relu_passthrough_grad: bool = True  # train-time straight-through gradient of the output ReLU


@dataclass
class ModelConfig:
    input_resolution: int = 256   # R
    grid_size: int = 16           # K
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    quantizer: QuantizerConfig = field(default_factory=QuantizerConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)


@dataclass
class LossConfig:
    kind: str = "l2"              # l2 (paper) | l1 (NDF / the authors' code)
    clamp: float = 0.1            # clamp predictions and targets at this distance (frame units); 0 = off
    reduction: str = "sum"        # sum (the paper's ||.||^2, NDF) | mean over query points; then batch mean
    vq_weight: float = 1.0


@dataclass
class DataConfig:
    n_points: int = 10000         # query points per shape per step (drawn from the cached boundary samples)
    val_n_points: int = 10000


@dataclass
class VQUDFConfig:
    preset_dir: ClassVar[str] = "vqudf"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def udf_loss(pred: torch.Tensor, target: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    """pred, target (B, M) frame units -> scalar. Clamping at ``cfg.clamp`` ignores far-away errors (NDF)."""
    if cfg.clamp and cfg.clamp > 0:
        pred, target = pred.clamp(max=cfg.clamp), target.clamp(max=cfg.clamp)
    diff = pred.float() - target.float()
    if cfg.kind == "l2":
        per = diff * diff
    elif cfg.kind == "l1":
        per = diff.abs()
    else:
        raise ValueError(f"loss.kind must be l2 or l1, got {cfg.kind!r}")
    if cfg.reduction == "mean":
        return per.mean()
    if cfg.reduction == "sum":
        return per.sum(-1).mean()
    raise ValueError(f"loss.reduction must be mean or sum, got {cfg.reduction!r}")


class VQUDF(nn.Module):
    """The VQUDF autoencoder (see the module docstring for shapes)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.encoder.resample not in RESAMPLE_MODES:
            raise ValueError(f"model.encoder.resample must be one of {RESAMPLE_MODES}, got {cfg.encoder.resample!r}")
        if cfg.grid_size < 2 or cfg.input_resolution < 2:
            raise ValueError("model.grid_size and model.input_resolution must be >= 2")
        self.cfg = cfg
        q = cfg.quantizer
        self.encoder = IFNetEncoder(cfg.encoder.channels, cfg.encoder.scales)
        self.project = nn.Conv3d(self.encoder.out_channels, q.code_dim, kernel_size=1)
        self.quantizer = VectorQuantizer(
            q.codebook_size, q.code_dim, beta=q.beta, init=q.init, kmeans_iters=q.kmeans_iters, ema=q.ema,
            ema_decay=q.ema_decay, restart_dead=q.restart_dead, restart_every=q.restart_every,
            dead_threshold=q.dead_threshold, buffer_size=q.buffer_size, l2_normalize=q.l2_normalize)
        self.decoder = ImplicitUDFDecoder(q.code_dim, cfg.decoder.hidden, cfg.decoder.offset_grid_units,
                                          cfg.decoder.use_point_coords,
                                          relu_passthrough_grad=cfg.decoder.relu_passthrough_grad)

    @property
    def codebook_size(self) -> int:
        return self.cfg.quantizer.codebook_size

    @property
    def grid_size(self) -> int:
        return self.cfg.grid_size

    @property
    def input_resolution(self) -> int:
        return self.cfg.input_resolution

    @property
    def code_dim(self) -> int:
        return self.cfg.quantizer.code_dim

    def _resample(self, vol: torch.Tensor) -> torch.Tensor:
        k = self.grid_size
        if self.cfg.encoder.resample == "area" and vol.shape[-1] > k:
            return F.adaptive_avg_pool3d(vol, k)
        if vol.shape[-1] == k:
            return vol
        return F.interpolate(vol, size=(k, k, k), mode="trilinear", align_corners=True)

    def encode(self, voxels: torch.Tensor) -> torch.Tensor:
        """voxels (B, R, R, R) -> z_e (B, C, K, K, K)."""
        if voxels.dim() != 4 or tuple(voxels.shape[1:]) != (self.input_resolution,) * 3:
            raise ValueError(f"VQUDF expects voxels of shape (B, {self.input_resolution}, "
                             f"{self.input_resolution}, {self.input_resolution}), got {tuple(voxels.shape)}")
        feats = self.encoder(voxels.float())
        grid = torch.cat([self._resample(f) for f in feats], dim=1)   # (B, 497 with all NDF scales, K, K, K)
        return self.project(grid)

    def quantize(self, z_e: torch.Tensor):
        """z_e -> (z_q, indices (B, K, K, K) long, vq_loss scalar, stats dict)."""
        return self.quantizer(z_e)

    def decode_indices(self, indices: torch.Tensor) -> torch.Tensor:
        """indices (B, K, K, K) long -> z_q (B, C, K, K, K) (codebook lookup)."""
        return self.quantizer.lookup(indices)

    def udf(self, z_q: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """z_q (B, C, K, K, K), points (B, M, 3) frame units -> (B, M) unsigned distances >= 0."""
        return self.decoder(z_q, points)

    def forward(self, voxels: torch.Tensor, points: torch.Tensor) -> dict:
        """-> dict(udf (B, M), vq_loss, indices, z_q, z_e, stats)."""
        z_e = self.encode(voxels)
        z_q, indices, vq_loss, stats = self.quantize(z_e)
        return {"udf": self.udf(z_q, points), "vq_loss": vq_loss, "indices": indices, "z_q": z_q, "z_e": z_e,
                "stats": stats}


def build_vqudf(cfg: VQUDFConfig | ModelConfig) -> VQUDF:
    return VQUDF(cfg.model if isinstance(cfg, VQUDFConfig) else cfg)


def load_vqudf(run_dir_or_ckpt, device="cpu"):
    """A VQUDF run folder (its ``checkpoints/last.pt``) or a checkpoint path -> (model.eval(), cfg, sha256)."""
    from ..config import load_config
    from ..train.checkpoint import CheckpointError, checkpoint_sha256, load_checkpoint, resolve_checkpoint

    path = resolve_checkpoint(run_dir_or_ckpt)
    ckpt = load_checkpoint(path, map_location="cpu", kind="vqudf")
    cfg = load_config(VQUDFConfig, ckpt["config"])
    model = VQUDF(cfg.model)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: model weights do not match its config ({exc})") from exc
    return model.to(device).eval(), cfg, checkpoint_sha256(path)
