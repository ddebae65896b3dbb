"""The one definition of the preprocessing cache: ``CACHE/<model_id>.npz`` per shape, plus ``CACHE/splits.json``.

Schema version 2 (v2 added ``uniform_points`` / ``uniform_udf``; an older entry fails to load with a
:class:`CacheError` and counts as stale, so prep redoes it). All coordinates are in the toolkit frame (:mod:`fullformer.frame`, frame units, shapes in
[-0.5, 0.5]^3); distances are in frame units.

==================  ================  ============  =====================================================
key                 dtype             shape         meaning
==================  ================  ============  =====================================================
schema_version      int32             ()            :data:`SCHEMA_VERSION`
model_id            str               ()            ShapeNet model id (32 hex digits)
synset              str               ()            ShapeNet synset id, e.g. ``02958343``
preset              str               ()            preprocessing preset name (``full-cars``, ...)
seed                int64             ()            RNG seed the samples were drawn with
source_sha256       str               ()            sha256 of the source mesh file's bytes
frame_center        float64           (3,)          source-frame bbox centre (see ``FrameTransform``)
frame_scale         float64           ()            frame units per source unit
input_points        float32           (N, 3)        surface points that made the voxel input
voxel_resolution    int32             ()            R: grid nodes per axis
voxels_packed       uint8             (ceil(R^3/8),) ``np.packbits`` of the (R, R, R) bool grid, C order
sigmas              float32           (S,)          boundary-sample noise std devs (frame units)
boundary_points     float32           (S, M, 3)     query points: surface samples + N(0, sigma^2) noise
boundary_udf        float32           (S, M)        exact unsigned distance of each query to the mesh
uniform_points      float32           (U, 3)        query points uniform in the frame box [-0.5, 0.5]^3
uniform_udf         float32           (U,)          exact unsigned distance of each uniform query (far-field
                                                    check of validation and reconstruct; optional share of
                                                    the training queries, ``data.uniform_fraction``);
                                                    U = 0 only in hand-built entries (no far-field check)
surface_points      float32           (P, 3)        dense area-weighted surface samples (evaluation)
surface_fps         float32           (2048, 3)     farthest-point subset of surface_points (metrics)
hull_voxels_packed  uint8             (ceil(R^3/8),) OPTIONAL (completion pairs): the voxel input of the hull
                                                    alone (exterior faces by fullformer.geometry.interior),
                                                    same frame, R and sampling as ``voxels_packed``; only in
                                                    entries of shapes with an interior (fullformer/data/hulls.py)
meta_json           str               ()            JSON: preset parameters, provenance, timing
==================  ================  ============  =====================================================
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from ..fileio import write_json_atomic
from ..frame import FrameTransform
from .npzfile import read_npz, write_npz

SCHEMA_VERSION = 2
SPLITS_FILE = "splits.json"
SPLIT_NAMES = ("train", "val", "test")

# key -> (dtype kind, number of dimensions); strings are stored as 0-d unicode arrays.
_SCHEMA = {
    "schema_version": ("i", 0),
    "model_id": ("U", 0),
    "synset": ("U", 0),
    "preset": ("U", 0),
    "seed": ("i", 0),
    "source_sha256": ("U", 0),
    "frame_center": ("f", 1),
    "frame_scale": ("f", 0),
    "input_points": ("f", 2),
    "voxel_resolution": ("i", 0),
    "voxels_packed": ("u", 1),
    "sigmas": ("f", 1),
    "boundary_points": ("f", 3),
    "boundary_udf": ("f", 2),
    "uniform_points": ("f", 2),
    "uniform_udf": ("f", 1),
    "surface_points": ("f", 2),
    "surface_fps": ("f", 2),
    "meta_json": ("U", 0),
    "hull_voxels_packed": ("u", 1),
}
# Optional keys: absent from older entries and from shapes without them; an entry is valid without them.
OPTIONAL_KEYS = ("hull_voxels_packed",)
CACHE_KEYS = tuple(k for k in _SCHEMA if k not in OPTIONAL_KEYS)


class CacheError(ValueError):
    """A cache entry is unreadable or does not follow the schema; the message names the file."""


@dataclass
class CacheEntry:
    """One preprocessed shape (see the module docstring for units and shapes)."""

    model_id: str
    synset: str
    preset: str
    seed: int
    source_sha256: str
    frame_center: np.ndarray
    frame_scale: float
    input_points: np.ndarray
    voxel_resolution: int
    voxels_packed: np.ndarray
    sigmas: np.ndarray
    boundary_points: np.ndarray
    boundary_udf: np.ndarray
    surface_points: np.ndarray
    surface_fps: np.ndarray
    # defaults only so hand-built entries (tests of other stages) stay short; preprocessing always fills them
    uniform_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.float32))
    uniform_udf: np.ndarray = field(default_factory=lambda: np.zeros((0,), dtype=np.float32))
    hull_voxels_packed: np.ndarray | None = None  # optional (see OPTIONAL_KEYS); None: not stored
    meta: dict = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION

    @property
    def transform(self) -> FrameTransform:
        return FrameTransform(center=np.asarray(self.frame_center, dtype=np.float64), scale=float(self.frame_scale))

    def voxels(self) -> np.ndarray:
        """(R, R, R) bool occupancy grid, indexed [ix, iy, iz]."""
        return unpack_voxels(self.voxels_packed, self.voxel_resolution)


def packed_length(resolution: int) -> int:
    """Bytes of a bit-packed (R, R, R) grid: ceil(R^3 / 8)."""
    return (int(resolution) ** 3 + 7) // 8


def pack_voxels(occupancy: np.ndarray) -> np.ndarray:
    """(R, R, R) bool -> (ceil(R^3 / 8),) uint8, C order."""
    return np.packbits(np.asarray(occupancy, dtype=bool).ravel(order="C"))


def unpack_voxels(packed: np.ndarray, resolution: int) -> np.ndarray:
    """Inverse of :func:`pack_voxels`: -> (R, R, R) bool."""
    n = resolution ** 3
    return np.unpackbits(np.asarray(packed, dtype=np.uint8), count=n).astype(bool).reshape((resolution,) * 3)


def entry_path(cache_dir, model_id: str) -> Path:
    return Path(cache_dir) / f"{model_id}.npz"


def list_entries(cache_dir) -> list[Path]:
    """Sorted entry files of a cache folder. Hidden files are left out: ``.<id>.npz.*`` are temp files of
    atomic writes (a killed run may leave one behind), and pathlib's glob would match them."""
    return sorted(p for p in Path(cache_dir).glob("*.npz") if not p.name.startswith("."))


def remove_stale_temp_files(cache_dir) -> int:
    """Delete temp files a killed writer left in ``cache_dir``; returns how many. Call before a batch starts
    (one batch job writes a cache folder at a time)."""
    n = 0
    for tmp in Path(cache_dir).glob(".*.npz*"):
        if tmp.is_file():
            tmp.unlink()
            n += 1
    return n


def save_entry(path, entry: CacheEntry) -> None:
    """Write ``entry`` to ``path`` atomically (temp file + rename)."""
    arrays = {}
    for f in fields(CacheEntry):
        if f.name == "meta":
            continue
        value = getattr(entry, f.name)
        if value is None and f.name in OPTIONAL_KEYS:
            continue
        kind, _ = _SCHEMA[f.name]
        if kind == "U":
            arrays[f.name] = np.array(str(value))
        elif kind == "i":
            arrays[f.name] = np.array(value, dtype=np.int64 if f.name == "seed" else np.int32)
        elif kind == "u":
            arrays[f.name] = np.asarray(value, dtype=np.uint8)
        elif f.name in ("frame_center", "frame_scale"):
            arrays[f.name] = np.asarray(value, dtype=np.float64)
        else:
            arrays[f.name] = np.asarray(value, dtype=np.float32)
    arrays["meta_json"] = np.array(json.dumps(entry.meta, default=str))
    write_npz(path, arrays)


def load_entry(path, keys=None) -> CacheEntry | dict:
    """Load and validate a cache entry. With ``keys`` (an iterable of key names) return only those, as a dict
    of arrays (fast path for training: npz members are read lazily)."""
    path = Path(path)

    def check_version(data) -> None:
        version = int(data["schema_version"])
        if version != SCHEMA_VERSION:
            raise CacheError(f"{path}: schema version {version}, expected {SCHEMA_VERSION}; re-run prep")

    raw = read_npz(path, CACHE_KEYS, CacheError, "cache entry", keys=keys, optional=OPTIONAL_KEYS,
                   missing=f" (schema v{SCHEMA_VERSION})", check=check_version)
    for k, v in raw.items():
        kind, ndim = _SCHEMA[k]
        if v.ndim != ndim or (kind == "f" and not np.all(np.isfinite(v))):
            raise CacheError(f"{path}: key {k!r} has shape {v.shape} or non-finite values")
    if keys is not None:
        return raw
    r = int(raw["voxel_resolution"])
    if raw["voxels_packed"].shape[0] != packed_length(r):
        raise CacheError(f"{path}: voxels_packed has {raw['voxels_packed'].shape[0]} bytes for R={r}")
    if "hull_voxels_packed" in raw and raw["hull_voxels_packed"].shape != raw["voxels_packed"].shape:
        raise CacheError(f"{path}: hull_voxels_packed has {raw['hull_voxels_packed'].shape[0]} bytes for R={r}")
    s = raw["sigmas"].shape[0]
    if raw["boundary_points"].shape[:1] != (s,) or raw["boundary_udf"].shape != raw["boundary_points"].shape[:2]:
        raise CacheError(f"{path}: boundary arrays do not match sigmas")
    u = raw["uniform_points"]
    if u.shape[1:] != (3,) or raw["uniform_udf"].shape != u.shape[:1]:
        raise CacheError(f"{path}: uniform_points {u.shape} / uniform_udf {raw['uniform_udf'].shape} do not match")
    return CacheEntry(
        model_id=str(raw["model_id"]), synset=str(raw["synset"]), preset=str(raw["preset"]),
        seed=int(raw["seed"]), source_sha256=str(raw["source_sha256"]),
        frame_center=raw["frame_center"], frame_scale=float(raw["frame_scale"]),
        input_points=raw["input_points"], voxel_resolution=r, voxels_packed=raw["voxels_packed"],
        sigmas=raw["sigmas"], boundary_points=raw["boundary_points"], boundary_udf=raw["boundary_udf"],
        surface_points=raw["surface_points"], surface_fps=raw["surface_fps"],
        uniform_points=raw["uniform_points"], uniform_udf=raw["uniform_udf"],
        hull_voxels_packed=raw.get("hull_voxels_packed"),
        meta=json.loads(str(raw["meta_json"])), schema_version=int(raw["schema_version"]),
    )


def entry_status(path, source_sha256: str, preset: str, seed: int | None = None) -> str:
    """'valid', 'missing', or 'stale: <why>' (wrong checksum/preset/seed/schema, unreadable file)."""
    path = Path(path)
    if not path.exists():
        return "missing"
    try:
        head = load_entry(path, keys=("source_sha256", "preset", "seed", "schema_version"))
    except CacheError as exc:
        return f"stale: {exc}"
    if str(head["source_sha256"]) != source_sha256:
        return "stale: source mesh changed"
    if str(head["preset"]) != preset:
        return f"stale: preset {str(head['preset'])!r} != {preset!r}"
    if seed is not None and int(head["seed"]) != seed:
        return f"stale: seed {int(head['seed'])} != {seed}"
    return "valid"


def write_splits(cache_dir, splits: dict) -> None:
    """Write ``CACHE/splits.json``: {"train": [ids], "val": [ids], "test": [ids]} (missing splits = [])."""
    write_json_atomic(Path(cache_dir) / SPLITS_FILE, {k: sorted(splits.get(k, [])) for k in SPLIT_NAMES})


def read_splits(cache_dir) -> dict:
    """Split -> ids of entries present in the cache. Without ``splits.json`` every entry is 'train'."""
    cache_dir = Path(cache_dir)
    present = {p.stem for p in list_entries(cache_dir)}
    path = cache_dir / SPLITS_FILE
    if not path.exists():
        return {"train": sorted(present), "val": [], "test": []}
    splits = json.loads(path.read_text())
    return {k: [i for i in splits.get(k, []) if i in present] for k in SPLIT_NAMES}
