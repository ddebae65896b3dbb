"""Voxelized input grids: each input point switches on its nearest grid node (NDF / IF-Net input).

The grid convention (R nodes per axis spanning [-0.5, 0.5] including both ends, indexed ``[ix, iy, iz]``) is
:mod:`fullformer.frame`'s; bit packing for storage is :func:`fullformer.data.cache.pack_voxels`.
"""
from __future__ import annotations

import numpy as np

from ..frame import nearest_node_index


def voxelize_points(points_frame: np.ndarray, resolution: int) -> np.ndarray:
    """(N, 3) frame points -> (R, R, R) bool occupancy, True at the nearest node of every point.

    Points outside the frame box set the nearest node on the grid's border (``nearest_node_index`` clips).
    """
    if resolution < 2:
        raise ValueError(f"voxel resolution must be >= 2 (nodes on both ends), got {resolution}")
    idx = nearest_node_index(np.asarray(points_frame).reshape(-1, 3), resolution)
    grid = np.zeros((resolution,) * 3, dtype=bool)
    grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return grid


def occupied_node_indices(occupancy: np.ndarray) -> np.ndarray:
    """(R, R, R) bool -> (K, 3) int64 indices of the occupied nodes, sorted row-major (ix, iy, iz)."""
    return np.argwhere(np.asarray(occupancy, dtype=bool)).astype(np.int64)
