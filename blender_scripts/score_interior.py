"""Score how much of each model's surface lies inside its outer shell -- runs inside Blender's Python ONLY.

Two ways to run the same file (it imports nothing from the project; it talks JSON files):

    python score_interior.py --job JOB.json --out RESULTS.jsonl          # bpy installed as a module
    blender -b --factory-startup --python score_interior.py -- --job JOB.json --out RESULTS.jsonl

JOB.json::

    {"models": [{"id": "...", "path": ".../model_normalized.obj"}, ...],
     "params": {"n_points": 10000, "seed": 0, "resolution": 256, "closing_radius": 0.02,
                "pocket_depth": 0.03, "min_cavity_radius": 0.03, "margin": 1.75, "fill": "auto",
                "points_dir": null, "fault_injection": null}}

For every model, in order, the script appends to RESULTS.jsonl (flushed + fsynced, so a crash loses nothing
finished) first ``{"event": "start", "id": ...}`` and then one result row::

    {"event": "result", "id", "n_points", "n_interior", "interior_ratio", "faces", "parts",
     "bbox": [[xmin, ymin, zmin], [xmax, ymax, zmax]], "seconds", "cpu_seconds", "blender_version",
     "backend": "blender", "method": "closing", "fill": "scipy" | "numpy",
     "error": null | "reason"}

The "start" line lets the parent (curation/blender.py) name the culprit when Blender crashes or hangs.

Method. Blender imports the OBJ (``bpy.ops.wm.obj_import``, no axis conversion, so coordinates are the
file's own) and joins all mesh objects into one triangle list (world transforms applied, loop triangles).
N points are sampled area-weighted with a seeded numpy generator and classified by the toolkit's interior
definition (``fullformer/geometry/interior.py``: surface splat on a voxel grid, closing of the free space
with a ball of radius r, flood fill from the border, shallow pockets, significant cavities). This file
carries a numpy-only TWIN of that algorithm, because a ``blender`` binary's Python has numpy but not scipy:
the functions between the "twin" markers below are verbatim copies of the module's (a test checks that and
the point-by-point agreement). Only the flood fill differs: ``scipy.ndimage.label`` when scipy imports
(the bpy module in the toolkit's venv), a numpy breadth-first fill otherwise (``params.fill`` = "numpy"
forces it).

``params.points_dir``: when set, the sample points (N, 3) float32 and their interior flags are also
written to ``points_dir/<id>.npz`` (the backend-agreement test scores the same points with open3d).
``params.fault_injection``: ``{"crash": [ids], "hang": [ids]}`` -- test-only hooks that make the process die
(os._exit) or sleep forever on those ids, to exercise the parent's crash/timeout recovery.
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np

DEFAULTS = {"n_points": 10000, "seed": 0, "resolution": 192, "closing_radius": 0.02, "pocket_depth": 0.03,
            "min_cavity_radius": 0.03, "margin": 1.75, "window_radius": 0.08, "min_enclosed_lines": 13}
METHOD = "closing"

# ============================================================================ twin: begin
# Verbatim copies of fullformer/geometry/interior.py (tests/test_interior.py compares the source;
# scripts/sync_interior_twin.py writes them).
SPLAT_SPACING = 0.5  # lattice spacing in voxels (the module's SPLAT_SPACING)


def sample_surface_seeded(vertices, faces, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted uniform surface samples from ``np.random.default_rng(seed)``.

    vertices (V, 3) float, faces (F, 3) int -> points (n, 3) float64 (mesh units) and their face indices
    (n,) int64. The Blender script's twin draws exactly the same points for the same seed, which is how the
    two backends are compared point by point.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = areas.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("zero surface area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(areas) / total
    face = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(areas) - 1)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0  # fold the unit square onto the triangle
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    points = a[face] + u[:, None] * (b[face] - a[face]) + v[:, None] * (c[face] - a[face])
    return points, face.astype(np.int64)


def grid_frame(vertices: np.ndarray, resolution: int, closing_radius: float):
    """Grid for a mesh -> (origin (3,), voxel edge h, shape (3,), voxels per bbox diagonal).

    Voxels of edge h = longest bbox side / resolution cover the bbox plus a free border of
    ceil(closing_radius * diagonal / h) + 3 voxels, so a ball can roll all the way round the model.
    """
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    ext = hi - lo
    longest = float(ext.max())
    if not np.isfinite(longest) or longest <= 0:
        raise ValueError("degenerate bbox (all vertices coincide or are not finite)")
    h = longest / int(resolution)
    per_diag = float(np.linalg.norm(ext)) / h
    pad = int(math.ceil(closing_radius * per_diag)) + 3
    shape = tuple(int(s) for s in np.ceil(ext / h).astype(np.int64) + 1 + 2 * pad)
    return lo - pad * h, h, shape, per_diag


def splat_triangles(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, h: float,
                    shape: tuple) -> np.ndarray:
    """(shape) bool grid, True in every voxel that holds a point of a barycentric lattice on a triangle.

    The lattice has n+1 points per edge with n = ceil(longest edge / (SPLAT_SPACING * h)); triangles are
    grouped by n so the work is vectorised. Voxel (i, j, k) covers origin + h * [i, i+1) x [j, j+1) x [k, k+1).
    """
    a = ((vertices[faces[:, 0]] - origin) / h).astype(np.float32)  # voxel units from here on
    e1 = ((vertices[faces[:, 1]] - vertices[faces[:, 0]]) / h).astype(np.float32)
    e2 = ((vertices[faces[:, 2]] - vertices[faces[:, 0]]) / h).astype(np.float32)
    longest = np.sqrt(np.maximum(np.maximum((e1 * e1).sum(1), (e2 * e2).sum(1)), ((e2 - e1) ** 2).sum(1)))
    n_sub = np.maximum(1, np.ceil(longest / SPLAT_SPACING).astype(np.int64))
    grid = np.zeros(shape, dtype=bool)
    flat = grid.reshape(-1)
    hi = np.asarray(shape, dtype=np.int64) - 1
    strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)
    for n in np.unique(n_sub):
        sel = np.nonzero(n_sub == n)[0]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        w1 = (i[keep] / n).astype(np.float32)[None, :, None]  # barycentric weights of vertices 1 and 2
        w2 = (j[keep] / n).astype(np.float32)[None, :, None]
        step = max(1, int(2_000_000 // w1.shape[1]))  # bounds the (faces x samples x 3) temporary
        for s in range(0, len(sel), step):
            f = sel[s:s + step]
            pts = a[f][:, None] + w1 * e1[f][:, None] + w2 * e2[f][:, None]
            idx = np.floor(pts.reshape(-1, 3)).astype(np.int64)
            np.clip(idx, 0, hi, out=idx)
            flat[idx @ strides] = True
    return grid


def squared_distance_truncated(feature: np.ndarray, k: int) -> np.ndarray:
    """Exact squared Euclidean distance (voxels^2) from every voxel centre to the nearest True voxel centre
    of ``feature``, for distances <= k; farther voxels get a value > k^2 (capped at 3 k^2 + 1).

    Separable min-plus transform (one pass per axis over offsets -k..k): a feature within distance k of a
    voxel is within k along every axis, so three truncated 1D passes find it exactly. uint8 for k <= 9,
    uint16 up to k = 100.
    """
    k = int(k)
    if not 1 <= k <= 100:
        raise ValueError(f"truncation k must be in [1, 100], got {k}")
    dtype = np.uint8 if 4 * k * k + 1 <= 255 else np.uint16
    cap = dtype(3 * k * k + 1)
    cur = np.where(feature, dtype(0), cap).astype(dtype)
    for axis in range(3):
        out = cur.copy()
        n = cur.shape[axis]
        for off in range(1, min(k, n - 1) + 1):
            add = dtype(off * off)
            lo_sl = [slice(None)] * 3
            hi_sl = [slice(None)] * 3
            lo_sl[axis], hi_sl[axis] = slice(None, -off), slice(off, None)
            lo_sl, hi_sl = tuple(lo_sl), tuple(hi_sl)
            # cur <= cap and cap + k^2 <= 4 k^2 + 1 fits the dtype: no overflow
            np.minimum(out[hi_sl], cur[lo_sl] + add, out=out[hi_sl])
            np.minimum(out[lo_sl], cur[hi_sl] + add, out=out[lo_sl])
        np.minimum(out, cap, out=out)
        cur = out
    return cur


def grow_within(region: np.ndarray, allowed: np.ndarray, steps: int) -> np.ndarray:
    """``region`` grown by ``steps`` 6-neighbour steps without leaving ``allowed`` (geodesic dilation)."""
    cur = region & allowed
    for _ in range(int(steps)):
        nxt = cur.copy()
        nxt[1:] |= cur[:-1]
        nxt[:-1] |= cur[1:]
        nxt[:, 1:] |= cur[:, :-1]
        nxt[:, :-1] |= cur[:, 1:]
        nxt[:, :, 1:] |= cur[:, :, :-1]
        nxt[:, :, :-1] |= cur[:, :, 1:]
        nxt &= allowed
        cur = nxt
    return cur


def border_mask(shape) -> np.ndarray:
    """(shape) bool, True on the six faces of the grid."""
    b = np.zeros(shape, dtype=bool)
    b[0], b[-1], b[:, 0], b[:, -1], b[:, :, 0], b[:, :, -1] = True, True, True, True, True, True
    return b


def coarsen_any(grid: np.ndarray) -> np.ndarray:
    """2x2x2 blocks -> one voxel, True when any voxel of the block is (odd sizes padded with False)."""
    pad = [(0, s % 2) for s in grid.shape]
    g = np.pad(grid, pad)
    x, y, z = (s // 2 for s in g.shape)
    return g.reshape(x, 2, y, 2, z, 2).any(axis=(1, 3, 5))


def upsample2(coarse: np.ndarray, shape) -> np.ndarray:
    """Inverse of :func:`coarsen_any`'s block map: every fine voxel takes its 2x2x2 block's value, cut to ``shape``."""
    up = np.repeat(np.repeat(np.repeat(coarse, 2, 0), 2, 1), 2, 2)
    return up[:shape[0], :shape[1], :shape[2]]


def near_any(grid: np.ndarray, coords: np.ndarray, radius: float) -> np.ndarray:
    """(N,) bool: some True voxel centre of ``grid`` lies within ``radius`` of each point (exact).

    coords (N, 3): positions in voxel units (voxel (i, j, k) has its centre at (i, j, k) + 0.5). A truncated
    distance transform settles most points from their own voxel's centre (which is at most sqrt(3)/2 away);
    only the points in the undecided band are checked against every voxel centre around them.
    """
    hi = np.asarray(grid.shape) - 1
    m = int(math.ceil(radius)) + 1
    # points beyond the grid are moved onto its outer layers (free air), so no index below leaves the grid
    c = np.clip(np.asarray(coords, dtype=np.float64) - 0.5, m, hi - m)
    own = np.floor(c + 0.5).astype(np.int64)  # the voxel holding each point
    k = int(math.ceil(radius + 1.0)) + 1
    # the transform only where it is read: the points' voxel box plus k (exact there: features farther
    # than k do not change a truncated distance)
    lo_box = np.maximum(own.min(axis=0) - k, 0) if len(own) else np.zeros(3, dtype=np.int64)
    hi_box = np.minimum(own.max(axis=0) + k + 1, hi + 1) if len(own) else np.ones(3, dtype=np.int64)
    sub = grid[lo_box[0]:hi_box[0], lo_box[1]:hi_box[1], lo_box[2]:hi_box[2]]
    rel = own - lo_box
    d_own = np.sqrt(squared_distance_truncated(sub, k)[rel[:, 0], rel[:, 1], rel[:, 2]].astype(np.float64))
    slack = 0.5 * math.sqrt(3.0) + 1e-9
    found = d_own <= radius - slack
    todo = np.nonzero((d_own <= radius + slack) & ~found)[0]
    if len(todo):
        ct = c[todo]
        base = np.floor(ct).astype(np.int64)
        r2 = float(radius) ** 2
        hit = np.zeros(len(todo), dtype=bool)
        rng = np.arange(-m + 1, m + 1)
        for off in np.stack(np.meshgrid(rng, rng, rng, indexing="ij"), -1).reshape(-1, 3):
            # nearest a centre base + off can be to a point of the unit cell [base, base + 1)
            gap = np.maximum(0, np.maximum(off - 1, -off))
            if float((gap * gap).sum()) > r2:
                continue
            v = base + off
            ok = ~hit & (((v - ct) ** 2).sum(axis=1) <= r2)
            if ok.any():
                vi = v[ok]
                hit[np.nonzero(ok)[0][grid[vi[:, 0], vi[:, 1], vi[:, 2]]]] = True
        found[todo] = hit
    return found


def enclosed_lines(solid: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """(N,) int: of 13 line directions through each seed voxel, how many hit ``solid`` both ways.

    seeds (N, 3) int voxel indices of ``solid`` (a bool grid). The lines are the 13 antipodal pairs of the
    26-neighbourhood; a ray steps one neighbour at a time and escapes when it leaves the grid. A point in a
    room whose walls have window openings sees walls along most lines; a point under a car's floor sees open
    air below it along every line that is not horizontal.
    """
    dirs = np.array([(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1),
                     (0, 1, -1), (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1)], dtype=np.int64)
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1, 3)
    # one flat int8 grid with a rim: 0 free, 1 solid, 2 beyond the grid (a ray stops on 1 or 2)
    cells = np.pad(solid.astype(np.int8), 1, constant_values=2)
    flat = cells.reshape(-1)
    strides = np.array([cells.shape[1] * cells.shape[2], cells.shape[2], 1], dtype=np.int64)
    start = (seeds + 1) @ strides
    both = np.ones((len(seeds), len(dirs)), dtype=bool)
    for sign in (1, -1):
        hit = np.zeros(both.size, dtype=bool)
        active = np.nonzero(both.reshape(-1))[0]  # (seed, direction) pairs still undecided, flat
        pos = start[active // len(dirs)]
        step = (sign * dirs @ strides)[active % len(dirs)]
        while len(active):
            pos = pos + step
            v = flat[pos]
            stop = v > 0
            hit[active[v == 1]] = True
            active, pos, step = active[~stop], pos[~stop], step[~stop]
        both &= hit.reshape(both.shape)
    return both.sum(axis=1)


def window_cabins(coarse_surface: np.ndarray, air: np.ndarray, deep: np.ndarray, per_diag: float,
                  window_radius: float, pocket_steps: int, min_lines: int, fill) -> np.ndarray:
    """Step 4b: outside air that is really a room behind window-sized openings -> (fine shape) bool voxels.

    Works on the 2x coarser grid (``coarse_surface``, ``deep``; ``air`` is the fine grid's outside air). A
    ball of radius ``window_radius * D``, rolled from a free border of its own, cannot pass an opening
    narrower than twice its radius (a window without glass, an open sunroof). The air the small balls reach
    but this ball does not (after both are grown by ``pocket_steps`` fine voxels) is a *pocket*. A pocket
    component is a cabin when one of its ``deep`` voxels (a cavity ball fits there; a strided sample of at
    most 1024) sees the surface both ways along at least ``min_lines`` of 13 lines (:func:`enclosed_lines`):
    the slab under a car's floor, open below, never does.
    """
    rb = 0.5 * window_radius * per_diag  # coarse voxels
    k = int(math.ceil(rb)) + 1
    pad = k + 2
    padded = np.pad(coarse_surface, pad)
    centres = squared_distance_truncated(padded, k) > rb * rb
    outside = fill(centres, border_mask(padded.shape))
    balls = (squared_distance_truncated(outside, k) <= rb * rb)[pad:-pad, pad:-pad, pad:-pad]
    free = ~coarse_surface
    wide = grow_within(balls & free, free, int(round(pocket_steps / 2)))
    coarse_air = coarsen_any(air) & free
    pocket = coarse_air & ~wide
    cand = np.argwhere(pocket & deep)
    if len(cand) == 0:
        return np.zeros(air.shape, dtype=bool)
    cand = cand[np.unique(np.linspace(0, len(cand) - 1, min(len(cand), 1024)).astype(np.int64))]
    rooms = cand[enclosed_lines(coarse_surface, cand) >= int(min_lines)]
    if len(rooms) == 0:
        return np.zeros(air.shape, dtype=bool)
    mark = np.zeros(coarse_surface.shape, dtype=bool)
    mark[rooms[:, 0], rooms[:, 1], rooms[:, 2]] = True
    # the grown `wide` only separates rooms from the outside; a room takes back the part of the growth that
    # the window ball itself does not reach (a dashboard just behind an open windscreen is in the cabin)
    room = grow_within(fill(pocket, mark), coarse_air & ~balls, int(round(pocket_steps / 2)))
    # back on the fine grid: the coarse pocket lacks the voxels that share a block with the surface, so
    # the room grows into the fine air beside its walls (2 steps: the width of a block), never into a ball
    return grow_within(upsample2(room, air.shape), air & ~upsample2(balls, air.shape), 2)


def classify_on_grid(surface: np.ndarray, per_diag: float, closing_radius: float, pocket_depth: float,
                     min_cavity_radius: float, margin: float, coords: np.ndarray, fill,
                     window_radius: float = 0.0, min_lines: int = 13) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 3-5 of the definition on a splat -> (interior (N,), exterior (N,), near_cavity (N,)) bools.

    coords (N, 3): the points in voxel units (``(p - origin) / h``). ``fill(mask, seeds)`` returns the
    voxels of ``mask`` 6-connected to ``seeds`` (scipy here, a numpy BFS in the Blender twin).
    ``window_radius`` 0 skips step 4b (cabins behind window-sized openings).
    """
    r = closing_radius * per_diag
    free = ~surface
    centres = squared_distance_truncated(surface, int(math.ceil(r)) + 1) > r * r
    outside = fill(centres, border_mask(surface.shape))
    # the balls themselves: centres > r from every surface voxel centre, so they hold no surface voxel
    air = free & (squared_distance_truncated(outside, int(math.ceil(r)) + 1) <= r * r)
    pocket_steps = int(round(pocket_depth * per_diag))
    air = grow_within(air, free, pocket_steps)
    enclosed = free & ~air
    # significant cavities: enclosed space that holds a ball of min_cavity_radius, tested on a 2x coarser
    # grid (a coarse voxel is free only when all 8 fine ones are), so large radii stay cheap
    coarse_surface = coarsen_any(surface)
    rc = 0.5 * min_cavity_radius * per_diag
    deep = squared_distance_truncated(coarse_surface, int(math.ceil(rc)) + 1) >= rc * rc
    cavity = fill(enclosed, upsample2(deep, surface.shape) & enclosed)
    if window_radius > 0:
        cabin = window_cabins(coarse_surface, air, deep, per_diag, window_radius, pocket_steps, min_lines, fill)
        cavity |= cabin
        air &= ~cabin
    exterior = near_any(air, coords, margin)
    near_cavity = near_any(cavity, coords, margin + 1.0)
    return near_cavity & ~exterior, exterior, near_cavity


# ============================================================================ twin: end
def fill_numpy(mask, seeds):
    """Voxels of ``mask`` 6-connected (inside ``mask``) to ``seeds & mask``: breadth-first, numpy only.

    Same answer as the module's scipy-based ``connected_to``; slower, for Pythons without scipy."""
    shape = mask.shape
    padded = np.zeros(tuple(s + 2 for s in shape), dtype=bool)  # a False rim: no neighbour index wraps
    padded[1:-1, 1:-1, 1:-1] = mask
    flat = padded.reshape(-1)
    sy, sx = padded.shape[2], padded.shape[1] * padded.shape[2]
    steps = np.array([1, -1, sy, -sy, sx, -sx], dtype=np.int64)
    seeded = np.zeros_like(padded)
    seeded[1:-1, 1:-1, 1:-1] = seeds & mask
    frontier = np.flatnonzero(seeded)
    visited = np.zeros(flat.shape, dtype=bool)
    visited[frontier] = True
    while len(frontier):
        nb = (frontier[:, None] + steps[None, :]).reshape(-1)
        nb = nb[flat[nb] & ~visited[nb]]
        nb = np.unique(nb)
        visited[nb] = True
        frontier = nb
    return visited.reshape(padded.shape)[1:-1, 1:-1, 1:-1]


def fill_scipy(mask, seeds):
    """The module's ``connected_to`` (scipy.ndimage.label, 6-connectivity)."""
    from scipy import ndimage

    labels, n = ndimage.label(mask)
    keep = np.zeros(n + 1, dtype=bool)
    keep[labels[seeds & mask]] = True
    keep[0] = False
    return keep[labels]


def choose_fill(kind="auto"):
    """("scipy" | "numpy", function): scipy when it imports (and kind is not "numpy")."""
    if kind not in ("auto", "numpy", "scipy"):
        raise ValueError(f"fill must be auto, numpy or scipy, got {kind!r}")
    if kind != "numpy":
        try:
            import scipy.ndimage  # noqa: F401

            return "scipy", fill_scipy
        except ImportError:
            if kind == "scipy":
                raise
    return "numpy", fill_numpy


def classify_points(vertices, triangles, points, params, fill=fill_numpy):
    """(N,) bool interior flags of points (N, 3) on the mesh (vertices (V, 3), triangles (F, 3)), mesh units."""
    p = dict(DEFAULTS, **{k: v for k, v in params.items() if k in DEFAULTS and v is not None})
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    origin, h, shape, per_diag = grid_frame(vertices, int(p["resolution"]), float(p["closing_radius"]))
    surface = splat_triangles(vertices, triangles, origin, h, shape)
    coords = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - origin) / h
    interior, _, _ = classify_on_grid(surface, per_diag, float(p["closing_radius"]), float(p["pocket_depth"]),
                                      float(p["min_cavity_radius"]), float(p["margin"]), coords, fill,
                                      float(p["window_radius"]), int(p["min_enclosed_lines"]))
    return interior


# ----------------------------------------------------------------------------- scene handling
def clear_scene():
    """Remove every object and the data blocks they leave behind (faster than read_factory_settings)."""
    import bpy

    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    for collection in (bpy.data.meshes, bpy.data.materials, bpy.data.images, bpy.data.textures,
                       bpy.data.curves):
        for block in list(collection):
            collection.remove(block)


def import_triangles(path):
    """Import an OBJ and join its mesh objects -> (vertices (V, 3) float64, triangles (F, 3) int64, parts)."""
    import bpy

    before = set(bpy.data.objects)
    # No axis conversion: keep the file's coordinates (the open3d backend and the manifest use them).
    result = bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z", validate_meshes=True)
    if "FINISHED" not in result:
        raise RuntimeError(f"obj_import returned {sorted(result)}")
    objects = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    vert_chunks, tri_chunks, offset = [], [], 0
    for obj in objects:
        mesh = obj.data
        mesh.calc_loop_triangles()
        n_v, n_t = len(mesh.vertices), len(mesh.loop_triangles)
        if n_v == 0 or n_t == 0:
            continue
        co = np.empty(n_v * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3).astype(np.float64)
        m = np.array(obj.matrix_world, dtype=np.float64)
        co = co @ m[:3, :3].T + m[:3, 3]
        tris = np.empty(n_t * 3, dtype=np.int32)
        mesh.loop_triangles.foreach_get("vertices", tris)
        vert_chunks.append(co)
        tri_chunks.append(tris.reshape(-1, 3).astype(np.int64) + offset)
        offset += n_v
    if not tri_chunks:
        raise RuntimeError("no triangles imported (empty or unreadable OBJ)")
    return np.concatenate(vert_chunks), np.concatenate(tri_chunks), len(objects)


# ----------------------------------------------------------------------------- scoring
def score_model(model, params, version, fill_name, fill):
    t0, c0 = time.perf_counter(), time.process_time()
    row = {"event": "result", "id": model["id"], "backend": "blender", "blender_version": version,
           "method": METHOD, "fill": fill_name,
           "n_points": 0, "n_interior": 0, "interior_ratio": None, "faces": None, "parts": None,
           "bbox": None, "seconds": None, "error": None}
    try:
        clear_scene()
        vertices, triangles, parts = import_triangles(model["path"])
        if not np.all(np.isfinite(vertices)):
            raise RuntimeError("NaN or infinite vertex coordinates")
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        n_points = int(params.get("n_points", DEFAULTS["n_points"]))
        points, _ = sample_surface_seeded(vertices, triangles, n_points, int(params.get("seed", 0)))
        interior = classify_points(vertices, triangles, points, params, fill)
        n_interior = int(interior.sum())
        row.update(n_points=n_points, n_interior=n_interior, interior_ratio=n_interior / n_points,
                   faces=len(triangles), parts=int(parts), bbox=[lo.tolist(), hi.tolist()])
        if params.get("points_dir"):
            os.makedirs(params["points_dir"], exist_ok=True)
            np.savez(os.path.join(params["points_dir"], model["id"] + ".npz"),
                     points=points.astype(np.float32), interior=interior)
    except Exception as exc:  # one bad model must not stop the batch
        row["error"] = f"{model['path']}: blender: {type(exc).__name__}: {str(exc).strip()}"
    row["seconds"] = round(time.perf_counter() - t0, 4)
    row["cpu_seconds"] = round(time.process_time() - c0, 4)  # wall time misleads on a shared machine
    return row


def append_line(fh, obj):
    fh.write(json.dumps(obj) + "\n")
    fh.flush()
    os.fsync(fh.fileno())


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", required=True, help="job JSON (models + params)")
    parser.add_argument("--out", required=True, help="results JSONL, appended to")
    args = parser.parse_args(argv)
    import bpy

    with open(args.job) as fh:
        job = json.load(fh)
    params = job.get("params", {})
    fill_name, fill = choose_fill(params.get("fill") or "auto")
    faults = params.get("fault_injection") or {}
    version = bpy.app.version_string
    with open(args.out, "a") as out:
        for model in job["models"]:
            append_line(out, {"event": "start", "id": model["id"]})
            if model["id"] in faults.get("crash", ()):
                os._exit(3)
            if model["id"] in faults.get("hang", ()):
                time.sleep(1e6)
            append_line(out, score_model(model, params, version, fill_name, fill))
    clear_scene()


if __name__ == "__main__":
    # Under `blender -b --python SCRIPT -- ARGS` our arguments follow "--"; as a plain script they don't.
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    main(argv)
