"""The one coordinate convention of the toolkit: frame, grid nodes, cell centres, grid_sample coordinates.
Modules of the toolkit that need one of these import it from here; the one copy outside is deliberate:
``benchmarks/prep.py`` times a stand-in for NDF's own preprocessing script, written the NDF way on purpose.
(Grids of other meanings, e.g. the per-cloud splat of :mod:`fullformer.metrics.interior`, are their own.)

**Toolkit frame ("NDF frame")**: a shape's axis-aligned bounding box is centred at the origin and scaled
uniformly so its longest side is 1, so the shape lies inside ``[-0.5, 0.5]^3``. Axes keep the source's
orientation (ShapeNet v2: +y up). All point clouds, UDF values and query points stored or produced by the
toolkit are in this frame, in *frame units* (1 = the longest bbox side).

**Voxel grid of resolution R**: ``R`` nodes per axis spanning ``[-0.5, 0.5]`` *including both ends*, node
``i`` at ``-0.5 + i / (R - 1)``. Arrays are indexed ``grid[ix, iy, iz]`` (x first).

**grid_sample coordinates**: :func:`torch.nn.functional.grid_sample` on a volume tensor ``(B, C, R, R, R)``
laid out ``[ix, iy, iz]`` expects the last grid dimension as ``(w, h, d) = (z, y, x)`` in ``[-1, 1]`` with
``align_corners=True``. :func:`to_grid_coords` does this swap and the factor 2 -- the "unit trap" of NDF,
where grid units are twice frame units and x/z are swapped, lives here and nowhere else.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FRAME_HALF_EXTENT = 0.5  # frame units: shapes lie in [-0.5, 0.5]^3
FRAME_DESCRIPTION = "toolkit frame: bbox-centred, longest side 1, [-0.5, 0.5]^3"  # what outputs record
GRID_UNITS_PER_FRAME_UNIT = 2.0  # grid_sample coordinates span [-1, 1]


@dataclass(frozen=True)
class FrameTransform:
    """Maps source coordinates to the toolkit frame: ``p_frame = (p_source - center) * scale``.

    center: (3,) bbox centre in source units; scale: frame units per source unit (1 / longest bbox side).
    """

    center: np.ndarray
    scale: float

    def to_frame(self, points_source: np.ndarray) -> np.ndarray:
        """(..., 3) source coordinates -> (..., 3) frame coordinates."""
        return (np.asarray(points_source, dtype=np.float64) - self.center) * self.scale

    def to_source(self, points_frame: np.ndarray) -> np.ndarray:
        """(..., 3) frame coordinates -> (..., 3) source coordinates."""
        return np.asarray(points_frame, dtype=np.float64) / self.scale + self.center

    def distance_to_source(self, distance_frame):
        """Distances scale by 1/scale (UDF values, Chamfer roots)."""
        return np.asarray(distance_frame) / self.scale

    def as_dict(self) -> dict:
        return {"center": [float(c) for c in self.center], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, d: dict) -> "FrameTransform":
        return cls(center=np.asarray(d["center"], dtype=np.float64), scale=float(d["scale"]))

    @classmethod
    def identity(cls) -> "FrameTransform":
        return cls(center=np.zeros(3), scale=1.0)


def frame_transform_for(points_source: np.ndarray) -> FrameTransform:
    """The transform that puts the bbox of ``points_source`` (N, 3) into the toolkit frame.

    Raises ValueError for empty input or a degenerate (zero-size) bbox.
    """
    pts = np.asarray(points_source, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("cannot normalise an empty point set")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    longest = float((hi - lo).max())
    if not np.isfinite(longest) or longest <= 0:
        raise ValueError(f"degenerate bounding box (longest side {longest})")
    return FrameTransform(center=(lo + hi) / 2.0, scale=1.0 / longest)


def normalize_mesh(mesh):
    """Return ``(mesh_in_frame, transform)`` for a trimesh.Trimesh; the input mesh is not modified."""
    transform = frame_transform_for(mesh.vertices)
    out = mesh.copy()
    out.vertices = transform.to_frame(mesh.vertices)
    return out, transform


# --- voxel grid ------------------------------------------------------------------------------------------

def grid_node_coords(resolution: int) -> np.ndarray:
    """(R,) frame coordinates of the grid nodes along one axis (both ends included)."""
    return np.linspace(-FRAME_HALF_EXTENT, FRAME_HALF_EXTENT, resolution)


def nearest_node_index(points_frame: np.ndarray, resolution: int) -> np.ndarray:
    """(N, 3) frame points -> (N, 3) int64 indices of their nearest grid node (clipped into the grid)."""
    pts = np.asarray(points_frame, dtype=np.float64)
    idx = np.rint((pts + FRAME_HALF_EXTENT) * (resolution - 1))
    return np.clip(idx, 0, resolution - 1).astype(np.int64)


def to_node_coords(points_frame, resolution: int):
    """Frame coordinates (..., 3) -> continuous node indices (..., 3) of a grid of ``resolution`` nodes per
    axis (node i at ``grid_node_coords(resolution)[i]``; axis order kept). Numpy arrays or torch tensors; the
    index space that trilinear sampling with align_corners=True interpolates in."""
    return (points_frame + FRAME_HALF_EXTENT) * ((resolution - 1) / (2 * FRAME_HALF_EXTENT))


def node_index_to_frame(index: np.ndarray, resolution: int) -> np.ndarray:
    """(N, 3) integer node indices -> (N, 3) frame coordinates."""
    return np.asarray(index, dtype=np.float64) / (resolution - 1) - FRAME_HALF_EXTENT


def cell_centers(resolution: int) -> np.ndarray:
    """(R^3, 3) frame coordinates of the centres of the R^3 cells that tile [-0.5, 0.5]^3, row-major
    over (ix, iy, iz) -- the order of the token grid (see fullformer.data.tokens)."""
    c = (np.arange(resolution) + 0.5) / resolution - FRAME_HALF_EXTENT
    g = np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1)
    return g.reshape(-1, 3)


# --- grid_sample ---------------------------------------------------------------------------------------

def to_grid_coords(points_frame):
    """Frame coordinates (..., 3) as (x, y, z) -> grid_sample coordinates (..., 3) as (z, y, x) in [-1, 1].

    Works for numpy arrays and torch tensors. Use with ``align_corners=True`` on volumes laid out
    ``(B, C, X, Y, Z)``.
    """
    return points_frame[..., [2, 1, 0]] * GRID_UNITS_PER_FRAME_UNIT


def frame_to_grid_units(length_frame: float) -> float:
    """A length in frame units -> the same length in grid_sample units."""
    return length_frame * GRID_UNITS_PER_FRAME_UNIT


def grid_to_frame_units(length_grid: float) -> float:
    """A length in grid_sample units -> the same length in frame units."""
    return length_grid / GRID_UNITS_PER_FRAME_UNIT


def inside_frame(points_frame: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(N,) bool: points inside [-0.5 - margin, 0.5 + margin]^3."""
    return np.all(np.abs(np.asarray(points_frame)) <= FRAME_HALF_EXTENT + margin, axis=-1)
