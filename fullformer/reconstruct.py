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

from .cloudio import cloud_to_entry, is_cloud_file, load_cloud
from .config import load_config
from .data.cache import load_entry
from .data.preprocess import PrepConfig, preprocess_mesh
from .decode import decoded_field_options, dense_cloud, mesh_resolution_for, udf_of_voxels
from .device import select_device
from .extract import DEFAULT_METHOD, NDF_KEEP_BELOW, ExtractionGuard
from .farfield import evaluate_far_field
from .fileio import write_json_atomic
from .geometry.sampling import EVAL_CLOUD_POINTS, fps_subset
from .limits import check_point_count, check_seed
from .mesh import NoSurfaceError, estimate_udf_offset, mesh_to_file
from .meshio import write_ply_points
from .metrics.chamfer import CD_VARIANT, chamfer_distance
from .provenance import provenance
from .render import render_side_by_side
from .runs import load_run

logger = logging.getLogger(__name__)

CD_POINTS = EVAL_CLOUD_POINTS


def mesh_path_for(cloud_path) -> Path:
    """The mesh file written next to a cloud: ``<name>.ply`` -> ``<name>.mesh.ply``."""
    p = Path(cloud_path)
    return p.with_name(p.stem + ".mesh.ply")


def picture_path_for(cloud_path) -> Path:
    """The picture of a reconstruction next to its input: ``<name>.ply`` -> ``<name>.png``."""
    return Path(cloud_path).with_suffix(".png")


def load_input(input_path, prep_config: dict | None, model_resolution: int, seed: int = 0,
               cloud_frame: str = "bbox"):
    """-> (CacheEntry, is_mesh). A mesh is preprocessed with ``prep_config`` (the training data's); a point
    cloud (:func:`fullformer.cloudio.is_cloud_file`) is voxelized like the training input
    (:func:`fullformer.cloudio.cloud_to_entry`, ``cloud_frame`` "bbox" or "toolkit") and counts as a mesh
    here (its output goes back to the cloud's units)."""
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
                extraction: str = DEFAULT_METHOD, guard: bool = True, mesh: str | None = None,
                mesh_resolution: int | None = None, picture: bool = True, **extract_kwargs) -> dict:
    """Reconstruct ``input_path`` with the VQUDF run ``run_dir``; write ``out_ply`` (+ ``.json``, + with
    ``picture`` ``<name>.png``: the reconstruction next to its input, + with ``mesh`` ``<name>.mesh.ply`` and
    its ``.mesh.png``).

    Returns dict(chamfer (frame units^2), chamfer_source (source units^2, meshes only), n_points, out_ply,
    far_field (far_false_rate, far_false_share, counts; None without uniform queries), codes_used, frame,
    extraction (dict: method, rounds, kept, dropped per guard reason, guard settings), dropped_outside_frame,
    mesh (the mesh record, or mesh_error), picture, checkpoint_sha256, seconds). extraction: one of
    :data:`fullformer.extract.METHODS`; ``even`` and ``resample`` run with the extraction guard (the input's
    occupancy: points far from every input voxel are dropped; ``guard=False`` turns it off), ``ndf`` without.
    mesh: ``udf`` meshes the decoded field, ``bpa`` / ``poisson`` the dense cloud (:mod:`fullformer.mesh`), in
    the input's frame like the cloud. extract_kwargs go to :func:`fullformer.extract.dense_point_cloud`.
    """
    n_points, seed = check_point_count(n_points), check_seed(seed)
    t0 = time.time()
    dev = select_device(device)
    mesh_resolution = mesh_resolution_for(mesh, mesh_resolution, dev) if mesh else None
    run = load_run(run_dir, "vqudf", dev)
    model = run.model
    entry, is_mesh = load_input(input_path, run.task_state.get("prep_config"), model.input_resolution, seed,
                                cloud_frame=cloud_frame)
    udf_fn, indices = udf_of_voxels(model, entry.voxels(), dev)
    t_enc = time.time()
    # the input's occupancy tells where a surface can be: the guard drops extracted points far from it
    ext_guard = ExtractionGuard(occupancy=entry.voxels()) if guard and extraction != "ndf" else None
    options = decoded_field_options(extraction, {"batch_size": batch_size, **extract_kwargs})
    cloud = dense_cloud(udf_fn, n_points, seed, 0, dev, extraction, options, guard=ext_guard)
    points = cloud.points
    t_ext = time.time()
    far_field = None
    if len(entry.uniform_points):
        far_field = evaluate_far_field(udf_fn, entry.uniform_points, entry.uniform_udf,
                                       threshold=extract_kwargs.get("keep_below", NDF_KEEP_BELOW),
                                       batch_size=batch_size, device=dev)
    if len(points):
        chamfer = chamfer_distance(fps_subset(points, cd_points, seed, pad=False),
                                   fps_subset(entry.surface_points, cd_points, seed, pad=False))
    else:
        logger.warning("%s: empty reconstruction, Chamfer distance undefined", input_path)
        chamfer = math.nan
    transform = entry.transform
    write_ply_points(out_ply, (transform.to_source(points) if is_mesh else points).astype(np.float32))
    png = None
    if picture:
        title = f"{Path(input_path).name}: Chamfer {chamfer:.3g} (squared, frame units)"
        png = str(render_side_by_side({"input": entry.surface_points, "VQUDF reconstruction": points},
                                      picture_path_for(out_ply), title=title))
    mesh_rec = None
    if mesh:
        offset = estimate_udf_offset(udf_fn, points, dev) if mesh == "udf" else 0.0
        try:
            mesh_rec = mesh_to_file(mesh_path_for(out_ply), mesh, udf_fn=udf_fn, points=points,
                                    resolution=mesh_resolution, device=dev,
                                    transform=transform if is_mesh else None,
                                    **({"udf_offset": offset} if mesh == "udf" else {}))
        except NoSurfaceError as exc:   # an undertrained field: say so, keep the cloud
            logger.warning("%s: no mesh: %s", input_path, exc)
            mesh_rec = {"mesh_error": str(exc)}
    result = {
        "input": str(input_path), "out_ply": str(out_ply), "n_points": int(len(points)),
        "chamfer": chamfer, "chamfer_variant": CD_VARIANT, "chamfer_points": cd_points,
        "chamfer_source": chamfer / transform.scale ** 2 if is_mesh else None,
        "frame": "source" if is_mesh else "toolkit", "transform": transform.as_dict(),
        "far_field": far_field, "extraction": cloud.stats, "dropped_outside_frame": cloud.dropped_outside,
        "cloud_input": entry.meta.get("cloud_input"),  # None unless the input was a point cloud (then: vs it)
        "mesh": mesh_rec, "picture": png,
        "codes_used": int(torch.unique(indices).numel()), "checkpoint_sha256": run.sha256, "run_dir": str(run_dir),
        "seconds": {"encode": round(t_enc - t0, 3), "extract": round(t_ext - t_enc, 3),
                    "total": round(time.time() - t0, 3)},
    }
    write_json_atomic(Path(str(out_ply) + ".json"), provenance(None, reconstruct=result, seed=seed))
    return result
