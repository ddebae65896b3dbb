"""Triangle meshes from any unsigned distance field (and, as baselines, from dense point clouds).

:func:`mesh_from_udf` -- direct meshing of a UDF in the spirit of MeshUDF (Guillard et al., ECCV 2022;
docs/reference.md, "Meshing UDFs"). A UDF has no inside/outside, so marching cubes cannot run on it as it is. Per grid
cell a *pseudo-sign* is recovered from the UDF gradients at its 8 corners: the corner nearest the surface
(with a gradient) is the reference (sign +); a corner whose gradient points against the reference's (``g_ref . g_i < 0``) lies
on the other side of the surface (sign -). Marching cubes (scikit-image, Lewiner) then runs on every cell
with its own signs -- cells are laid out as separate 2x2x2 blocks of one volume and the library's mask keeps
only the real cells -- so open surfaces (a sheet, a seat back, a windscreen) stay single open sheets instead
of the double walls a ``|f| = eps`` iso-surface would give. Steps:

1. coarse-to-fine: blocks of ``coarse_factor``^3 cells are tested at their centres (no gradients): a UDF is
   1-Lipschitz, so a block the surface crosses has its centre within half a block diagonal of it (x ``band``
   for learned fields). Kept blocks split into 8 children, down to single cells. At 128^3 on a car with
   interior this evaluated 0.27M centres (first blocks of 4 cells) and 0.15M corner nodes with gradients,
   instead of 2.1M nodes with gradients for the whole grid. The grid is shifted by ``GRID_SHIFT`` (~1% of a
   cell) so that faces lying on node planes do not fall on UDF zeros without gradient.
2. fine level: the field and its autograd gradient at the nodes of those cells, in chunks of ``chunk``
   points (bounds memory: ~ chunk x the callable's per-point memory);
3. per-cell pseudo-signs and marching cubes on the cells with a sign change;
4. clean-up: faces whose centroid UDF exceeds ``face_max_udf`` (spurious faces where the gradient flips
   without a surface: medial planes between close sheets, the extension past a boundary) removed,
   duplicate vertices merged, degenerate faces and components under ``min_component_faces`` removed.

Known limits (MeshUDF's): thin parts closer than about one cell leave small holes or are merged; surface
boundaries are jagged at the cell scale; face winding is consistent inside a cell only (the field has no
orientation; :func:`fullformer.render` shades both sides).

:func:`mesh_from_cloud` -- ball pivoting (NDF's choice) or screened Poisson through pymeshlab, from a dense
cloud (e.g. :func:`fullformer.extract.dense_point_cloud` output).

Units: everything in the toolkit frame (:mod:`fullformer.frame`: ``[-0.5, 0.5]^3``, grid of ``resolution``
nodes per axis, both ends included); UDF values in frame units.
"""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes
import torch

from .fileio import atomic_path
from .render import render_mesh_views

from . import frame

logger = logging.getLogger(__name__)

MESH_METHODS = ("udf", "bpa", "poisson")
DEFAULT_CHUNK = 100_000            # points per UDF call (gradients need the graph: keep it moderate)
DEFAULT_CPU_RESOLUTION = 128       # nodes per axis
DEFAULT_GPU_RESOLUTION = 256
BPA_RADIUS_SPACINGS = 2.0          # ball radius = this x the mean 6-neighbour spacing of the cloud

# The grid is evaluated shifted by these fractions of a cell (vertices are placed in the same shifted grid).
# Why: a surface through grid nodes (a flat face at the frame's +-0.5, or any axis-aligned face on a node
# plane) gives UDF 0 there -- no gradient and no strict sign change, so marching cubes would leave a hole.
GRID_SHIFT = np.array([0.0137, 0.0071, 0.0113])

# Cell corner offsets (dx, dy, dz) in the order of the 2x2x2 block handed to marching cubes.
_CORNERS = np.array([[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)], dtype=np.int64)


class NoSurfaceError(ValueError):
    """The field has no zero crossing / nothing below the threshold: no mesh (never an empty file)."""


def default_resolution(device) -> int:
    """Grid nodes per axis for ``--mesh-resolution``'s default: 128 on CPU, 256 on a GPU."""
    return DEFAULT_GPU_RESOLUTION if torch.device(device).type == "cuda" else DEFAULT_CPU_RESOLUTION


def _evaluate(udf_fn, points: np.ndarray, chunk: int, device, grad: bool):
    """UDF (N,) float64 (and gradient (N, 3) float64 with ``grad``) at points (N, 3) frame units, in chunks."""
    n = len(points)
    values = np.empty(n, dtype=np.float64)
    grads = np.empty((n, 3), dtype=np.float64) if grad else None
    for s in range(0, n, chunk):
        x = torch.tensor(points[s:s + chunk], dtype=torch.float32, device=device)
        if grad:
            x.requires_grad_(True)
            with torch.enable_grad():
                f = udf_fn(x).float()
                (g,) = torch.autograd.grad(f.sum(), x)
            grads[s:s + chunk] = g.detach().cpu().double().numpy()
        else:
            with torch.no_grad():
                f = udf_fn(x).float()
        f = f.detach().reshape(-1)
        if len(f) != len(x):
            raise ValueError(f"udf_fn returned {len(f)} values for {len(x)} points; expected (N,) for (N, 3)")
        values[s:s + chunk] = f.cpu().double().numpy()
    return values, grads


def _surface_cells(udf_fn, resolution: int, coarse_factor: int, band: float, offset: float, chunk, device):
    """Fine cells (M, 3) int64 (origin node indices) that can hold surface, found coarse-to-fine.

    Cells of ``coarse_factor`` fine cells per side are tested at their centres: a UDF is 1-Lipschitz, so a
    cell the surface crosses has its centre within half a diagonal of it (times ``band``, plus ``offset``).
    Cells that pass split into 8 children, down to single fine cells. Returns (cells, centres evaluated,
    smallest UDF seen).
    """
    n = resolution - 1
    size = 1 << max(0, int(math.ceil(math.log2(max(1, coarse_factor)))))
    axis = np.arange(0, n, size)
    cells = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    evaluated, lowest = 0, math.inf
    while True:
        centre = (cells + np.minimum(cells + size, n)) / 2.0
        u, _ = _evaluate(udf_fn, frame.node_index_to_frame(centre, resolution), chunk, device, grad=False)
        evaluated += len(u)
        lowest = min(lowest, float(u.min())) if len(u) else lowest
        cells = cells[u <= band * math.sqrt(3.0) * size / (2.0 * n) + offset]
        if size == 1 or len(cells) == 0:
            return cells, evaluated, lowest
        size //= 2
        children = (cells[:, None, :] + size * _CORNERS[None]).reshape(-1, 3)
        cells = children[(children < n).all(axis=1)]


def mesh_from_udf(udf_fn: Callable[[torch.Tensor], torch.Tensor], resolution: int = DEFAULT_CPU_RESOLUTION,
                  device="cpu", chunk: int = DEFAULT_CHUNK, coarse_factor: int = 8, band: float = 1.5,
                  udf_offset: float = 0.0, face_max_udf: float | None = None,
                  min_component_faces: int = 16, return_stats: bool = False):
    """Mesh the zero level set of ``udf_fn`` -> ``trimesh.Trimesh`` in frame units (see the module docstring).

    udf_fn: (N, 3) float32 tensor on ``device`` (frame units) -> (N,) unsigned distances (frame units),
    differentiable w.r.t. the points (a VQUDF decoder via :func:`fullformer.extract.vqudf_udf_fn`, or an exact
    mesh UDF via :func:`fullformer.geometry.udf.mesh_udf_fn`).
    resolution: grid nodes per axis over [-0.5, 0.5] (cell size h = 1 / (resolution - 1)).
    coarse_factor: fine cells per side of the first (coarsest) search blocks, rounded up to a power of 2
    (<= 1: test every fine cell's centre).
    band: a block is kept when the UDF at its centre is within ``band`` x its half diagonal (+ ``udf_offset``);
    > 1 allows for learned fields that are not exactly 1-Lipschitz.
    udf_offset: the field's value on the surface (0 for an exact UDF; a learned one may stay a little above).
    face_max_udf: faces whose centroid UDF is above this are removed (default ``udf_offset + 0.25 h``).
    min_component_faces: connected components with fewer faces are removed.
    Raises :class:`NoSurfaceError` when no cell has a zero crossing or every face is removed.
    With ``return_stats`` returns ``(mesh, stats)``: nodes evaluated, cells, faces removed, seconds.
    """
    if resolution < 3:
        raise ValueError(f"resolution must be >= 3 grid nodes per axis, got {resolution}")
    t0 = time.time()
    device = torch.device(device)
    n = resolution - 1
    h = 1.0 / n
    stats = {"resolution": int(resolution), "cell_size": h}

    # 1. Which fine cells can hold surface (coarse-to-fine, or every cell's centre with coarse_factor <= 1).
    cells, n_centres, lowest = _surface_cells(udf_fn, resolution, coarse_factor, band, udf_offset, chunk, device)
    stats["centres_evaluated"] = int(n_centres)
    if len(cells) == 0:
        raise NoSurfaceError(f"no surface found: the UDF never comes within {band} half cell diagonals of "
                             f"{udf_offset} on the {resolution}^3 grid (minimum {lowest:.4g} frame units)")

    # 2. Field and gradient at the nodes of those cells (each node once).
    corner_nodes = cells[:, None, :] + _CORNERS[None]              # (M, 8, 3)
    lin = (corner_nodes[..., 0] * resolution + corner_nodes[..., 1]) * resolution + corner_nodes[..., 2]
    nodes, inverse = np.unique(lin.reshape(-1), return_inverse=True)
    inverse = inverse.reshape(-1, 8)
    node_idx = np.stack(np.unravel_index(nodes, (resolution,) * 3), -1)
    u, g = _evaluate(udf_fn, frame.node_index_to_frame(node_idx + GRID_SHIFT, resolution), chunk, device, grad=True)
    stats["nodes_fine"] = int(len(nodes))
    stats["nodes_full_grid"] = int(resolution ** 3)
    t_field = time.time()

    # 3. Pseudo-signs per cell: the corner nearest the surface is the reference.
    cu = u[inverse]                                                 # (M, 8)
    cg = g[inverse]                                                 # (M, 8, 3)
    # A corner exactly on the surface has no gradient (|g| = 0): it cannot be the reference.
    valid = np.linalg.norm(cg, axis=2) > 0.5
    ref = np.argmin(np.where(valid, cu, np.inf), axis=1)
    g_ref = cg[np.arange(len(cg)), ref]                             # (M, 3)
    sign = np.where(np.einsum("mkc,mc->mk", cg, g_ref) < 0, -1.0, 1.0)
    values = sign * cu
    crossing = (values.min(axis=1) < 0) & (values.max(axis=1) > 0)
    cells, values = cells[crossing], values[crossing]
    stats["cells_crossing"] = int(len(cells))
    if len(cells) == 0:
        raise NoSurfaceError(f"no surface found: no grid cell has a pseudo-sign change at resolution {resolution} "
                             f"(UDF minimum {u.min():.4g} frame units, cell size {h:.4g})")

    # Marching cubes on every cell with its own signs: cell i is block [:, :, 2i:2i+2] of one volume; the
    # library's mask (checked at a cell's far corner) drops the cells that would straddle two blocks.
    m = len(cells)
    volume = values.reshape(m, 2, 2, 2).transpose(1, 2, 0, 3).reshape(2, 2, 2 * m).astype(np.float32)
    mask = np.zeros(volume.shape, dtype=bool)
    mask[1, 1, 1::2] = True
    verts, faces, _, _ = marching_cubes(volume, level=0.0, mask=mask, allow_degenerate=False)
    block = np.minimum((verts[:, 2] // 2).astype(np.int64), m - 1)
    local = verts.astype(np.float64)
    local[:, 2] -= 2 * block
    vertices, faces = _weld(cells[block], local, faces, resolution)
    t_mc = time.time()

    # 4. Clean-up.
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.update_faces(mesh.unique_faces())
    n_raw = len(mesh.faces)
    limit = udf_offset + 0.25 * h if face_max_udf is None else float(face_max_udf)
    if len(mesh.faces):
        centroid_udf, _ = _evaluate(udf_fn, mesh.triangles_center, chunk, device, grad=False)
        mesh.update_faces(centroid_udf <= limit)
    mesh = _drop_small_components(mesh, min_component_faces)
    mesh.remove_unreferenced_vertices()
    stats.update(faces_marching_cubes=int(n_raw), faces_removed=int(n_raw - len(mesh.faces)),
                 face_max_udf=float(limit), faces=int(len(mesh.faces)),
                 seconds={"field": round(t_field - t0, 3), "marching_cubes": round(t_mc - t_field, 3),
                          "cleanup": round(time.time() - t_mc, 3), "total": round(time.time() - t0, 3)})
    if len(mesh.faces) == 0:
        raise NoSurfaceError(f"no surface found: all {n_raw} marching-cubes faces have a centroid UDF above "
                             f"{limit:.4g} frame units (resolution {resolution})")
    logger.info("mesh_from_udf: %d faces at %d^3 (%d of %d nodes evaluated) in %.2f s", len(mesh.faces),
                resolution, stats["nodes_fine"] + n_centres, resolution ** 3, stats["seconds"]["total"])
    return (mesh, stats) if return_stats else mesh


def _weld(origin: np.ndarray, local: np.ndarray, faces: np.ndarray, resolution: int):
    """Merge the per-cell copies of each vertex -> (vertices (V, 3) frame units, faces (F, 3)).

    origin: (N, 3) node index of each vertex's cell, local: (N, 3) position inside it in [0, 1] cell units.
    Why not merge by position: the library's float32 interpolation puts the copies of one vertex ~1e-8 apart,
    so rounding-based merging leaves cracks. A marching-cubes vertex lies on one grid edge (or on a node), so
    the edge is its key: copies are averaged, faces re-indexed, faces that collapse are dropped.
    """
    snapped = np.rint(local)
    off = np.abs(local - snapped)
    axis = np.argmax(off, axis=1)
    on_node = off[np.arange(len(off)), axis] < 1e-6
    base = origin + snapped.astype(np.int64)
    rows = np.flatnonzero(~on_node)
    base[rows, axis[rows]] = origin[rows, axis[rows]] + np.floor(local[rows, axis[rows]]).astype(np.int64)
    key = ((base[:, 0] * resolution + base[:, 1]) * resolution + base[:, 2]) * 4 + np.where(on_node, 3, axis)
    _, inverse = np.unique(key, return_inverse=True)
    position = frame.node_index_to_frame(origin + local + GRID_SHIFT, resolution)
    count = np.bincount(inverse).astype(np.float64)
    welded = np.stack([np.bincount(inverse, weights=position[:, c]) for c in range(3)], -1) / count[:, None]
    f = inverse[faces]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return welded, f[keep]


def _drop_small_components(mesh, min_faces: int):
    """Remove connected components (shared edges) with fewer than ``min_faces`` faces, and degenerate faces."""
    mesh.update_faces(mesh.nondegenerate_faces())
    if min_faces <= 1 or len(mesh.faces) == 0:
        return mesh
    adj = mesh.face_adjacency
    nf = len(mesh.faces)
    graph = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(nf, nf))
    _, label = connected_components(graph, directed=False)
    size = np.bincount(label)
    mesh.update_faces(size[label] >= min_faces)
    return mesh


def mesh_from_cloud(points: np.ndarray, method: str = "bpa", normals: np.ndarray | None = None,
                    poisson_depth: int = 8, normal_neighbours: int = 10, ball_radius: float | None = None):
    """Baseline meshes of a dense cloud (N, 3) through pymeshlab -> ``trimesh.Trimesh`` (same units).

    method: ``bpa`` (ball pivoting, NDF's choice: keeps thin open parts, leaves holes where the cloud is
    sparse; ``ball_radius`` in the cloud's units, default ``BPA_RADIUS_SPACINGS`` x the mean point spacing) or ``poisson``
    (screened Poisson at octree ``poisson_depth``: watertight, closes open and thin parts into blobs). Normals
    (N, 3) are estimated from ``normal_neighbours`` neighbours when not given. Raises NoSurfaceError when the
    method returns no face.
    """
    import pymeshlab
    if method not in ("bpa", "poisson"):
        raise ValueError(f"mesh_from_cloud: method must be 'bpa' or 'poisson', got {method!r}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 4:
        raise NoSurfaceError(f"no surface found: {len(pts)} points are too few to mesh")
    ms = pymeshlab.MeshSet()
    if normals is None:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts))
        ms.compute_normal_for_point_clouds(k=normal_neighbours)
    else:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts, v_normals_matrix=np.asarray(normals, np.float64)))
    if method == "bpa":
        if ball_radius is None:
            # Why not pymeshlab's automatic radius: it is bbox-based and took minutes on 10^5 points; twice
            # the mean spacing of the cloud pivots over the sampling gaps and runs in seconds.
            ball_radius = BPA_RADIUS_SPACINGS * float(cKDTree(pts).query(pts, k=7)[0][:, 1:].mean())
        ms.generate_surface_reconstruction_ball_pivoting(ballradius=pymeshlab.PureValue(float(ball_radius)))
    else:
        ms.generate_surface_reconstruction_screened_poisson(depth=int(poisson_depth), preclean=True)
    out = ms.current_mesh()
    faces = out.face_matrix()
    if len(faces) == 0:
        raise NoSurfaceError(f"no surface found: {method} returned no face for {len(pts)} points")
    mesh = trimesh.Trimesh(out.vertex_matrix(), faces, process=True)
    mesh.remove_unreferenced_vertices()
    return mesh


def write_mesh(mesh, path) -> "Path":
    """Write ``mesh`` atomically as PLY (binary) or OBJ, by the suffix of ``path``. Refuses an empty mesh."""
    path = Path(path)
    if len(mesh.faces) == 0:
        raise NoSurfaceError(f"{path}: refusing to write a mesh without faces")
    suffix = path.suffix.lower()
    if suffix not in (".ply", ".obj"):
        raise ValueError(f"{path}: mesh files are .ply or .obj")
    with atomic_path(path, suffix=suffix) as tmp:
        mesh.export(tmp, file_type=suffix[1:])
    return path


def mesh_to_file(out_path, method: str = "udf", udf_fn=None, points: np.ndarray | None = None,
                 resolution: int | None = None, device="cpu", transform=None, preview: bool = True,
                 title: str | None = None, **kwargs) -> dict:
    """Mesh one shape and write it (+ a shaded ``.png`` preview next to it); the one call the CLIs and the
    demo use. -> dict(out, method, faces, vertices, seconds, preview, stats).

    method ``udf`` needs ``udf_fn`` (frame units, see :func:`mesh_from_udf`; ``resolution`` defaults to
    :func:`default_resolution` of ``device``); ``bpa`` / ``poisson`` need ``points`` (N, 3) frame units.
    transform: a :class:`fullformer.frame.FrameTransform` to write the mesh in source units (the preview
    stays in the frame). kwargs go to the mesher. Raises NoSurfaceError (and writes nothing) when no surface.
    """
    t0 = time.time()
    stats = {}
    if method == "udf":
        if udf_fn is None:
            raise ValueError("mesh method 'udf' needs a UDF callable")
        resolution = int(resolution or default_resolution(device))
        mesh, stats = mesh_from_udf(udf_fn, resolution, device=device, return_stats=True, **kwargs)
        stats["udf_offset"] = float(kwargs.get("udf_offset", 0.0))
    elif method in ("bpa", "poisson"):
        if points is None:
            raise ValueError(f"mesh method {method!r} needs a point cloud")
        mesh = mesh_from_cloud(points, method, **kwargs)
    else:
        raise ValueError(f"unknown mesh method {method!r}; expected one of {MESH_METHODS}")
    seconds = time.time() - t0
    out_path = Path(out_path)
    png = None
    if preview:
        png = render_mesh_views(mesh, _preview_path(out_path), title=title or f"{out_path.name} ({method})")
    written = mesh
    if transform is not None:
        written = mesh.copy()
        written.vertices = transform.to_source(mesh.vertices)
    write_mesh(written, out_path)
    return {"out": str(out_path), "method": method, "faces": int(len(mesh.faces)),
            "vertices": int(len(mesh.vertices)), "resolution": resolution if method == "udf" else None,
            "seconds": round(seconds, 3), "preview": str(png) if png else None, "stats": stats}


def estimate_udf_offset(udf_fn, points: np.ndarray, device="cpu", quantile: float = 0.9,
                        max_points: int = 20_000) -> float:
    """The level a learned UDF takes on its surface, from points on it (N, 3) frame units (e.g. the NDF dense
    cloud): the ``quantile`` of the field there (frame units; 0.0 for no points). A trained decoder rarely
    reaches exactly 0, so :func:`mesh_from_udf` needs this as ``udf_offset`` to keep its faces."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return 0.0
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    u, _ = _evaluate(udf_fn, pts, DEFAULT_CHUNK, torch.device(device), grad=False)
    return float(np.quantile(u, quantile))


def _preview_path(mesh_path):
    """``x.mesh.ply`` -> ``x.mesh.png``."""
    return mesh_path.with_suffix(".png")
