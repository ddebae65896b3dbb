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

Why visibility and not the mesh definition (:mod:`fullformer.geometry.interior`, closing + flood fill):
a generated cloud has no surface, only ~2048 samples, so its splat must be dilated to be closed at all
and a closing of that splat would swallow thin cabin parts. The fraction of escaping directions stays
small for cabin parts behind window openings (they subtend a small solid angle) and is large for
outer-shell points. The two algorithms differ, so they share no code beyond the frame convention;
the mesh definition is the one that decides datasets, this one only compares clouds.

Measured on the mesh definition's variants (fullformer/synth/variants.py) and synthetic cars, 2048
area-weighted samples, defaults (48^3, dilate 1, 64 directions, interior = no ray escapes), per-point
accuracy / interior fraction vs truth (2026-12-16): closed skin with 250 thin rods 0.994 (0.430 vs 0.436),
floating parts 0.998, cabin in an arch body 0.911 (0.215 vs 0.206), thin rods in a box 0.891 (0.227 vs
0.336), holed / slit shells 0.94, bulky solids near walls 0.946, parts within 1% of the shell 0.78 (0.22
vs 0.39), double-walled shell 0.59 (the inner wall, 1.5% inside, reads as shell), hull with wheels in
deep arches 0.939 (0.061 vs 0), wheels touching 0.979 (0.021); synthetic cars: glazed cabins 0.93-0.94
(fraction within 0.05), open windows 0.86-0.87, hull-only 0.92-0.94 (0.06-0.08). So it under-counts
interiors that hug the shell and over-counts hulls by ~0.07: compare interior fractions between sets
rather than reading them as absolute.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import ndimage

from ..frame import frame_transform_for

SPLAT_RESOLUTION, SPLAT_POINTS = 48, 2048  # 48^3 voxels for 2048 points: the splat density auto_resolution keeps
DEFAULT_RESOLUTION = None  # None: auto_resolution(N), 48 at 2048 points, scaled with sqrt(N / 2048), in [16, 64]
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
    return int(np.clip(round(SPLAT_RESOLUTION * np.sqrt(n_points / SPLAT_POINTS)), 16, 64))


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


def method_description(n_directions: int = DEFAULT_DIRECTIONS,
                       escape_threshold: float = DEFAULT_ESCAPE_THRESHOLD) -> str:
    """How :func:`interior_mask` decides, in words, built from its settings (the defaults unless given)."""
    escapes = int(np.floor(escape_threshold * n_directions))  # most escaping rays an interior point may have
    rule = "no ray escapes" if escapes == 0 else f"at most {escapes} of {n_directions} rays escape"
    return (f"visibility on a splat ({SPLAT_RESOLUTION}^3 at {SPLAT_POINTS} points), {n_directions} ray "
            f"directions, interior = {rule}")
