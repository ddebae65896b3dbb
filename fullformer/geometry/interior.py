"""THE definition of "interior" for meshes: a surface point is interior when it is not on the outer shell.

Definition (method ``"closing"``; every length is relative to the mesh's own bbox):

1. **Grid.** Voxels of edge ``h = longest_bbox_side / resolution`` cover the bbox plus a free border of
   ``ceil(r / h) + 3`` voxels on every side (so a ball can roll all the way round the model).
2. **Surface splat.** Every triangle is sampled on a barycentric lattice with spacing <= h / 2; every voxel
   that holds a sample is *surface*. (Thin parts, open shells and triangle soups splat like any other.)
3. **Closing of the free space.** ``r = closing_radius * bbox_diagonal``. A *ball centre* is a free voxel
   whose Euclidean distance to the nearest surface voxel exceeds ``r`` (so a ball of radius r centred there
   touches no surface). The *exterior centres* are the ball centres 6-connected to the grid border
   (flood fill). The exterior region is the union of those balls: space a ball of radius r can reach from
   outside. Openings narrower than ``2 r`` (door seams, missing faces, small holes) let no ball through, so
   they do not expose what lies behind them; a wheel arch, the underbody or the outside of a hull are
   reached.
4. **Classification.** A point p is *exterior* when its distance to the nearest exterior centre is at most
   ``r + margin * h`` (the ball touches it, up to the grid's quantisation), otherwise *interior*.
   The distance is read from an exact Euclidean distance transform with trilinear interpolation.

No step looks at how far an interior part is from the shell or how large its cavity is; only the outer
shell's reachability matters. The limit is resolution: a part closer than about ``margin`` voxels to the
outer side of the shell (0.5-0.7% of the diagonal at 256 voxels) reads as shell.

Defaults (:class:`InteriorParams`): resolution 256 voxels along the longest side, closing radius 1% of the
bbox diagonal, margin 1.75 voxels. Measured accuracy and speed: ``benchmarks/interior.py`` and
data_manifests/README.md.

The Blender backend (``blender_scripts/score_interior.py``) carries a numpy-only twin of this algorithm
(a ``blender`` binary's Python has no scipy); ``tests/test_interior.py`` checks the twin point by point.
This module is the reference: change the algorithm here and in the twin together.

Public API::

    InteriorParams(resolution=256, closing_radius=0.01, margin=1.75)
    classify_points(vertices (V,3), faces (F,3), points (N,3), params=None) -> (N,) bool, True = interior
    interior_face_mask(vertices, faces, params=None) -> (F,) bool
    sample_surface_seeded(vertices, faces, n, seed) -> (points (n,3), face index (n,))  (the scorers' sampler)
    exterior_distance(vertices, faces, points, params) -> (N,) float, distance to the exterior centres / h
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["InteriorParams", "METHOD", "classify_points", "interior_face_mask", "sample_surface_seeded",
           "exterior_distance", "splat_triangles", "surface_grid", "exterior_centres", "interior_from_grid"]

METHOD = "closing"


@dataclass(frozen=True)
class InteriorParams:
    """Parameters of the interior definition (recorded with every score: ``asdict(params)``).

    resolution: voxels along the bbox's longest side (>= 32; 256 default).
    closing_radius: ball radius r as a fraction of the bbox diagonal (0.01 default): openings narrower than
        2 r do not expose what is behind them.
    margin: tolerance in voxels added to r when deciding whether a ball touches a point (1.75 default; it
        absorbs the splat's quantisation, about one voxel).
    """

    resolution: int = 256
    closing_radius: float = 0.01
    margin: float = 1.75

    def __post_init__(self):
        if int(self.resolution) < 32:
            raise ValueError(f"InteriorParams.resolution must be >= 32, got {self.resolution}")
        if not 0.0 < float(self.closing_radius) < 0.5:
            raise ValueError(f"InteriorParams.closing_radius must be in (0, 0.5), got {self.closing_radius}")
        if not 0.0 <= float(self.margin) <= 16.0:
            raise ValueError(f"InteriorParams.margin must be in [0, 16] voxels, got {self.margin}")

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
def _grid_frame(vertices: np.ndarray, params: InteriorParams):
    """(origin (3,), voxel edge h, shape (3,), r in voxels, border pad in voxels) for a mesh."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    ext = hi - lo
    longest = float(ext.max())
    if not np.isfinite(longest) or longest <= 0:
        raise ValueError("degenerate bbox (all vertices coincide or are not finite)")
    h = longest / int(params.resolution)
    r_vox = float(params.closing_radius) * float(np.linalg.norm(ext)) / h
    pad = int(math.ceil(r_vox)) + 3
    shape = np.ceil(ext / h).astype(np.int64) + 1 + 2 * pad
    origin = lo - pad * h
    return origin, h, tuple(int(s) for s in shape), r_vox, pad


def splat_triangles(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, h: float,
                    shape: tuple) -> np.ndarray:
    """(shape) bool grid, True in every voxel that holds a point of a barycentric lattice on a triangle.

    The lattice has n+1 points per edge with n = ceil(longest edge / (h / 2)); triangles are grouped by n
    so the work is vectorised. Voxel (i, j, k) covers origin + h * [i, i+1) x [j, j+1) x [k, k+1).
    """
    tri = vertices[faces]  # (F, 3, 3)
    edges = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]], axis=1)
    longest = np.linalg.norm(edges, axis=2).max(axis=1)
    n_sub = np.maximum(1, np.ceil(longest / (0.5 * h)).astype(np.int64))
    grid = np.zeros(shape, dtype=bool)
    flat = grid.reshape(-1)
    dims = np.asarray(shape, dtype=np.int64)
    strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)
    for n in np.unique(n_sub):
        sel = np.nonzero(n_sub == n)[0]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        w1, w2 = i[keep] / n, j[keep] / n  # (S,) barycentric weights of vertices 1 and 2
        # chunks keep the (faces x samples x 3) temporary below ~24 MB
        step = max(1, int(1_000_000 // len(w1)))
        for s in range(0, len(sel), step):
            t = tri[sel[s:s + step]]
            pts = t[:, None, 0] + w1[None, :, None] * (t[:, None, 1] - t[:, None, 0]) + \
                w2[None, :, None] * (t[:, None, 2] - t[:, None, 0])
            idx = np.floor((pts.reshape(-1, 3) - origin) / h).astype(np.int64)
            np.clip(idx, 0, dims - 1, out=idx)
            flat[idx @ strides] = True
    return grid


def surface_grid(vertices, faces, params: InteriorParams):
    """Splat of a mesh on its interior grid -> (grid bool, origin, h, r_vox)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise ValueError("mesh has no faces")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("NaN or infinite vertex coordinates")
    origin, h, shape, r_vox, _ = _grid_frame(vertices, params)
    return splat_triangles(vertices, faces, origin, h, shape), origin, h, r_vox


def exterior_centres(surface: np.ndarray, r_vox: float) -> np.ndarray:
    """Ball centres reachable from the grid border: free voxels farther than r_vox (voxels) from every surface
    voxel, 6-connected to the border. (shape) bool."""
    from scipy import ndimage

    free_dist = ndimage.distance_transform_edt(~surface)
    centres = free_dist > r_vox
    labels, _ = ndimage.label(centres)  # default structure: 6-connectivity
    border = np.unique(np.concatenate([labels[0].ravel(), labels[-1].ravel(), labels[:, 0].ravel(),
                                       labels[:, -1].ravel(), labels[:, :, 0].ravel(),
                                       labels[:, :, -1].ravel()]))
    border = border[border > 0]
    return np.isin(labels, border)


def _trilinear(values: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Trilinear interpolation of a (X, Y, Z) array at (N, 3) voxel-centre coordinates (clamped)."""
    hi = np.asarray(values.shape) - 1
    c = np.clip(coords, 0, hi)
    i0 = np.minimum(np.floor(c).astype(np.int64), hi - 1)
    f = c - i0
    out = np.zeros(len(c))
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1 - f[:, 2]
                out += wx * wy * wz * values[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
    return out


def interior_from_grid(centres: np.ndarray, origin, h: float, r_vox: float, points, margin: float):
    """(N,) bool interior flags and (N,) distance (voxels) from each point to the nearest exterior centre."""
    from scipy import ndimage

    dist = ndimage.distance_transform_edt(~centres).astype(np.float32)
    coords = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - origin) / h - 0.5  # voxel-centre coords
    d = _trilinear(dist, coords)
    return d > r_vox + float(margin), d


def exterior_distance(vertices, faces, points, params: InteriorParams | None = None) -> np.ndarray:
    """(N,) float: distance from each point to the nearest exterior ball centre minus r, in voxels
    (<= ``params.margin`` means on the outer shell)."""
    params = params or InteriorParams()
    surface, origin, h, r_vox = surface_grid(vertices, faces, params)
    _, d = interior_from_grid(exterior_centres(surface, r_vox), origin, h, r_vox, points, params.margin)
    return d - r_vox


def classify_points(vertices, faces, points, params: InteriorParams | None = None) -> np.ndarray:
    """(N,) bool, True = interior (not on the outer shell), for points (N, 3) in the mesh's own units.

    vertices (V, 3) float, faces (F, 3) int. The points need not lie on the mesh (but the definition is
    meant for surface points). Raises ValueError for a mesh without faces, with non-finite vertices or a
    degenerate bbox.
    """
    params = params or InteriorParams()
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    surface, origin, h, r_vox = surface_grid(vertices, faces, params)
    interior, _ = interior_from_grid(exterior_centres(surface, r_vox), origin, h, r_vox, points,
                                     params.margin)
    return interior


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
