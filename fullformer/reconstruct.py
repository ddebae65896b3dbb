"""Reconstruct one shape with a trained VQUDF: input -> voxels -> codes -> UDF -> dense point cloud.

The input is a mesh file (preprocessed exactly like the training data: the preprocessing parameters are read
from the checkpoint) or a cache entry ``.npz``. The cloud is written as PLY in the *input's* frame: source
units for a mesh (via its :class:`~fullformer.frame.FrameTransform`), toolkit frame units for a cache entry.
A JSON sidecar ``OUT.json`` records the settings, the checkpoint hash and versions.

Chamfer distance (``fullformer.metrics.chamfer``: squared distances, sum of the two means) is computed in the
toolkit frame between 2048-point farthest-point subsets of the reconstruction and of the input's dense
surface samples (the metrics' convention); ``chamfer_source`` rescales it to source units for a mesh.

The JSON also holds ``far_field`` (:mod:`fullformer.farfield`): the model's false-surface rate and share on
the entry's uniform queries in the box (exact UDF from preprocessing), and the extraction guard's stats.
"""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np
import torch

from .geometry.sampling import EVAL_CLOUD_POINTS, fps_subset

logger = logging.getLogger(__name__)

CD_POINTS = EVAL_CLOUD_POINTS


def load_input(input_path, prep_config: dict | None, model_resolution: int, seed: int = 0,
               cloud_frame: str = "bbox"):
    """-> (CacheEntry, is_mesh). A mesh is preprocessed with ``prep_config`` (the training data's); a point
    cloud (:func:`fullformer.cloudio.is_cloud_file`) is voxelized like the training input
    (:func:`fullformer.cloudio.cloud_to_entry`, ``cloud_frame`` "bbox" or "toolkit") and counts as a mesh
    here (its output goes back to the cloud's units)."""
    from .cloudio import cloud_to_entry, is_cloud_file, load_cloud
    from .config import load_config
    from .data.cache import load_entry
    from .data.preprocess import PrepConfig, preprocess_mesh

    input_path = Path(input_path)
    if is_cloud_file(input_path):
        if prep_config is None:
            raise ValueError("the checkpoint records no preprocessing config; cannot voxelize a cloud like training")
        prep = load_config(PrepConfig, prep_config)
        entry = cloud_to_entry(load_cloud(input_path), prep, seed=seed, frame=cloud_frame, source=str(input_path))
        is_mesh = True
    elif input_path.suffix.lower() == ".npz":
        entry, is_mesh = load_entry(input_path), False
    else:
        if prep_config is None:
            raise ValueError("the checkpoint records no preprocessing config; pass a cache .npz instead")
        prep = load_config(PrepConfig, prep_config)
        entry, is_mesh = preprocess_mesh(input_path, prep, seed=seed), True
    if entry.voxel_resolution != model_resolution:
        raise ValueError(f"{input_path}: voxel resolution {entry.voxel_resolution}, the model expects "
                         f"{model_resolution}")
    return entry, is_mesh


def reconstruct(run_dir, input_path, out_ply, n_points: int = 100_000, device: str = "auto", seed: int = 0,
                batch_size: int = 50_000, cd_points: int = CD_POINTS, cloud_frame: str = "bbox",
                extraction: str = "default", guard: bool = True, **extract_kwargs) -> dict:
    """Reconstruct ``input_path`` with the VQUDF run ``run_dir``; write ``out_ply`` (+ ``.json``).

    Returns dict(chamfer (frame units^2), chamfer_source (source units^2, meshes only), n_points, out_ply,
    far_field (far_false_rate, far_false_share, counts; None without uniform queries), codes_used, frame,
    extraction (dict: method, rounds, kept, dropped per guard reason, guard settings), checkpoint_sha256,
    seconds). extraction: "default" (toolkit procedure + the extraction guard: input occupancy and slope
    checks, ``guard=False`` turns it off) or "ndf" (NDF's exact procedure, no guard). extract_kwargs go to
    :func:`fullformer.extract.dense_point_cloud` (thresholds, n_seeds, ...).
    """
    from .device import select_device
    from .extract import NDF_KEEP_BELOW, ExtractionGuard, dense_point_cloud, vqudf_udf_fn
    from .fileio import write_json_atomic
    from .meshio import write_ply_points
    from .metrics.chamfer import CD_VARIANT, chamfer_distance
    from .runs import load_vqudf
    from .provenance import provenance
    from .checkpoint import load_checkpoint

    t0 = time.time()
    dev = select_device(device)
    model, cfg, sha = load_vqudf(run_dir, device=dev)
    task_state = load_checkpoint(run_dir, kind="vqudf").get("task_state", {})
    entry, is_mesh = load_input(input_path, task_state.get("prep_config"), model.input_resolution, seed,
                                cloud_frame=cloud_frame)
    voxels = torch.from_numpy(entry.voxels().astype(np.float32))[None].to(dev)
    with torch.no_grad():
        z_q, indices, _, _ = model.quantize(model.encode(voxels))
    t_enc = time.time()
    ext_stats: dict = {}
    # the input's occupancy tells where a surface can be: the guard drops extracted points far from it
    ext_guard = ExtractionGuard(occupancy=entry.voxels()) if guard and extraction == "default" else None
    points = dense_point_cloud(vqudf_udf_fn(model, z_q), n_points=n_points, batch_size=batch_size, seed=seed,
                               device=dev, method=extraction, guard=ext_guard, stats=ext_stats,
                               **extract_kwargs)
    t_ext = time.time()
    far_field = None
    if len(entry.uniform_points):
        from .farfield import evaluate_far_field

        far_field = evaluate_far_field(vqudf_udf_fn(model, z_q), entry.uniform_points, entry.uniform_udf,
                                       threshold=extract_kwargs.get("keep_below", NDF_KEEP_BELOW),
                                       batch_size=batch_size, device=dev)
    if len(points):
        chamfer = chamfer_distance(fps_subset(points, cd_points, seed, pad=False),
                                   fps_subset(entry.surface_points, cd_points, seed, pad=False))
    else:
        logger.warning("%s: empty reconstruction, Chamfer distance undefined", input_path)
        chamfer = math.nan
    transform = entry.transform
    out_points = transform.to_source(points) if is_mesh else points
    write_ply_points(out_ply, out_points.astype(np.float32))
    result = {
        "input": str(input_path), "out_ply": str(out_ply), "n_points": int(len(points)),
        "chamfer": chamfer, "chamfer_variant": CD_VARIANT, "chamfer_points": cd_points,
        "chamfer_source": chamfer / transform.scale ** 2 if is_mesh else None,
        "frame": "source" if is_mesh else "toolkit", "transform": transform.as_dict(),
        "far_field": far_field, "extraction": ext_stats,
        "cloud_input": entry.meta.get("cloud_input"),  # None unless the input was a point cloud (then: vs it)
        "codes_used": int(torch.unique(indices).numel()), "checkpoint_sha256": sha, "run_dir": str(run_dir),
        "seconds": {"encode": round(t_enc - t0, 3), "extract": round(t_ext - t_enc, 3),
                    "total": round(time.time() - t0, 3)},
    }
    write_json_atomic(Path(str(out_ply) + ".json"), provenance(None, reconstruct=result, seed=seed))
    return result
