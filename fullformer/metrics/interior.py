"""Split a point cloud into exterior and interior points ("interior" = not visible from outside).

Method (visibility on a splat of the cloud; no mesh needed):

1. The cloud is put into its own bbox frame (longest side 1, :func:`fullformer.frame.frame_transform_for`)
   and splatted into a ``resolution``^3 occupancy grid (default 48^3 for 2048 points, scaled with the
   square root of the point count); the grid is dilated by ``dilate`` voxels so the gaps
   between sparse samples do not let rays through.
2. From the centre of every occupied voxel that holds a point, rays are marched (1-voxel steps) along
   ``n_directions`` directions spread evenly over the sphere (Fibonacci lattice), starting ``dilate + 1.5``
   voxels away so a point's own (dilated) surface does not block it. A ray *escapes* when it leaves the grid
   without meeting an occupied voxel.
3. A point is **interior** when the fraction of escaping rays from its voxel is at most ``escape_threshold``.

Why visibility and not a flood fill or a 6-axis ray test: ShapeNet-style cars often have open windows. A
flood fill leaks through them and a test that needs all 6 axis rays to hit fails for seats seen through a side
window, while the *fraction* of directions that escape stays small for cabin parts (the window openings
subtend a small solid angle) and is large (about half the sphere) for outer-shell points. Validated on the
synthetic cars of :mod:`fullformer.synth` (glazed and open windows) in tests/test_metrics.py; measured on
8 cars x 2048 area-weighted samples (4 glazed, 4 open) with the defaults (48^3, dilate 1, 64 directions,
interior = no ray escapes): per-point accuracy 0.89-0.94 (glazed) / 0.83-0.90 (open); recall of interior
points 0.81-0.95 (glazed) / 0.61-0.81 (open: seats seen through a window opening count as exterior); per-cloud
interior fraction within 0.06 of the generator's interior_area_fraction. Hull-only cars get 0.05-0.07
(wheels inside deep wheel arches count as interior) -- so compare interior fractions between sets rather
than reading them as absolute.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import ndimage

from ..frame import frame_transform_for

DEFAULT_RESOLUTION = None  # None: 48 at 2048 points, scaled with sqrt(N / 2048) (splat density), in [16, 64]
DEFAULT_DIRECTIONS = 64
DEFAULT_ESCAPE_THRESHOLD = 0.01  # with 64 directions: no ray escapes


@lru_cache(maxsize=8)
def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def auto_resolution(n_points: int) -> int:
    """Grid resolution that keeps the splat about as dense as 2048 points at 48^3 (surface ~ res^2)."""
    return int(np.clip(round(48 * np.sqrt(n_points / 2048)), 16, 64))


def escape_fractions(points: np.ndarray, resolution: int = DEFAULT_RESOLUTION,
                     n_directions: int = DEFAULT_DIRECTIONS, dilate: int = 1,
                     stop_after: int | None = None) -> np.ndarray:
    """(N,) fraction in [0, 1] of ray directions that escape the splat of the cloud from each point.

    stop_after: stop tracing a voxel once more than this many of its rays escaped (its fraction is then only
    a lower bound, which is enough to decide a threshold); None traces every ray."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros(0)
    try:
        unit = frame_transform_for(pts).to_frame(pts)
    except ValueError:  # a single point or a degenerate cloud: nothing encloses anything
        return np.ones(len(pts))
    res = int(resolution) if resolution else auto_resolution(len(pts))
    vox = np.clip(np.floor((unit + 0.5) * res).astype(np.int64), 0, res - 1)  # (N, 3)
    occ = np.zeros((res, res, res), dtype=bool)
    occ[vox[:, 0], vox[:, 1], vox[:, 2]] = True
    if dilate > 0:
        occ = ndimage.binary_dilation(occ, structure=ndimage.generate_binary_structure(3, 3), iterations=dilate)
    uniq, inverse = np.unique(vox, axis=0, return_inverse=True)  # rays once per occupied voxel
    dirs = fibonacci_directions(int(n_directions))  # (D, 3)
    t = np.arange(dilate + 1.5, res * np.sqrt(3.0) + 1.0, 1.0, dtype=np.float32)  # (S,) voxel units
    centres = (uniq + 0.5).astype(np.float32)  # (U, 3) voxel-unit coordinates of voxel centres
    n_escaped = np.zeros(len(uniq), dtype=np.int64)
    active = np.arange(len(uniq))
    # Directions in a scrambled order so early ones cover the sphere; voxels that already escaped more often
    # than ``stop_after`` are settled and dropped (only their count's side of the threshold matters then).
    order = np.random.default_rng(0).permutation(len(dirs))
    for k in order:  # D iterations, vectorised over the still-active voxels and the steps
        if len(active) == 0:
            break
        p = np.floor(centres[active, None, :] + t[None, :, None] * dirs[k].astype(np.float32)).astype(np.int32)
        inside = np.all((p >= 0) & (p < res), axis=-1)  # (A, S)
        np.clip(p, 0, res - 1, out=p)
        hit = occ[p[..., 0], p[..., 1], p[..., 2]] & inside
        n_escaped[active] += ~hit.any(axis=1)
        if stop_after is not None:
            active = active[n_escaped[active] <= stop_after]
    return (n_escaped / len(dirs))[inverse.reshape(-1)]


def interior_mask(points: np.ndarray, resolution: int = DEFAULT_RESOLUTION, n_directions: int = DEFAULT_DIRECTIONS,
                  escape_threshold: float = DEFAULT_ESCAPE_THRESHOLD, dilate: int = 1) -> np.ndarray:
    """(N,) bool: True for interior points (escape fraction <= ``escape_threshold``)."""
    stop = int(np.floor(escape_threshold * n_directions))
    return escape_fractions(points, resolution, n_directions, dilate, stop_after=stop) <= escape_threshold


def split_interior(points: np.ndarray, **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) -> (exterior points (Ne, 3), interior points (Ni, 3)); kwargs go to :func:`interior_mask`."""
    pts = np.asarray(points)
    mask = interior_mask(pts, **kwargs)
    return pts[~mask], pts[mask]
