"""Export a preprocessing cache in the layouts the point-cloud baselines' ShapeNet loaders read.

``fullformer-prep export --cache CACHE --format pointflow|dpm --out DIR`` (docs/reference.md, "Baseline data layouts"):

==========  =======================================================================================================
format      what is written (coordinates in the toolkit frame: mesh bbox centred, longest side 1, [-0.5, 0.5]^3)
==========  =======================================================================================================
pointflow   ``DIR/<synset>/<train|val|test>/<model_id>.npy``, one float32 array (15000, 3) of surface points per
            shape (PointFlow's ``ShapeNetCore.v2.PC15k`` layout; LION and PVD read the same). Point it at DIR as
            its ``--data_dir``.
dpm         ``DIR/shapenet.hdf5`` with ``f[<synset>][<train|val|test>]`` float32 (B, 2048, 3) (the 2048-point
            farthest-point subsets ``surface_fps``), the file DPM's ``ShapeNetCore`` dataset opens.
==========  =======================================================================================================

Both also get ``DIR/export.json`` (ids per split and synset, cache, counts, resampling) and ``DIR/NORMALISATION.md``
(what the baselines' loaders do to these coordinates on load, so their numbers can be put next to ours).

Splits come from :func:`fullformer.data.cache.read_splits` (``CACHE/splits.json``; without it every entry is
``train``). Points are surface samples of the preprocessed mesh: a shape with more than the format's point count
is subsampled (seeded, without replacement); one with fewer is topped up with a seeded draw with replacement,
and the number of such shapes is recorded.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from fullformer.data.cache import CacheError, entry_path, load_entry, read_splits
from fullformer.fileio import atomic_path, write_json_atomic, write_text_atomic
from fullformer.metrics.evaluate import resample_cloud

logger = logging.getLogger(__name__)

FORMATS = ("pointflow", "dpm")
POINTFLOW_POINTS = 15000
DPM_POINTS = 2048
DPM_FILE = "shapenet.hdf5"

NORMALISATION_NOTE = """# Normalisation of this export

The coordinates are in the FullFormer toolkit frame: each shape's *mesh* bounding box is centred at the origin
and scaled so its longest side is 1 (points in [-0.5, 0.5]^3, y up, as ShapeNetCore v2 orients cars).
The baselines normalise again when they load:

- **PointFlow** (`ShapeNet15kPointClouds`): by default (`normalize_per_shape=False`) it subtracts the mean of
  all training points and divides by their global standard deviation (one scalar, or per axis with
  `normalize_std_per_axis`), and undoes it before its own evaluation; with `normalize_per_shape=True` each
  shape is centred and scaled by its own std. LION and PVD follow PointFlow.
- **DPM** (`ShapeNetCore(path, cates, split, scale_mode)`): `scale_mode=None` keeps these coordinates;
  `shape_unit` centres each cloud on its mean and divides by its std; `shape_bbox` centres its bbox and divides
  by half the longest side ([-1, 1]); `global_unit` uses the whole split's mean and std. DPM shuffles each split
  with seed 2020.

To score their samples in the same frame as FullFormer's, de-normalise them as their loaders allow (or
train with DPM's `scale_mode=None`), then run
`fullformer evaluate --generated samples.npy --reference CACHE --split test --frame none`;
if their samples stay in a per-shape frame, use `--frame bbox_unit` (or `bbox_pm1` for DPM's `shape_bbox`) so
both sets are normalised the same way, and say so next to the numbers.
"""


def _collect(cache_dir: Path, splits_wanted) -> list[dict]:
    """[{id, split, path}] for every entry of the wanted splits, sorted by split then id."""
    splits = read_splits(cache_dir)
    rows = []
    for split in splits_wanted:
        for model_id in sorted(splits.get(split, [])):
            rows.append({"id": model_id, "split": split, "path": entry_path(cache_dir, model_id)})
    return rows


def export_cache(cache_dir, fmt: str, out_dir, splits=("train", "val", "test"), seed: int = 0,
                 n_points: int | None = None) -> dict:
    """Write the entries of ``cache_dir`` in ``fmt`` (``pointflow`` or ``dpm``) under ``out_dir``.

    n_points: points per shape (default 15000 for PointFlow, 2048 for DPM). seed: subsampling seed (per shape:
    ``[seed, index]``). Returns the summary written to ``out_dir/export.json``. Raises ValueError when the
    cache holds no entry of the wanted splits, CacheError naming the entry when one is unreadable.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose one of {FORMATS}")
    t0 = time.perf_counter()
    cache_dir, out_dir = Path(cache_dir), Path(out_dir)
    if not cache_dir.is_dir():
        raise ValueError(f"{cache_dir}: no such cache folder")
    n_points = n_points or (POINTFLOW_POINTS if fmt == "pointflow" else DPM_POINTS)
    rows = _collect(cache_dir, splits)
    if not rows:
        raise ValueError(f"{cache_dir}: no cache entries in splits {list(splits)} (see {cache_dir}/splits.json)")
    # DPM's arrays are the metric subsets (surface_fps); PointFlow's 15k clouds come from the dense samples.
    key = "surface_points" if fmt == "pointflow" else "surface_fps"
    out_dir.mkdir(parents=True, exist_ok=True)
    per_split: dict[str, dict[str, list]] = {}
    clouds: dict[tuple[str, str], list[np.ndarray]] = {}
    topped_up = subsampled = 0
    for index, row in enumerate(rows):
        data = load_entry(row["path"], keys=(key, "synset"))
        pts = np.asarray(data[key], dtype=np.float32)
        if len(pts) < n_points:
            topped_up += 1
        elif len(pts) > n_points:
            subsampled += 1
        pts = resample_cloud(pts, n_points, np.random.default_rng([seed, index]))
        synset = str(data["synset"]) or "unknown"
        per_split.setdefault(synset, {}).setdefault(row["split"], []).append(row["id"])
        if fmt == "pointflow":
            target = out_dir / synset / row["split"] / f"{row['id']}.npy"
            target.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(target, suffix=".npy") as tmp:
                with open(tmp, "wb") as fh:
                    np.save(fh, pts)
        else:
            clouds.setdefault((synset, row["split"]), []).append(pts)
    files = []
    if fmt == "dpm":
        import h5py

        target = out_dir / DPM_FILE
        with atomic_path(target, suffix=".hdf5") as tmp:
            with h5py.File(tmp, "w") as f:
                for (synset, split), arrs in sorted(clouds.items()):
                    f.create_dataset(f"{synset}/{split}", data=np.stack(arrs).astype(np.float32))
        files.append(str(target))
    if topped_up:
        logger.warning("%d shapes had fewer than %d %s and were topped up with repeated points", topped_up,
                       n_points, key)
    summary = {
        "format": fmt, "cache": str(cache_dir), "out_dir": str(out_dir), "n_points": n_points, "source_key": key,
        "frame": "toolkit (mesh bbox centred, longest side 1, [-0.5, 0.5]^3)", "seed": seed,
        "n_shapes": len(rows), "subsampled": subsampled, "topped_up_with_replacement": topped_up,
        "ids": per_split, "files": files or None, "seconds": round(time.perf_counter() - t0, 3),
    }
    write_text_atomic(out_dir / "NORMALISATION.md", NORMALISATION_NOTE)
    write_json_atomic(out_dir / "export.json", summary)
    return summary


__all__ = ["FORMATS", "export_cache", "CacheError"]
