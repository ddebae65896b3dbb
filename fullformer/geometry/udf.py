"""Exact unsigned distance from query points to a triangle mesh (the UDF ground truth).

open3d's ``RaycastingScene`` (Embree BVH) finds the closest triangle of each query fast, but computes in
float32. :func:`unsigned_distance` therefore takes the closest *triangle* from open3d and recomputes the
distance to it exactly in float64 (:func:`point_triangle_distance`), so results agree with an exact float64
closest-point search to ~1e-8 frame units. Why refine: open3d's own float32 distances were off by up to
2.7e-5 frame units (near sliver triangles of a 47k-face synthetic car; ~1e-6 typical worst case), above the
1e-5 tolerance; its triangle *choice* matched a brute-force float64 search on every query checked (9k
queries on 7 meshes, worst case 5e-9). Also note that ``trimesh.proximity.closest_point`` is not exact either:
it misses the closest triangle for some queries (errors ~1e-5 on pymeshlab's airplane.obj), so tests compare
against a pruned brute-force reference.

Units: whatever the mesh and queries are in (frame units in the toolkit).
"""
from __future__ import annotations

import numpy as np

DEFAULT_CHUNK = 1_000_000  # queries per open3d call: bounds the temporary memory (~100 bytes per query)


class MeshDistance:
    """A reusable distance query structure for one mesh.

    vertices: (V, 3) float, faces: (F, 3) int. ``n_threads``: open3d worker threads (0 = all cores; use 1
    per joblib worker to avoid oversubscription).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, n_threads: int = 0):
        import open3d as o3d  # heavy import, kept local

        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise ValueError(f"expected (F, 3) triangles, got faces of shape {self.faces.shape}")
        self.n_threads = int(n_threads)
        self._o3c = o3d.core
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=self.n_threads)
        self._scene.add_triangles(
            o3d.core.Tensor(self.vertices.astype(np.float32)),
            o3d.core.Tensor(self.faces.astype(np.uint32)),
        )

    def closest_triangle(self, queries: np.ndarray) -> np.ndarray:
        """(Q, 3) queries -> (Q,) int64 index of the closest triangle (open3d, float32 search)."""
        q = self._o3c.Tensor(np.ascontiguousarray(queries, dtype=np.float32))
        result = self._scene.compute_closest_points(q, nthreads=self.n_threads)
        return result["primitive_ids"].numpy().astype(np.int64)

    def distance(self, queries: np.ndarray, chunk: int = DEFAULT_CHUNK, refine: bool = True) -> np.ndarray:
        """(Q, 3) queries -> (Q,) float64 unsigned distances to the mesh surface.

        ``refine=False`` returns open3d's float32 distances (faster, error up to ~1e-6 of the mesh size).
        """
        queries = np.asarray(queries, dtype=np.float64).reshape(-1, 3)
        # Why sort: neighbouring queries then walk the same BVH nodes (~25% less time); undone below.
        order = spatial_order(queries)
        ordered = queries[order]
        dist = np.empty(len(queries), dtype=np.float64)
        for s in range(0, len(ordered), chunk):
            q = ordered[s:s + chunk]
            if refine:
                tri = self.vertices[self.faces[self.closest_triangle(q)]]
                dist[s:s + chunk] = point_triangle_distance(q, tri)
            else:
                qt = self._o3c.Tensor(np.ascontiguousarray(q, dtype=np.float32))
                dist[s:s + chunk] = self._scene.compute_distance(qt, nthreads=self.n_threads).numpy()
        out = np.empty_like(dist)
        out[order] = dist
        return out


def unsigned_distance(vertices: np.ndarray, faces: np.ndarray, queries: np.ndarray,
                      chunk: int = DEFAULT_CHUNK, n_threads: int = 0, refine: bool = True) -> np.ndarray:
    """Exact unsigned distance (Q,) float64 of queries (Q, 3) to the mesh (vertices (V, 3), faces (F, 3))."""
    return MeshDistance(vertices, faces, n_threads=n_threads).distance(queries, chunk=chunk, refine=refine)


def spatial_order(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """(N,) permutation sorting points (N, 3) along a Morton (Z-order) curve over their bbox."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    lo, hi = p.min(axis=0), p.max(axis=0)
    cells = (1 << bits) - 1
    g = np.clip(((p - lo) / np.maximum(hi - lo, 1e-12) * cells).astype(np.int64), 0, cells)
    code = np.zeros(len(p), dtype=np.int64)
    for axis in range(3):  # spread the 10 bits of each axis to every third bit ("magic numbers")
        x = g[:, axis]
        x = (x | (x << 16)) & 0x030000FF
        x = (x | (x << 8)) & 0x0300F00F
        x = (x | (x << 4)) & 0x030C30C3
        x = (x | (x << 2)) & 0x09249249
        code |= x << axis
    return np.argsort(code)


def point_triangle_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Row-wise exact distance (Q,) float64 from points (Q, 3) to triangles (Q, 3, 3), vectorised
    (the norm of ``points - point_triangle_closest(points, triangles)``)."""
    p = np.asarray(points, dtype=np.float64)
    return np.linalg.norm(p - point_triangle_closest(p, triangles), axis=1)


def point_triangle_closest(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Row-wise closest points (Q, 3) float64 on triangles (Q, 3, 3) to points (Q, 3), vectorised.

    Closest point by Voronoi region of the triangle (vertex, edge or face; Ericson, *Real-Time Collision
    Detection*, 5.1.5), evaluated for all rows at once. Degenerate (zero-area) triangles are handled by the
    edge/vertex regions.
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a

    def dot(u, v):
        return np.einsum("ij,ij->i", u, v)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    # Default: interior of the face (barycentric v, w).
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / denom
        v_face, w_face = vb * inv, vc * inv
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    closest = a + v_face[:, None] * ab + w_face[:, None] * ac
    assigned = np.zeros(len(p), dtype=bool)

    # Regions are tested in Ericson's order; the first match wins (``assigned`` masks later ones).
    regions = (
        ((d1 <= 0) & (d2 <= 0), lambda m: a[m]),
        ((d3 >= 0) & (d4 <= d3), lambda m: b[m]),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda m: a[m] + t_ab[m, None] * ab[m]),
        ((d6 >= 0) & (d5 <= d6), lambda m: c[m]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda m: a[m] + t_ac[m, None] * ac[m]),
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), lambda m: b[m] + t_bc[m, None] * (c[m] - b[m])),
    )
    for condition, point_of in regions:
        m = condition & ~assigned
        if m.any():
            closest[m] = point_of(m)
            assigned |= m
    # Degenerate triangles that fall through every region (denom == 0): use the nearest of the 3 edges.
    bad = ~np.isfinite(closest).all(axis=1)
    if bad.any():
        closest[bad] = _closest_on_edges(p[bad], a[bad], b[bad], c[bad])
    return closest


def _closest_on_edges(p, a, b, c):
    best = None
    best_d = None
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        ee = np.einsum("ij,ij->i", e, e)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(ee > 0, np.einsum("ij,ij->i", p - u, e) / ee, 0.0)
        q = u + np.clip(t, 0.0, 1.0)[:, None] * e
        d = np.einsum("ij,ij->i", p - q, p - q)
        if best is None:
            best, best_d = q, d
        else:
            closer = d < best_d
            best[closer], best_d[closer] = q[closer], d[closer]
    return best


def mesh_udf_fn(vertices: np.ndarray, faces: np.ndarray, n_threads: int = 0):
    """The exact UDF of a mesh as a torch callable, for :func:`fullformer.mesh.mesh_from_udf` and
    :func:`fullformer.extract.dense_point_cloud`: (N, 3) float tensor -> (N,) distances (same dtype/device),
    differentiable: the gradient is the unit vector from the closest surface point to the query (float64
    closest points, as :meth:`MeshDistance.distance`). vertices (V, 3), faces (F, 3) in the queries' units.
    """
    import torch

    distance = MeshDistance(vertices, faces, n_threads=n_threads)

    class _ExactUDF(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x):
            q = x.detach().cpu().double().numpy()
            tri = distance.vertices[distance.faces[distance.closest_triangle(q)]]
            offset = q - point_triangle_closest(q, tri)
            d = np.linalg.norm(offset, axis=1)
            # On the surface (d == 0) the UDF has no gradient; 0 there, as autograd does for |x| at 0.
            direction = offset / np.maximum(d, 1e-300)[:, None]
            ctx.save_for_backward(torch.from_numpy(direction).to(x.device, x.dtype))
            return torch.from_numpy(d).to(x.device, x.dtype)

        @staticmethod
        def backward(ctx, grad_out):
            (direction,) = ctx.saved_tensors
            return grad_out[:, None] * direction

    return _ExactUDF.apply
