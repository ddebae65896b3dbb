"""Completion training pairs: a shape with an interior and its hull, in the same frame.

The **hull** of a mesh is its exterior faces by THE interior definition
(:func:`fullformer.geometry.interior.interior_face_mask`). For every cache entry of a shape that has interior
faces, :func:`add_hull_inputs` stores the hull's voxel input as the optional cache key
``hull_voxels_packed`` (schema: :mod:`fullformer.data.cache`): ``n_input_points`` area-weighted samples of the
hull faces (the entry's preset), voxelized at the entry's R in the entry's frame -- exactly what
preprocessing makes of a hull-only mesh, so a user's hull at ``fullformer complete`` time looks like the
training hulls. Shapes without interior faces get no hull key (they are not pairs).

:func:`fullformer.encode.encode_hulls` (above the data layer: it runs the model) turns those inputs into hull
tokens with the frozen VQUDF that made the full shapes' tokens, as a token set of its own at
``TOKENS/hull/<split>.npz`` (same file format, ids = the entries with a hull, :func:`entries_with_hull`;
:mod:`fullformer.data.tokens`). ``fullformer encode`` calls it after the full shapes.
"""
from __future__ import annotations

import logging
import zlib
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..geometry.interior import interior_face_mask
from ..geometry.sampling import SurfaceSampler
from ..geometry.voxel import voxelize_points
from ..meshio import MeshError, file_sha256, load_mesh
from .cache import CacheError, entry_path, list_entries, load_entry, pack_voxels, save_entry
from .npzfile import NPZ_READ_ERRORS

logger = logging.getLogger(__name__)

HULL_SUBDIR = "hull"
HULL_KEY = "hull_voxels_packed"
_HULL_STREAM = 0x48554C4C  # "HULL": the hull samples' own random stream, apart from preprocessing's


def hull_tokens_dir(tokens_dir) -> Path:
    """The hull token set that belongs to the token set ``tokens_dir``."""
    return Path(tokens_dir) / HULL_SUBDIR


def hull_rng(seed: int, model_id: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(model_id.encode("utf-8")), _HULL_STREAM])


def hull_voxels(vertices: np.ndarray, faces: np.ndarray, interior: np.ndarray, n_points: int, resolution: int,
                rng: np.random.Generator) -> np.ndarray:
    """The hull's packed voxel input: ``n_points`` area-weighted samples of the faces with ``interior`` False.

    vertices (V, 3) in the toolkit frame, faces (F, 3), interior (F,) bool -> (ceil(R^3 / 8),) uint8.
    Raises ValueError when every face is interior (no hull)."""
    faces = np.asarray(faces)
    interior = np.asarray(interior, dtype=bool)
    if interior.shape != (len(faces),):
        raise ValueError(f"interior mask has shape {interior.shape}, expected ({len(faces)},)")
    hull = faces[~interior]
    if len(hull) == 0:
        raise ValueError("every face is interior: the shape has no hull")
    points = SurfaceSampler(np.asarray(vertices, dtype=np.float64), hull).sample(int(n_points), rng)
    return pack_voxels(voxelize_points(points.astype(np.float32), int(resolution)))


def interior_faces_fn(params=None):
    """THE interior definition as ``mask_fn(vertices, faces) -> (F,) bool`` (``params``: InteriorParams)."""
    return lambda vertices, faces: interior_face_mask(vertices, faces, params)


def hull_input(path, mask_fn=None, overwrite: bool = False) -> dict:
    """One cache entry's hull input, computed but not stored: {"id", "status": "added" | "kept" |
    "no_interior" | "failed", "hull": packed voxels (with "added"), "error" (with "failed")}. Reads the entry
    and its source mesh (``meta.source_path``; its sha256 must still match) and writes nothing, so a batch
    worker can run it; :func:`add_hull_inputs` stores the result. mask_fn: as there."""
    path = Path(path)
    mid = path.stem
    try:
        entry = load_entry(path)
        if entry.hull_voxels_packed is not None and not overwrite:
            return {"id": mid, "status": "kept"}
        source = entry.meta.get("source_path")
        if not source or not Path(source).is_file():
            raise CacheError(f"{path}: source mesh {source!r} not found (needed for the hull)")
        if file_sha256(source) != entry.source_sha256:
            raise CacheError(f"{path}: source mesh {source} changed since preprocessing; re-run prep")
        mesh = load_mesh(source)
        vertices = entry.transform.to_frame(mesh.vertices)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        interior = np.asarray((mask_fn or interior_faces_fn())(vertices, faces), dtype=bool)
        if not interior.any():
            return {"id": mid, "status": "no_interior"}
        n_points = int(entry.meta.get("preset", {}).get("n_input_points", len(entry.input_points)))
        packed = hull_voxels(vertices, faces, interior, n_points, entry.voxel_resolution, hull_rng(entry.seed, mid))
        return {"id": mid, "status": "added", "hull": packed}
    except (CacheError, MeshError, ValueError) as exc:
        return {"id": mid, "status": "failed", "error": str(exc)}


def add_hull_inputs(cache_dir, ids=None, mask_fn=None, overwrite: bool = False, progress: bool = True,
                    map_unordered=None) -> dict:
    """Store ``hull_voxels_packed`` in every entry of ``cache_dir`` (or of ``ids``) whose shape has interior
    faces, reading each entry's source mesh (``meta.source_path``; its sha256 must still match).

    mask_fn(vertices (V, 3), faces (F, 3)) -> (F,) bool interior: default THE interior definition with its
    default parameters (:func:`interior_faces_fn`; about 6 s per car on one core at resolution 256).
    Entries that already hold a hull are kept (resume) unless ``overwrite``.
    map_unordered(fn, paths, mask_fn, overwrite) -> iterator of (path, result, error): runs :func:`hull_input`
    per entry elsewhere (worker processes, a cluster: ``curation.cluster``), in any order; ``error`` is None
    or why a task did not come back. Default: one by one in this process. Only this function writes.
    Returns {"added": [ids], "kept": [ids], "no_interior": [ids], "failures": [{"id", "error"}]} (ids sorted).
    """
    mask_fn = mask_fn or interior_faces_fn()
    paths = [entry_path(cache_dir, i) for i in ids] if ids is not None else list_entries(cache_dir)
    out = {"added": [], "kept": [], "no_interior": [], "failures": []}
    if map_unordered is None:
        tasks = ((p, hull_input(p, mask_fn, overwrite), None) for p in paths)
    else:
        tasks = map_unordered(hull_input, paths, mask_fn, overwrite)
    for path, result, error in tqdm(tasks, total=len(paths), desc="hull inputs", unit="shape", disable=not progress):
        if error is not None:
            result = {"id": Path(path).stem, "status": "failed", "error": f"{path}: {error}"}
        if result["status"] == "added":
            try:
                entry = load_entry(path)
                entry.hull_voxels_packed = result["hull"]
                save_entry(path, entry)
            except (CacheError, ValueError) as exc:
                result = {"id": result["id"], "status": "failed", "error": str(exc)}
        if result["status"] == "failed":
            logger.error("no hull for %s: %s", result["id"], result["error"])
            out["failures"].append({"id": result["id"], "error": result["error"]})
        else:
            out[result["status"]].append(result["id"])
    for key in ("added", "kept", "no_interior"):
        out[key].sort()
    out["failures"].sort(key=lambda f: f["id"])
    logger.info("hull inputs in %s: %d added, %d kept, %d without interior, %d failures", cache_dir,
                len(out["added"]), len(out["kept"]), len(out["no_interior"]), len(out["failures"]))
    return out


def entries_with_hull(cache_dir, ids) -> list[str]:
    """The ids among ``ids`` whose cache entry stores a hull input (reads only the npz directory)."""
    found = []
    for mid in ids:
        try:
            with np.load(entry_path(cache_dir, mid), allow_pickle=False) as data:
                if HULL_KEY in data.files:
                    found.append(mid)
        except NPZ_READ_ERRORS:  # a torn entry too (BadZipFile): reported by the full shapes' encoding
            continue
    return found
