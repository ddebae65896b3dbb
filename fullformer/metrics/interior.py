"""Split a point cloud into exterior and interior points by THE interior definition.

The rule is :func:`fullformer.geometry.interior.classify_cloud_points`: the definition that decides datasets
(outer shell by a closing of the free space and a flood fill, cavities, rooms behind windows), applied to the
cloud with each point splatted as a small disk in place of triangles, in the cloud's own bbox (so the split
does not depend on the frame the metrics use). Every cloud is judged by the same rule as every mesh.

Density. The definition needs a splat without holes wider than its closing ball, and it cannot separate a
part from the shell when they are closer than about the point spacing. Measured on the interior variants,
synthetic cars and pymeshlab's hull-only meshes (``benchmarks/interior.py --clouds``, docs/metrics.md): at
:data:`RELIABLE_POINTS` area-weighted points over a car-sized shape it is right (per-point accuracy >= 0.96
on every shape, hull-only shapes <= 0.015); at half that density the worst shape reads 0.94 (hull-only still
<= 0.016), at a quarter 0.86 (hull-only up to 0.027), and at 8192 points or fewer it is not right (worst
0.83-0.78, hull-only 0.04-0.15). So a sparse cloud should be split through a denser cloud of the surface:
``interior_mask(points, dense=...)`` classifies the dense cloud and gives each point the label of its nearest
dense point (`fullformer evaluate` does this
with the dense clouds that samples and caches hold, see :func:`.cloudsets.load_dense_cloud`).
"""
from __future__ import annotations

from dataclasses import asdict

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.interior import CloudSplat, InteriorParams, classify_cloud_points

# Points over a car-sized shape from which the split is right (measured: docs/metrics.md, median nearest-
# neighbour spacing ~0.21 % of the bbox diagonal); evaluate splits through dense clouds subsampled to this.
RELIABLE_POINTS = 65536


def interior_mask(points, dense=None, params: InteriorParams | None = None,
                  splat: CloudSplat | None = None) -> np.ndarray:
    """(N,) bool, True for the interior points of a cloud (N, 3).

    dense: optional denser cloud (M, 3) of the same surface in the same coordinates; it is classified
    instead and each of ``points`` takes the label of its nearest dense point. A cloud too small to splat
    (at most ``splat.neighbours`` distinct points) or without extent (all points in one place) encloses
    nothing: all False.
    Raises ValueError for non-finite coordinates.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    src = pts if dense is None else np.asarray(dense, dtype=np.float64).reshape(-1, 3)
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(src))):
        raise ValueError("interior split: point cloud contains NaN or infinite coordinates")
    splat = splat or CloudSplat()
    if len(pts) == 0:
        return np.zeros(0, dtype=bool)
    try:
        labels = classify_cloud_points(src, params, splat)
    except ValueError:  # coordinates are finite (checked): too few distinct points or no extent to splat
        return np.zeros(len(pts), dtype=bool)
    if dense is None:
        return labels
    _, nearest = cKDTree(src).query(pts, k=1)
    return labels[nearest]


def method_description(params: InteriorParams | None = None, splat: CloudSplat | None = None) -> str:
    """How :func:`interior_mask` decides, in words, built from its settings (the defaults unless given)."""
    params, splat = params or InteriorParams(), splat or CloudSplat()
    p = params.record()
    return (f"the interior definition (closing r = {p['closing_radius']:g} x bbox diagonal, "
            f"{p['resolution']} voxels) on a disk splat of the cloud (radius {splat.radius_scale:g} x the "
            f"distance to the {splat.neighbours}th neighbour); sparse clouds through their dense cloud, "
            f"subsampled to {RELIABLE_POINTS} points")


def method_record(params: InteriorParams | None = None, splat: CloudSplat | None = None) -> dict:
    """The settings of the split, for metrics.json: {"method", ... InteriorParams ..., "splat": {...}}."""
    params, splat = params or InteriorParams(), splat or CloudSplat()
    return {**params.record(), "splat": asdict(splat), "reliable_points": RELIABLE_POINTS}
