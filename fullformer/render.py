"""Point-cloud previews with matplotlib (Agg, headless): orthographic views coloured by depth, and a
cut-away view that removes one half of the shape so the interior (seats, bulkheads) is visible.

Points are in the toolkit frame (+y up for ShapeNet). Each view projects onto two frame axes and colours
points by their depth along the third (near = bright); points are drawn far-to-near so near ones cover far
ones. The cut-away removes every point on the near side of the mid-plane across the shape's shorter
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
    extent = points.max(axis=0) - points.min(axis=0) if len(points) else np.ones(3)
    axis = 0 if extent[0] <= extent[2] else 2          # the axis across the shape (a car's width)
    center = 0.5 * (points[:, axis].max() + points[:, axis].min()) if len(points) else 0.0
    kept = points[points[:, axis] <= center]
    horizontal = 2 if axis == 0 else 0
    return kept, (horizontal, 1, axis, +1), f"cut-away ({'xyz'[axis]} > mid removed)"


def _project(points: np.ndarray, view: str):
    if view == "iso":
        return (*_iso_project(points), "iso")
    if view == "cutaway":
        kept, (h, v, d, s), label = cutaway_points(points)
        return kept[:, h], kept[:, v], s * kept[:, d], label
    h, v, d, s = VIEWS[view]
    return points[:, h], points[:, v], s * points[:, d], view


def _draw(ax, points: np.ndarray, view: str, point_size: float):
    u, v, depth, label = _project(points, view)
    if len(u):
        order = np.argsort(depth)  # far first, near last (painter's order)
        ax.scatter(u[order], v[order], c=depth[order], cmap="viridis", s=point_size, marker=".", linewidths=0,
                   rasterized=True)
    ax.set_xlim(-0.55, 0.55)
    ax.set_ylim(-0.55, 0.55)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(label, fontsize=8)


def _max_points(points: np.ndarray, limit: int, seed: int = 0) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) > limit:
        points = points[np.random.default_rng(seed).choice(len(points), limit, replace=False)]
    return points


def render_views(points: np.ndarray, path, title: str | None = None, views=DEFAULT_VIEWS,
                 max_points: int = 20000, point_size: float = 1.0, dpi: int = 100) -> Path:
    """Write a PNG with one panel per view of ``points`` (N, 3) frame units; views from :data:`DEFAULT_VIEWS`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .fileio import atomic_path

    points = _max_points(points, max_points)
    fig, axes = plt.subplots(1, len(views), figsize=(2.4 * len(views), 2.6), squeeze=False)
    for ax, view in zip(axes[0], views):
        _draw(ax, points, view, point_size)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return path


def render_side_by_side(clouds: dict, path, views=("front", "side", "iso", "cutaway"), max_points: int = 20000,
                        point_size: float = 1.0, dpi: int = 100, title: str | None = None) -> Path:
    """One row per named cloud (e.g. {"ground truth": gt, "reconstruction": rec}), one column per view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .fileio import atomic_path

    names = list(clouds)
    if not names:
        raise ValueError("render_side_by_side needs at least one cloud")
    fig, axes = plt.subplots(len(names), len(views), figsize=(2.4 * len(views), 2.5 * len(names)), squeeze=False)
    for row, name in enumerate(names):
        pts = _max_points(clouds[name], max_points)
        for col, view in enumerate(views):
            _draw(axes[row, col], pts, view, point_size)
        axes[row, 0].set_ylabel(f"{name}\n({len(np.asarray(clouds[name]).reshape(-1, 3))} pts)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return path
