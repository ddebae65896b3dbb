"""Point encoder at the points' own precision: a local-pool PointNet whose per-point features are scattered
into the voxel grid (Convolutional Occupancy Networks' "local pool PointNet" encoder), so the 3D CNN after it
sees where inside a voxel each surface point lies instead of one occupancy bit per voxel.

Shapes and units (frame units, see :mod:`fullformer.frame`)::

    points  (B, N, 3)        surface points of the input (a cache entry's ``input_points``)
    out     (B, C, R, R, R)  per-node mean of the features of the points whose nearest grid node it is
                             (0 at nodes without points); the voxel grid's own node layout, [ix, iy, iz]

Per point the network sees its position (x2, so [-1, 1]) and its offset from its nearest node in node
spacings ([-0.5, 0.5]): the sub-voxel detail a 32^3 occupancy grid rounds away. ``blocks`` residual MLP
blocks of width ``channels``; after each block but the last, every point also gets the max over the points
of its node (local pooling), so points of one voxel share context before the final scatter.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .. import frame


class ResnetBlockFC(nn.Module):
    """x (..., n_in) -> (..., n_out): two ReLU-linear layers with a (projected) skip connection."""

    def __init__(self, n_in: int, n_out: int):
        super().__init__()
        self.fc_0 = nn.Linear(n_in, n_out)
        self.fc_1 = nn.Linear(n_out, n_out)
        self.skip = nn.Linear(n_in, n_out, bias=False) if n_in != n_out else None
        nn.init.zeros_(self.fc_1.weight)  # each block starts as its skip path (ConvONet's init)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.fc_1(F.relu(self.fc_0(F.relu(x))))
        return (x if self.skip is None else self.skip(x)) + h


def node_index(points: torch.Tensor, resolution: int) -> torch.Tensor:
    """(B, N, 3) frame points -> (B, N, 3) long index of the nearest grid node (clipped into the grid), as
    :func:`fullformer.frame.nearest_node_index` (the voxelisation's rule)."""
    idx = torch.round((points + frame.FRAME_HALF_EXTENT) * (resolution - 1))
    return idx.clamp(0, resolution - 1).long()


class LocalPoolPointNet(nn.Module):
    """points (B, N, 3) -> feature volume (B, channels, R, R, R) (see the module docstring)."""

    def __init__(self, resolution: int, channels: int = 32, blocks: int = 3):
        super().__init__()
        if resolution < 2 or channels < 1 or blocks < 1:
            raise ValueError(f"point encoder needs resolution >= 2, channels >= 1, blocks >= 1; "
                             f"got {resolution}, {channels}, {blocks}")
        self.resolution, self.channels = int(resolution), int(channels)
        self.fc_in = nn.Linear(6, 2 * channels)
        self.blocks = nn.ModuleList([ResnetBlockFC(2 * channels, channels) for _ in range(blocks)])
        self.fc_out = nn.Linear(channels, channels)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"point encoder expects points of shape (B, N, 3), got {tuple(points.shape)}")
        b, n, _ = points.shape
        r = self.resolution
        points = points.float()
        ijk = node_index(points, r)                                        # (B, N, 3)
        node = ijk.float() / (r - 1) - frame.FRAME_HALF_EXTENT
        offset = (points - node) * (r - 1)                                 # node spacings, [-0.5, 0.5] inside
        flat = (ijk[..., 0] * r + ijk[..., 1]) * r + ijk[..., 2]           # (B, N) row-major node index
        flat = flat + torch.arange(b, device=flat.device)[:, None] * r ** 3  # one index space per batch item
        # pool over the occupied nodes only (a few thousand), not over all B R^3 of them
        occupied, group = torch.unique(flat.reshape(-1), return_inverse=True)
        net = self.fc_in(torch.cat([points * frame.GRID_UNITS_PER_FRAME_UNIT, offset], dim=-1).reshape(b * n, 6))
        for i, block in enumerate(self.blocks):
            if i:
                net = torch.cat([net, _group_reduce(net, group, len(occupied), "amax")[group]], dim=-1)
            net = block(net)
        feats = _group_reduce(self.fc_out(net), group, len(occupied), "mean")  # (n_occupied, C)
        out = feats.new_zeros(b * r ** 3, self.channels).index_copy(0, occupied, feats)
        return out.reshape(b, r, r, r, self.channels).permute(0, 4, 1, 2, 3)


def _group_reduce(feats: torch.Tensor, group: torch.Tensor, n_groups: int, reduce: str) -> torch.Tensor:
    """(P, C) features, (P,) group of each -> (n_groups, C) max or mean per group."""
    index = group[:, None].expand_as(feats)
    return feats.new_zeros(n_groups, feats.shape[1]).scatter_reduce(0, index, feats, reduce=reduce,
                                                                  include_self=False)
