"""Completion training pairs: a shape with an interior and its hull, in the same frame.

The **hull** of a mesh is its exterior faces by THE interior definition
(:func:`fullformer.geometry.interior.interior_face_mask`). For every cache entry of a shape that has interior
faces, :func:`add_hull_inputs` stores the hull's voxel input as the optional cache key
``hull_voxels_packed`` (schema: :mod:`fullformer.data.cache`): ``n_input_points`` area-weighted samples of the
hull faces (the entry's preset), voxelized at the entry's R in the entry's frame -- exactly what
preprocessing makes of a hull-only mesh, so a user's hull at ``fullformer complete`` time looks like the
training hulls. Shapes without interior faces get no hull key (they are not pairs).

:func:`encode_hulls` turns those inputs into hull tokens with the frozen VQUDF that made the full shapes'
tokens, as a token set of its own at ``TOKENS/hull/<split>.npz`` (same file format, ids = the entries with a
hull; :mod:`fullformer.data.tokens`). ``fullformer encode`` calls it after the full shapes.
"""
from __future__ import annotations

import logging
import zlib
from pathlib import Path

import numpy as np

from .cache import CacheError, entry_path, list_entries, load_entry, pack_voxels, read_splits, save_entry, unpack_voxels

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
    from ..geometry.sampling import SurfaceSampler
    from ..geometry.voxel import voxelize_points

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
    from ..geometry.interior import interior_face_mask

    return lambda vertices, faces: interior_face_mask(vertices, faces, params)


def add_hull_inputs(cache_dir, ids=None, mask_fn=None, overwrite: bool = False, progress: bool = True) -> dict:
    """Store ``hull_voxels_packed`` in every entry of ``cache_dir`` (or of ``ids``) whose shape has interior
    faces, reading each entry's source mesh (``meta.source_path``; its sha256 must still match).

    mask_fn(vertices (V, 3), faces (F, 3)) -> (F,) bool interior: default THE interior definition with its
    default parameters (:func:`interior_faces_fn`; about 6 s per car on one core at resolution 256).
    Entries that already hold a hull are kept (resume) unless ``overwrite``. Returns
    {"added": [ids], "kept": [ids], "no_interior": [ids], "failures": [{"id", "error"}]}.
    """
    from tqdm import tqdm

    from ..meshio import MeshError, file_sha256, load_mesh

    mask_fn = mask_fn or interior_faces_fn()
    paths = [entry_path(cache_dir, i) for i in ids] if ids is not None else list_entries(cache_dir)
    out = {"added": [], "kept": [], "no_interior": [], "failures": []}
    for path in tqdm(paths, desc="hull inputs", unit="shape", disable=not progress):
        mid = path.stem
        try:
            entry = load_entry(path)
            if entry.hull_voxels_packed is not None and not overwrite:
                out["kept"].append(mid)
                continue
            source = entry.meta.get("source_path")
            if not source or not Path(source).is_file():
                raise CacheError(f"{path}: source mesh {source!r} not found (needed for the hull)")
            if file_sha256(source) != entry.source_sha256:
                raise CacheError(f"{path}: source mesh {source} changed since preprocessing; re-run prep")
            mesh = load_mesh(source)
            vertices = entry.transform.to_frame(mesh.vertices)
            faces = np.asarray(mesh.faces, dtype=np.int64)
            interior = np.asarray(mask_fn(vertices, faces), dtype=bool)
            if not interior.any():
                out["no_interior"].append(mid)
                continue
            n_points = int(entry.meta.get("preset", {}).get("n_input_points", len(entry.input_points)))
            entry.hull_voxels_packed = hull_voxels(vertices, faces, interior, n_points, entry.voxel_resolution,
                                                   hull_rng(entry.seed, mid))
            save_entry(path, entry)
            out["added"].append(mid)
        except (CacheError, MeshError, ValueError) as exc:
            logger.error("no hull for %s: %s", mid, exc)
            out["failures"].append({"id": mid, "error": str(exc)})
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
        except (OSError, ValueError):
            continue  # unreadable entries are reported by the full shapes' encoding
    return found


def encode_hulls(model, vqudf_sha256: str, vqudf_checkpoint: str, cache_dir, tokens_dir, batch_size: int = 8,
                 progress: bool = True) -> dict:
    """Hull tokens of every entry with a hull input, per split, into ``TOKENS/hull/<split>.npz``.

    model: the frozen VQUDF (eval mode, on its device) that made ``TOKENS``; sha256 / checkpoint path are
    recorded as in the full shapes' token set. Nothing is written when no entry has a hull. A split already
    encoded by the same checkpoint from the same ids is kept. Returns {"n": {split: count}, "failures": [...]}.
    """
    import torch

    from ..provenance import provenance
    from .tokens import SPLIT_NAMES, TokenError, TokenSet, grid_to_sequence, load_token_set, save_token_set, split_path

    splits = read_splits(cache_dir)
    ids = {s: entries_with_hull(cache_dir, splits.get(s, [])) for s in SPLIT_NAMES}
    summary = {"n": {s: 0 for s in SPLIT_NAMES}, "failures": [], "dir": str(hull_tokens_dir(tokens_dir))}
    if not any(ids.values()):
        return summary
    dev = next(model.parameters()).device
    v, k, r = int(model.codebook_size), int(model.grid_size), int(model.input_resolution)
    for split in SPLIT_NAMES:
        path = split_path(hull_tokens_dir(tokens_dir), split)
        if path.exists():
            try:
                old = load_token_set(path)
                if old.vqudf_sha256 == vqudf_sha256 and set(old.ids) | set(old.meta.get("failed_ids", [])) == set(ids[split]):
                    summary["n"][split] = len(old)
                    continue
            except TokenError as exc:
                logger.warning("re-encoding %s: %s", path, exc)
        done, seqs, failures = [], [], []
        for start in range(0, len(ids[split]), batch_size):
            batch, vox = [], []
            for mid in ids[split][start:start + batch_size]:
                try:
                    raw = load_entry(entry_path(cache_dir, mid), keys=(HULL_KEY, "voxel_resolution"))
                    if int(raw["voxel_resolution"]) != r:
                        raise CacheError(f"{entry_path(cache_dir, mid)}: voxel resolution {int(raw['voxel_resolution'])}"
                                         f", VQUDF expects {r}")
                    vox.append(unpack_voxels(raw[HULL_KEY], r))
                    batch.append(mid)
                except CacheError as exc:
                    failures.append({"id": mid, "split": split, "error": str(exc)})
            if vox:
                x = torch.from_numpy(np.stack(vox).astype(np.float32)).to(dev)
                with torch.no_grad():
                    _, indices, _, _ = model.quantize(model.encode(x))
                seqs.append(grid_to_sequence(indices).cpu().numpy().astype(np.int32))
                done += batch
        meta = provenance(None, cache_dir=str(cache_dir), what="hull tokens (completion pairs)", failures=failures,
                          failed_ids=[f["id"] for f in failures])
        save_token_set(path, TokenSet(split=split, ids=done, sequences=np.concatenate(seqs) if seqs else
                                      np.zeros((0, k ** 3), np.int32), codebook_size=v, grid_size=k,
                                      vqudf_sha256=vqudf_sha256, vqudf_checkpoint=vqudf_checkpoint, meta=meta))
        summary["n"][split] = len(done)
        summary["failures"] += failures
    logger.info("%s: hull tokens %s", hull_tokens_dir(tokens_dir), summary["n"])
    return summary
