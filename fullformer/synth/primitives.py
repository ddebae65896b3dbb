"""Vectorised mesh primitives for the procedural ShapeNet-style generator.

Conventions (all functions):

* vertices are ``(V, 3) float64`` arrays in metres (any consistent unit works; the writer normalises),
  faces are ``(F, 3) int64`` arrays of 0-based vertex indices into the returned vertices;
* closed primitives are wound counter-clockwise seen from outside (right-hand normals point outward);
* ``axis`` arguments are 3-vectors (need not be unit length); ``center`` arguments are 3-vectors.
"""
from __future__ import annotations

import numpy as np

Mesh = tuple[np.ndarray, np.ndarray]  # (vertices (V,3) float64, faces (F,3) int64)


# ----------------------------------------------------------------------------------------- small helpers
def rotation_matrix(axis, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    x, y, z = a
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


def frame_from_axis(axis) -> np.ndarray:
    """(3, 3) orthonormal frame whose columns (u, v, w) satisfy w = axis/|axis| and u x v = w."""
    w = np.asarray(axis, dtype=np.float64)
    w = w / np.linalg.norm(w)
    helper = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, w)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    return np.stack([u, v, w], axis=1)


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) triangle areas (units^2) of ``faces`` into ``vertices``."""
    v = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed enclosed volume (units^3); positive for a closed, outward-wound surface."""
    v = vertices[faces]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def orient_outward(mesh: Mesh) -> Mesh:
    """Flip all faces of a closed(ish) mesh if its signed volume is negative."""
    v, f = mesh
    if signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


def transform(mesh: Mesh, rotation: np.ndarray | None = None, translation=None) -> Mesh:
    """Apply ``v @ rotation.T + translation`` (rotation (3,3), translation (3,)); faces unchanged."""
    v, f = mesh
    if rotation is not None:
        v = v @ np.asarray(rotation).T
    if translation is not None:
        v = v + np.asarray(translation, dtype=np.float64)
    return v, f


def mirror_x(mesh: Mesh) -> Mesh:
    """Mirror across the x = 0 plane, reversing the winding so normals stay outward."""
    v, f = mesh
    return v * np.array([-1.0, 1.0, 1.0]), f[:, ::-1].copy()


# ----------------------------------------------------------------------------------------- grids and lofts
def grid_faces(n_rows: int, n_cols: int, wrap: bool = False) -> np.ndarray:
    """Triangles of a row-major vertex grid (vertex ``r * n_cols + c``).

    Each cell (r, c) -- between rows r, r+1 and columns c, c+1 (c+1 taken mod n_cols when ``wrap``) --
    becomes the two triangles ``(a, b, d)``, ``(a, d, e)`` with a=(r,c), b=(r,c+1), d=(r+1,c+1), e=(r+1,c);
    cell (r, c) owns faces ``2 * (r * n_cells_per_row + c)`` and ``+1``. Returns (2*cells, 3) int64.
    """
    nc = n_cols if wrap else n_cols - 1
    r, c = np.meshgrid(np.arange(n_rows - 1), np.arange(nc), indexing="ij")
    r, c = r.ravel(), c.ravel()
    c1 = (c + 1) % n_cols
    a = r * n_cols + c
    b = r * n_cols + c1
    d = (r + 1) * n_cols + c1
    e = (r + 1) * n_cols + c
    f = np.empty((len(a) * 2, 3), dtype=np.int64)
    f[0::2] = np.stack([a, b, d], axis=1)
    f[1::2] = np.stack([a, d, e], axis=1)
    return f


def loft(loops: np.ndarray, cap_start: bool = True, cap_end: bool = True) -> Mesh:
    """Skin a sequence of closed loops ``(n_rows, n_cols, 3)`` into a tube, optionally fan-capping the ends.

    Faces: first the tube, ``2 * (n_rows - 1) * n_cols`` (cell (r, c) owns faces 2*(r*n_cols+c), +1, see
    :func:`grid_faces`), then the start cap (``n_cols``), then the end cap (``n_cols``). Cap centres are
    the loop centroids, appended after the grid vertices. Winding is outward when each loop runs
    counter-clockwise seen from the side the rows advance towards (use :func:`orient_outward` otherwise).
    """
    n_rows, n_cols, _ = loops.shape
    v = loops.reshape(-1, 3)
    faces = [grid_faces(n_rows, n_cols, wrap=True)]
    verts = [v]
    nv = len(v)
    c = np.arange(n_cols)
    c1 = (c + 1) % n_cols
    if cap_start:
        verts.append(loops[0].mean(axis=0, keepdims=True))
        faces.append(np.stack([np.full(n_cols, nv), c1, c], axis=1))
        nv += 1
    if cap_end:
        verts.append(loops[-1].mean(axis=0, keepdims=True))
        base = (n_rows - 1) * n_cols
        faces.append(np.stack([np.full(n_cols, nv), base + c, base + c1], axis=1))
        nv += 1
    return np.concatenate(verts), np.concatenate(faces).astype(np.int64)


def revolve(radii: np.ndarray, zs: np.ndarray, n_seg: int, center=(0.0, 0.0, 0.0),
            cap_start: bool = True, cap_end: bool = True, ry_scale: float = 1.0) -> Mesh:
    """Surface of revolution about the z axis: radius ``radii[i]`` (metres) at height ``zs[i]``.

    ``radii`` and ``zs`` are (n,) arrays (zs increasing); ``ry_scale`` squashes the y radius (ellipse).
    Returns a closed (capped) or open tube translated to ``center``.
    """
    t = np.linspace(0.0, 2.0 * np.pi, n_seg, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t) * ry_scale], axis=1)  # (n_seg, 2)
    loops = np.empty((len(zs), n_seg, 3))
    loops[:, :, :2] = radii[:, None, None] * ring[None]
    loops[:, :, 2] = np.asarray(zs)[:, None]
    v, f = loft(loops, cap_start=cap_start, cap_end=cap_end)
    return v + np.asarray(center, dtype=np.float64), f


# ----------------------------------------------------------------------------------------- solids
def box(center, size, subdiv: int = 1, rotation: np.ndarray | None = None) -> Mesh:
    """Closed axis-aligned box of ``size`` (sx, sy, sz) metres, rotated by ``rotation`` (3,3) about its
    centre, then placed at ``center``. Each face is an ``subdiv x subdiv`` grid: 12*subdiv^2 triangles;
    shared edge/corner vertices are merged, so the box is watertight."""
    n = int(max(1, subdiv)) + 1
    s = np.linspace(-0.5, 0.5, n)
    a, b = np.meshgrid(s, s, indexing="ij")
    a, b = a.ravel(), b.ravel()
    half = np.full_like(a, 0.5)
    f_one = grid_faces(n, n)
    vs, fs = [], []
    # (u, v, normal) axis triples; u x v = +normal keeps the grid winding outward.
    for ax_u, ax_v, ax_n in ((1, 2, 0), (2, 0, 1), (0, 1, 2)):
        for sign in (1.0, -1.0):
            p = np.empty((len(a), 3))
            p[:, ax_n] = sign * half
            if sign > 0:
                p[:, ax_u], p[:, ax_v] = b, a
            else:
                p[:, ax_u], p[:, ax_v] = a, b
            fs.append(f_one + sum(len(x) for x in vs))
            vs.append(p)
    v, f = merge_exact((np.concatenate(vs), np.concatenate(fs)))  # exact: coordinates are +-0.5 grids
    v = v * np.asarray(size, dtype=np.float64)
    if rotation is not None:
        v = v @ np.asarray(rotation).T
    return v + np.asarray(center, dtype=np.float64), f


def cylinder(center, axis, radius: float, length: float, n_seg: int = 24, caps: bool = True,
             n_len: int = 1) -> Mesh:
    """Cylinder of ``radius`` and ``length`` (metres) centred at ``center`` along ``axis``.

    ``n_seg`` segments around, ``n_len`` segments along; capped with triangle fans when ``caps``.
    Faces: 2*n_seg*n_len (+ 2*n_seg for caps).
    """
    zs = np.linspace(-0.5 * length, 0.5 * length, int(n_len) + 1)
    v, f = revolve(np.full(len(zs), float(radius)), zs, n_seg, cap_start=caps, cap_end=caps)
    return transform((v, f), frame_from_axis(axis), center)


def torus(center, axis, major: float, minor: float, n_major: int = 32, n_minor: int = 12,
          minor_axial: float | None = None) -> Mesh:
    """Closed torus around ``axis`` through ``center``: tube centre-line radius ``major``, tube radius
    ``minor`` radially and ``minor_axial`` (default ``minor``) along the axis -- an elliptical tube gives
    tyre-like shapes. Faces: 2*n_major*n_minor; vertices: n_major*n_minor."""
    ma = minor if minor_axial is None else minor_axial
    u = np.linspace(0.0, 2.0 * np.pi, n_major, endpoint=False)
    w = np.linspace(0.0, 2.0 * np.pi, n_minor, endpoint=False)
    U, W = np.meshgrid(u, w, indexing="ij")
    r = major + minor * np.cos(W)
    v = np.stack([r * np.cos(U), r * np.sin(U), ma * np.sin(W)], axis=-1).reshape(-1, 3)
    f = grid_faces(n_major, n_minor, wrap=True)
    # close the seam along the major direction as well
    fa = grid_faces(2, n_minor, wrap=True)
    last = (n_major - 1) * n_minor
    seam = np.where(fa < n_minor, fa + last, fa - n_minor)
    f = np.concatenate([f, seam])
    v, f = orient_outward((v, f))
    return transform((v, f), frame_from_axis(axis), center)


def extrude_polygon(poly_zy: np.ndarray, x0: float, x1: float) -> Mesh:
    """Prism from a convex 2-D polygon given in the (z, y) plane, extruded along x from ``x0`` to ``x1``.

    ``poly_zy`` is (n, 2) in metres, any orientation. Faces: 2n (walls) + 2n (fan caps).
    """
    p = np.asarray(poly_zy, dtype=np.float64)
    n = len(p)
    loops = np.empty((2, n, 3))
    loops[:, :, 0] = np.array([x0, x1])[:, None]
    loops[:, :, 1] = p[None, :, 1]
    loops[:, :, 2] = p[None, :, 0]
    return orient_outward(loft(loops))


def merge_exact(mesh: Mesh) -> Mesh:
    """Merge bit-identical vertices (deterministic; keeps first-occurrence order)."""
    v, f = mesh
    _, first, inv = np.unique(v, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return v[first[order]], remap[inv.reshape(-1)][f]


def smooth_curve(points_xy, x_eval: np.ndarray, sigma: float, n_fine: int = 4000) -> np.ndarray:
    """Evaluate a piecewise-linear curve through ``points_xy`` ((k, 2), x increasing) at ``x_eval``,
    after Gaussian smoothing with standard deviation ``sigma`` (same units as x): rounds the corners of
    a polygonal profile. Ends are edge-padded so endpoint values are preserved approximately."""
    p = np.asarray(points_xy, dtype=np.float64)
    xs = np.linspace(p[0, 0], p[-1, 0], n_fine)
    ys = np.interp(xs, p[:, 0], p[:, 1])
    dx = xs[1] - xs[0]
    k = max(1, int(round(3 * sigma / dx)))
    t = np.arange(-k, k + 1) * dx
    ker = np.exp(-0.5 * (t / max(sigma, 1e-12)) ** 2)
    ker /= ker.sum()
    ys = np.convolve(np.pad(ys, k, mode="edge"), ker, mode="valid")
    return np.interp(x_eval, xs, ys)
