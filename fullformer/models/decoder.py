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


class ImplicitUDFDecoder(nn.Module):
    """(grid (B, C, K, K, K), points (B, M, 3) frame units) -> udf (B, M) >= 0, frame units."""

    def __init__(self, in_channels: int, hidden: Sequence[int] = (512, 256, 256),
                 offset_grid_units: float = NDF_OFFSET_GRID_UNITS, use_point_coords: bool = True,
                 output_bias: float = 0.05, relu_passthrough_grad: bool = True):
        super().__init__()
        self.relu_passthrough_grad = bool(relu_passthrough_grad)
        self.register_buffer("offsets", neighbour_offsets(offset_grid_units), persistent=False)
        self.use_point_coords = bool(use_point_coords)
        n_in = in_channels * self.offsets.shape[0] + (3 if self.use_point_coords else 0)
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [nn.Linear(n_in, int(h)), nn.ReLU()]
            n_in = int(h)
        self.mlp = nn.Sequential(*layers)
        self.out = nn.Linear(n_in, 1)
        # A small positive output bias keeps the final ReLU alive at the start of training.
        nn.init.constant_(self.out.bias, output_bias)

    def forward(self, grid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """grid (B, C, K, K, K) any float dtype, points (B, M, 3) frame units -> (B, M) float32 UDF."""
        b, m, _ = points.shape
        # float32 end to end, autocast or not (module docstring: bf16 coordinates blur sigma = 0.003 detail)
        with torch.autocast(device_type=points.device.type, enabled=False):
            points = points.float()
            p = points[:, :, None, :] + self.offsets.float()    # (B, M, 7, 3)
            feats = sample_grid(grid, p).reshape(b, m, -1)      # (B, M, 7 C)
            if self.use_point_coords:
                feats = torch.cat([feats, points], dim=-1)
            raw = self.out(self.mlp(feats)).squeeze(-1)
        udf = F.relu(raw)
        if self.relu_passthrough_grad and self.training:
            # Forward: ReLU (UDF >= 0). Backward: identity, so a unit pushed below 0 still feels the targets
            # that want it larger -- without this the output ReLU can die on small nets (all outputs 0).
            udf = raw + (udf - raw).detach()
        return udf
