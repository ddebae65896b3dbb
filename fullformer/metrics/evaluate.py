"""`fullformer evaluate`: compare a generated set of point clouds with a reference set.

The job, in three parts: loading both sets (:mod:`.cloudsets`: folders of clouds, preprocessing caches or
array files of other methods, resampled to ``n_points``) -> normalising both in ``frame`` (:mod:`.frames`)
-> computing (:mod:`.scores`: Chamfer matrices gen x ref, gen x gen, ref x ref, the last cached on disk by a
hash of the normalised reference set; MMD / COV / 1-NNA / JSD, + EMD with ``emd=True``, + interior metrics
with ``interior=True``) -> ``out_dir/metrics.json`` (raw, unscaled values; COV and 1-NNA as fractions) and
``out_dir/metrics.md`` (formatting: :mod:`.report`, the paper-style table). The settings and their defaults
are :class:`EvaluateConfig`.

Seeds: with ``seeds=K`` (or a list of seeds) the metrics are computed on K random subsets of the generated set,
each of the reference set's size and drawn without replacement (the common practice of sampling a larger
generated set); ``metrics`` then holds the mean over subsets, ``metrics_std`` the standard deviation and
``per_seed`` every subset's values. The distance matrices are computed once for the whole generated set and
indexed per subset. Without seeds every generated cloud is used once.

Only this module's top imports light modules (no torch): the CLI reads :class:`EvaluateConfig` at start-up.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..fileio import check_writable_space, write_json_atomic, write_text_atomic
from ..geometry.sampling import EVAL_CLOUD_POINTS, resample_cloud  # noqa: F401  resample_cloud: re-exported for callers
from ..limits import check_point_count, check_seed
from .cloudsets import is_array_file, load_cloud_set
from .frames import FRAME_DESCRIPTIONS, FRAMES, apply_frame
from .report import format_report

logger = logging.getLogger(__name__)


@dataclass
class EvaluateConfig:
    """The settings of an evaluation and their defaults: :func:`evaluate` takes them as keyword arguments and
    the `fullformer evaluate` options read their defaults and choices from here."""

    frame: Optional[str] = "none"   # one of FRAMES; None (the CLI without --frame): "none" for folders and
    #                                 caches, refused for array files (they carry no frame)
    n_points: int = EVAL_CLOUD_POINTS  # points per cloud (others are resampled, seeded)
    emd: bool = False               # also MMD / COV / 1-NNA with EMD
    emd_method: str = "auto"        # auto | exact | sinkhorn; auto: exact on CPU, the approximate Sinkhorn on CUDA
    emd_workers: int = -1           # worker processes of the exact EMD (-1: one per CPU core, 1: none)
    seeds: Optional[int] = None     # K generated subsets of the reference size (or a list of seeds); None: all once
    device: str = "auto"            # auto | cpu | cuda | cuda:N
    interior: bool = True           # the interior split and interior metrics
    n_interior: int = 512           # points each interior part is resampled to
    interior_points: int = 65536    # the split runs on each cloud's dense cloud subsampled to this many points
    interior_workers: int = -1      # processes splitting clouds side by side (-1: one per CPU core, 1: none)
    #                                 (interior.RELIABLE_POINTS: where the split is measured to be right)
    split: Optional[str] = None     # cache split(s) to use, e.g. "test" or "test+val"
    cache_dir: Optional[str] = None  # reference-block cache; None: out_dir/../.metric_cache; False disables
    seed: int = 0                   # seed of the resampling and of the subsets
    chunk: Optional[int] = None     # cloud pairs per batched product (None: by memory, see .chamfer)
    backend: str = "auto"           # Chamfer backend: auto | faiss | kdtree | torch; auto: faiss on CPU, torch on CUDA


def evaluate(generated, reference, out_dir, frame: str | None = EvaluateConfig.frame,
             n_points: int = EvaluateConfig.n_points, emd: bool = EvaluateConfig.emd, seeds=EvaluateConfig.seeds,
             device=EvaluateConfig.device, interior: bool = EvaluateConfig.interior,
             split: str | None = EvaluateConfig.split, cache_dir=EvaluateConfig.cache_dir,
             seed: int = EvaluateConfig.seed, emd_method: str = EvaluateConfig.emd_method,
             emd_workers: int = EvaluateConfig.emd_workers, n_interior: int = EvaluateConfig.n_interior,
             interior_points: int = EvaluateConfig.interior_points, chunk: int | None = EvaluateConfig.chunk,
             interior_workers: int = EvaluateConfig.interior_workers,
             backend: str = EvaluateConfig.backend, progress: bool = True, generated_key: str | None = None,
             reference_key: str | None = None) -> dict:
    """Evaluate ``generated`` against ``reference`` (folders, caches or array files, see :mod:`.cloudsets`).

    frame: "none" | "bbox_unit" | "bbox_pm1" (applied to both sets). seeds: None, K, or a list of seeds for
    K generated subsets of the reference size. split: cache split of the reference (and of the generated set
    when it is a cache too). cache_dir: where reference-reference blocks and the reference set's interior
    split are cached (default ``out_dir/../.metric_cache``; False disables). emd_method: "auto" (exact on
    CPU, the APPROXIMATE Sinkhorn on CUDA), "exact" or "sinkhorn"; emd_workers: processes of the exact
    EMD. interior_points: the interior split runs on the dense cloud each file holds (sample ``points``,
    cache ``surface_points``), subsampled to this many points (see :mod:`.interior`). backend: Chamfer backend ("auto": faiss on CPU,
    torch on CUDA; see :mod:`.chamfer`). Returns the dict written to ``out_dir/metrics.json``.

    Either set may be one array file (N, P, 3) as other methods write their samples (``generated_key`` /
    ``reference_key`` pick the npz array or HDF5 dataset). Such a file carries no frame, so ``frame=None``
    (the CLI's default) is refused for it: the caller must say how both sets are normalised.
    """
    from ..device import select_device
    from ..provenance import provenance
    from . import scores
    from .chamfer import CD_VARIANT, pick_backend
    from .jsd import JSD_RESOLUTION

    if frame is None:
        arrays = [str(p) for p in (generated, reference) if is_array_file(p)]
        if arrays:
            # Another method's samples may be in its own frame (DPM: per-shape bbox in [-1, 1]); scoring them
            # against toolkit-frame clouds without saying so would give numbers off by large factors.
            raise ValueError(f"{', '.join(arrays)}: an array of clouds carries no frame; choose --frame: none (both "
                             "sets already in the toolkit frame [-0.5, 0.5]), bbox_unit (each cloud's bbox centred, "
                             "longest side 1) or bbox_pm1 (DPM's shape_bbox, [-1, 1])")
        frame = "none"
    if frame not in FRAMES:
        raise ValueError(f"unknown frame {frame!r}; choose one of {FRAMES}")
    check_point_count(n_points, "--points")  # before any cloud is loaded
    if interior and int(interior_points) < 1:
        raise ValueError(f"interior_points must be >= 1, got {interior_points}")
    check_seed(seed, "--seed")
    t0 = time.time()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    check_writable_space(out_dir)  # a full disk fails now, not after the metrics
    if cache_dir is None:
        cache_dir = out_dir.resolve().parent / ".metric_cache"
    elif cache_dir is False:
        cache_dir = None
    dev = select_device(device or "auto")
    seed_list = scores.seed_list(seeds)

    # loading
    gen_set = load_cloud_set(generated, n_points, seed, split=split, key=generated_key)
    ref_set = load_cloud_set(reference, n_points, seed, split=split, key=reference_key)
    gen = apply_frame(gen_set["clouds"], frame)
    ref = apply_frame(ref_set["clouds"], frame)
    G, R = len(gen), len(ref)
    if G < 2 or R < 2:
        raise ValueError(f"need at least 2 clouds per set (generated {G}, reference {R})")
    logger.info("evaluate: %d generated vs %d reference clouds, %d points, frame %s, device %s",
                G, R, n_points, frame, dev)

    # computing
    cd_kw = dict(device=dev, chunk=chunk, progress=progress, backend=backend)
    blocks, cd_cache, emd_label = scores.distance_blocks(gen, ref, frame, cache_dir, cd_kw, emd, emd_method, dev,
                                                         progress, emd_workers)
    interior_data, interior_failures, split_points = None, [], None
    if interior:
        # split on the loaded clouds (their files' dense clouds are in the same coordinates), before framing
        masks_g, count_g, fail_g = scores.interior_masks(gen_set, interior_points, seed, progress, "interior (gen)",
                                                         interior_workers)
        masks_r, count_r, fail_r = scores.cached_interior_masks(ref_set, interior_points, seed, progress,
                                                                "interior (ref)", cache_dir, interior_workers)
        interior_data = scores.interior_blocks(gen, ref, masks_g, masks_r, n_interior, seed, cd_kw)
        interior_failures = fail_g + fail_r
        split_points = {"generated": int(np.median(count_g)), "reference": int(np.median(count_r))}
    subsets = scores.generated_subsets(G, R, seed, seed_list)
    per_seed = [scores.subset_metrics(sel, gen, ref, blocks, interior_data) for sel in subsets]
    metrics, metrics_std = scores.aggregate(per_seed)

    result = {
        "metrics": metrics,
        "metrics_std": metrics_std if seed_list is not None else None,
        "per_seed": per_seed if seed_list is not None else None,
        "frame": frame,
        "frame_description": FRAME_DESCRIPTIONS[frame],
        "cd_variant": CD_VARIANT,
        "cd_backend": pick_backend(backend, dev),
        "emd_variant": emd_label,
        "jsd_variant": f"base-2 JSD, {JSD_RESOLUTION}^3 grid i/{JSD_RESOLUTION - 1}-0.5 inside radius 0.5, "
                       "nearest grid point, counts pooled per set",
        "one_nna_tie_rule": "self excluded; ties between sets count as misclassified (gen == ref -> 0)",
        "interior_method": scores.interior_method(n_interior) if interior else None,
        "interior_settings": scores.interior_settings() if interior else None,
        "interior_split_points": split_points,  # median points per cloud the split ran on
        "interior_failures": interior_failures,
        "n_points": n_points,
        "n_generated": G,
        "n_reference": R,
        "subset_size": int(len(subsets[0])),
        "seeds": seed_list,
        "resample_seed": seed,
        "generated": {k: gen_set[k] for k in ("source", "kind", "resampled", "failures")},
        "reference": {k: ref_set[k] for k in ("source", "kind", "resampled", "failures")},
        "split": split,
        "device": str(dev),
        "reference_block_cache": cd_cache,
        "seconds": round(time.time() - t0, 3),
        "provenance": provenance(),
    }
    # formatting
    write_json_atomic(out_dir / "metrics.json", result)
    write_text_atomic(out_dir / "metrics.md", format_report(result))
    logger.info("evaluate: wrote %s (%.1f s)", out_dir / "metrics.json", result["seconds"])
    return result
