"""Normalisation frames for evaluation, applied identically to the generated and the reference set.

Published numbers differ by large factors depending on this choice (docs/reference.md, "Generation metrics"), so every
result records the frame it used.

==========  ===================================================================================================
frame       what happens to each cloud (N, 3)
==========  ===================================================================================================
none        nothing: clouds are taken as they are, i.e. in the toolkit frame (:mod:`fullformer.frame`; a shape's
            *mesh* bbox is centred with longest side 1, so clouds lie in [-0.5, 0.5]^3). This is FullFormer's
            setting.
bbox_unit   each cloud's *own* bbox is centred at the origin and scaled uniformly so its longest side is 1
            (cloud in [-0.5, 0.5]^3) -- :func:`fullformer.frame.frame_transform_for` applied per cloud.
bbox_pm1    as ``bbox_unit`` but the longest side is 2: centre the cloud's bbox, divide by *half* its longest
            side, so the cloud spans [-1, 1] along its longest axis (the Diffusion baseline's ``shape_bbox``
            normalisation, Luo & Hu 2021). CD/MMD values are 4x those of ``bbox_unit`` for the same shapes.
==========  ===================================================================================================
"""
from __future__ import annotations

import numpy as np

from ..frame import frame_transform_for

FRAMES = ("none", "bbox_unit", "bbox_pm1")

FRAME_DESCRIPTIONS = {
    "none": "as given (toolkit frame: mesh bbox centred, longest side 1, clouds in [-0.5, 0.5]^3)",
    "bbox_unit": "per cloud: own bbox centred, scaled so its longest side is 1 ([-0.5, 0.5])",
    "bbox_pm1": "per cloud: own bbox centred, divided by half its longest side ([-1, 1], Diffusion/DPM style)",
}


def normalize_cloud(points: np.ndarray, frame: str) -> np.ndarray:
    """(N, 3) -> (N, 3) float32 cloud in ``frame`` (see the module table)."""
    if frame not in FRAMES:
        raise ValueError(f"unknown frame {frame!r}; choose one of {FRAMES}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if frame == "none":
        return pts.astype(np.float32)
    unit = frame_transform_for(pts).to_frame(pts)  # longest side 1
    if frame == "bbox_pm1":
        unit = unit * 2.0  # longest side 2: divide by half the longest side
    return unit.astype(np.float32)


def apply_frame(clouds: np.ndarray, frame: str) -> np.ndarray:
    """(B, N, 3) -> (B, N, 3) float32, each cloud normalised by :func:`normalize_cloud`."""
    clouds = np.asarray(clouds)
    if frame == "none":
        return clouds.astype(np.float32)
    return np.stack([normalize_cloud(c, frame) for c in clouds]) if len(clouds) else clouds.astype(np.float32)
