"""Torch dataset over a preprocessing cache: voxel input + a fresh mix of UDF query points per item.

    ds = UDFDataset("cache/", split="train", n_points=50000)
    ds.set_epoch(epoch)            # new query points every epoch, reproducible from (seed, epoch, index)
    item = ds[0]
    item["voxels"]   # (R, R, R) float32 in {0, 1}, indexed [ix, iy, iz]
    item["points"]   # (M, 3) float32 query points, frame units
    item["udf"]      # (M,) float32 exact unsigned distance, frame units
    item["model_id"] # str
    item["far_points"], item["far_udf"]  # (F, 3), (F,) only with n_far_points=F > 0: the first F cached
                                         # uniform queries and their exact UDF (fixed: the far-field check)
    item["input_points"]  # (N, 3) float32 only with input_points=True: the surface points that made the
                          # voxel input (a point encoder's input); N = the fewest any entry of the set holds

The M query points are drawn from the cached boundary samples, ``round(M * (1 - u) * fraction)`` from each
sigma (``sigma_fractions``; NDF's mix: 1% sigma 0.08, 49% sigma 0.02, 50% sigma 0.003) and ``round(M * u)``
from the cached uniform queries in the box (``uniform_fraction`` u, 0 in NDF), without replacement while a
source has enough samples. They come grouped by source, sigmas first in the cache's order, then uniform (the
loss sums over points, so order does not matter). Every entry's header is checked when the dataset is built, so a bad file fails before training
starts with a :class:`~fullformer.data.cache.CacheError` naming it.
"""
from __future__ import annotations

import logging
import zipfile
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from .cache import (
    CACHE_KEYS,
    SCHEMA_VERSION,
    CacheError,
    entry_path,
    load_entry,
    packed_length,
    read_splits,
    unpack_voxels,
)

logger = logging.getLogger(__name__)

ITEM_KEYS = ("voxels_packed", "voxel_resolution", "boundary_points", "boundary_udf", "model_id")
UNIFORM_KEYS = ("uniform_points", "uniform_udf")
NDF_SIGMA_FRACTIONS = (0.01, 0.49, 0.5)   # NDF's share per sigma (0.08, 0.02, 0.003)


def split_counts(n_points: int, fractions) -> np.ndarray:
    """Points per sigma: (S,) int64 summing to ``n_points`` (largest-remainder rounding of n * fraction)."""
    f = np.asarray(fractions, dtype=np.float64)
    if f.ndim != 1 or len(f) == 0 or np.any(f < 0) or f.sum() <= 0:
        raise ValueError(f"sigma fractions must be non-negative with a positive sum, got {fractions}")
    exact = n_points * f / f.sum()
    counts = np.floor(exact).astype(np.int64)
    remainder = n_points - counts.sum()
    counts[np.argsort(-(exact - counts), kind="stable")[:remainder]] += 1
    return counts


def read_entry_header(path) -> dict:
    """{key: (shape, dtype)} of a cache entry's arrays, read from the .npy headers only (no array data)."""
    path = Path(path)
    header = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for name in zf.namelist():
                with zf.open(name) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
                header[name.removesuffix(".npy")] = (tuple(shape), dtype)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise CacheError(f"{path}: unreadable cache entry ({type(exc).__name__}: {exc})") from exc
    return header


class UDFDataset(Dataset):
    """Items of one split of a cache folder (see the module docstring for the item layout).

    cache_dir: folder of ``<id>.npz`` entries + ``splits.json``; split: train | val | test | all;
    n_points: M query points per item; sigma_fractions: share of each cached sigma (must match the number of
    sigmas in the cache); uniform_fraction: share of the M drawn from the uniform queries in the box;
    n_far_points: up to F fixed uniform queries added per item for the far-field check (0: none; fewer, with
    a warning, when an entry holds fewer; ``self.n_far_points`` is the count used); input_points: add each
    entry's input surface points (the first ``self.n_input_points``, the smallest count in the set, so items
    stack into batches); seed: base seed of the per-item sampling; ids: explicit model ids (overrides split).
    """

    def __init__(self, cache_dir, split: str = "train", n_points: int = 50000,
                 sigma_fractions=NDF_SIGMA_FRACTIONS, seed: int = 0, ids=None, uniform_fraction: float = 0.0,
                 n_far_points: int = 0, input_points: bool = False):
        self.cache_dir = Path(cache_dir)
        if not self.cache_dir.is_dir():
            raise CacheError(f"{self.cache_dir}: cache folder not found")
        if ids is None:
            splits = read_splits(self.cache_dir)
            if split == "all":
                ids = sorted(set().union(*splits.values()))
            elif split in splits:
                ids = splits[split]
            else:
                raise ValueError(f"split must be one of {tuple(splits) + ('all',)}, got {split!r}")
        self.ids = list(ids)
        if not self.ids:
            raise CacheError(f"{self.cache_dir}: no cache entries for split {split!r} (run fullformer-prep sample-udf)")
        if n_points < 1:
            raise ValueError(f"n_points must be >= 1, got {n_points}")
        self.split = split
        self.n_points = int(n_points)
        self.sigma_fractions = tuple(float(f) for f in sigma_fractions)
        self.uniform_fraction = float(uniform_fraction)
        if not 0.0 <= self.uniform_fraction <= 1.0:
            raise ValueError(f"uniform_fraction must be in [0, 1], got {uniform_fraction}")
        self.with_input_points = bool(input_points)
        self.n_input_points = 0
        self.n_far_points = int(n_far_points)
        if self.n_far_points < 0:
            raise ValueError(f"n_far_points must be >= 0, got {n_far_points}")
        split_counts(1, self.sigma_fractions)  # validates the fractions (non-negative, positive sum)
        f = np.asarray(self.sigma_fractions) / sum(self.sigma_fractions)
        # (S + 1,) points per source: the S sigmas, then the uniform queries
        self.counts = split_counts(self.n_points, [*(f * (1.0 - self.uniform_fraction)), self.uniform_fraction])
        self.seed = int(seed)
        self.epoch = 0
        self.paths = [entry_path(self.cache_dir, i) for i in self.ids]
        self.voxel_resolution, self.sigmas = self._validate_all()

    def _validate_all(self):
        """Check every entry's keys, schema version and shapes (headers only, fast); returns (R, sigmas)."""
        resolution, sigmas, first, min_uniform, min_input = None, None, None, None, None
        for path in self.paths:
            if not path.is_file():
                raise CacheError(f"{path}: cache entry listed in splits.json is missing")
            header = read_entry_header(path)
            missing = [k for k in CACHE_KEYS if k not in header]
            if missing:
                raise CacheError(f"{path}: missing keys {missing} (schema v{SCHEMA_VERSION})")
            small = load_entry(path, keys=("schema_version", "voxel_resolution", "sigmas"))  # checks version
            r = int(small["voxel_resolution"])
            s = len(small["sigmas"])
            bp, bu, vp = header["boundary_points"][0], header["boundary_udf"][0], header["voxels_packed"][0]
            if len(bp) != 3 or bp[0] != s or bp[2] != 3 or bu != bp[:2] or bp[1] < 1:
                raise CacheError(f"{path}: boundary_points {bp} / boundary_udf {bu} do not match {s} sigmas")
            n_uniform = int(header["uniform_points"][0][0])
            if self.uniform_fraction > 0 and n_uniform == 0:
                raise CacheError(f"{path}: no uniform queries (uniform_points is empty) but uniform_fraction="
                                 f"{self.uniform_fraction}; re-run prep (schema v{SCHEMA_VERSION}, n_uniform > 0)")
            min_uniform = n_uniform if min_uniform is None else min(min_uniform, n_uniform)
            n_input = int(header["input_points"][0][0])
            if self.with_input_points and n_input == 0:
                raise CacheError(f"{path}: no input_points, but the model reads the input's surface points")
            min_input = n_input if min_input is None else min(min_input, n_input)
            if vp != (packed_length(r),):
                raise CacheError(f"{path}: voxels_packed has shape {vp}, expected ({packed_length(r)},) for R={r}")
            if s != len(self.sigma_fractions):
                raise CacheError(f"{path}: {s} sigmas {small['sigmas'].tolist()} but sigma_fractions has "
                                 f"{len(self.sigma_fractions)} values {self.sigma_fractions}")
            if resolution is None:
                resolution, sigmas, first = r, small["sigmas"].copy(), path
            elif r != resolution or not np.allclose(small["sigmas"], sigmas):
                raise CacheError(f"{path}: R={r}, sigmas {small['sigmas'].tolist()} differ from {first} "
                                 f"(R={resolution}, sigmas {sigmas.tolist()}): mixed presets in one split")
        if self.n_far_points > (min_uniform or 0):
            # up to n_far_points: every item needs the same count (batches), so the smallest entry decides
            logger.warning("%s: far-field check on %d uniform queries per shape (asked %d; the cache has no more)",
                           self.cache_dir, min_uniform or 0, self.n_far_points)
            self.n_far_points = int(min_uniform or 0)
        if self.with_input_points:
            self.n_input_points = int(min_input)
        return resolution, sigmas

    def set_epoch(self, epoch: int) -> None:
        """Choose the epoch whose query-point draw ``__getitem__`` returns (call before each epoch)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index: int) -> dict:
        with_uniform = self.counts[-1] > 0 or self.n_far_points > 0
        keys = ITEM_KEYS + (UNIFORM_KEYS if with_uniform else ()) + (("input_points",) if self.with_input_points else ())
        data = load_entry(self.paths[index], keys=keys)
        rng = np.random.default_rng([self.seed, self.epoch, int(index)])
        sources = [(data["boundary_points"][s], data["boundary_udf"][s]) for s in range(len(self.counts) - 1)]
        if self.counts[-1] > 0:
            sources.append((data["uniform_points"], data["uniform_udf"]))
        points, udf = [], []
        for (src_points, src_udf), k in zip(sources, self.counts):
            available = src_points.shape[0]
            pick = rng.choice(available, size=int(k), replace=bool(k > available))
            points.append(src_points[pick])
            udf.append(src_udf[pick])
        voxels = unpack_voxels(data["voxels_packed"], int(data["voxel_resolution"]))
        item = {
            "voxels": torch.from_numpy(voxels.astype(np.float32)),
            "points": torch.from_numpy(np.concatenate(points).astype(np.float32, copy=False)),
            "udf": torch.from_numpy(np.concatenate(udf).astype(np.float32, copy=False)),
            "model_id": str(data["model_id"]),
        }
        if self.with_input_points:
            item["input_points"] = torch.from_numpy(data["input_points"][:self.n_input_points].astype(np.float32))
        if self.n_far_points:
            item["far_points"] = torch.from_numpy(data["uniform_points"][:self.n_far_points].astype(np.float32))
            item["far_udf"] = torch.from_numpy(data["uniform_udf"][:self.n_far_points].astype(np.float32))
        return item
