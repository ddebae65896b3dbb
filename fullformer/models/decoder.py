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
        self._kept = None  # (grid, its version, upsampled volume): see the module docstring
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
        """The volumes the MLP samples: [grid] or [grid, upsampled grid]."""
        if self.upsampler is None:
            return [grid]
        reuse = not self.training and not grid.requires_grad
        kept = self._kept
        if reuse and kept is not None and kept[0] is grid and kept[1] == grid._version:
            return [grid, kept[2]]
        up = self.upsampler(grid)
        self._kept = (grid, grid._version, up) if reuse else None
        return [grid, up]

    def forward(self, grid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """grid (B, C, K, K, K) any float dtype, points (B, M, 3) frame units -> (B, M) float32 UDF."""
        b, m, _ = points.shape
        volumes = self.volumes(grid)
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
            raw = self.out(self.mlp(feats)).squeeze(-1)
        udf = F.relu(raw)
        if self.relu_passthrough_grad and self.training:
            # Forward: ReLU (UDF >= 0). Backward: identity, so a unit pushed below 0 still feels the targets
            # that want it larger -- without this the output ReLU can die on small nets (all outputs 0).
            udf = raw + (udf - raw).detach()
        return udf
