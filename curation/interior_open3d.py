"""The in-process scoring backend ("open3d", for users without Blender and as a cross-check).

It runs THE interior definition, :mod:`fullformer.geometry.interior`, on the mesh that the toolkit's loader
(:func:`fullformer.meshio.load_mesh`) reads, with the same seeded area-weighted sampler as the Blender
script, so the two backends classify the very same points (tests/test_interior.py checks >= 99.5%
agreement). The name is historical (the old ray rule cast its rays with open3d); nothing here needs open3d.
"""
from __future__ import annotations

import time

import numpy as np

from fullformer.geometry.interior import (
    InteriorParams,
    classify_points,
    sample_surface_seeded,
)
from fullformer.meshio import MeshError, load_mesh

__all__ = ["score_mesh_arrays", "score_model_open3d"]


def score_mesh_arrays(vertices, triangles, n_points: int = 10000, seed: int = 0,
                      params: InteriorParams | None = None) -> dict:
    """Sample ``n_points`` surface points (seeded) of a mesh (vertices (V, 3), triangles (F, 3)) and classify them.

    Returns {"n_points", "n_interior", "interior_ratio", "points" (N, 3), "interior" (N,) bool}.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    points, _ = sample_surface_seeded(vertices, triangles, n_points, seed)
    interior = classify_points(vertices, triangles, points, params)
    n_interior = int(interior.sum())
    return {"n_points": int(n_points), "n_interior": n_interior, "interior_ratio": n_interior / n_points,
            "points": points, "interior": interior}


def score_model_open3d(model: dict, n_points: int = 10000, seed: int = 0,
                       params: InteriorParams | None = None) -> dict:
    """Score one model ``{"id", "path"}`` -> a result row with the same fields as the Blender script's.

    A file that ``load_mesh`` rejects becomes a row with ``error`` set to the MeshError text (it names the
    file and the problem); any other failure names the file too.
    """
    params = params or InteriorParams()
    t0, c0 = time.perf_counter(), time.process_time()
    row = {"id": model["id"], "backend": "open3d", "blender_version": None, "method": params.record()["method"],
           "n_points": 0, "n_interior": 0, "interior_ratio": None, "faces": None, "parts": None, "bbox": None,
           "seconds": None, "error": None}
    try:
        mesh = load_mesh(model["path"], merge_vertices=False)  # merging changes no splat voxel
        vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        scored = score_mesh_arrays(vertices, triangles, n_points, seed, params)
        row.update(n_points=scored["n_points"], n_interior=scored["n_interior"],
                   interior_ratio=scored["interior_ratio"], faces=len(triangles),
                   parts=int(mesh.metadata.get("parts", 1)),
                   bbox=[vertices.min(axis=0).tolist(), vertices.max(axis=0).tolist()])
    except MeshError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # one bad model must not stop the batch
        row["error"] = f"{model['path']}: interior: {type(exc).__name__}: {exc}"
    row["seconds"] = round(time.perf_counter() - t0, 4)
    row["cpu_seconds"] = round(time.process_time() - c0, 4)
    return row
