"""Exact interior truth of a synthetic model as surface samples: what benchmarks score interior recall with.

The synthetic models (:mod:`fullformer.synth.writer`) say which faces are interior by construction
(``model_normalized.truth.json``, in the OBJ's face order). :func:`truth_cloud` samples the model's surface
area-uniformly *with face ids* and labels every point by its face: exact, no cloud heuristic.
:func:`nearest_face_interior` labels any other cloud (a reconstruction, an extraction) by the face nearest
to each point, which is exact for points on the surface.

The OBJ is read exactly as written (vertices, then the faces of every part, 1-based, no texture or normal
indices), so face ids match the truth file one to one; a loader that drops degenerate or duplicated faces
would not keep that order.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..frame import FrameTransform
from ..geometry.sampling import SurfaceSampler, triangle_areas
from ..geometry.udf import MeshDistance, mesh_udf_fn
from .writer import read_face_truth


def read_synth_obj(obj_path) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic model's OBJ -> (vertices (V, 3) float64 source units, faces (F, 3) int64, 0-based) in the
    file's order. Raises ValueError naming the file when it is not in the writer's layout."""
    verts, faces = [], []
    with open(obj_path) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append(line.split()[1:4])
            elif line.startswith("f "):
                corners = line.split()[1:]
                if len(corners) != 3 or any("/" in c for c in corners):
                    raise ValueError(f"{obj_path}: not a fullformer.synth OBJ (face line {line.strip()!r})")
                faces.append(corners)
    if not verts or not faces:
        raise ValueError(f"{obj_path}: no vertices or no faces")
    return np.asarray(verts, np.float64), np.asarray(faces, np.int64) - 1


class SynthTruth:
    """One synthetic model in the toolkit frame with its per-face interior truth.

    obj_path: ``.../models/model_normalized.obj`` (its ``.truth.json`` next to it); transform: the frame of
    the cache entry made from it (``CacheEntry.transform``), so samples share the entry's frame; n_threads:
    the distance queries' threads (1: one per process, for parallel workers; 0: all cores)."""

    def __init__(self, obj_path, transform: FrameTransform, n_threads: int = 1):
        self.obj_path = Path(obj_path)
        self.n_threads = int(n_threads)
        vertices, self.faces = read_synth_obj(self.obj_path)
        self.vertices = transform.to_frame(vertices)
        self.face_interior = read_face_truth(self.obj_path)
        if len(self.face_interior) != len(self.faces):
            raise ValueError(f"{self.obj_path}: {len(self.faces)} faces but its truth file lists "
                             f"{len(self.face_interior)}")
        self._distance = None

    @property
    def interior_area_fraction(self) -> float:
        area = triangle_areas(self.vertices, self.faces)
        return float(area[self.face_interior].sum() / area.sum())

    def sample(self, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """-> (points (n, 3) float32 frame units, area-uniform; interior (n,) bool, exact)."""
        pts, face = SurfaceSampler(self.vertices, self.faces).sample(n, np.random.default_rng([int(seed), 29]),
                                                                     return_faces=True)
        return pts.astype(np.float32), self.face_interior[face]

    def nearest_face_interior(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) frame points -> (N,) bool: whether the face nearest to each point is interior."""
        if len(points) == 0:
            return np.zeros(0, bool)
        if self._distance is None:
            self._distance = MeshDistance(self.vertices, self.faces, n_threads=self.n_threads)
        return self.face_interior[self._distance.closest_triangle(np.asarray(points, np.float64))]

    def udf_fn(self):
        """The model's exact UDF as a differentiable torch callable (frame units, :func:`mesh_udf_fn`)."""
        return mesh_udf_fn(self.vertices, self.faces, n_threads=self.n_threads)


def synth_obj_path(shapenet_root, synset: str, model_id: str) -> Path:
    """Where a synthetic model's OBJ lives in the ShapeNet layout the writer makes."""
    return Path(shapenet_root) / synset / model_id / "models" / "model_normalized.obj"
