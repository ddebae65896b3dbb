"""Point sampling on meshes and point clouds.

- :func:`sample_surface`: area-weighted uniform samples on a triangle mesh (vectorised, seeded), the way NDF
  samples its boundary and evaluation points.
- :func:`farthest_point_sample`: exact greedy farthest-point subset (the 2048-point clouds the metrics use),
  accelerated with spatial blocks.

All coordinates keep the units of the input (the toolkit frame when called from preprocessing).
"""
from __future__ import annotations

import numpy as np


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 areas of the triangles ``vertices[faces]``."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


class SurfaceSampler:
    """Area-weighted sampler for one mesh; precomputes the area CDF once for repeated draws.

    vertices: (V, 3) float, faces: (F, 3) int. Raises ValueError when the mesh has zero total area.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.cumulative_area = np.cumsum(triangle_areas(self.vertices, self.faces))
        self.total_area = float(self.cumulative_area[-1]) if len(self.cumulative_area) else 0.0
        if not np.isfinite(self.total_area) or self.total_area <= 0:
            raise ValueError(f"cannot sample a surface of total area {self.total_area}")

    def sample(self, n: int, rng: np.random.Generator, return_faces: bool = False):
        """(n, 3) float64 points uniform by area (and with ``return_faces`` their (n,) int64 triangles)."""
        # Pick triangles with probability proportional to area (inverse CDF), then a uniform point inside
        # each: the square-root trick maps two uniforms to uniform barycentric coordinates.
        face_index = np.searchsorted(self.cumulative_area, rng.random(n) * self.total_area, side="right")
        face_index = np.minimum(face_index, len(self.faces) - 1)  # guards the u -> 1.0 rounding edge
        r1 = np.sqrt(rng.random(n))
        r2 = rng.random(n)
        tri = self.vertices[self.faces[face_index]]  # (n, 3, 3)
        points = ((1.0 - r1)[:, None] * tri[:, 0] + (r1 * (1.0 - r2))[:, None] * tri[:, 1]
                  + (r1 * r2)[:, None] * tri[:, 2])
        if return_faces:
            return points, face_index
        return points


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator,
                   return_faces: bool = False):
    """``n`` points drawn uniformly by area on the mesh surface.

    vertices: (V, 3) float, faces: (F, 3) int; rng: a numpy Generator (the only source of randomness).
    Returns (n, 3) float64 points, and with ``return_faces`` also the (n,) int64 index of the triangle each
    point lies on. Raises ValueError when the mesh has zero total area. For several draws on one mesh use
    :class:`SurfaceSampler` (same results, the area CDF computed once).
    """
    return SurfaceSampler(vertices, faces).sample(n, rng, return_faces=return_faces)


def farthest_point_sample(points: np.ndarray, k: int, start_index: int = 0,
                          points_per_block: int = 4096) -> np.ndarray:
    """Indices (k,) int64 of a greedy farthest-point subset of ``points`` (N, 3).

    Starts at ``start_index`` (deterministic; pass a seeded random index for a random start) and repeatedly
    adds the point farthest from the chosen set (exact greedy FPS, squared distances in float32). With
    ``k >= N`` every index is returned once.

    Why blocked: plain FPS costs O(N k). Points are bucketed into spatial blocks with bounding boxes; once
    the chosen set is dense, a new centre can only lower the distances of points in the few blocks whose box
    is closer to it than their current maximum, and the next farthest point is found from per-block maxima.
    100k -> 2048 takes ~0.25 s of CPU (vs ~0.6 s for the dense loop).
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = len(pts)
    if n == 0:
        raise ValueError("farthest_point_sample: empty point set")
    if not 0 <= start_index < n:
        raise ValueError(f"farthest_point_sample: start_index {start_index} outside [0, {n})")
    if k >= n:
        return np.arange(n, dtype=np.int64)

    # Bucket points into a g^3 grid over their bbox; sorted by bucket, each block is a contiguous slice.
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    g = max(1, int(round(1.5 * (n / points_per_block) ** (1.0 / 3.0))))
    cell = np.clip(((pts - lo) / np.maximum(hi - lo, 1e-12) * g).astype(np.int64), 0, g - 1)
    bucket = (cell[:, 0] * g + cell[:, 1]) * g + cell[:, 2]
    order = np.argsort(bucket, kind="stable")
    bucket = bucket[order]
    sorted_pts = pts[order]
    starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
    ends = np.r_[starts[1:], n]
    n_blocks = len(starts)
    block_lo = np.minimum.reduceat(sorted_pts, starts, axis=0)
    block_hi = np.maximum.reduceat(sorted_pts, starts, axis=0)
    x, y, z = (np.ascontiguousarray(sorted_pts[:, i]) for i in range(3))

    nearest_sq = np.full(n, np.inf, dtype=np.float32)  # squared distance to the chosen set
    block_max = np.full(n_blocks, np.inf, dtype=np.float32)  # max of nearest_sq per block
    d = np.empty(n, dtype=np.float32)
    t = np.empty(n, dtype=np.float32)

    def update(s, e, px, py, pz):  # nearest_sq[s:e] = min(nearest_sq, |p - c|^2), in place
        dd, tt = d[s:e], t[s:e]
        np.subtract(x[s:e], px, out=dd)
        np.multiply(dd, dd, out=dd)
        np.subtract(y[s:e], py, out=tt)
        np.multiply(tt, tt, out=tt)
        np.add(dd, tt, out=dd)
        np.subtract(z[s:e], pz, out=tt)
        np.multiply(tt, tt, out=tt)
        np.add(dd, tt, out=dd)
        np.minimum(nearest_sq[s:e], dd, out=nearest_sq[s:e])

    position = np.empty(n, dtype=np.int64)
    position[order] = np.arange(n)
    current = int(position[start_index])
    chosen = np.empty(k, dtype=np.int64)
    for i in range(k):
        chosen[i] = order[current]
        c = sorted_pts[current]
        px, py, pz = x[current], y[current], z[current]
        gap = np.maximum(np.maximum(block_lo - c, c - block_hi), 0.0)
        box_sq = np.einsum("ij,ij->i", gap, gap)
        touched = np.flatnonzero(box_sq < block_max)
        if len(touched) * 4 > n_blocks:  # early on most blocks change: one dense pass is cheaper
            update(0, n, px, py, pz)
            block_max = np.maximum.reduceat(nearest_sq, starts)
        else:
            for b in touched:
                s, e = starts[b], ends[b]
                update(s, e, px, py, pz)
                block_max[b] = nearest_sq[s:e].max()
        b = int(np.argmax(block_max))
        current = int(starts[b] + np.argmax(nearest_sq[starts[b]:ends[b]]))
    return chosen


EVAL_CLOUD_POINTS = 2048  # points per cloud in the generation metrics (the paper's, PointFlow's convention)


# --- cutting a cloud to N points (the one place; metrics, samples and reconstructions use these) -----------

def fps_subset(points: np.ndarray, k: int, seed: int | None = None, pad: bool = True) -> np.ndarray:
    """(P, 3) -> (k, 3) farthest-point subset, same dtype.

    seed: None starts at index 0; an int starts at a seeded random index. When P < k: with ``pad`` the cloud
    is topped up with seeded repeats (so every cloud of a set has k points), else returned as it is. An
    empty cloud gives (0, 3)."""
    pts = np.asarray(points).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 3), dtype=pts.dtype if pts.dtype.kind == "f" else np.float32)
    if len(pts) < k:
        if not pad:
            return pts
        extra = np.random.default_rng(0 if seed is None else seed).choice(len(pts), k - len(pts))
        return np.concatenate([pts, pts[extra]])
    start = 0 if seed is None else int(np.random.default_rng(seed).integers(len(pts)))
    return pts[farthest_point_sample(pts, k, start_index=start)]


def resample_cloud(points: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) -> (n_points, 3) float32, random: a seeded subsample without replacement if N >= n_points, else
    all N points plus n_points - N drawn with replacement. Raises ValueError for an empty cloud."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = len(pts)
    if n == n_points:
        return pts
    if n == 0:
        raise ValueError("cannot resample an empty cloud")
    if n > n_points:
        return pts[np.sort(rng.choice(n, n_points, replace=False))]
    return np.concatenate([pts, pts[rng.integers(0, n, n_points - n)]])
