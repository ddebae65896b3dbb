"""VQUDF: voxels (and/or surface points) -> IF-Net features -> K^3 grid -> quantization -> implicit UDF
decoder.

Shapes and units (frame units throughout, see :mod:`fullformer.frame`)::

    voxels   (B, R, R, R) float {0, 1}  input occupancy, indexed [ix, iy, iz]
    input_points (B, N, 3)              surface points of the input (cache ``input_points``); read only
                                        when ``encoder.input`` is points | both (:mod:`.pointnet`
                                        scatters their features into the R^3 grid): ``points`` puts them in
                                        place of the IF-Net's first conv (its scale-1 volume, channels[0];
                                        scale 0 stays the occupancy), ``both`` stacks them with the
                                        occupancy as the IF-Net's input (point_channels + 1 channels)
    z_e      (B, C, K, K, K)            encoder output: the kept IF-Net volumes, each trilinearly resampled
                                        to the K^3 node grid (align_corners=True), concatenated, then a
                                        1x1x1 conv to the code dim C
    indices  (B, K, K, K) long          code per grid node; row-major flattening gives the token sequence
                                        (all NO_CODE = -1 without a quantizer)
    z_q      (B, C, K, K, K)            quantized grid (codebook vectors; z_e itself without a quantizer)
    points   (B, M, 3)                  query points; udf (B, M) >= 0

Quantizers (``quantizer.kind``): ``vq`` (learned codebook, :class:`.quantizer.VectorQuantizer`; cosine lookup
with ``l2_normalize``), ``fsq`` (finite scalar quantization, ``levels``, prod(levels) codes) and ``none``
(the continuous line: same encoder and decoder, no quantization, no tokens).

Grid node (i, j, k) sits at ``fullformer.frame.grid_node_coords(K)[[i, j, k]]``.

Loss (:func:`udf_loss`): the paper's squared UDF error, with predictions and targets clamped at 0.1 as NDF
(configurable: l2 | l1, clamp, mean | sum over points), plus ``vq_weight * vq_loss``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from .decoder import NDF_OFFSET_GRID_UNITS, ImplicitUDFDecoder
from .ifnet import ALL_SCALES, NDF_CHANNELS, IFNetEncoder
from .pointnet import LocalPoolPointNet
from .quantizer import INIT_MODES, QUANTIZER_KINDS, FiniteScalarQuantizer, NoQuantizer, VectorQuantizer
from .ranges import RangeError, check, check_each

RESAMPLE_MODES = ("trilinear", "area")
ENCODER_INPUTS = ("voxels", "points", "both")  # occupancy grid | point-encoder features | both, stacked


@dataclass
class EncoderConfig:
    channels: list[int] = field(default_factory=lambda: list(NDF_CHANNELS))  # conv_in + 5 stages
    scales: list[int] = field(default_factory=lambda: list(ALL_SCALES))      # 0 = input ... 6 = last stage
    resample: str = "trilinear"  # trilinear (paper) | area (average-pool when shrinking: less aliasing)
    input: str = "voxels"        # voxels (paper) | points | both: what the IF-Net reads (see the docstring)
    point_channels: int = 32     # point encoder channels with input both (points: channels[0], declared there)
    point_blocks: int = 3        # point encoder: residual blocks (local max-pooling between them)

    def __post_init__(self):
        if len(self.channels) != len(NDF_CHANNELS):
            raise RangeError("channels", self.channels, f"{len(NDF_CHANNELS)} integers >= 1 (conv_in + 5 stages)")
        check_each("channels", self.channels, ge=1)
        if not self.scales or len(set(self.scales)) != len(self.scales):
            raise RangeError("scales", self.scales, f"distinct indices in {ALL_SCALES}")
        check_each("scales", self.scales, choices=ALL_SCALES)
        check("resample", self.resample, choices=RESAMPLE_MODES)
        check("input", self.input, choices=ENCODER_INPUTS)
        check("point_channels", self.point_channels, ge=1, allowed="an integer >= 1")
        check("point_blocks", self.point_blocks, ge=1, allowed="an integer >= 1")

    @property
    def uses_points(self) -> bool:
        return self.input in ("points", "both")


@dataclass
class QuantizerConfig:
    kind: str = "vq"              # vq (learned codebook) | fsq (finite scalar) | none (continuous line)
    codebook_size: int = 8192     # vq: codes; fsq: must equal prod(levels); none: unused
    code_dim: int = 512           # channels of z_e / z_q (fsq projects them to len(levels) values and back)
    levels: list[int] = field(default_factory=lambda: [8, 5, 5, 5])  # fsq only: steps per dimension
    beta: float = 0.25            # commitment weight, on the encoder term
    init: str = "kmeans"          # kmeans | data | random (random = taming's uniform init)
    kmeans_iters: int = 10
    # k-means / data init waits until this many encoder outputs are gathered (over several batches;
    # 0: 2 x codebook_size) ...
    init_vectors: int = 0
    # ... for at most this many training calls; then it runs on what it has (>= codebook_size vectors)
    # or keeps the random init, with a logged warning either way
    init_max_batches: int = 64
    ema: bool = False             # EMA codebook updates instead of the codebook loss
    ema_decay: float = 0.99
    restart_dead: bool = True     # restart codes unused for restart_every steps from recent encoder outputs
    restart_every: int = 20
    dead_threshold: float = 1.0
    buffer_size: int = 16384      # recent encoder outputs kept (restart candidates, the init's sample)
    l2_normalize: bool = False

    def __post_init__(self):
        check("kind", self.kind, choices=QUANTIZER_KINDS)
        check_each("levels", self.levels, ge=2)
        if not self.levels:
            raise RangeError("levels", self.levels, "a non-empty list of integers >= 2")
        if self.kind == "fsq" and self.codebook_size != self.fsq_codes:
            raise RangeError("codebook_size", self.codebook_size,
                             f"{self.fsq_codes} = the product of levels {self.levels} (kind fsq)")
        check("codebook_size", self.codebook_size, ge=1, allowed="an integer >= 1")
        check("code_dim", self.code_dim, ge=1, allowed="an integer >= 1")
        check("beta", self.beta, ge=0.0)
        check("init", self.init, choices=INIT_MODES)
        check("kmeans_iters", self.kmeans_iters, ge=0, allowed="an integer >= 0")
        check("init_vectors", self.init_vectors, ge=0, allowed="an integer >= 0 (0: 2 x codebook_size)")
        check("init_max_batches", self.init_max_batches, ge=1, allowed="an integer >= 1")
        check("ema_decay", self.ema_decay, gt=0.0, lt=1.0)
        check("restart_every", self.restart_every, ge=0, allowed="an integer >= 0")
        check("dead_threshold", self.dead_threshold, ge=0.0)
        check("buffer_size", self.buffer_size, ge=1, allowed="an integer >= 1")
        if self.kind == "vq" and self.init != "random" and self.buffer_size < self.min_init_vectors:
            raise RangeError("buffer_size", self.buffer_size,
                             f">= the {self.min_init_vectors} vectors the {self.init} init gathers "
                             "(quantizer.init_vectors, default 2 x codebook_size)")

    @property
    def min_init_vectors(self) -> int:
        return self.init_vectors or 2 * self.codebook_size

    @property
    def fsq_codes(self) -> int:
        n = 1
        for v in self.levels:
            n *= int(v)
        return n


@dataclass
class DecoderConfig:
    hidden: list[int] = field(default_factory=lambda: [512, 256, 256])
    offset_grid_units: float = NDF_OFFSET_GRID_UNITS
    use_point_coords: bool = True
    relu_passthrough_grad: bool = True  # train-time straight-through gradient of the output ReLU
    # conv upsampler before the MLP: one 2x stage (K -> 2K - 1) per entry, that many channels; [] = none (NDF)
    upsample_channels: list[int] = field(default_factory=list)

    def __post_init__(self):
        check_each("hidden", self.hidden, ge=1)
        check_each("upsample_channels", self.upsample_channels, ge=1)
        check("offset_grid_units", self.offset_grid_units, ge=0.0, le=1.0)


@dataclass
class ModelConfig:
    # R: None = the cache's voxel resolution (declared once, by the preprocessing preset); a number must
    # match the cache (checked before training)
    input_resolution: Optional[int] = None
    grid_size: int = 16           # K
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    quantizer: QuantizerConfig = field(default_factory=QuantizerConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)

    def __post_init__(self):
        check("input_resolution", self.input_resolution, ge=2, allowed="an integer >= 2, or null (from the cache)")
        check("grid_size", self.grid_size, ge=2, allowed="an integer >= 2")


@dataclass
class LossConfig:
    kind: str = "l2"              # l2 (paper) | l1 (NDF / the authors' code)
    clamp: float = 0.1            # clamp predictions and targets at this distance (frame units); 0 = off
    reduction: str = "sum"        # sum (the paper's ||.||^2, NDF) | mean over query points; then batch mean
    vq_weight: float = 1.0

    def __post_init__(self):
        check("kind", self.kind, choices=("l2", "l1"))
        check("clamp", self.clamp, ge=0.0, allowed=">= 0 (0: off)")
        check("reduction", self.reduction, choices=("sum", "mean"))
        check("vq_weight", self.vq_weight, ge=0.0)


@dataclass
class DataConfig:
    n_points: int = 10000         # query points per shape per step (drawn from the cached boundary samples)
    val_n_points: int = 10000
    # share of each cached sigma (0.08, 0.02, 0.003) among the near-surface queries: NDF's 1% / 49% / 50%
    sigma_fractions: list[float] = field(default_factory=lambda: [0.01, 0.49, 0.5])
    uniform_fraction: float = 0.0  # share of the queries drawn uniform in the box (cache uniform_*); NDF: 0
    val_far_points: int = 10000   # uniform queries per val shape for the far-field check (0: off)

    def __post_init__(self):
        check("n_points", self.n_points, ge=1, allowed="an integer >= 1")
        check("val_n_points", self.val_n_points, ge=1, allowed="an integer >= 1")
        check_each("sigma_fractions", self.sigma_fractions, ge=0.0, le=1.0)
        check("uniform_fraction", self.uniform_fraction, ge=0.0, le=1.0)
        check("val_far_points", self.val_far_points, ge=0, allowed="an integer >= 0 (0: off)")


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
        if cfg.input_resolution is None:
            raise ValueError("model.input_resolution is not set: take it from the cache "
                             "(fullformer.runs.resolve_input_resolution) before building the model")
        self.cfg = cfg
        q, enc = cfg.quantizer, cfg.encoder
        point_channels = enc.channels[0] if enc.input == "points" else enc.point_channels
        self.point_encoder = (LocalPoolPointNet(cfg.input_resolution, point_channels, enc.point_blocks)
                              if enc.uses_points else None)
        in_channels = enc.point_channels + 1 if enc.input == "both" else 1
        self.encoder = IFNetEncoder(enc.channels, enc.scales, in_channels=in_channels, stem=enc.input != "points")
        self.project = nn.Conv3d(self.encoder.out_channels, q.code_dim, kernel_size=1)
        if q.kind == "fsq":
            self.quantizer = FiniteScalarQuantizer(q.levels, q.code_dim)
        elif q.kind == "none":
            self.quantizer = NoQuantizer(q.code_dim)
        else:
            self.quantizer = VectorQuantizer(
                q.codebook_size, q.code_dim, beta=q.beta, init=q.init, kmeans_iters=q.kmeans_iters, ema=q.ema,
                ema_decay=q.ema_decay, restart_dead=q.restart_dead, restart_every=q.restart_every,
                dead_threshold=q.dead_threshold, buffer_size=q.buffer_size, l2_normalize=q.l2_normalize,
                init_vectors=q.init_vectors, init_max_batches=q.init_max_batches)
        self.decoder = ImplicitUDFDecoder(q.code_dim, cfg.decoder.hidden, cfg.decoder.offset_grid_units,
                                          cfg.decoder.use_point_coords,
                                          relu_passthrough_grad=cfg.decoder.relu_passthrough_grad,
                                          upsample_channels=cfg.decoder.upsample_channels)

    @property
    def codebook_size(self) -> int:
        """Codes a token can take (0 without a quantizer: such a model makes no tokens)."""
        return self.quantizer.codebook_size

    @property
    def is_quantized(self) -> bool:
        """False for the continuous line (``quantizer.kind: none``): no codebook, no token sequences."""
        return self.cfg.quantizer.kind != "none"

    @property
    def uses_input_points(self) -> bool:
        """True when :meth:`encode` needs the input's surface points (``encoder.input`` points | both)."""
        return self.point_encoder is not None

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

    def encode(self, voxels: torch.Tensor, input_points: Optional[torch.Tensor] = None) -> torch.Tensor:
        """voxels (B, R, R, R) [+ input_points (B, N, 3), frame units, when :attr:`uses_input_points`]
        -> z_e (B, C, K, K, K)."""
        if voxels.dim() != 4 or tuple(voxels.shape[1:]) != (self.input_resolution,) * 3:
            raise ValueError(f"VQUDF expects voxels of shape (B, {self.input_resolution}, "
                             f"{self.input_resolution}, {self.input_resolution}), got {tuple(voxels.shape)}")
        x = voxels.float()[:, None]                                    # (B, 1, R, R, R)
        if self.point_encoder is not None:
            if input_points is None:
                raise ValueError(f"this VQUDF reads the input's surface points (model.encoder.input: "
                                 f"{self.cfg.encoder.input}); pass input_points (B, N, 3), e.g. a cache "
                                 "entry's input_points")
            if input_points.dim() != 3 or input_points.shape[0] != voxels.shape[0] or input_points.shape[-1] != 3:
                raise ValueError(f"input_points must have shape ({voxels.shape[0]}, N, 3), "
                                 f"got {tuple(input_points.shape)}")
            point_feats = self.point_encoder(input_points)              # (B, Cp, R, R, R)
            if self.cfg.encoder.input == "points":   # the point features stand in for the IF-Net's first conv
                return self._to_grid(self.encoder(x, first=point_feats))
            x = torch.cat([x, point_feats], dim=1)
        return self._to_grid(self.encoder(x))

    def _to_grid(self, feats: list[torch.Tensor]) -> torch.Tensor:
        grid = torch.cat([self._resample(f) for f in feats], dim=1)   # (B, 497 with all NDF scales, K, K, K)
        return self.project(grid)

    def quantize(self, z_e: torch.Tensor):
        """z_e -> (z_q, indices (B, K, K, K) long, vq_loss scalar, stats dict)."""
        return self.quantizer(z_e)

    def decode_indices(self, indices: torch.Tensor) -> torch.Tensor:
        """indices (B, K, K, K) long -> z_q (B, C, K, K, K) (codebook lookup; ValueError without a
        quantizer)."""
        return self.quantizer.lookup(indices)

    def udf(self, z_q: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """z_q (B, C, K, K, K), points (B, M, 3) frame units -> (B, M) unsigned distances >= 0."""
        return self.decoder(z_q, points)

    def forward(self, voxels: torch.Tensor, points: torch.Tensor,
                input_points: Optional[torch.Tensor] = None) -> dict:
        """-> dict(udf (B, M), vq_loss, indices, z_q, z_e, stats)."""
        z_e = self.encode(voxels, input_points)
        z_q, indices, vq_loss, stats = self.quantize(z_e)
        return {"udf": self.udf(z_q, points), "vq_loss": vq_loss, "indices": indices, "z_q": z_q, "z_e": z_e,
                "stats": stats}
