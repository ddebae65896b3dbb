"""Decoding: codes or a UDF -> a guarded, evenly sampled dense cloud -> an optional mesh -> files, previews.

The one home of what every command and benchmark does once it holds a shape's codes or its UDF (`sample`,
`complete`, `reconstruct`, the demo, the quality / decoder / completion benchmarks)::

    udf_of_codes(vqudf, codes)          (K^3,) codes -> the decoded UDF as a callable (M, 3) -> (M,)
    udf_of_voxels(vqudf, voxels)        an input grid -> encode, quantize -> its UDF callable (+ the codes)
    dense_cloud(udf_fn, n, seed, index) -> DenseCloud: the even extraction (fullformer.extract), points kept
                                        inside the frame (or a tighter box the caller knows) and topped up
                                        (a decoded field with decoded_field_options: thinned to even density)
    decode_codes(vqudf, codes, ...)     many shapes' codes -> one DenseCloud each, with the seeds of `sample`
    write_shape(out_dir, name, ...)     <name>.npz, <name>.ply (+ <name>.mesh.ply), then <name>.json
    shape_done(out_dir, name, mesh)     whether a shape's files are all there (the resume test)
    make_previews(out_dir, names, ...)  the missing PNG previews of many shapes, in one Blender process

Random streams: shape ``index`` of a run with ``seed`` extracts with :func:`extract_seed` (seed, index,
attempt), so the same codes give the same cloud whichever command decodes them.

Files of one shape (frame units, :data:`fullformer.frame.FRAME_DESCRIPTION`)::

    <name>.npz        points (P, 3) float32, points_2048 (2048, 3) farthest-point subset (the metrics' input),
                      + the caller's arrays (tokens, index, seed, ...)
    <name>.ply        the dense cloud
    <name>.mesh.ply   with a mesh method: the triangle mesh (:mod:`fullformer.mesh`)
    <name>.json       the shape's record (n_points, timings, the caller's fields; previews once made),
                      written LAST: a shape whose record exists is complete, so a killed run redoes only the
                      shape it was writing
    <name>.png        preview: iso view + a cut-away showing the interior (Blender), or front / side / top /
                      iso + cut-away (matplotlib); <name>.mesh.png the mesh's
"""
from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .data.npzfile import write_npz
from .data.tokens import sequence_to_grid
from .extract import DEFAULT_METHOD, ExtractionGuard, dense_point_cloud, vqudf_udf_fn
from .fileio import write_json_atomic
from .frame import inside_frame
from .geometry.sampling import EVAL_CLOUD_POINTS, fps_subset
from .limits import check_grid_resolution
from .mesh import NoSurfaceError, default_resolution, estimate_udf_offset, mesh_to_file
from .meshio import write_ply_points
from .render_blender import PREVIEW_RESOLUTION, PREVIEW_VIEWS, load_geometry, render_previews

logger = logging.getLogger(__name__)

#: extraction attempts per cloud: points outside the box are dropped and the next attempt tops them up
EXTRACT_ATTEMPTS = 4
#: the even extraction of a decoded (trained) field, under the caller's options: 1.5x the points are made and
#: thinned to even density. A trained field's minima are soft (slopes of 0.1-0.4 near its surface, where a
#: true UDF has 1), so the seed band f < level + band is a thicker slab around its softest parts -- thin
#: interior parts most -- and they got more than their area's share (docs/extraction.md, "Decoded fields").
#: One unit-slope step also leaves those points spread across the slab (a decoded body panel reads as two
#: layers), so points move to their descent line's first minimum instead (project="valley") -- where the field
#: is not too soft: below a slope of 0.1 (thin interior parts, whose decoded minimum is not always where the
#: true faces are) a point keeps the unit-slope step, blended up to 0.25 (chosen on validation cars;
#: docs/extraction.md, "Decoded fields: the valley projection")
DECODED_FIELD_OPTIONS = {"oversample": 1.5, "thin_k": 16, "project": "valley", "valley_fraction": 1.0,
                         "valley_slopes": (0.1, 0.25)}


@dataclass
class DenseCloud:
    """One decoded shape: ``points`` (P, 3) float32 frame units (P < the points asked for only when the field
    has too little surface), ``dropped_outside`` (points extraction put outside the box), ``stats`` (the
    extraction's, of its first attempt: method, rounds, guard drops, ...), ``seconds``."""

    points: np.ndarray
    dropped_outside: int = 0
    stats: dict = field(default_factory=dict)
    seconds: float = 0.0


def extract_seed(seed: int, index: int, attempt: int = 0) -> int:
    """The extraction seed of shape ``index`` of a run with ``seed`` (its ``attempt``-th top-up)."""
    return int(np.random.SeedSequence([int(seed), int(index), 1, int(attempt)]).generate_state(1)[0])


def udf_of_codes(vqudf, codes, device=None) -> Callable[[torch.Tensor], torch.Tensor]:
    """One shape's codes ((K^3,) token sequence, or a (K, K, K) index grid) -> its UDF callable
    (M, 3) frame units -> (M,) frame units, on the model's device."""
    device = device or next(vqudf.parameters()).device
    codes = torch.as_tensor(np.asarray(codes), dtype=torch.long, device=device)
    grid = codes[None] if codes.dim() == 3 else sequence_to_grid(codes.reshape(1, -1), vqudf.grid_size)
    with torch.no_grad():
        z_q = vqudf.decode_indices(grid.to(device))
    return vqudf_udf_fn(vqudf, z_q)


def udf_of_voxels(vqudf, voxels: np.ndarray, device=None):
    """An (R, R, R) bool input grid -> (its UDF callable, its codes (K, K, K) long): encode, quantize,
    decode (what reconstruction does)."""
    device = device or next(vqudf.parameters()).device
    x = torch.from_numpy(np.asarray(voxels, np.float32))[None].to(device)
    with torch.no_grad():
        z_q, indices, _, _ = vqudf.quantize(vqudf.encode(x))
    return vqudf_udf_fn(vqudf, z_q), indices[0]


def decoded_field_options(method: str, options: dict | None = None) -> dict:
    """The extraction options of a decoded field: :data:`DECODED_FIELD_OPTIONS` (method ``even`` only) under
    the caller's ``options``, which win."""
    return {**(DECODED_FIELD_OPTIONS if method == "even" else {}), **(options or {})}


def reconstruction_cloud(vqudf, voxels: np.ndarray, n_points: int, seed: int = 0, index: int = 0, device=None,
                         method: str = DEFAULT_METHOD, options: dict | None = None, guard: bool = True) -> DenseCloud:
    """The VQUDF reconstruction of an input grid as a dense cloud: :func:`udf_of_voxels`, then
    :func:`dense_cloud` with the extraction guard of the input's occupancy (``guard``; not for ``ndf``)."""
    device = device or next(vqudf.parameters()).device
    udf_fn, _ = udf_of_voxels(vqudf, voxels, device)
    occupancy = ExtractionGuard(occupancy=np.asarray(voxels, bool)) if guard and method != "ndf" else None
    return dense_cloud(udf_fn, n_points, seed, index, device, method, decoded_field_options(method, options),
                       guard=occupancy)


def dense_cloud(udf_fn, n_points: int, seed: int = 0, index: int = 0, device="cpu", method: str = DEFAULT_METHOD,
                options: dict | None = None, inside=None, guard=None, attempts: int = EXTRACT_ATTEMPTS) -> DenseCloud:
    """A dense cloud of ``n_points`` on ``udf_fn``'s surface inside the frame box -> :class:`DenseCloud`.

    Why the box: gradient steps can carry points past [-0.5, 0.5]^3, where a decoder only extrapolates
    (border padding); the shape lives inside the frame by definition, so those points are dropped and topped
    up by further extraction (new seeds). inside: (P, 3) -> (P,) bool, a tighter box where the caller knows
    one (e.g. a given hull's). guard: an :class:`fullformer.extract.ExtractionGuard` (``even`` / ``resample``
    only). options: further keyword arguments of :func:`fullformer.extract.dense_point_cloud`."""
    keep = inside or inside_frame
    options = dict(options or {})
    if guard is not None:
        options["guard"] = guard
    t0 = time.perf_counter()
    kept, have, dropped, first_stats = [], 0, 0, {}
    for attempt in range(attempts):
        want = n_points - have
        stats: dict = {}
        pts = np.asarray(dense_point_cloud(udf_fn, n_points=want if attempt == 0 else max(want, 1024), method=method,
                                           seed=extract_seed(seed, index, attempt), device=device, stats=stats,
                                           **options), dtype=np.float32)
        first_stats = first_stats or stats
        ok = keep(pts)
        dropped += int((~ok).sum())
        kept.append(pts[ok][:want])
        have += len(kept[-1])
        if have >= n_points or len(pts) == 0:
            break
    points = np.concatenate(kept) if kept else np.zeros((0, 3), np.float32)
    return DenseCloud(points, dropped, first_stats, time.perf_counter() - t0)


def decode_codes(vqudf, codes, n_points: int, seed: int = 0, indices=None, device=None,
                 method: str = DEFAULT_METHOD, options: dict | None = None, inside=None) -> list[DenseCloud]:
    """Token sequences (N, K^3) -> one :class:`DenseCloud` each; shape j uses the random stream
    (seed, indices[j]) (default indices 0..N-1), exactly as `fullformer sample` decodes sample indices[j]."""
    codes = np.asarray(codes)
    indices = list(range(len(codes))) if indices is None else list(indices)
    device = device or next(vqudf.parameters()).device
    options = decoded_field_options(method, options)
    return [dense_cloud(udf_of_codes(vqudf, c, device), n_points, seed, i, device, method, options, inside)
            for c, i in zip(codes, indices)]


# --- files of one shape --------------------------------------------------------------------------------

def record_path(out_dir, name: str) -> Path:
    return Path(out_dir) / f"{name}.json"


def read_record(out_dir, name: str) -> dict | None:
    """A shape's record, or None when it is missing or torn (the shape is then not done)."""
    try:
        rec = json.loads(record_path(out_dir, name).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and "n_points" in rec else None


def shape_done(out_dir, name: str, mesh: bool = False) -> bool:
    """Whether ``name``'s files are complete: its record (written last), .npz and .ply, and with ``mesh`` its
    .mesh.ply (unless its record says the shape had no surface to mesh)."""
    out_dir = Path(out_dir)
    rec = read_record(out_dir, name)
    if rec is None or not all((out_dir / f"{name}{s}").is_file() for s in (".npz", ".ply")):
        return False
    return not mesh or "mesh_error" in rec or (out_dir / f"{name}.mesh.ply").is_file()


def write_shape(out_dir, name: str, points: np.ndarray, arrays: dict | None = None, record: dict | None = None,
                mesh: str | None = None, udf_fn=None, mesh_resolution: int | None = None, device="cpu",
                n_fps: int = EVAL_CLOUD_POINTS) -> dict:
    """Write one shape's files (module docstring): npz (points, points_2048 + ``arrays``), ply, the mesh
    when ``mesh`` names a method (``udf`` needs ``udf_fn``), stale previews removed, and the record LAST
    -> the record (``record`` + name, n_points, mesh fields)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    record_path(out_dir, name).unlink(missing_ok=True)  # the shape is not done until its record is back
    points = np.asarray(points, np.float32).reshape(-1, 3)
    fps = fps_subset(points, n_fps).astype(np.float32)
    write_npz(out_dir / f"{name}.npz", {"points": points, f"points_{n_fps}": fps, **(arrays or {})})
    write_ply_points(out_dir / f"{name}.ply", points)
    for stale in (".png", ".mesh.png", ".mesh.ply"):   # a redone shape's old previews and mesh
        (out_dir / f"{name}{stale}").unlink(missing_ok=True)
    rec = {"name": name, **(record or {}), "n_points": int(len(points))}
    if mesh:
        rec.update(mesh_shape(out_dir, name, mesh, udf_fn, points, mesh_resolution, device))
    write_json_atomic(record_path(out_dir, name), rec)
    return rec


def mesh_resolution_for(mesh: str | None, resolution: int | None, device) -> int | None:
    """The grid nodes per axis a ``udf`` mesh uses (None for the cloud methods); a size that cannot fit in
    memory is refused before any work (ValueError naming ``--mesh-resolution``)."""
    if mesh != "udf":
        return None
    return check_grid_resolution(resolution) if resolution else int(default_resolution(device))


def mesh_shape(out_dir: Path, name: str, method: str, udf_fn, points: np.ndarray, resolution, device) -> dict:
    """Write ``OUT/<name>.mesh.ply`` of one decoded shape (its preview is made with the others, see
    :func:`make_previews`) -> record fields: mesh_faces + seconds_mesh, or mesh_error (no surface to mesh)."""
    # a trained decoder stays a little above 0 on its surface: the cloud tells how much
    kw = {"udf_offset": estimate_udf_offset(udf_fn, points, device)} if method == "udf" else {}
    try:
        rec = mesh_to_file(Path(out_dir) / f"{name}.mesh.ply", method, udf_fn=udf_fn, points=points,
                           resolution=resolution, device=device, preview=False, **kw)
    except NoSurfaceError as exc:
        logger.warning("%s: no mesh: %s", name, exc)
        return {"mesh_error": str(exc)}
    return {"mesh_faces": rec["faces"], "seconds_mesh": rec["seconds"]}


def make_previews(out_dir, names, engine: str, resolution=PREVIEW_RESOLUTION) -> dict | None:
    """Make the missing ``<name>.png`` (and, where a mesh exists, ``<name>.mesh.png``) of ``names`` in one
    :func:`fullformer.render_blender.render_previews` call, and record each one's renderer in the shape's
    record (``preview`` / ``mesh_preview``) -> the run's ``previews`` summary (None when none was missing)."""
    out_dir = Path(out_dir)
    items, where = [], []
    for name in names:
        stem = out_dir / name
        if not stem.with_suffix(".png").is_file() and stem.with_suffix(".npz").is_file():
            with np.load(stem.with_suffix(".npz"), allow_pickle=False) as d:
                points = np.asarray(d["points"], np.float32)
            items.append({"geometry": {"points": points}, "out_png": stem.with_suffix(".png"),
                          "title": f"{name} ({len(points)} points)"})
            where.append((name, "preview"))
        mesh_ply, mesh_png = out_dir / f"{name}.mesh.ply", out_dir / f"{name}.mesh.png"
        if mesh_ply.is_file() and not mesh_png.is_file():
            items.append({"geometry": load_geometry(mesh_ply), "out_png": mesh_png, "title": f"{name} mesh"})
            where.append((name, "mesh_preview"))
    if not items:
        return None
    t0 = time.perf_counter()
    results = render_previews(items, engine=engine, resolution=resolution)
    seconds = time.perf_counter() - t0
    updates: dict[str, dict] = {}
    for (name, key), res in zip(where, results):
        entry = {"file": Path(res["out_png"]).name, "renderer": res["renderer"]}
        if res.get("fallback_reason"):
            entry["fallback_reason"] = res["fallback_reason"]
        updates.setdefault(name, {})[key] = entry
    for name, fields in updates.items():
        rec = read_record(out_dir, name)
        if rec is not None:
            write_json_atomic(record_path(out_dir, name), {**rec, **fields})
    renderers = sorted({r["renderer"] for r in results})
    logger.info("%d previews (%s) in %.1f s", len(results), ", ".join(renderers), seconds)
    return {"engine": engine, "renderers": renderers, "n": len(results), "seconds": round(seconds, 3),
            "blender_views": list(PREVIEW_VIEWS), "blender_resolution": [int(v) for v in resolution]}
