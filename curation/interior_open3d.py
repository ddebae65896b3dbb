"""The interior classification of ``blender_scripts/score_interior.py``, with open3d's RaycastingScene.

For users without Blender and as a cross-check. The two backends share their definitions: the direction
sets, the hit threshold and the seeded area-weighted sampler are imported from the Blender script (those
helpers are pure numpy; the script imports bpy only inside the functions that need it). A point is
*interior* when at least ``ceil(min_hit_fraction * D)`` of its D rays hit geometry and their mean hit
distance is at least ``min_cavity`` x bbox diagonal; every ray starts
``eps * bbox_diagonal`` along its own direction from the point, so it cannot hit the face it lies on.

:func:`classify_points` takes explicit points, which is how the agreement test scores exactly the samples
the Blender backend drew.
"""
from __future__ import annotations

import time

import numpy as np

from blender_scripts.score_interior import direction_set, is_interior, required_hits, sample_surface
from fullformer.meshio import MeshError, load_mesh

__all__ = ["classify_points", "score_mesh_arrays", "score_model_open3d", "direction_set", "required_hits",
           "sample_surface"]


def classify_points(vertices, triangles, points, directions: int = 6, min_hit_fraction: float = 1.0,
                    eps: float = 1e-4, min_cavity: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Ray-hit counts and interior flags for surface points.

    vertices (V, 3), triangles (F, 3) int, points (N, 3), all in the mesh's own units; ``eps`` and
    ``min_cavity`` (minimum mean hit distance) are relative to the bbox diagonal of ``vertices``. Returns
    hits (N,) int32 (exact counts, no early exit) and interior (N,) bool.
    """
    import open3d as o3d

    vertices = np.asarray(vertices, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    dirs = direction_set(int(directions))
    diag = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                        o3d.core.Tensor(np.asarray(triangles, dtype=np.uint32)))
    # rays laid out (N, D, 6): origin offset along its own direction, then the direction.
    origins = points[:, None, :] + (eps * diag) * dirs[None, :, :]
    rays = np.concatenate([origins, np.broadcast_to(dirs, origins.shape)], axis=2).reshape(-1, 6)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().reshape(len(points), -1)
    hit = np.isfinite(t_hit)
    hits = hit.sum(axis=1).astype(np.int32)
    dist_sum = np.where(hit, t_hit, 0.0).sum(axis=1, dtype=np.float64)
    need = required_hits(len(dirs), min_hit_fraction)
    return hits, is_interior(hits, dist_sum, need, min_cavity * diag)


def score_mesh_arrays(vertices, triangles, n_points: int = 10000, seed: int = 0, directions: int = 6,
                      min_hit_fraction: float = 1.0, eps: float = 1e-4, min_cavity: float = 0.0) -> dict:
    """Sample ``n_points`` (same sampler and seed as the Blender script) and classify them."""
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    points, _ = sample_surface(vertices, triangles, n_points, seed)
    hits, interior = classify_points(vertices, triangles, points, directions, min_hit_fraction, eps, min_cavity)
    n_interior = int(interior.sum())
    return {"n_points": int(n_points), "n_interior": n_interior, "interior_ratio": n_interior / n_points,
            "points": points, "hits": hits, "interior": interior}


def score_model_open3d(model: dict, n_points: int = 10000, seed: int = 0, directions: int = 6,
                       min_hit_fraction: float = 1.0, eps: float = 1e-4, min_cavity: float = 0.0) -> dict:
    """Score one model ``{"id", "path"}`` -> a result row with the same fields as the Blender script's.

    A file that ``load_mesh`` rejects becomes a row with ``error`` set to the MeshError text.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    row = {"id": model["id"], "backend": "open3d", "blender_version": None, "n_points": 0, "n_interior": 0,
           "interior_ratio": None, "faces": None, "parts": None, "bbox": None, "seconds": None, "error": None}
    try:
        mesh = load_mesh(model["path"], merge_vertices=False)  # merging changes no ray hit
        vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        scored = score_mesh_arrays(vertices, triangles, n_points, seed, directions, min_hit_fraction, eps,
                                   min_cavity)
        row.update(n_points=scored["n_points"], n_interior=scored["n_interior"],
                   interior_ratio=scored["interior_ratio"], faces=int(len(triangles)),
                   parts=int(mesh.metadata.get("parts", 1)),
                   bbox=[vertices.min(axis=0).tolist(), vertices.max(axis=0).tolist()])
    except MeshError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # an open3d failure on one model must not stop the batch
        row["error"] = f"{model['path']}: open3d: {type(exc).__name__}: {exc}"
    row["seconds"] = round(time.perf_counter() - t0, 4)
    row["cpu_seconds"] = round(time.process_time() - c0, 4)  # all threads of this process
    return row
