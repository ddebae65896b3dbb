"""Point sampling on meshes and point clouds.

- :func:`sample_surface`: area-weighted uniform samples on a triangle mesh (vectorised, seeded), the way NDF
  samples its boundary and evaluation points.
- :func:`farthest_point_sample`: greedy farthest-point subset (the 2048-point clouds the metrics use).

All coordinates keep the units of the input (the toolkit frame when called from preprocessing).
"""
from __future__ import annotations

import numpy as np


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 areas of the triangles ``vertices[faces]``."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator,
                   return_faces: bool = False):
    """``n`` points drawn uniformly by area on the mesh surface.

    vertices: (V, 3) float, faces: (F, 3) int; rng: a numpy Generator (the only source of randomness).
    Returns (n, 3) float64 points, and with ``return_faces`` also the (n,) int64 index of the triangle each
    point lies on. Raises ValueError when the mesh has zero total area.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    areas = triangle_areas(vertices, faces)
    cumulative = np.cumsum(areas)
    total = cumulative[-1] if len(cumulative) else 0.0
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"cannot sample a surface of total area {total}")
    # Pick triangles with probability proportional to area (inverse CDF), then a uniform point inside each:
    # the square-root trick maps two uniforms to uniform barycentric coordinates.
    face_index = np.searchsorted(cumulative, rng.random(n) * total, side="right")
    face_index = np.minimum(face_index, len(faces) - 1)  # guards the u == 1.0 - eps rounding edge
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    tri = vertices[faces[face_index]]  # (n, 3, 3)
    points = ((1.0 - r1)[:, None] * tri[:, 0] + (r1 * (1.0 - r2))[:, None] * tri[:, 1]
              + (r1 * r2)[:, None] * tri[:, 2])
    if return_faces:
        return points, face_index
    return points


def farthest_point_sample(points: np.ndarray, k: int, start_index: int = 0) -> np.ndarray:
    """Indices (k,) int64 of a greedy farthest-point subset of ``points`` (N, 3).

    Starts at ``start_index`` (deterministic; pass a seeded random index for a random start) and repeatedly
    adds the point farthest from the chosen set. With ``k >= N`` every index is returned once.
    Cost O(N k); 100k -> 2048 takes ~0.2 s (float32, in-place numpy updates).
    """
    pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    n = len(pts)
    if n == 0:
        raise ValueError("farthest_point_sample: empty point set")
    if k >= n:
        return np.arange(n, dtype=np.int64)
    # Separate coordinate columns make each update three fused passes over contiguous memory.
    x, y, z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
    chosen = np.empty(k, dtype=np.int64)
    nearest_sq = np.full(n, np.inf, dtype=np.float32)  # squared distance to the chosen set
    d = np.empty(n, dtype=np.float32)
    t = np.empty(n, dtype=np.float32)
    current = int(start_index)
    for i in range(k):
        chosen[i] = current
        px, py, pz = x[current], y[current], z[current]
        np.subtract(x, px, out=d)
        np.multiply(d, d, out=d)
        np.subtract(y, py, out=t)
        np.multiply(t, t, out=t)
        np.add(d, t, out=d)
        np.subtract(z, pz, out=t)
        np.multiply(t, t, out=t)
        np.add(d, t, out=d)
        np.minimum(nearest_sq, d, out=nearest_sq)
        current = int(np.argmax(nearest_sq))
    return chosen
