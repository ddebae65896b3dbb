"""Loading the two cloud sets of `fullformer evaluate` (the job: :mod:`.evaluate`).

A set is a folder of ``.ply`` / ``.npz`` clouds (npz key ``points_2048`` when present, else ``points``; when
both ``x.ply`` and ``x.npz`` exist, as `fullformer sample` writes them, only ``x.npz`` is used; mesh files
``x.mesh.ply`` are skipped), or a preprocessing cache folder (:mod:`fullformer.data.cache`; detected by
``<id>.npz`` entries holding ``surface_fps``; their 2048-point farthest-point subsets are used, restricted to
``split`` from ``splits.json`` when given), or one array file (N, P, 3) as other methods write their samples
(``.npy`` / ``.npz`` / ``.h5``, :func:`fullformer.cloudio.load_cloud_array`). Clouds whose point count
differs from ``n_points`` are resampled (:func:`fullformer.geometry.sampling.resample_cloud`, seed = ``seed``
and the cloud's index in its sorted folder).
"""
from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import numpy as np

from ..data.cache import list_entries
from ..data.npzfile import NPZ_READ_ERRORS
from ..geometry.sampling import EVAL_CLOUD_POINTS, resample_cloud

logger = logging.getLogger(__name__)

CLOUD_SUFFIXES = (".ply", ".npz")


def _is_cache_dir(folder: Path) -> bool:
    # The first readable entry decides: a torn first file (a killed writer) must not turn a cache into a
    # "folder of clouds" whose every entry then fails.
    for p in list_entries(folder)[:16]:
        try:
            with np.load(p) as data:
                return "surface_fps" in data.files
        except NPZ_READ_ERRORS:
            continue
    return False


def is_array_file(path) -> bool:
    """True when ``path`` is one array file of clouds (N, P, 3) (another method's samples), not a folder."""
    from ..cloudio import ARRAY_SUFFIXES

    p = Path(path)
    return p.is_file() and p.suffix.lower() in ARRAY_SUFFIXES


def _load_array_set(path: Path, n_points: int, seed: int, key: str | None) -> dict:
    """One array file (B, P, 3) -> the :func:`load_cloud_set` dict; clouds named ``<stem>[i]``."""
    from ..cloudio import load_cloud_array
    from ..meshio import MeshError

    try:
        arr = load_cloud_array(path, key=key)
    except MeshError as exc:
        raise ValueError(str(exc)) from exc
    resampled = 0
    if arr.shape[1] == 1:
        warnings.warn(f"{path}: clouds of 1 point (resampled to {n_points} copies; their metrics are not "
                      "meaningful)", stacklevel=2)
    if arr.shape[1] != n_points:
        resampled = len(arr)
        arr = np.stack([resample_cloud(c, n_points, np.random.default_rng([seed, i])) for i, c in enumerate(arr)])
    return {"names": [f"{path.stem}[{i}]" for i in range(len(arr))], "clouds": arr.astype(np.float32),
            "source": str(path) + (f":{key}" if key else ""), "kind": "array", "resampled": resampled,
            "failures": [], "files": [None] * len(arr)}


def load_cloud_set(path, n_points: int = EVAL_CLOUD_POINTS, seed: int = 0, split: str | None = None,
                   key: str | None = None) -> dict:
    """Load a set of clouds. Returns {"names": [..], "clouds": (B, n_points, 3) float32, "source": str,
    "kind": "folder"|"cache"|"array", "resampled": int, "failures": [{"file", "error"}], "files": [path of
    each cloud, None for array files]}.

    ``path`` may also be one array file (B, P, 3) (``.npy``, ``.npz``, ``.h5``; ``key``: npz array or HDF5
    dataset, see :func:`fullformer.cloudio.load_cloud_array`). Raises ValueError naming the folder or file
    when it holds no usable cloud."""
    from ..data.cache import CacheError, load_entry, read_splits
    from ..meshio import MeshError, read_points

    folder = Path(path)
    if is_array_file(folder):
        return _load_array_set(folder, n_points, seed, key)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder of point clouds nor an array file (.npy/.npz/.h5 of (N, P, 3))")
    kind = "cache" if _is_cache_dir(folder) else "folder"
    if kind == "cache":
        if split is not None:
            splits = read_splits(folder)
            ids = set()
            for name in split.split("+"):  # "test+val" pools splits (small demo sets)
                if name not in splits:
                    raise ValueError(f"{folder}: unknown split {name!r} (have {sorted(splits)})")
                if not splits[name]:
                    sizes = ", ".join(f"{k} {len(v)}" for k, v in splits.items())
                    listed = (json.loads((folder / "splits.json").read_text()).get(name, [])
                              if (folder / "splits.json").exists() else None)
                    why = ("the cache has no splits.json, so every entry counts as train" if listed is None else
                           f"splits.json lists {len(listed)} {name} ids but none has an entry here (run prep for "
                           f"them)" if listed else
                           f"splits.json lists no {name} ids (too few models were selected for a {name} split; "
                           "`fullformer-curate split` warned)")
                    raise ValueError(f"{folder}: the {name} split is empty (entries per split: {sizes}): {why}; "
                                     f"choose another --split or select more models")
                ids.update(splits[name])
            files = [folder / f"{i}.npz" for i in sorted(ids)]
        else:
            files = list_entries(folder)
    else:
        if split is not None:
            logger.debug("%s is not a preprocessing cache; split %s does not apply to it", folder, split)
        # One cloud per stem: `fullformer sample` writes sample_000.ply (dense) next to sample_000.npz (with
        # its points_2048 subset); the .npz wins.
        by_stem: dict[str, Path] = {}
        for p in sorted(folder.iterdir()):
            # sample_000.mesh.ply is the mesh of sample_000 (`--mesh`), not another cloud
            if (p.is_file() and p.suffix.lower() in CLOUD_SUFFIXES and not p.name.startswith(".")
                    and not p.name.endswith(".mesh.ply")):
                if p.stem not in by_stem or p.suffix.lower() == ".npz":
                    by_stem[p.stem] = p
        files = [by_stem[k] for k in sorted(by_stem)]
    names, clouds, failures, resampled, loaded = [], [], [], 0, files
    files = []  # of the clouds loaded (for load_dense_cloud)
    for index, f in enumerate(loaded):
        try:
            if kind == "cache":
                pts = load_entry(f, keys=("surface_fps",))["surface_fps"]
            elif f.suffix.lower() == ".npz":
                with np.load(f) as data:
                    key = "points_2048" if "points_2048" in data.files else "points"
                    if key not in data.files:
                        raise MeshError(f, f"npz has neither 'points_2048' nor 'points' (keys {data.files})")
                    pts = np.asarray(data[key], dtype=np.float32)
            else:
                pts = read_points(f)
            pts = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
            if len(pts) == 0 or not np.all(np.isfinite(pts)):
                raise MeshError(f, "empty cloud or non-finite coordinates")
        except (MeshError, CacheError, *NPZ_READ_ERRORS) as exc:  # a torn .npz too: skipped, recorded
            logger.warning("skipping %s: %s", f, exc)
            failures.append({"file": str(f), "error": str(exc)})
            continue
        if len(pts) == 1:  # resampling makes n_points copies of it: metrics that mean nothing, said aloud
            warnings.warn(f"{f}: a cloud of 1 point (resampled to {n_points} copies of it; its metrics are not "
                          "meaningful)", stacklevel=2)
        if len(pts) != n_points:
            resampled += 1
            pts = resample_cloud(pts, n_points, np.random.default_rng([seed, index]))
        names.append(f.stem)
        clouds.append(pts)
        files.append(str(f))
    if not clouds:
        raise ValueError(f"{folder}: no usable point clouds (.ply / .npz{' cache entries' if kind == 'cache' else ''}"
                         f"{' in split ' + split if split else ''}; {len(failures)} failed)")
    return {"names": names, "clouds": np.stack(clouds), "source": str(folder), "kind": kind,
            "resampled": resampled, "failures": failures, "files": files}


def load_dense_cloud(file: str | None, kind: str, max_points: int, seed: int = 0) -> np.ndarray | None:
    """The densest cloud a set's file holds, (M, 3) float32 with M <= ``max_points`` (a seeded random subset
    when it holds more), or None when it holds nothing denser than the evaluated cloud (array files).

    Cache entries: ``surface_points``; sample .npz: ``points`` (the dense cloud next to ``points_2048``);
    .ply: the file's points. ``file`` and ``kind`` as :func:`load_cloud_set` returns them ("files", "kind")."""
    from ..data.cache import load_entry
    from ..meshio import read_points

    if file is None or kind == "array":
        return None
    f = Path(file)
    if kind == "cache":
        pts = load_entry(f, keys=("surface_points",))["surface_points"]
    elif f.suffix.lower() == ".npz":
        with np.load(f) as data:
            pts = data["points"] if "points" in data.files else None
        if pts is None:
            return None
    else:
        pts = read_points(f)
    pts = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
    if len(pts) > max_points:
        pts = pts[np.sort(np.random.default_rng([seed, len(pts)]).choice(len(pts), max_points, replace=False))]
    return pts
