"""THE definition of "interior" for meshes: a surface point is interior when it is not on the outer shell.

Definition (method ``"closing"``; every length is relative to the mesh's own bbox, D = its diagonal):

1. **Grid.** Voxels of edge ``h = longest_bbox_side / resolution`` cover the bbox plus a free border of
   ``ceil(r / h) + 3`` voxels on every side (so a ball can roll all the way round the model).
2. **Surface splat.** Every triangle is sampled on a barycentric lattice with spacing <= h / 2; every voxel
   that holds a sample is *surface*. Open shells, thin parts and triangle soups splat like any other part.
3. **Closing of the free space (outside air).** ``r = closing_radius * D``. A *ball centre* is a voxel
   farther than r from every surface voxel; the ball centres 6-connected to the grid border are flood-filled
   and the union of their balls is the space a ball of radius r reaches from outside. Openings narrower than
   ``2 r`` (door seams, missing faces, small holes) let no ball through, so they do not expose what is
   behind them. That region is then grown through free space by ``pocket_depth * D`` (6-connected steps):
   shallow pockets a ball cannot enter (the gap between a tyre and its arch, the wedge where a wheel
   touches the body) are outside air too, while a cabin behind a small hole is exposed only that close to
   the hole.
4. **Cavities.** The free space that is not outside air is *enclosed*. An enclosed region counts as a
   cavity only when a ball of radius ``min_cavity_radius * D`` fits somewhere in it (tested on a 2x coarser
   grid): the tube of a closed tyre around its rim or the overlap of two intersecting parts is no cabin.
   **4b. Rooms behind windows.** A second, larger ball (``window_radius * D``, on the 2x coarser grid) is
   rolled the same way; it cannot pass an opening narrower than ``2 * window_radius`` (a window without
   glass, an open sunroof). Outside air that only the small balls reach is a *pocket*; a pocket is a room,
   and counts as a cavity, when a cavity ball fits in it and from some point deep in it all 13 lines of the
   26-neighbourhood (``min_enclosed_lines``) meet the surface both ways. The slab under a car's floor, a
   wheel's dish or the corners of an open crate are pockets too, but some line from each of their points
   leaves into open air.
5. **Classification.** A point is *exterior* when a voxel centre of outside air (rooms excluded) lies
   within ``margin`` voxels of it, and *interior* when it is not exterior and a cavity voxel centre lies
   within ``margin + 1`` voxels (exact distances from the point, not from its voxel).

No step measures how far an interior part is from the shell or how cluttered its surroundings are: a thin
rod in a closed cabin is as interior as a seat. Limits, by construction: a part closer than about
``margin`` voxels to the outer side of the shell (0.5% of D at 256 voxels) reads as shell; parts within
``pocket_depth`` of a window opening read as exterior; a cabin behind an opening wider than
``2 * window_radius`` (a convertible with its top down, a car body without a floor) is in plain view from
outside and reads as exterior.

Defaults (:class:`InteriorParams`): 192 voxels along the longest side, r = 2% of D (1% let the balls in
through the 10-15 cm missing faces of coarse synthetic hulls), pocket depth 3% of D, cavity ball 3% of D,
margin 1.75 voxels, window ball 8% of D (a real car's side window is about 4.5% of D tall, a windscreen
7-8%, a sunroof 5% wide; 8% closes all of them but not the open top of a crate or a convertible), all 13
lines. Measured (benchmarks/interior.py, data_manifests/README.md): per-point accuracy >=
0.97 on every variant of :mod:`fullformer.synth.variants` and on the glazed synthetic cars, hull-only
shapes <= 0.015, ~1.8 CPU s for a 50k-face car (0.7 s at resolution 192).

The Blender backend (``blender_scripts/score_interior.py``) carries a numpy-only twin of this algorithm
(a ``blender`` binary's Python has no scipy): the functions marked below are copied verbatim and
``tests/test_interior.py`` checks both the copies and the point-by-point agreement. This module is the
reference: change the algorithm here and re-copy the twin.

Public API::

    InteriorParams(resolution=192, closing_radius=0.02, min_cavity_radius=0.03, pocket_depth=0.03, margin=1.75,
                   window_radius=0.08, min_enclosed_lines=13)
    classify_points(vertices (V,3), faces (F,3), points (N,3), params=None) -> (N,) bool, True = interior
    interior_face_mask(vertices, faces, params=None) -> (F,) bool
    sample_surface_seeded(vertices, faces, n, seed) -> (points (n,3), face index (n,))  (the scorers' sampler)
    classify_points_detail(...) -> {"interior", "exterior", "near_cavity"} (N,) bool each
    CloudSplat(neighbours=5, radius_scale=1.0, max_radius_ratio=3.0, extra_margin=0.5)
    classify_cloud_points(points (N,3), params=None, splat=None) -> (N,) bool, True = interior (a cloud)

**Point clouds.** A cloud has no triangles to splat in step 2, so each point is splatted as a small flat
disk (a surfel, :class:`CloudSplat`): in the plane of its nearest points, of about the local point spacing in
radius. Overlapping disks close the splat wherever the cloud is dense and keep it as thin as a triangle
splat; steps 1 and 3-5 are the same (the grid is the cloud's own bbox). Where the cloud is too sparse the
disks leave holes a ball can pass, and parts closer to the shell than about the point spacing merge with it:
accuracy against per-face truth by density is measured in ``benchmarks/interior.py --clouds`` and tabled in
docs/metrics.md.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

__all__ = [
    "METHOD",
    "CloudSplat",
    "InteriorParams",
    "classify_cloud_points",
    "classify_cloud_points_detail",
    "classify_on_grid",
    "classify_points",
    "classify_points_detail",
    "connected_to",
    "enclosed_lines",
    "grid_frame",
    "grow_within",
    "interior_face_mask",
    "near_any",
    "sample_surface_seeded",
    "splat_disks",
    "splat_triangles",
    "squared_distance_truncated",
    "surface_grid",
    "upsample2",
    "window_cabins",
]

METHOD = "closing"
# the functions the Blender twin carries verbatim, in its order (scripts/sync_interior_twin.py copies them)
TWIN_FUNCTIONS = ("sample_surface_seeded", "grid_frame", "splat_triangles", "squared_distance_truncated",
                  "grow_within", "border_mask", "coarsen_any", "upsample2", "near_any", "enclosed_lines",
                  "window_cabins", "classify_on_grid")
SPLAT_SPACING = 0.5  # lattice spacing in voxels: <= 1/2 leaves no voxel gap a 6-connected fill could pass


@dataclass(frozen=True)
class InteriorParams:
    """Parameters of the interior definition (recorded with every score: ``asdict(params)``).

    resolution: voxels along the bbox's longest side (>= 32; 192 default).
    closing_radius: ball radius r as a fraction of the bbox diagonal (0.02 default): openings narrower than
        2 r do not expose what is behind them.
    min_cavity_radius: an enclosed cavity counts only when a ball of this radius (fraction of the bbox
        diagonal, 0.03 default) fits in it; smaller pockets (a tyre's tube around its rim, the wedge where a
        wheel touches an arch, overlapping parts) are not an interior.
    pocket_depth: how far (fraction of the bbox diagonal, 0.03 default) outside air reaches, through free
        space, beyond where the balls reach: pockets that shallow are outside (a tyre in a deep arch).
    margin: tolerance in voxels added to r when deciding whether a ball touches a point (1.75 default; it
        absorbs the splat's quantisation, about one voxel).
    """

    # one line per field, for command-line help (curation/cli_curate.py builds its options from these)
    HELP = {
        "resolution": "Voxels along the bbox's longest side.",
        "closing_radius": "Small ball radius (fraction of the bbox diagonal): gaps narrower than twice it stay closed.",
        "min_cavity_radius": "A cavity counts when a ball this large (fraction of the diagonal) fits in it.",
        "pocket_depth": "Shallow pockets beyond the balls' reach (fraction of the diagonal) count as outside.",
        "margin": "Touch tolerance in voxels.",
        "window_radius": "Window ball radius (fraction of the diagonal): a room behind openings narrower than "
                         "twice it (glass-less windows, open sunroof) counts as a cabin; 0 turns this off.",
        "min_enclosed_lines": "A pocket is a room when some deep point in it sees walls both ways along at least "
                              "this many of 13 lines.",
    }

    resolution: int = 192
    closing_radius: float = 0.02
    min_cavity_radius: float = 0.03
    pocket_depth: float = 0.03
    margin: float = 1.75
    window_radius: float = 0.08
    min_enclosed_lines: int = 13

    def __post_init__(self):
        if int(self.resolution) < 32:
            raise ValueError(f"InteriorParams.resolution must be >= 32, got {self.resolution}")
        if not 0.0 < float(self.closing_radius) < 0.5:
            raise ValueError(f"InteriorParams.closing_radius must be in (0, 0.5), got {self.closing_radius}")
        if not float(self.closing_radius) <= float(self.min_cavity_radius) < 0.5:
            raise ValueError("InteriorParams.min_cavity_radius must be in [closing_radius, 0.5), got "
                             f"{self.min_cavity_radius}")
        if not 0.0 <= float(self.pocket_depth) < 0.5:
            raise ValueError(f"InteriorParams.pocket_depth must be in [0, 0.5), got {self.pocket_depth}")
        if not 0.0 <= float(self.margin) <= 16.0:
            raise ValueError(f"InteriorParams.margin must be in [0, 16] voxels, got {self.margin}")
        if not (float(self.window_radius) == 0.0 or float(self.closing_radius) < float(self.window_radius) < 0.5):
            raise ValueError("InteriorParams.window_radius must be 0 (off) or in (closing_radius, 0.5), got "
                             f"{self.window_radius}")
        if not 1 <= int(self.min_enclosed_lines) <= 13:
            raise ValueError(f"InteriorParams.min_enclosed_lines must be in [1, 13], got {self.min_enclosed_lines}")

    def record(self) -> dict:
        """The dict stored in score rows and manifests: {"method": "closing", resolution, closing_radius, margin}."""
        return {"method": METHOD, **asdict(self)}


# ----------------------------------------------------------------------------- sampling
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


# ----------------------------------------------------------------------------- grid
# Everything from here to classify_on_grid is numpy only and is copied verbatim into the Blender script's
# twin (blender_scripts/score_interior.py); only the flood fill differs (scipy.ndimage.label here).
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


def upsample2(coarse: np.ndarray, shape) -> np.ndarray:
    """Inverse of :func:`coarsen_any`'s block map: every fine voxel takes its 2x2x2 block's value, cut to ``shape``."""
    up = np.repeat(np.repeat(np.repeat(coarse, 2, 0), 2, 1), 2, 2)
    return up[:shape[0], :shape[1], :shape[2]]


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


def connected_to(mask: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """Voxels of ``mask`` 6-connected (inside ``mask``) to a True voxel of ``seeds & mask``. (shape) bool."""
    labels, n = ndimage.label(mask)  # default structure: 6-connectivity
    keep = np.zeros(n + 1, dtype=bool)
    keep[labels[seeds & mask]] = True
    keep[0] = False
    return keep[labels]


def surface_grid(vertices, faces, params: InteriorParams):
    """Splat of a mesh on its interior grid -> (surface (X, Y, Z) bool, origin (3,), h, voxels per diagonal)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise ValueError("mesh has no faces")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("NaN or infinite vertex coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"face index out of range [0, {len(vertices)})")
    origin, h, shape, per_diag = grid_frame(vertices, params.resolution, params.closing_radius)
    return splat_triangles(vertices, faces, origin, h, shape), origin, h, per_diag


def classify_points_detail(vertices, faces, points, params: InteriorParams | None = None) -> dict:
    """:func:`classify_points` with the intermediate flags: {"interior", "exterior", "near_cavity"} (N,) bool."""
    params = params or InteriorParams()
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    surface, origin, h, per_diag = surface_grid(vertices, faces, params)
    interior, exterior, near_cavity = classify_on_grid(
        surface, per_diag, params.closing_radius, params.pocket_depth, params.min_cavity_radius,
        params.margin, (points - origin) / h, connected_to, params.window_radius, params.min_enclosed_lines)
    return {"interior": interior, "exterior": exterior, "near_cavity": near_cavity}


# ----------------------------------------------------------------------------- point clouds
@dataclass(frozen=True)
class CloudSplat:
    """How a point cloud is splatted in place of triangles (recorded with every cloud score: ``asdict``).

    Each point stands for a flat disk of the surface around it (a surfel): centred on the point, in the
    plane of its ``neighbours`` nearest points (the two main axes of their covariance), of radius
    ``radius_scale`` x the distance to the ``neighbours``-th of them (capped at ``max_radius_ratio`` x the
    cloud's median of that distance, so a stray point does not splat a large disk). Disks of neighbouring
    points overlap, so the splat is closed wherever the cloud is dense, and it is as thin as a triangle
    splat, so walls keep their thickness and gaps their width. A disk strays from the surface by up to
    about half a voxel more than a triangle's lattice (its plane is fitted, and tilted where the surface
    bends), so ``extra_margin`` voxels are added to the definition's ``margin`` (measured: hull-only shapes
    read 0.015-0.022 interior at 32k points with 0, 0.009-0.016 with 0.5).
    """

    neighbours: int = 5
    radius_scale: float = 1.0
    max_radius_ratio: float = 3.0
    extra_margin: float = 0.5

    def __post_init__(self):
        if not 3 <= int(self.neighbours) <= 64:
            raise ValueError(f"CloudSplat.neighbours must be in [3, 64], got {self.neighbours}")
        if not 0.0 < float(self.radius_scale) <= 4.0:
            raise ValueError(f"CloudSplat.radius_scale must be in (0, 4], got {self.radius_scale}")
        if not float(self.max_radius_ratio) >= 1.0:
            raise ValueError(f"CloudSplat.max_radius_ratio must be >= 1, got {self.max_radius_ratio}")
        if not 0.0 <= float(self.extra_margin) <= 4.0:
            raise ValueError(f"CloudSplat.extra_margin must be in [0, 4] voxels, got {self.extra_margin}")


def surfel_disks(points: np.ndarray, splat: CloudSplat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Disks of a cloud (N, 3) (N > ``splat.neighbours``) -> (first axis (N, 3), second axis (N, 3), radius (N,)),
    axes unit length, radius in the points' units."""
    k = int(splat.neighbours)
    dist, nb = cKDTree(points).query(points, k=k + 1)  # the point itself comes first
    near = points[nb]  # (N, k + 1, 3)
    near = near - near.mean(axis=1, keepdims=True)
    _, axes = np.linalg.eigh(np.einsum("nki,nkj->nij", near, near))  # ascending: the normal is axes[..., 0]
    radius = dist[:, k] * float(splat.radius_scale)
    radius = np.minimum(radius, float(splat.max_radius_ratio) * float(np.median(radius)))
    return axes[:, :, 2], axes[:, :, 1], radius


def splat_disks(points: np.ndarray, first: np.ndarray, second: np.ndarray, radius: np.ndarray,
                origin: np.ndarray, h: float, shape: tuple) -> np.ndarray:
    """(shape) bool grid, True in every voxel that holds a point of a square lattice on a disk.

    Disk i: centre ``points[i]``, axes ``first[i]``, ``second[i]``, radius ``radius[i]`` (points' units). The
    lattice spacing is <= SPLAT_SPACING voxels (as for triangles); disks are grouped by lattice size."""
    grid = np.zeros(shape, dtype=bool)
    flat = grid.reshape(-1)
    hi = np.asarray(shape, dtype=np.int64) - 1
    strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)
    p = ((points - origin) / h).astype(np.float32)  # voxel units from here on
    u = (first * (radius / h)[:, None]).astype(np.float32)  # axes scaled to the radius
    v = (second * (radius / h)[:, None]).astype(np.float32)
    n_sub = np.maximum(1, np.ceil(radius / (SPLAT_SPACING * h)).astype(np.int64))
    for n in np.unique(n_sub):
        sel = np.nonzero(n_sub == n)[0]
        i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
        keep = i * i + j * j <= n * n
        wi = (i[keep] / n).astype(np.float32)[None, :, None]
        wj = (j[keep] / n).astype(np.float32)[None, :, None]
        step = max(1, int(2_000_000 // wi.shape[1]))  # bounds the (disks x samples x 3) temporary
        for s in range(0, len(sel), step):
            d = sel[s:s + step]
            pts = p[d][:, None] + wi * u[d][:, None] + wj * v[d][:, None]
            idx = np.floor(pts.reshape(-1, 3)).astype(np.int64)
            np.clip(idx, 0, hi, out=idx)
            flat[idx @ strides] = True
    return grid


def cloud_surface_grid(points, params: InteriorParams, splat: CloudSplat):
    """Disk splat of a cloud on its interior grid -> (surface bool grid, origin (3,), h, voxels per diagonal)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) <= int(splat.neighbours):
        raise ValueError(f"a cloud of {len(points)} points is too small to splat: needs more than "
                         f"{splat.neighbours} (CloudSplat.neighbours)")
    if not np.all(np.isfinite(points)):
        raise ValueError("NaN or infinite point coordinates")
    origin, h, shape, per_diag = grid_frame(points, params.resolution, params.closing_radius)
    unique = np.unique(points, axis=0)  # repeated points (an up-sampled cloud) would give disks of radius 0
    if len(unique) <= int(splat.neighbours):
        raise ValueError(f"a cloud of {len(unique)} distinct points is too small to splat: needs more than "
                         f"{splat.neighbours} (CloudSplat.neighbours)")
    return splat_disks(unique, *surfel_disks(unique, splat), origin, h, shape), origin, h, per_diag


def classify_cloud_points_detail(points, params: InteriorParams | None = None,
                                 splat: CloudSplat | None = None) -> dict:
    """:func:`classify_cloud_points` with the intermediate flags: {"interior", "exterior", "near_cavity"} (N,)."""
    params, splat = params or InteriorParams(), splat or CloudSplat()
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    surface, origin, h, per_diag = cloud_surface_grid(points, params, splat)
    interior, exterior, near_cavity = classify_on_grid(
        surface, per_diag, params.closing_radius, params.pocket_depth, params.min_cavity_radius,
        params.margin + float(splat.extra_margin), (points - origin) / h, connected_to, params.window_radius,
        params.min_enclosed_lines)
    return {"interior": interior, "exterior": exterior, "near_cavity": near_cavity}


def classify_cloud_points(points, params: InteriorParams | None = None, splat: CloudSplat | None = None) -> np.ndarray:
    """(N,) bool, True = interior, for the points (N, 3) of a cloud sampled from a surface: the definition
    above with the cloud's disks (:class:`CloudSplat`) splatted in place of triangles (steps 1, 3-5 as for
    meshes, in the cloud's own bbox). Meant for dense clouds; how accuracy falls with density is measured in
    ``benchmarks/interior.py --clouds`` (docs/metrics.md). Raises ValueError for non-finite points, a cloud
    of at most ``splat.neighbours`` points or a degenerate bbox.
    """
    return classify_cloud_points_detail(points, params, splat)["interior"]


def classify_points(vertices, faces, points, params: InteriorParams | None = None) -> np.ndarray:
    """(N,) bool, True = interior (not on the outer shell), for points (N, 3) in the mesh's own units.

    vertices (V, 3) float, faces (F, 3) int. The points need not lie on the mesh (but the definition is
    meant for surface points). Raises ValueError for a mesh without faces, with non-finite vertices, face
    indices out of range or a degenerate bbox.
    """
    return classify_points_detail(vertices, faces, points, params)["interior"]


# barycentric sample positions inside a face: the centroid and three points halfway to the vertices
_FACE_BARY = np.array([[1 / 3, 1 / 3, 1 / 3], [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])


def interior_face_mask(vertices, faces, params: InteriorParams | None = None) -> np.ndarray:
    """(F,) bool: a face is interior when most of its samples are interior.

    Each face is sampled at its centroid and halfway from it to each vertex (4 points, equal area shares);
    ties (2 of 4) count as interior only when the centroid is interior.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri = vertices[faces]  # (F, 3, 3)
    pts = np.einsum("sk,fkd->fsd", _FACE_BARY, tri).reshape(-1, 3)
    flags = classify_points(vertices, faces, pts, params).reshape(len(faces), len(_FACE_BARY))
    votes = flags.sum(axis=1)
    return (votes > 2) | ((votes == 2) & flags[:, 0])
