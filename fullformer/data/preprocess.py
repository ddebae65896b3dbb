"""Per-shape preprocessing: one mesh file -> one :class:`~fullformer.data.cache.CacheEntry`.

For each shape (all in the toolkit frame, :mod:`fullformer.frame`):

1. load with :func:`fullformer.meshio.load_mesh` and normalise (bbox centred, longest side 1);
2. ``n_input_points`` area-weighted surface samples -> the (R, R, R) voxel input (nearest grid node of each);
3. per sigma in ``sigmas``: ``n_boundary_per_sigma`` surface samples + N(0, sigma^2) noise = query points,
   with their exact unsigned distance to the mesh (:mod:`fullformer.geometry.udf`);
4. ``n_uniform`` query points uniform in the frame box [-0.5, 0.5]^3 with their exact unsigned distance (the
   far-field check: NDF's three sigmas leave most of the box without a query, see ``fullformer.farfield``);
5. ``n_surface_points`` dense surface samples for evaluation, and their ``n_fps`` farthest-point subset.

Randomness comes from one ``numpy.random.SeedSequence([seed, crc32(model_id)])`` split into independent
streams per step, so an entry depends only on (mesh bytes, preset, seed, model id) -- not on the order or the
worker it was made in. The batch job over a dataset lives in ``curation/prep.py``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..config import config_to_dict, load_config
from ..frame import FRAME_HALF_EXTENT, normalize_mesh
from ..geometry.sampling import EVAL_CLOUD_POINTS, SurfaceSampler, farthest_point_sample
from ..geometry.udf import MeshDistance
from ..geometry.voxel import voxelize_points
from ..meshio import file_sha256, load_mesh
from ..provenance import provenance
from .cache import CacheEntry, pack_voxels

logger = logging.getLogger(__name__)

UDF_METHOD = "open3d RaycastingScene closest triangle (float32) + exact float64 point-triangle distance"


@dataclass
class PrepConfig:
    """Preprocessing parameters (presets: ``fullformer/configs/prep/<name>.yaml``). Lengths in frame units."""

    preset_dir: ClassVar[str] = "prep"

    name: str = "cpu-small"
    synset: str = "02958343"           # default ShapeNet synset the batch job processes
    n_input_points: int = 3000         # surface points voxelized into the encoder input
    voxel_resolution: int = 32         # R: grid nodes per axis
    sigmas: tuple[float, ...] = (0.08, 0.02, 0.003)
    n_boundary_per_sigma: int = 20000  # query points (with exact UDF) per sigma
    n_uniform: int = 20000             # query points uniform in the box (with exact UDF): far-field check
    n_surface_points: int = 20000      # dense surface samples (evaluation)
    n_fps: int = EVAL_CLOUD_POINTS     # farthest-point subset of the surface samples (metrics)

    def __post_init__(self):
        self.sigmas = tuple(float(s) for s in self.sigmas)
        for key in ("n_input_points", "n_boundary_per_sigma", "n_uniform", "n_surface_points", "n_fps"):
            if getattr(self, key) < 1:
                raise ValueError(f"PrepConfig.{key} must be >= 1, got {getattr(self, key)}")
        if self.voxel_resolution < 2:
            raise ValueError(f"PrepConfig.voxel_resolution must be >= 2, got {self.voxel_resolution}")
        if not self.sigmas or any(s <= 0 for s in self.sigmas):
            raise ValueError(f"PrepConfig.sigmas must be positive, got {self.sigmas}")


def load_prep_config(preset="cpu-small", overrides=None) -> PrepConfig:
    """A :class:`PrepConfig` from a preset name, YAML path or dict, with ``key=value`` overrides."""
    return load_config(PrepConfig, preset, overrides=overrides)


def preset_tag(cfg: PrepConfig) -> str:
    """The ``preset`` string stored in cache entries: ``<name>@<10 hex of the parameters' sha256>``.

    Why a digest: entries made with edited or overridden parameters (``--points-per-sigma``) under the same
    preset name must count as stale, and :func:`fullformer.data.cache.entry_status` compares this string.
    """
    params = json.dumps(config_to_dict(cfg), sort_keys=True, default=list)
    return f"{cfg.name}@{hashlib.sha256(params.encode()).hexdigest()[:10]}"


def shapenet_ids_from_path(mesh_path) -> tuple[str, str | None]:
    """(model_id, synset or None) from ``.../<synset>/<id>/models/model_normalized.obj``.

    Other layouts: ``.../<id>/model_normalized.obj`` -> (<id>, None); anything else -> (file stem, None).
    """
    p = Path(mesh_path)
    if p.parent.name == "models" and len(p.parents) >= 3:
        return p.parents[1].name, p.parents[2].name
    if p.stem == "model_normalized" and p.parent.name:
        return p.parent.name, None
    return p.stem, None


def model_seed_sequence(seed: int, model_id: str) -> np.random.SeedSequence:
    """The root of all randomness for one model (stable across runs, machines and worker order)."""
    return np.random.SeedSequence([int(seed), zlib.crc32(model_id.encode("utf-8"))])


class _StageClock:
    """Wall and CPU (process) seconds per named stage; CPU time is the honest figure on a busy machine."""

    def __init__(self):
        self.wall, self.cpu = {}, {}
        self._t0 = self._t = time.perf_counter()
        self._c0 = self._c = time.process_time()

    def lap(self, name: str) -> None:
        t, c = time.perf_counter(), time.process_time()
        self.wall[name], self.cpu[name] = round(t - self._t, 4), round(c - self._c, 4)
        self._t, self._c = t, c

    def finish(self) -> None:
        self.wall["total"] = round(time.perf_counter() - self._t0, 4)
        self.cpu["total"] = round(time.process_time() - self._c0, 4)


def preprocess_mesh(mesh_path, cfg: PrepConfig, seed: int = 0, model_id: str | None = None,
                    synset: str | None = None, n_threads: int = 0, source_sha256: str | None = None) -> CacheEntry:
    """Preprocess one mesh file into a cache entry (see the module docstring; shapes in ``data/cache.py``).

    model_id / synset default to the ShapeNet layout of ``mesh_path`` (else the file stem / ``cfg.synset``).
    n_threads: open3d threads for the distance queries (0 = all cores; the batch job passes 1 per worker).
    source_sha256: the file's checksum when the caller already has it (saves a second read).
    Raises :class:`fullformer.meshio.MeshError` for unusable files (message names the file).
    """
    clock = _StageClock()
    mesh_path = Path(mesh_path)
    path_id, path_synset = shapenet_ids_from_path(mesh_path)
    model_id = model_id or path_id
    synset = synset or path_synset or cfg.synset

    sha = source_sha256 or file_sha256(mesh_path)
    source_mesh = load_mesh(mesh_path)
    mesh, transform = normalize_mesh(source_mesh)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    clock.lap("load")

    # spawn(5)[:4] == spawn(4): adding the uniform stream left the older streams (and samples) unchanged
    rng_input, rng_boundary, rng_surface, rng_fps, rng_uniform = (
        np.random.default_rng(s) for s in model_seed_sequence(seed, model_id).spawn(5))

    # Voxel input from the float32 points we store, so the grid is exactly reproducible from the entry.
    sampler = SurfaceSampler(vertices, faces)
    input_points = sampler.sample(cfg.n_input_points, rng_input).astype(np.float32)
    occupancy = voxelize_points(input_points, cfg.voxel_resolution)
    clock.lap("input_voxels")

    n_q = cfg.n_boundary_per_sigma
    boundary = np.empty((len(cfg.sigmas), n_q, 3), dtype=np.float32)
    for i, sigma in enumerate(cfg.sigmas):
        surface = sampler.sample(n_q, rng_boundary)
        boundary[i] = surface + rng_boundary.normal(0.0, sigma, size=surface.shape)
    half = FRAME_HALF_EXTENT
    uniform = rng_uniform.uniform(-half, half, size=(cfg.n_uniform, 3)).astype(np.float32)
    clock.lap("boundary_sampling")

    # Distances of the stored (float32-rounded) query points, so every (point, udf) pair is consistent.
    distance = MeshDistance(vertices, faces, n_threads=n_threads)
    queries = np.concatenate([boundary.reshape(-1, 3), uniform]).astype(np.float64)
    all_udf = distance.distance(queries)
    boundary_udf = all_udf[:boundary.shape[0] * n_q].reshape(len(cfg.sigmas), n_q)
    uniform_udf = all_udf[boundary.shape[0] * n_q:]
    clock.lap("udf")

    surface_points = sampler.sample(cfg.n_surface_points, rng_surface).astype(np.float32)
    n_fps = min(cfg.n_fps, len(surface_points))
    fps_idx = farthest_point_sample(surface_points, n_fps, start_index=int(rng_fps.integers(len(surface_points))))
    surface_fps = surface_points[fps_idx]
    clock.lap("surface_fps")
    clock.finish()

    meta = {
        "preset": config_to_dict(cfg),
        "preset_tag": preset_tag(cfg),
        "source_path": str(mesh_path),
        "n_vertices": int(len(vertices)),
        "n_faces": int(len(faces)),
        "parts": int(source_mesh.metadata.get("parts", 1)),
        "frame": transform.as_dict(),
        "udf_method": UDF_METHOD,
        "seconds": clock.wall,          # wall seconds per stage + total
        "cpu_seconds": clock.cpu,       # CPU seconds of this process per stage + total
        "provenance": provenance(config_to_dict(cfg), seed=int(seed)),
    }
    logger.debug("preprocessed %s (%d faces) in %.2f s", mesh_path, len(faces), clock.wall["total"])
    return CacheEntry(
        model_id=model_id, synset=synset, preset=preset_tag(cfg), seed=int(seed), source_sha256=sha,
        frame_center=transform.center, frame_scale=transform.scale,
        input_points=input_points, voxel_resolution=cfg.voxel_resolution, voxels_packed=pack_voxels(occupancy),
        sigmas=np.asarray(cfg.sigmas, dtype=np.float32), boundary_points=boundary,
        boundary_udf=boundary_udf.astype(np.float32), uniform_points=uniform,
        uniform_udf=uniform_udf.astype(np.float32), surface_points=surface_points, surface_fps=surface_fps,
        meta=meta,
    )
