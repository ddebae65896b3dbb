"""Jensen-Shannon divergence between the point distributions of two sets of clouds (PointFlow semantics).

Grid: the 28^3 points ``i / 27 - 0.5`` (i = 0..27 per axis), of which only those with norm <= 0.5 are kept
(the grid inside the radius-0.5 sphere). Every point of every cloud is assigned to its nearest kept grid
point; counts are pooled over all clouds of a set and normalised into a distribution; the result is the
JSD with base-2 logarithms, so 0 <= JSD <= 1. Clouds are used in whatever frame they are given (points
outside the sphere still go to their nearest kept grid point, as in PointFlow). The value depends on the
reference set (and its size) -- compare only numbers computed against the same reference set.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from ..frame import FRAME_HALF_EXTENT, grid_node_coords

JSD_RESOLUTION = 28


@lru_cache(maxsize=4)
def sphere_grid(resolution: int = JSD_RESOLUTION) -> np.ndarray:
    """(K, 3) grid points ``i / (resolution - 1) - 0.5`` (the frame's grid nodes) with norm <= 0.5."""
    c = grid_node_coords(resolution)
    g = np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1).reshape(-1, 3)
    return g[np.linalg.norm(g, axis=1) <= FRAME_HALF_EXTENT]


@lru_cache(maxsize=4)
def _grid_tree(resolution: int) -> cKDTree:
    return cKDTree(sphere_grid(resolution))


def occupancy_counts(clouds, resolution: int = JSD_RESOLUTION) -> np.ndarray:
    """(K,) int64 number of points (pooled over all clouds) whose nearest kept grid point is each cell.

    clouds: (B, N, 3) array, or a list of (N_i, 3) arrays."""
    pts = np.concatenate([np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in clouds])
    _, idx = _grid_tree(resolution).query(pts, workers=-1)
    return np.bincount(idx, minlength=len(sphere_grid(resolution))).astype(np.int64)


def _entropy2(p: np.ndarray) -> float:
    p = p[p > 0]
    return float(-(p * np.log2(p)).sum())


def jsd_from_counts(counts_a: np.ndarray, counts_b: np.ndarray) -> float:
    """Base-2 JSD between two count vectors (each normalised to a distribution)."""
    p = np.asarray(counts_a, dtype=np.float64)
    q = np.asarray(counts_b, dtype=np.float64)
    if p.sum() <= 0 or q.sum() <= 0:
        raise ValueError("JSD needs two non-empty point sets")
    p, q = p / p.sum(), q / q.sum()
    m = 0.5 * (p + q)
    value = _entropy2(m) - 0.5 * (_entropy2(p) + _entropy2(q))
    return float(min(max(value, 0.0), 1.0))  # clip rounding noise only


def jsd_between_sets(gen, ref, resolution: int = JSD_RESOLUTION) -> float:
    """JSD (base 2, in [0, 1]) between the pooled occupancy of ``gen`` and ``ref`` (each (B, N, 3))."""
    return jsd_from_counts(occupancy_counts(gen, resolution), occupancy_counts(ref, resolution))
