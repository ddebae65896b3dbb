"""NDF's IF-Net encoder: a 3D CNN over the voxelised input that keeps every intermediate feature volume.

Stages (NDF's encoder): the input itself (1 channel, R^3), then ``conv_in`` 1->16 at R^3, then five
stages of two 3^3 convs each (16->32,32 / 32->64,64 / 64->128,128 / 128->128,128 / 128->128,128), each at
half the previous resolution (max-pool 2 before it). Every conv is followed by ReLU; each stage ends with a
BatchNorm (ReLU then BatchNorm, as NDF). With all 7 volumes kept: 1+16+32+64+128+128+128 = 497 channels.

Volumes are laid out ``(B, C, X, Y, Z)`` (the frame's ``[ix, iy, iz]`` order, see :mod:`fullformer.frame`).
The input may carry more than one channel (``in_channels``: e.g. the point encoder's feature volume beside
the occupancy); scale 0 then has that many channels. Without the stem (``stem=False``) the caller hands in
the scale-1 volume itself (``first``: the point encoder's features, ``channels[0]`` of them at R^3) in place
of ``conv_in``'s output, which saves the costliest convolution (the one at full resolution).
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

NDF_CHANNELS = (16, 32, 64, 128, 128, 128)  # conv_in, then the five double-conv stages
ALL_SCALES = (0, 1, 2, 3, 4, 5, 6)          # 0 = the input voxels, 1 = conv_in, 2..6 = the stages


class IFNetEncoder(nn.Module):
    """voxels (B, R, R, R) or (B, in_channels, R, R, R) float -> list of feature volumes
    [(B, C_s, R_s, R_s, R_s)] for the kept scales.

    channels: output channels of conv_in and of the five stages (NDF: 16, 32, 64, 128, 128, 128; scale it
    down for CPU). scales: which of the 7 volumes to return (0 = input, 1 = conv_in, 2..6 = stages).
    Resolutions: scale 0 and 1 at R, scale s >= 2 at R / 2^(s-1) (floor; at least 1).
    """

    def __init__(self, channels: Sequence[int] = NDF_CHANNELS, scales: Sequence[int] = ALL_SCALES,
                 in_channels: int = 1, stem: bool = True):
        super().__init__()
        channels = tuple(int(c) for c in channels)
        if len(channels) != 6:
            raise ValueError(f"IF-Net needs 6 channel counts (conv_in + 5 stages), got {channels}")
        scales = tuple(sorted(set(int(s) for s in scales)))
        if not scales or scales[0] < 0 or scales[-1] > 6:
            raise ValueError(f"IF-Net scales must be a non-empty subset of 0..6, got {scales}")
        self.channels, self.scales, self.in_channels = channels, scales, int(in_channels)
        self.n_stages = max(scales) - 1  # stages actually needed (no compute past the last kept scale)
        self.stem = bool(stem)
        if self.stem:
            self.conv_in = nn.Conv3d(self.in_channels, channels[0], 3, padding=1)
            self.bn_in = nn.BatchNorm3d(channels[0])
        self.stages = nn.ModuleList()
        c_prev = channels[0]
        for c in channels[1:1 + max(self.n_stages, 0)]:
            self.stages.append(nn.ModuleDict({
                "conv_a": nn.Conv3d(c_prev, c, 3, padding=1),
                "conv_b": nn.Conv3d(c, c, 3, padding=1),
                "bn": nn.BatchNorm3d(c),
            }))
            c_prev = c

    @property
    def feature_channels(self) -> list[int]:
        """Channels of each returned volume, in order."""
        all_c = (self.in_channels,) + self.channels
        return [all_c[s] for s in self.scales]

    @property
    def out_channels(self) -> int:
        return sum(self.feature_channels)

    def forward(self, voxels: torch.Tensor, first: torch.Tensor | None = None) -> list[torch.Tensor]:
        """first: (B, channels[0], R, R, R), the scale-1 volume, required without the stem (else unused)."""
        x = voxels.unsqueeze(1) if voxels.dim() == 4 else voxels  # (B, 1, R, R, R)
        feats = {0: x}
        if max(self.scales) >= 1:
            if self.stem:
                net = _batch_norm(self.bn_in, F.relu(self.conv_in(x)))
            elif first is None or first.shape[1] != self.channels[0] or first.shape[2:] != x.shape[2:]:
                raise ValueError(f"an IF-Net without its stem needs the scale-1 volume (B, {self.channels[0]}, "
                                 f"{', '.join(map(str, x.shape[2:]))}), got "
                                 f"{None if first is None else tuple(first.shape)}")
            else:
                net = first
            feats[1] = net
            for i, stage in enumerate(self.stages):
                if min(net.shape[-3:]) >= 2:
                    net = F.max_pool3d(net, 2)
                net = F.relu(stage["conv_a"](net))
                net = F.relu(stage["conv_b"](net))
                net = _batch_norm(stage["bn"], net)
                feats[i + 2] = net
        return [feats[s] for s in self.scales]


def _batch_norm(bn: nn.BatchNorm3d, x: torch.Tensor) -> torch.Tensor:
    """BatchNorm, except that a volume with one value per channel (batch 1 at 1^3, e.g. the last stage of a
    32^3 input) is normalised with the running statistics: batch statistics of one value are undefined."""
    if bn.training and x.shape[0] * x.shape[2] * x.shape[3] * x.shape[4] == 1:
        return F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, training=False, eps=bn.eps)
    return bn(x)
