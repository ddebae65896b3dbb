"""`fullformer complete`: fill a hull-only shape (a car with nothing inside) with an interior that fits it.

Per hull (a mesh file, or a cache ``.npz``: its ``hull_voxels_packed`` when stored, else its voxel input):

1. the hull -> toolkit frame (bbox-centred, longest side 1: a hull bounds its car, so the car's frame) ->
   ``n_input_points`` area-weighted samples (the VQUDF's preprocessing preset) -> voxel input ->
   the frozen VQUDF's codes (the hull tokens);
2. the completion transformer (:mod:`fullformer.models.completion`) draws ``n`` full-shape code sequences
   given the whole hull (completion ``i`` uses the random stream ``(seed, i)``, :mod:`fullformer.generate`);
3. each -> VQUDF decoder -> dense point cloud (as ``fullformer sample``) kept inside the hull's box
   (:func:`hull_box_test`; dropped points are topped up), split into exterior / interior points by visibility
   (:mod:`fullformer.metrics.interior`), and scored against the input hull.

Outputs in ``OUT``::

    completion_000.ply / .npz   dense cloud (frame units); npz: points, points_2048, interior_2048 (bool),
                                tokens, hull_tokens, index, seed
    completion_000.png          preview of the completion: iso view + a cut-away showing the interior (Blender),
                                or front / side / top / iso + cut-away (matplotlib); ``preview_engine`` as in
                                ``fullformer sample`` (auto | blender | matplotlib | none)
    completion_000.hull.png     the input hull next to the completion (matplotlib; not with engine none)
    completion_000.mesh.ply     with ``mesh``: triangle mesh (frame units; :mod:`fullformer.mesh`) + .mesh.png
    completion_000.json         how well the hull was kept (units: frame units, squared for Chamfer)
    completion.json             settings, checkpoints + sha256s, all per-shape records, previews, provenance
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from .data.npzfile import write_npz
from .fileio import write_json_atomic
from .geometry.sampling import EVAL_CLOUD_POINTS
from .render_blender import PREVIEW_RESOLUTION
from .sample import SampleConfig as _D  # the sampling defaults (shared with `fullformer sample`)

logger = logging.getLogger(__name__)

SUMMARY_FILE = "completion.json"
N_EVAL = EVAL_CLOUD_POINTS
DEFAULT_INPUT_POINTS = 3000


class CompletionError(ValueError):
    """Bad hull input or checkpoints that do not fit together; the message names the file."""


def completion_name(i: int) -> str:
    return f"completion_{i:03d}"


def hull_input(hull_path, resolution: int, n_input_points: int, seed: int = 0):
    """A hull file -> (voxels (R, R, R) bool, hull surface samples (N_EVAL, 3) frame units or None).

    ``.npz``: a cache entry (its stored hull input, else its voxel input; surface samples: none for a stored
    hull, else its ``surface_fps``). A mesh (any format :func:`fullformer.meshio.load_mesh` reads): every face is hull."""
    from .data.cache import CacheError, load_entry, unpack_voxels
    from .data.hulls import hull_rng, hull_voxels
    from .frame import normalize_mesh
    from .geometry.sampling import SurfaceSampler
    from .meshio import MeshError, load_mesh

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
    false far field of the decoded codes (issue 19), and dropping them lets extraction top up inside instead.
    The reconstruction's occupancy guard would drop the cabin (it lies away from every hull voxel), the box
    does not."""
    from .frame import FRAME_HALF_EXTENT, grid_node_coords, inside_frame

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
    from scipy.spatial import cKDTree

    from .metrics.chamfer import chamfer_distance
    from .metrics.interior import interior_mask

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


def complete_hull(vqudf_run, completion_run, hull_path, n: int, out_dir, seed: int = _D.seed,
                  n_points: int = _D.n_points, temperature: float = _D.temperature, top_k: int | None = _D.top_k,
                  top_p: float | None = _D.top_p, batch_size: int = _D.batch_size, device: str = _D.device,
                  amp: str = _D.amp, progress: bool = True, extract_options: dict | None = None,
                  mesh: str | None = _D.mesh, mesh_resolution: int | None = _D.mesh_resolution,
                  preview_engine: str = _D.preview_engine, preview_resolution=PREVIEW_RESOLUTION) -> dict:
    """Write ``n`` completions of the hull ``hull_path`` into ``out_dir`` (module docstring); returns the
    completion.json dict. Raises CompletionError / SampleError / CheckpointError with the file named.
    extract_options: extra keyword arguments of :func:`fullformer.extract.dense_point_cloud` (e.g. max_rounds).
    mesh / mesh_resolution / preview_engine / preview_resolution: as :func:`fullformer.sample.sample_shapes`."""
    import torch

    from .data.tokens import grid_to_sequence, sequence_to_grid
    from .device import amp_dtype, select_device
    from .extract import dense_point_cloud, vqudf_udf_fn
    from .generate import SamplingSettings, generate
    from .meshio import write_ply_points
    from .metrics.interior import interior_mask
    from .provenance import provenance
    from .render import render_side_by_side
    from .runs import load_vqudf
    from .geometry.sampling import fps_subset
    from .render_blender import PREVIEW_ENGINES, check_engine
    from .sample import N_FPS, _extract_inside_frame, check_compatible, make_previews, mesh_shape
    from .checkpoint import load_checkpoint, resolve_checkpoint
    from .train.completion_task import load_completion

    if n < 1:
        raise CompletionError(f"n must be >= 1, got {n}")
    if not Path(hull_path).is_file():
        raise CompletionError(f"{hull_path}: hull file not found")
    check_engine(preview_engine, PREVIEW_ENGINES)
    settings = SamplingSettings(temperature=temperature, top_k=top_k or None, top_p=top_p)
    settings.check()
    dev = select_device(device)
    if mesh:
        from .mesh import default_resolution

        mesh_resolution = int(mesh_resolution or default_resolution(dev)) if mesh == "udf" else None
    vqudf_path, comp_path = str(resolve_checkpoint(vqudf_run)), str(resolve_checkpoint(completion_run))
    vqudf, vqudf_cfg, vqudf_sha = load_vqudf(vqudf_run, dev)
    model, cfg, comp_sha, task_state = load_completion(completion_run, dev)
    check_compatible(vqudf, cfg, task_state, vqudf_sha, comp_path, vqudf_path)
    prep = load_checkpoint(vqudf_path, kind="vqudf").get("task_state", {}).get("prep_config") or {}
    n_input = int(prep.get("n_input_points", DEFAULT_INPUT_POINTS))

    t0 = time.time()
    voxels, hull_points = hull_input(hull_path, int(vqudf.input_resolution), n_input, seed)
    with torch.no_grad():
        x = torch.from_numpy(voxels.astype(np.float32))[None].to(dev)
        z_q_hull, hull_idx, _, _ = vqudf.quantize(vqudf.encode(x))
    hull_codes = grid_to_sequence(hull_idx)  # (1, K^3)
    in_hull_box = hull_box_test(voxels)
    if hull_points is None:  # a stored hull input only: its own decoding stands in for the hull surface
        hull_points = fps_subset(dense_point_cloud(vqudf_udf_fn(vqudf, z_q_hull), n_points=4 * N_EVAL, seed=seed,
                                                    device=dev, **(extract_options or {})), N_FPS).astype(np.float32)
    bound = model.bind(hull_codes.to(dev))
    codes, stats = generate(bound, n, seed=seed, settings=settings, batch_size=batch_size, return_stats=True,
                            amp=amp_dtype(dev, amp), progress=progress)
    t_tokens = time.time() - t0

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    records = []
    for i in range(n):
        t1 = time.time()
        with torch.no_grad():
            z_q = vqudf.decode_indices(sequence_to_grid(codes[i:i + 1], vqudf.grid_size).to(dev))
        points, n_outside = _extract_inside_frame(dense_point_cloud, vqudf_udf_fn(vqudf, z_q), n_points, seed, i,
                                                  dev, extract_options or {}, inside=in_hull_box)
        fps = fps_subset(points, N_FPS).astype(np.float32)
        interior = interior_mask(fps) if len(fps) else np.zeros(0, bool)
        scores = hull_scores(fps, hull_points, interior)
        tokens = codes[i].numpy().astype(np.int32)
        stem = out_dir / completion_name(i)
        write_npz(stem.with_suffix(".npz"), dict(points=points, points_2048=fps, interior_2048=interior, tokens=tokens,
                                                 hull_tokens=hull_codes[0].cpu().numpy().astype(np.int32),
                                                 index=np.int64(i), seed=np.int64(seed)))
        write_ply_points(stem.with_suffix(".ply"), points)
        for stale in (".png", ".hull.png", ".mesh.ply", ".mesh.png"):  # a redone completion's old files
            Path(f"{stem}{stale}").unlink(missing_ok=True)
        if preview_engine != "none":
            render_side_by_side({"input hull": hull_points, completion_name(i): points}, Path(f"{stem}.hull.png"),
                                title=f"{Path(hull_path).name} -> {completion_name(i)} "
                                      f"(interior {scores['interior_fraction'] or 0:.2f})")
        rec = {"index": i, "name": completion_name(i), "n_points": int(len(points)), **scores,
               "end_prob": float(stats["end_prob"][i]),
               "codes_kept_from_hull": float((tokens == hull_codes[0].cpu().numpy()).mean()),
               "dropped_outside_hull_box": int(n_outside),
               "seconds_extract": round(time.time() - t1, 3)}
        if mesh:
            rec.update(mesh_shape(out_dir, completion_name(i), mesh, vqudf_udf_fn(vqudf, z_q), points,
                                  mesh_resolution, dev))
        write_json_atomic(stem.with_suffix(".json"), rec)  # rewritten below with its previews
        records.append(rec)
    previews = None
    if preview_engine != "none":  # after all shapes, in one Blender process
        per_record = {r["index"]: r for r in records}
        previews = make_previews(out_dir, range(n), per_record, preview_engine, preview_resolution,
                                 name_of=completion_name)
        for rec in records:
            write_json_atomic(out_dir / f"{rec['name']}.json", rec)
    summary = provenance(None, hull=str(hull_path), n=n, seed=int(seed), n_points=int(n_points),
                         settings={"temperature": temperature, "top_k": settings.top_k, "top_p": top_p,
                                   "extract_options": extract_options or {},
                                   "mesh": {"method": mesh, "resolution": mesh_resolution} if mesh else None},
                         previews=previews,
                         vqudf_checkpoint=vqudf_path, vqudf_sha256=vqudf_sha, completion_checkpoint=comp_path,
                         completion_sha256=comp_sha, device=str(dev), seconds_tokens=round(t_tokens, 3),
                         frame="toolkit frame: bbox-centred, longest side 1, [-0.5, 0.5]^3",
                         units="hull_chamfer: frame units^2 (squared, sum of means); hull_to_completion: frame units",
                         completions=records)
    write_json_atomic(out_dir / SUMMARY_FILE, summary)
    logger.info("wrote %d completions of %s to %s", n, hull_path, out_dir)
    return summary
