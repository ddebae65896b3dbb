"""`fullformer complete`: fill a hull-only shape (a car with nothing inside) with an interior that fits it.

Per hull (a mesh file, or a cache ``.npz``: its ``hull_voxels_packed`` when stored, else its voxel input):

1. the hull -> toolkit frame (bbox-centred, longest side 1: a hull bounds its car, so the car's frame) ->
   ``n_input_points`` area-weighted samples (the VQUDF's preprocessing preset) -> voxel input ->
   the frozen VQUDF's codes (the hull tokens);
2. the completion transformer (:mod:`fullformer.models.completion`) draws ``n`` full-shape code sequences
   given the whole hull (completion ``i`` uses the random stream ``(seed, i)``, :mod:`fullformer.generate`);
3. each -> :mod:`fullformer.decode` (as ``fullformer sample``), the cloud kept inside the hull's box
   (:func:`hull_box_test`; dropped points are topped up), split into exterior / interior points
   (:func:`fullformer.metrics.interior.interior_mask`), and scored against the input hull.

Outputs in ``OUT``::

    completion_000.ply / .npz   dense cloud (frame units); npz: points, points_2048, interior_2048 (bool),
                                tokens, hull_tokens, index, seed
    completion_000.png          preview of the completion: iso view + a cut-away showing the interior (Blender),
                                or front / side / top / iso + cut-away (matplotlib); ``preview_engine`` as in
                                ``fullformer sample`` (auto | blender | matplotlib | none)
    completion_000.hull.png     the input hull next to the completion (matplotlib; not with engine none)
    completion_000.mesh.ply     with ``mesh``: triangle mesh (frame units; :mod:`fullformer.mesh`) + .mesh.png
    completion_000.json         the completion's record, written last: how well the hull was kept (units:
                                frame units, squared for Chamfer), timings, previews
    completion.json             settings, checkpoints + sha256s, all per-shape records, previews, provenance

Files and resume as in ``fullformer sample`` (:mod:`fullformer.decode`): a killed run redoes only the
completion it was writing; one writer per folder.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from .data.cache import CacheError, load_entry, unpack_voxels
from .data.hulls import hull_rng, hull_voxels
from .data.tokens import grid_to_sequence
from .decode import decode_codes, decoded_field_options, dense_cloud, make_previews, mesh_resolution_for, \
    read_record, shape_done, udf_of_codes, write_shape
from .device import amp_dtype, select_device
from .extract import METHODS, vqudf_udf_fn
from .fileio import file_sha256, write_json_atomic
from .frame import FRAME_DESCRIPTION, FRAME_HALF_EXTENT, grid_node_coords, inside_frame, normalize_mesh
from .generate import SamplingSettings, generate
from .geometry.sampling import EVAL_CLOUD_POINTS, SurfaceSampler, fps_subset
from .limits import check_point_count, check_seed
from .meshio import MeshError, load_mesh
from .metrics.chamfer import chamfer_distance
from .metrics.interior import interior_mask
from .provenance import provenance
from .render import render_side_by_side
from .render_blender import PREVIEW_ENGINES, PREVIEW_RESOLUTION, check_engine
from .runlock import run_lock
from .runs import load_run
from .sample import check_compatible, check_settings
from .sample_config import SampleConfig  # the sampling defaults (shared with `fullformer sample`)

logger = logging.getLogger(__name__)

SUMMARY_FILE = "completion.json"
N_EVAL = EVAL_CLOUD_POINTS  # points of the scored subset and of the hull surface samples
DEFAULT_INPUT_POINTS = 3000
HULL_STREAM = 1 << 30  # extraction stream of the hull's own decoding (completions use 0 .. n-1)


class CompletionError(ValueError):
    """Bad hull input or checkpoints that do not fit together; the message names the file."""


def completion_name(i: int) -> str:
    return f"completion_{i:03d}"


def hull_input(hull_path, resolution: int, n_input_points: int, seed: int = 0):
    """A hull file -> (voxels (R, R, R) bool, hull surface samples (N_EVAL, 3) frame units or None).

    ``.npz``: a cache entry (its stored hull input, else its voxel input; surface samples: none for a stored
    hull, else its ``surface_fps``). A mesh (any format :func:`fullformer.meshio.load_mesh` reads): every face is
    hull."""
    path = Path(hull_path)
    if path.suffix.lower() == ".npz":
        try:
            entry = load_entry(path)
        except CacheError as exc:
            raise CompletionError(str(exc)) from exc
        if entry.voxel_resolution != resolution:
            raise CompletionError(f"{path}: voxel resolution {entry.voxel_resolution}, the VQUDF expects {resolution}")
        if entry.hull_voxels_packed is not None:
            return unpack_voxels(entry.hull_voxels_packed, resolution), None
        return entry.voxels(), np.asarray(entry.surface_fps, dtype=np.float32)
    try:
        mesh, _ = normalize_mesh(load_mesh(path))
    except (MeshError, ValueError) as exc:
        raise CompletionError(f"{path}: not a usable hull mesh ({exc})") from exc
    vertices, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    packed = hull_voxels(vertices, faces, np.zeros(len(faces), bool), n_input_points, resolution,
                         hull_rng(seed, path.stem))
    surface = SurfaceSampler(vertices, faces).sample(N_EVAL, np.random.default_rng([int(seed), 2])).astype(np.float32)
    return unpack_voxels(packed, resolution), surface


def hull_box_test(voxels: np.ndarray, margin_cells: float = 2.0):
    """The hull's voxel input (R, R, R) bool -> a test (P, 3) frame points -> (P,) bool: inside the box of the
    occupied nodes, grown by ``margin_cells`` grid cells (frame units: margin_cells / (R - 1)).

    Why: a hull bounds its car, so a completion has no surface outside the hull's box; points there come from a
    false far field of the decoded codes, and dropping them lets extraction top up inside instead.
    The reconstruction's occupancy guard would drop the cabin (it lies away from every hull voxel), the box
    does not."""
    occupied = np.argwhere(np.asarray(voxels, bool))
    res = voxels.shape[0]
    if len(occupied) == 0:  # no hull voxel: only the frame bounds the shape
        return inside_frame
    nodes = grid_node_coords(res)
    pad = margin_cells / (res - 1)
    lo = np.maximum(nodes[occupied.min(axis=0)] - pad, -FRAME_HALF_EXTENT)
    hi = np.minimum(nodes[occupied.max(axis=0)] + pad, FRAME_HALF_EXTENT)
    return lambda p: np.all((np.asarray(p) >= lo) & (np.asarray(p) <= hi), axis=-1)


def hull_scores(points: np.ndarray, hull_points: np.ndarray | None, interior: np.ndarray | None = None) -> dict:
    """How well a completion (N, 3) kept the hull (M, 3) and how much interior it made.

    n_points_scored: N; interior_fraction: share of the points that are interior (visibility, metrics/interior.py).
    hull_chamfer: Chamfer (squared, sum of means; frame units^2) between the completion's exterior points
    and the hull; hull_to_completion: mean distance from a hull point to the completion (frame units).
    interior: the (N,) interior mask of ``points`` when already computed."""
    out = {"n_points_scored": int(len(points))}
    if len(points) == 0:
        return {**out, "interior_fraction": None, "hull_chamfer": None, "hull_to_completion": None}
    interior = interior_mask(points) if interior is None else np.asarray(interior, bool)
    out["interior_fraction"] = float(interior.mean())
    if hull_points is not None and len(hull_points):
        exterior = points[~interior] if (~interior).any() else points
        out["hull_chamfer"] = chamfer_distance(exterior, hull_points)
        out["hull_to_completion"] = float(cKDTree(points).query(hull_points)[0].mean())
    return out


def complete_hull(vqudf_run, completion_run, hull_path, n: int, out_dir, seed: int = SampleConfig.seed,
                  n_points: int = SampleConfig.n_points, temperature: float = SampleConfig.temperature,
                  top_k: int | None = SampleConfig.top_k, top_p: float | None = SampleConfig.top_p,
                  batch_size: int = SampleConfig.batch_size, device: str = SampleConfig.device,
                  amp: str = SampleConfig.amp, progress: bool = True, extraction: str = SampleConfig.extraction,
                  extract_options: dict | None = None, mesh: str | None = SampleConfig.mesh,
                  mesh_resolution: int | None = SampleConfig.mesh_resolution,
                  preview_engine: str = SampleConfig.preview_engine, preview_resolution=PREVIEW_RESOLUTION) -> dict:
    """Write ``n`` completions of the hull ``hull_path`` into ``out_dir`` (module docstring); returns the
    completion.json dict. Raises CompletionError / SampleError / CheckpointError / RunLockedError with the
    file named. Resumes like `sample`: a completion whose record and files exist is kept, a folder made with
    other settings is refused. extraction / extract_options / mesh / mesh_resolution / preview_engine /
    preview_resolution: as :func:`fullformer.sample.sample_shapes`."""
    if int(n) != n or n < 1:
        raise CompletionError(f"n must be an integer >= 1, got {n}")
    n_points, seed = check_point_count(n_points), check_seed(seed)
    if not Path(hull_path).is_file():
        raise CompletionError(f"{hull_path}: hull file not found")
    if extraction not in METHODS:
        raise ValueError(f"extraction must be one of {METHODS}, got {extraction!r}")
    check_engine(preview_engine, PREVIEW_ENGINES)
    settings = SamplingSettings(temperature=temperature, top_k=top_k or None, top_p=top_p)
    settings.check()
    dev = select_device(device)
    mesh_resolution = mesh_resolution_for(mesh, mesh_resolution, dev)
    vq, comp = load_run(vqudf_run, "vqudf", dev), load_run(completion_run, "completion", dev)
    check_compatible(vq, comp)
    vqudf = vq.model
    n_input = int((vq.task_state.get("prep_config") or {}).get("n_input_points", DEFAULT_INPUT_POINTS))
    out_dir = Path(out_dir)
    run_settings = {"hull": str(hull_path), "hull_sha256": file_sha256(hull_path), "seed": int(seed),
                    "n_points": int(n_points), "temperature": float(temperature), "top_k": settings.top_k,
                    "top_p": top_p, "extraction": extraction, "extract_options": extract_options or {},
                    "mesh": {"method": mesh, "resolution": mesh_resolution} if mesh else None,
                    "vqudf_sha256": vq.sha256, "completion_sha256": comp.sha256}
    with run_lock(out_dir, "fullformer complete"):
        old = check_settings(out_dir / SUMMARY_FILE, run_settings)
        t0 = time.time()
        voxels, hull_points = hull_input(hull_path, int(vqudf.input_resolution), n_input, seed)
        with torch.no_grad():
            x = torch.from_numpy(voxels.astype(np.float32))[None].to(dev)
            z_q_hull, hull_idx, _, _ = vqudf.quantize(vqudf.encode(x))
        hull_codes = grid_to_sequence(hull_idx)  # (1, K^3)
        in_hull_box = hull_box_test(voxels)
        if hull_points is None:  # a stored hull input only: its own decoding stands in for the hull surface
            hull_cloud = dense_cloud(vqudf_udf_fn(vqudf, z_q_hull), 4 * N_EVAL, seed, HULL_STREAM, dev, extraction,
                                     decoded_field_options(extraction, extract_options), inside=in_hull_box)
            hull_points = fps_subset(hull_cloud.points, N_EVAL).astype(np.float32)
        todo = [i for i in range(n) if not shape_done(out_dir, completion_name(i), mesh=bool(mesh))]
        logger.info("completing %s: %d of %d completions to make (%d done)", hull_path, len(todo), n, n - len(todo))
        codes = np.zeros((0, hull_codes.shape[1]), np.int64)
        end_prob = []
        if todo:
            bound = comp.model.bind(hull_codes.to(dev))
            codes_t, stats = generate(bound, len(todo), seed=seed, settings=settings, batch_size=batch_size,
                                      indices=todo, return_stats=True, amp=amp_dtype(dev, amp), progress=progress)
            codes, end_prob = codes_t.numpy(), stats["end_prob"]
        t_tokens = time.time() - t0
        hull_tokens = hull_codes[0].cpu().numpy().astype(np.int32)
        clouds = decode_codes(vqudf, codes, n_points, seed, todo, dev, extraction, extract_options, inside=in_hull_box)
        for j, (i, cloud) in enumerate(zip(todo, clouds)):
            fps = fps_subset(cloud.points, N_EVAL).astype(np.float32)
            interior = interior_mask(fps) if len(fps) else np.zeros(0, bool)
            scores = hull_scores(fps, hull_points, interior)
            tokens = codes[j].astype(np.int32)
            name = completion_name(i)
            if preview_engine != "none":  # the hull next to the completion; made before the record (its file)
                render_side_by_side({"input hull": hull_points, name: cloud.points}, out_dir / f"{name}.hull.png",
                                    title=f"{Path(hull_path).name} -> {name} "
                                          f"(interior {scores['interior_fraction'] or 0:.2f})")
            write_shape(out_dir, name, cloud.points,
                        arrays={"interior_2048": interior, "tokens": tokens, "hull_tokens": hull_tokens,
                                "index": np.int64(i), "seed": np.int64(seed)},
                        record={"index": i, **scores, "end_prob": float(end_prob[j]),
                                "codes_kept_from_hull": float((tokens == hull_tokens).mean()),
                                "dropped_outside_hull_box": cloud.dropped_outside,
                                "seconds_extract": round(cloud.seconds, 3)},
                        mesh=mesh, udf_fn=udf_of_codes(vqudf, tokens, dev) if mesh else None,
                        mesh_resolution=mesh_resolution, device=dev)
        previews = (old or {}).get("previews")
        if preview_engine != "none":  # after all shapes, in one Blender process
            previews = make_previews(out_dir, [completion_name(i) for i in range(n)], preview_engine,
                                     preview_resolution) or previews
        records = [r for r in (read_record(out_dir, completion_name(i)) for i in range(n)) if r is not None]
        summary = provenance(None, settings=run_settings, hull=str(hull_path), n=n, seed=int(seed),
                             n_points=int(n_points), previews=previews, vqudf_checkpoint=str(vq.path),
                             vqudf_sha256=vq.sha256, completion_checkpoint=str(comp.path),
                             completion_sha256=comp.sha256, device=str(dev), seconds_tokens=round(t_tokens, 3),
                             frame=FRAME_DESCRIPTION,
                             units="hull_chamfer: frame units^2 (squared, sum of means); hull_to_completion: "
                                   "frame units", completions=records)
        write_json_atomic(out_dir / SUMMARY_FILE, summary)
    logger.info("wrote %d completions of %s to %s", n, hull_path, out_dir)
    return summary
