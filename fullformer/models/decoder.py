"""NDF-style implicit decoder: UDF at query points from a feature grid (in VQUDF: the quantized K^3 grid).

For every query point p (frame units) the grid is sampled trilinearly (``grid_sample``, align_corners=True,
border padding, coordinates from :func:`fullformer.frame.to_grid_coords`) at p and at the 6 points
p +- d along each axis, d = 0.0722 grid_sample units (NDF's number; = 0.0361 frame units, converted with
:func:`fullformer.frame.grid_to_frame_units`). The 7 feature vectors (plus p itself, optionally) go through
an MLP (NDF: 512-256-256-1, ReLU); a ReLU on the output keeps the UDF >= 0 (frame units). In training the
output ReLU passes gradients straight through (``relu_passthrough_grad``) so it cannot die.

Precision: the decoder always runs in float32, also under autocast (bf16/fp16 are for the encoder's
convolutions). bf16 rounds a frame coordinate by up to ~1e-3 -- a third of the finest noise level
sigma = 0.003 -- so casting query points, grid_sample or the MLP to the grid's dtype would blur the learned
near-surface field; the MLP on M points is cheap next to the encoder.

The K^3 grid's node (i, j, k) sits at frame position ``grid_node_coords(K)[[i, j, k]]`` (nodes span
[-0.5, 0.5] including both ends), which is what align_corners=True sampling assumes.

Optional convolutional upsampler (``upsample_channels``, one entry per stage): before the point queries,
the grid goes through a 3^3 conv, then per stage a trilinear 2x upsampling that keeps the nodes (K -> 2K - 1,
align_corners=True) and two 3^3 convs (ReLU), like the decoder of an image VQ-VAE. The MLP then reads the
7 samples of both the grid and the last upsampled volume: each code can unfold into detail finer than its
cell, while the token grid (K^3) stays what it is. In eval mode the upsampled volume of the last grid is
kept and reused while the same (unchanged, gradient-free) grid tensor is queried again, so extraction's
many calls on one shape run the convolutions once.

Speed on CPU, in eval mode (extraction, validation): both volumes are sampled in one pass (the grid is
upsampled trilinearly to the upsampler's nodes and stacked with its output: the same trilinear values,
:meth:`ImplicitUDFDecoder.sampled_volume`), the MLP runs on transposed (features x points) activations so
grid_sample's channels-first output is never transposed, and one shape's many queries are split into one
batch item per thread (CPU grid_sample parallelises over the batch only). Training keeps the points-first
layout, bit for bit. Extraction queries one fixed shape many times: :meth:`ImplicitUDFDecoder.field` hands
it the shape's UDF as a callable, on CPU a :class:`FoldedField` (the first layer folded into per-node
tables, no grid_sample; ~3x faster, the same UDF to float32 rounding). Measured on `cpu-fsq-up` VQUDFs,
2 cores: docs/performance.md.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from .. import frame

NDF_OFFSET_GRID_UNITS = 0.0722


def neighbour_offsets(offset_grid_units: float = NDF_OFFSET_GRID_UNITS) -> torch.Tensor:
    """(7, 3) offsets in frame units: the point itself, then -x, +x, -y, +y, -z, +z."""
    d = frame.grid_to_frame_units(offset_grid_units)
    offs = [[0.0, 0.0, 0.0]]
    for axis in range(3):
        for sign in (-1.0, 1.0):
            o = [0.0, 0.0, 0.0]
            o[axis] = sign * d
            offs.append(o)
    return torch.tensor(offs, dtype=torch.float32)


def sample_grid(grid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """grid (B, C, X, Y, Z), points (B, M, P, 3) frame units -> (B, M, P, C) float32 trilinear features.

    Coordinates and sampling are float32 whatever the grid's dtype or an active autocast (see the module
    docstring)."""
    b, m, p, _ = points.shape
    with torch.autocast(device_type=points.device.type, enabled=False):
        g = frame.to_grid_coords(points.float()).reshape(b, m, p, 1, 3)
        out = F.grid_sample(grid.float(), g, mode="bilinear", padding_mode="border",
                            align_corners=True)  # (B, C, M, P, 1)
    return out[..., 0].permute(0, 2, 3, 1)


def cpu_parts(points: torch.Tensor, min_queries_per_thread: int = 4096) -> int:
    """How many batch items one shape's (1, M, 3) CPU queries are split into: the torch thread count when each
    thread gets at least ``min_queries_per_thread`` queries, else 1 (GPU, a batch of shapes, few queries)."""
    if points.device.type != "cpu" or points.shape[0] != 1:
        return 1
    threads = torch.get_num_threads()
    return threads if threads > 1 and points.shape[1] >= threads * min_queries_per_thread else 1


class ConvUpsampler(nn.Module):
    """grid (B, C, K, K, K) -> (B, channels[-1], K', K', K'), K' = 2K - 1 per stage (nodes kept)."""

    def __init__(self, in_channels: int, channels: Sequence[int]):
        super().__init__()
        channels = [int(c) for c in channels]
        self.conv_in = nn.Conv3d(in_channels, channels[0], 3, padding=1)
        self.stages = nn.ModuleList()
        c_prev = channels[0]
        for c in channels:
            self.stages.append(nn.ModuleList([nn.Conv3d(c_prev, c, 3, padding=1), nn.Conv3d(c, c, 3, padding=1)]))
            c_prev = c
        self.out_channels = c_prev

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        net = F.relu(self.conv_in(grid))
        for conv_a, conv_b in self.stages:
            k = net.shape[-1]
            net = F.interpolate(net, size=(2 * k - 1,) * 3, mode="trilinear", align_corners=True)
            net = F.relu(conv_b(F.relu(conv_a(net))))
        return net


class ImplicitUDFDecoder(nn.Module):
    """(grid (B, C, K, K, K), points (B, M, 3) frame units) -> udf (B, M) >= 0, frame units."""

    def __init__(self, in_channels: int, hidden: Sequence[int] = (512, 256, 256),
                 offset_grid_units: float = NDF_OFFSET_GRID_UNITS, use_point_coords: bool = True,
                 output_bias: float = 0.05, relu_passthrough_grad: bool = True,
                 upsample_channels: Sequence[int] = ()):
        super().__init__()
        self.relu_passthrough_grad = bool(relu_passthrough_grad)
        self.register_buffer("offsets", neighbour_offsets(offset_grid_units), persistent=False)
        self.use_point_coords = bool(use_point_coords)
        self.upsampler = ConvUpsampler(in_channels, upsample_channels) if len(upsample_channels) else None
        self._kept = None  # (grid, its version, upsampled volume, merged volume or None): module docstring
        sampled = in_channels + (self.upsampler.out_channels if self.upsampler is not None else 0)
        n_in = sampled * self.offsets.shape[0] + (3 if self.use_point_coords else 0)
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [nn.Linear(n_in, int(h)), nn.ReLU()]
            n_in = int(h)
        self.mlp = nn.Sequential(*layers)
        self.out = nn.Linear(n_in, 1)
        # A small positive output bias keeps the final ReLU alive at the start of training.
        nn.init.constant_(self.out.bias, output_bias)

    def volumes(self, grid: torch.Tensor) -> list[torch.Tensor]:
        """The volumes the MLP reads: [grid] or [grid, upsampled grid]."""
        if self.upsampler is None:
            return [grid]
        reuse = not self.training and not grid.requires_grad
        kept = self._kept
        if reuse and kept is not None and kept[0] is grid and kept[1] == grid._version:
            return [grid, kept[2]]
        up = self.upsampler(grid)
        self._kept = (grid, grid._version, up, None) if reuse else None
        return [grid, up]

    def sampled_volume(self, grid: torch.Tensor) -> torch.Tensor:
        """The one volume the eval layout samples -> (B, C [+ C'], K', K', K') float32: the grid, or the grid
        trilinearly upsampled to the upsampler's nodes stacked with the upsampler's output. Sampling the
        upsampled grid gives the grid's own trilinear values (its nodes keep the grid's nodes and each fine cell
        lies in one coarse cell, where the coarse interpolant is trilinear), so one sampling pass reads both.
        Kept with the upsampled volume while the same grid is queried again."""
        volumes = self.volumes(grid)
        if len(volumes) == 1:
            return grid.float()
        kept = self._kept
        if kept is not None and kept[0] is grid and kept[3] is not None:
            return kept[3]
        with torch.autocast(device_type=grid.device.type, enabled=False):
            coarse = F.interpolate(grid.float(), size=volumes[1].shape[-3:], mode="trilinear", align_corners=True)
            merged = torch.cat([coarse, volumes[1].float()], dim=1)
        if kept is not None and kept[0] is grid:
            self._kept = (*kept[:3], merged)
        return merged

    def forward(self, grid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """grid (B, C, K, K, K) any float dtype, points (B, M, 3) frame units -> (B, M) float32 UDF.

        Training runs the points-first layout its checkpoints were trained with, bit for bit (a short CPU
        training run is chaotic: rounding in another order sends it elsewhere); eval mode (extraction,
        validation) runs the faster layout of :meth:`_raw`, equal to rounding (a test checks both)."""
        if self.training:
            raw = self._raw_points_first(self.volumes(grid), points)
            udf = F.relu(raw)
            if self.relu_passthrough_grad:
                # Forward: ReLU (UDF >= 0). Backward: identity, so a unit pushed below 0 still feels the targets
                # that want it larger -- without this the output ReLU can die on small nets (all outputs 0).
                udf = raw + (udf - raw).detach()
            return udf
        b, m, _ = points.shape
        volume = self.sampled_volume(grid)
        parts = cpu_parts(points)
        if parts > 1:
            # CPU grid_sample runs one thread per batch item: one shape's M queries become `parts` items of one
            # expanded volume (every query is computed as before: the same UDF bit for bit)
            size = -(-m // parts)
            points = F.pad(points, (0, 0, 0, size * parts - m)).reshape(parts, size, 3)
            raw = self._raw(volume.expand(parts, -1, -1, -1, -1), points).reshape(1, -1)[:, :m]
        else:
            raw = self._raw(volume, points)
        return F.relu(raw)

    def _raw_points_first(self, volumes: list[torch.Tensor], points: torch.Tensor) -> torch.Tensor:
        """The MLP's output before the final ReLU, (B, M), in the training layout: per point the 7 samples of
        every volume, then the coordinates, through the MLP as nn.Linear layers."""
        b, m, _ = points.shape
        # float32 end to end, autocast or not (module docstring: bf16 coordinates blur sigma = 0.003 detail)
        with torch.autocast(device_type=points.device.type, enabled=False):
            points = points.float()
            p = points[:, :, None, :] + self.offsets.float()    # (B, M, 7, 3)
            # the MLP input (B, M, 7 C [+ 7 C'] [+ 3]) written in place: one copy of the sampled features
            # instead of three (permute, cat of the volumes, cat of the coordinates; 20% of a forward pass)
            sampled = [sample_grid(v, p) for v in volumes]          # (B, M, 7, C) each
            n_off, width = p.shape[2], sum(s.shape[3] for s in sampled)  # per offset: every volume's channels
            feats = points.new_empty(b, m, n_off * width + (3 if self.use_point_coords else 0))
            per_offset = feats[:, :, :n_off * width].view(b, m, n_off, width)
            start = 0
            for s in sampled:
                per_offset[..., start:start + s.shape[3]].copy_(s)
                start += s.shape[3]
            if self.use_point_coords:
                feats[:, :, n_off * width:] = points
            return self.out(self.mlp(feats)).squeeze(-1)

    def _raw(self, volume: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """The MLP's output before the final ReLU, (B, M), in the eval layout, from the sampled volume
        (B, C_s, ...) at points (B, M, 3). The MLP runs on transposed activations (features x points):
        grid_sample returns channels-first features, and transposing them to points-first (and back in the
        backward pass) was a fifth of an extraction on CPU. The first layer's weight columns are ordered per
        offset, every channel (the checkpoint's layout), so they are permuted to the sampled rows' (channel,
        offset) order."""
        b, m, _ = points.shape
        with torch.autocast(device_type=points.device.type, enabled=False):
            points = points.float()
            p = points[:, None, :, :] + self.offsets.float()[None, :, None, :]    # (B, 7, M, 3), offset-major
            g = frame.to_grid_coords(p).reshape(b, p.shape[1], m, 1, 3)
            sampled = F.grid_sample(volume, g, mode="bilinear", padding_mode="border",
                                    align_corners=True)                          # (B, C_s, 7, M, 1)
            h = sampled.reshape(b, -1, m)                                        # rows (channel, offset)
            if self.use_point_coords:
                h = torch.cat([h, points.transpose(1, 2)], dim=1)                # (B, 7 C_s + 3, M)
            first = True
            for layer in [*self.mlp, self.out]:
                if isinstance(layer, nn.Linear):
                    weight = layer.weight[:, self._column_order(volume.shape[1])] if first else layer.weight
                    first = False
                    h = (torch.addmm(layer.bias[:, None], weight, h[0])[None] if b == 1 else
                         torch.baddbmm(layer.bias[None, :, None], weight.expand(b, -1, -1), h))
                else:
                    h = layer(h)
        return h[:, 0]

    def field(self, grid: torch.Tensor, folded: bool | None = None):
        """One shape's UDF as a callable for extraction: points (M, 3) frame units -> (M,) float32 >= 0, the
        eval-mode forward's values, differentiable w.r.t. the points only (the grid and the weights are the
        field's constants; train the decoder through :meth:`forward`).

        grid: (1, C, K, K, K). folded: query through :class:`FoldedField` (the first layer folded into
        per-node tables); None: on CPU, where 3-D grid_sample is most of a query's cost."""
        if grid.shape[0] != 1:
            raise ValueError(f"field needs one shape's grid, got batch {grid.shape[0]}")
        grid = grid.detach()
        if folded is None:
            folded = grid.device.type == "cpu" and len(self.mlp) > 0
        if folded:
            return FoldedField(self, grid)
        return lambda points: self(grid, points[None])[0]

    def _column_order(self, channels: int) -> torch.Tensor:
        """Indices of the first layer's columns in the sampled rows' order: row c * 7 + k holds channel c at
        offset k, which the checkpoint's layout puts in column k * C_s + c; the coordinates stay last."""
        n_off = self.offsets.shape[0]
        per_offset = torch.arange(n_off * channels, device=self.offsets.device).reshape(n_off, channels)
        coords = torch.arange(n_off * channels, n_off * channels + (3 if self.use_point_coords else 0),
                              device=self.offsets.device)
        return torch.cat([per_offset.t().reshape(-1), coords])


class FoldedField:
    """A decoder's UDF of one fixed grid with the first layer folded into the sampled volume: the CPU query
    path of extraction, equal to the eval-mode forward to float32 rounding (a test checks value and gradient).

    Why it is the same function: the first layer is linear and trilinear sampling is linear, so
    ``W1 [f_1(p) .. f_7(p), p] = sum_k sum_corners w_corner(p + d_k) (V W1_k^T)[corner] + W1_p p``, with
    ``W1_k`` (H x C) the first layer's block of offset k and V the (N nodes, C) sampled volume. Each block is
    applied once per node (``table``: (7 N, H)), and a query gathers 7 x 8 weighted rows of H values (one
    ``embedding_bag``) instead of sampling 7 x 8 x C channels and multiplying a (7 C + 3)-wide row by W1.
    Why it is faster on CPU: torch has no vectorised CPU kernel for 3-D grid_sample (about 2/3 of a query),
    and the first layer was most of the MLP's arithmetic. Measured: docs/performance.md."""

    def __init__(self, decoder: ImplicitUDFDecoder, grid: torch.Tensor):
        with torch.no_grad(), torch.autocast(device_type=grid.device.type, enabled=False):
            volume = decoder.sampled_volume(grid.detach())[0].float()          # (C, R, R, R)
            channels, r = volume.shape[0], volume.shape[-1]
            if volume.shape[1:] != (r, r, r) or r < 2:
                raise ValueError(f"FoldedField needs a cubic volume of >= 2 nodes per axis, got {tuple(volume.shape)}")
            if not len(decoder.mlp) or not all(isinstance(m, (nn.Linear, nn.ReLU)) for m in decoder.mlp):
                raise ValueError("FoldedField needs a hidden MLP of Linear and ReLU layers")
            offsets = decoder.offsets.float()                                   # (7, 3) frame units
            n_off = offsets.shape[0]
            first = decoder.mlp[0]
            blocks = first.weight.detach().float()[:, :n_off * channels].reshape(-1, n_off, channels)  # (H, 7, C)
            nodes = volume.reshape(channels, -1).t()                            # (N, C), node (i R + j) R + k
            self.table = torch.einsum("nc,hkc->knh", nodes, blocks).reshape(n_off * r ** 3, -1).contiguous()
            self.bias = first.bias.detach().float()
            self.coord_weight = (first.weight.detach().float()[:, n_off * channels:].t().contiguous()
                                 if decoder.use_point_coords else None)       # (3, H)
            self.layers = [(m.weight.detach().float(), m.bias.detach().float())
                           for m in [*decoder.mlp, decoder.out] if isinstance(m, nn.Linear)][1:]
        self.offsets, self.resolution = offsets, r
        corner = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], device=grid.device)
        self._corner_rows = (corner[:, 0] * r + corner[:, 1]) * r + corner[:, 2]          # (8,)
        self._offset_rows = torch.arange(n_off, device=grid.device) * r ** 3            # (7,)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """points (M, 3) frame units -> (M,) float32 UDF >= 0 (frame units)."""
        m, r = points.shape[0], self.resolution
        if m == 0:
            return points.new_zeros(0, dtype=torch.float32)
        with torch.autocast(device_type=points.device.type, enabled=False):
            x = points.float()
            # border padding as grid_sample's: coordinates clipped into the grid, zero gradient outside and on
            # the box's faces (torch.clamp would pass it there)
            q = frame.to_node_coords(x[:, None, :] + self.offsets, r)                   # (M, 7, 3)
            q = torch.where((q > 0) & (q < r - 1), q, q.detach().clamp(0, r - 1))
            lower = q.detach().floor().clamp(max=r - 2)
            t = q - lower                                                        # (M, 7, 3) in [0, 1]
            lower = lower.long()
            rows = (lower[..., 0] * r + lower[..., 1]) * r + lower[..., 2] + self._offset_rows      # (M, 7)
            rows = (rows[..., None] + self._corner_rows).reshape(m, -1)                        # (M, 56)
            wx, wy, wz = (torch.stack([1 - t[..., a], t[..., a]], dim=-1) for a in range(3))   # (M, 7, 2)
            w = (wx[..., :, None, None] * wy[..., None, :, None] * wz[..., None, None, :]).reshape(m, -1)
            h = F.embedding_bag(rows, self.table, per_sample_weights=w, mode="sum") + self.bias
            if self.coord_weight is not None:
                h = torch.addmm(h, x, self.coord_weight)
            for weight, bias in self.layers:
                h = torch.addmm(bias, F.relu(h), weight.t())
        return F.relu(h[:, 0])
