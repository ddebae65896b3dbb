"""Point-cloud previews with matplotlib (Agg, headless): orthographic views coloured by depth, and a
cut-away view that removes one half of the shape so the interior (seats, bulkheads) is visible.

Points are in the toolkit frame (+y up for ShapeNet). Each view projects onto two frame axes and colours
points by their depth along the third (near = yellow, far = purple); points are splatted far-to-near into a
pixel image so near ones cover far ones. The cut-away removes every point on the near side of the mid-plane across the shape's shorter
horizontal axis (for a car: one side wall and half the cabin) and looks at the cut face from that side.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

# name -> (horizontal axis, vertical axis, depth axis, depth sign): depth sign +1 looks from +depth.
VIEWS = {
    "front": (0, 1, 2, +1),   # looking along -z
    "side": (2, 1, 0, -1),    # looking along +x
    "top": (0, 2, 1, +1),     # looking down -y
    "iso": None,              # rotated 3/4 view
}
DEFAULT_VIEWS = ("front", "side", "top", "iso", "cutaway")


def _iso_project(points: np.ndarray):
    """(N, 3) -> (u, v, depth) of a view rotated 35 deg about y then 25 deg about x."""
    a, b = np.radians(35.0), np.radians(25.0)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    p = points @ (rx @ ry).T
    return p[:, 0], p[:, 1], p[:, 2]


def cutaway_points(points: np.ndarray):
    """Drop the near half across the shorter horizontal axis (x or z).

    Returns (kept points (M, 3), view tuple (h, v, depth, sign), label)."""
    keep, view, label = cutaway_mask(points)
    return points[keep], view, label


def cutaway_mask(points: np.ndarray):
    """(N,) bool of the points the cut-away keeps, its view tuple (h, v, depth, sign) and label."""
    extent = points.max(axis=0) - points.min(axis=0) if len(points) else np.ones(3)
    axis = 0 if extent[0] <= extent[2] else 2          # the axis across the shape (a car's width)
    center = 0.5 * (points[:, axis].max() + points[:, axis].min()) if len(points) else 0.0
    horizontal = 2 if axis == 0 else 0
    return points[:, axis] <= center, (horizontal, 1, axis, +1), f"cut-away ({'xyz'[axis]} > mid removed)"


def _project(points: np.ndarray, view: str):
    if view == "iso":
        return (*_iso_project(points), "iso")
    if view == "cutaway":
        kept, (h, v, d, s), label = cutaway_points(points)
        return kept[:, h], kept[:, v], s * kept[:, d], label
    h, v, d, s = VIEWS[view]
    return points[:, h], points[:, v], s * points[:, d], view


def _raster(u, v, depth, pixels: int, splat: int, colours: np.ndarray | None = None) -> np.ndarray:
    """Splat points into a (pixels, pixels, 3) float RGB image, nearest point wins (a z-buffer by draw order).
    colours: (N, 3) RGB in [0, 1] per point (default: viridis by depth).

    Why not ``ax.scatter``: drawing 10^4..10^5 markers per panel is ~10x slower than this numpy splat."""
    import matplotlib

    img = np.ones((pixels, pixels, 3))
    if len(u) == 0:
        return img
    lim = FRAME_HALF_EXTENT_VIEW
    col = np.clip(((u + lim) / (2 * lim) * (pixels - 1)).astype(np.int64), 0, pixels - 1)
    row = np.clip(((lim - v) / (2 * lim) * (pixels - 1)).astype(np.int64), 0, pixels - 1)
    if colours is None:
        span = np.ptp(depth) or 1.0
        colours = matplotlib.colormaps["viridis"]((depth - depth.min()) / span)[:, :3]
    order = np.argsort(depth)  # far first, near last: later writes win
    for dr in range(splat):
        for dc in range(splat):
            r, c = np.clip(row[order] + dr, 0, pixels - 1), np.clip(col[order] + dc, 0, pixels - 1)
            img[r, c] = colours[order]
    return img


FRAME_HALF_EXTENT_VIEW = 0.55  # panels show [-0.55, 0.55]^2 frame units


def _draw(ax, points: np.ndarray, view: str, pixels: int = 240, splat: int = 2):
    u, v, depth, label = _project(points, view)
    lim = FRAME_HALF_EXTENT_VIEW
    ax.imshow(_raster(u, v, depth, pixels, splat), extent=(-lim, lim, -lim, lim), interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(label, fontsize=8)


def _max_points(points: np.ndarray, limit: int, seed: int = 0) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) > limit:
        points = points[np.random.default_rng(seed).choice(len(points), limit, replace=False)]
    return points


def render_views(points: np.ndarray, path, title: str | None = None, views=DEFAULT_VIEWS,
                 max_points: int = 100_000, pixels: int = 240, dpi: int = 100) -> Path:
    """Write a PNG with one panel per view of ``points`` (N, 3) frame units; views from :data:`DEFAULT_VIEWS`."""
    return _render_grid([(None, points)], path, views, max_points, pixels, dpi, title, row_height=2.6)


def render_side_by_side(clouds: dict, path, views=("front", "side", "iso", "cutaway"), max_points: int = 100_000,
                        pixels: int = 240, dpi: int = 100, title: str | None = None) -> Path:
    """One row per named cloud (e.g. {"ground truth": gt, "reconstruction": rec}), one column per view."""
    if not clouds:
        raise ValueError("render_side_by_side needs at least one cloud")
    return _render_grid(list(clouds.items()), path, views, max_points, pixels, dpi, title, row_height=2.5)


def _render_grid(rows, path, views, max_points, pixels, dpi, title, row_height) -> Path:
    """rows: [(label or None, (N, 3) points)] -> a PNG with one row per cloud and one column per view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .fileio import atomic_path

    fig, axes = plt.subplots(len(rows), len(views), figsize=(2.4 * len(views), row_height * len(rows)),
                             squeeze=False)
    for r, (label, cloud) in enumerate(rows):
        pts = _max_points(cloud, max_points)
        for c, view in enumerate(views):
            _draw(axes[r, c], pts, view, pixels)
        if label is not None:
            axes[r, 0].set_ylabel(f"{label}\n({len(np.asarray(cloud).reshape(-1, 3))} pts)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    # the title and view labels take a fixed height (inches), not a fixed share of a tall many-row figure
    height = row_height * len(rows)
    top = 1 - min(0.15 if title else 0.1, (0.9 if title else 0.45) / height)
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.02, top=top, wspace=0.05, hspace=0.15)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return path


# --- meshes ----------------------------------------------------------------------------------------------

MESH_BASE_COLOUR = np.array([0.62, 0.70, 0.82])  # light steel blue, shaded by the headlight


def _shade_mesh_view(points: np.ndarray, normals: np.ndarray, view: str):
    """-> (u, v, depth, RGB colours, label) of surface samples shaded by a headlight along the view direction.

    Two-sided Lambert (|n . view|): a UDF mesh has no orientation, so both sides of a sheet are lit."""
    if view == "iso":
        u, v, depth = _iso_project(points)
        _, _, n_depth = _iso_project(normals)
        label = "iso"
    elif view == "cutaway":
        keep, (h, vv, d, sgn), label = cutaway_mask(points)
        points, normals = points[keep], normals[keep]
        u, v, depth, n_depth = points[:, h], points[:, vv], sgn * points[:, d], normals[:, d]
    else:
        h, vv, d, sgn = VIEWS[view]
        u, v, depth, n_depth, label = points[:, h], points[:, vv], sgn * points[:, d], normals[:, d], view
    light = 0.2 + 0.8 * np.abs(n_depth)
    return u, v, depth, np.clip(MESH_BASE_COLOUR[None] * light[:, None], 0, 1), label


def render_mesh_views(mesh, path, title: str | None = None, views=DEFAULT_VIEWS, n_samples: int = 300_000,
                      pixels: int = 240, dpi: int = 100, seed: int = 0) -> Path:
    """Write a PNG with one shaded panel per view of a triangle mesh (trimesh.Trimesh, frame units),
    including the cut-away that shows the cabin. The surface is drawn as ``n_samples`` area-uniform samples
    coloured by their face's headlight shading (the point splatter's z-buffer, so 10^5-face meshes render in
    about a second)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .fileio import atomic_path
    from .geometry.sampling import sample_surface

    points, face = sample_surface(mesh.vertices, mesh.faces, n_samples, np.random.default_rng(seed),
                                  return_faces=True)
    normals = np.asarray(mesh.face_normals)[face]
    fig, axes = plt.subplots(1, len(views), figsize=(2.4 * len(views), 2.6), squeeze=False)
    lim = FRAME_HALF_EXTENT_VIEW
    for c, view in enumerate(views):
        u, v, depth, colours, label = _shade_mesh_view(points, normals, view)
        axes[0, c].imshow(_raster(u, v, depth, pixels, 2, colours), extent=(-lim, lim, -lim, lim),
                          interpolation="nearest")
        axes[0, c].set_xticks([])
        axes[0, c].set_yticks([])
        axes[0, c].set_title(label, fontsize=8)
    axes[0, 0].set_ylabel(f"{len(mesh.faces)} faces", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.85 if title else 0.9, wspace=0.05)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return path
