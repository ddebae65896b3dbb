"""Dense point clouds from any unsigned distance field (UDF): three procedures, one entry point.

:func:`dense_point_cloud` ``(udf_fn, n_points, method=...)`` -> (P, 3) float32 points (frame units, see
:mod:`fullformer.frame`) on the zero level set of ``udf_fn``. The procedures (``method``, :data:`METHODS`):

``"even"`` (the default, :func:`even_point_cloud`) samples the surface *evenly*: every part gets its area's
share of the points. Gradient descent from uniform seeds does not: a seed lands on the surface nearest to it,
so a part gets the share of the *space* nearest to it (the outer body drowns the cabin), points pile up on
convex edges (every seed outside an edge lands on it), and resampling around kept points inherits the bias.
Instead:

1. candidate cells: the frame box is cut into ``levels[0]^3`` cells, refined (each candidate into 8) to
   ``levels[-1]^3``; a cell stays a candidate while f at its centre is below ``band`` + ``slack`` times its
   half-diagonal (a distance field changes by at most the distance moved: no cell that holds band points is
   dropped; ``slack`` > 1 covers trained fields that are steeper than a true UDF);
2. band seeds: points uniform in the candidate cells (all cells of the last level have the same volume, so
   this is uniform in their union) are kept where f < ``band``: uniform in a band of half-width ``band``
   around the surface, so each part's share is its area's share (up to the band's ends at open edges);
   they are drawn and projected chunk by chunk until the cloud is full (a prefix of i.i.d. seeds is as
   uniform as all of them);
3. projection: ``project_steps`` steps of ``x <- x - normalize(grad f) * (f - level)``, ``level`` the field's
   value on its surface (0 for a true UDF; measured on a trained decoder, whose minima sit a little above 0,
   by a line search along the descent direction of a few thousand seeds); points with f < ``keep_below`` are
   kept (NDF's 0.009), and the band of step 2 is f < level + ``band``. A trained field is soft (its slope
   near thin parts is well below 1), so one such step stops short and leaves a slab of points around the
   surface: ``project="valley"`` moves each point instead (a fraction of the way) to the first minimum of f
   along its descent line, keeping the step where the field is softest (``valley_slopes``; a line search;
   the decoded-field default, :data:`fullformer.decode.DECODED_FIELD_OPTIONS`);
4. thinning: ``oversample`` times the wanted points are made, then thinned to ``n_points`` with keep weights
   proportional to each point's area share (squared distance to its ``thin_k``-th neighbour), which removes
   what is left of the piles on convex edges.

``"resample"`` (:func:`resample_point_cloud`) is the toolkit's earlier procedure (NDF's algorithm, one step
= the full predicted distance, rounds resampled around kept points): kept for comparison, it has the spread
problems above. ``"ndf"`` (:func:`ndf_point_cloud`) is NDF's ``generation.py`` procedure exactly, its
parameters converted to frame units.

Units -- the one place where NDF's numbers are converted into the toolkit frame: NDF's distance values f
are in mesh units, which *are* frame units, so its thresholds on f carry over unchanged (clamp 0.1, keep
0.009, resample 0.03). NDF's *coordinates* are grid units (2x frame units), so its resampling noise
N(0, (0.1/3)^2) becomes ``grid_to_frame_units(0.1/3)`` = 0.0167 frame units here, and because our points
live in the same units as f, one descent step moves the full predicted distance (``step_scale=1``); NDF's
own code effectively moved half of it (``step_scale=0.5`` mimics that). NDF's procedure: 200000 seeds
uniform in NDF's box [-1.5, 1.5] grid units (= [-0.75, 0.75] frame units), 7 steps of half the predicted
distance, the first round's points discarded, a point kept when the distance evaluated *before* its last
move is < 0.009, every later round resampled from the previous round's f < 0.03 points + N(0, 0.0167^2)
noise, rounds until ``n_points`` are collected (then a random subset of that size).

Extraction guard (``even`` and ``resample``; :class:`ExtractionGuard`): a decoder trained only near the
surface can predict small distances far from the shape (a *false far field*) and extraction keeps them.
Kept points pass two optional checks, and the drops are counted per reason (``stats``):

- ``outside_occupancy``: with an input occupancy grid (reconstruction), a point whose nearest grid node is
  more than ``margin`` frame units (Chebyshev, rounded up to whole nodes) from every occupied node is
  dropped -- the input has no surface there (the margin covers the gaps between sparse input points);
- ``flat``: the true UDF rises with slope 1 away from a surface, so along one of the 6 axis directions the
  rise over ``probe`` frame units is >= probe / sqrt(3); a point where the largest of the 6 rises is below
  ``min_slope * probe`` sits on a flat low plateau, not a surface, and is dropped. Off unless asked
  (``ExtractionGuard(min_slope=0.3)``): on a trained cpu-small VQUDF it also dropped true surface, because
  a decoder's minima are soft.

A field with no surface (no point below the thresholds) gives what it has, possibly an empty (0, 3) array,
with a warning; no procedure loops forever (``max_rounds``).
"""
from __future__ import annotations

import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from . import frame

logger = logging.getLogger(__name__)

NDF_CLAMP = 0.1                                  # f units (= frame units)
NDF_KEEP_BELOW = 0.009                           # f units
NDF_RESAMPLE_BELOW = 0.03                        # f units
NDF_NOISE_STD = frame.grid_to_frame_units(0.1 / 3.0)  # NDF: 0.1/3 grid units -> frame units
NDF_STEPS = 7
NDF_SEEDS = 200_000                              # NDF generation.py sample_num
NDF_SEED_HALF_EXTENT = frame.grid_to_frame_units(1.5)  # NDF seeds in [-1.5, 1.5] grid units -> 0.75 frame
NDF_STEP_SCALE = 0.5                             # NDF moves grid coordinates (2x frame) by mesh-unit distances
METHODS = ("even", "resample", "ndf")
DEFAULT_METHOD = "even"
EVEN_BAND = 0.003                # f units: seeds are kept in the band f < surface level + 0.003
EVEN_LEVELS = (16, 32, 64)       # candidate cells per axis, coarse to fine (64: cells of 0.0156 frame units)
EVEN_SLACK = 1.5                 # candidate test: f(centre) < band + 1.5 x half-diagonal (trained fields)
EVEN_PROJECT_STEPS = 1           # descent steps from the band onto the surface (2 cost 1.4x, same Chamfer)
EVEN_OVERSAMPLE = 1.0            # points made per point returned; the excess is thinned to even density
EVEN_THIN_K = 8                  # neighbour whose distance measures a point's share of the surface
PROJECTIONS = ("step", "valley")  # step 3: unit-slope steps to the surface level, or to the descent line's minimum


@dataclass
class ExtractionGuard:
    """Checks that drop points of a false far field (module docstring). Lengths in frame units.

    occupancy: (R, R, R) bool input grid over the frame box (nodes at ``frame.grid_node_coords(R)``), or None
    (no occupancy check); margin: allowed distance from an occupied node (frame units; 0.06 = 2 nodes at
    R = 32, 16 at R = 256); probe: the step of
    the slope check; min_slope: required largest rise / probe (0, the default, turns the slope check off; a
    true UDF gives >= 1/sqrt(3) = 0.577)."""

    occupancy: np.ndarray | None = None
    margin: float = 0.06
    probe: float = 0.015
    min_slope: float = 0.0  # off by default: on trained fields it dropped true surface (see docstring)

    def __post_init__(self):
        self._tree = None
        if self.occupancy is not None:
            occ = np.asarray(self.occupancy, dtype=bool)
            if occ.ndim != 3 or len(set(occ.shape)) != 1:
                raise ValueError(f"ExtractionGuard: occupancy must be (R, R, R), got {occ.shape}")
            self._resolution = occ.shape[0]
            self._nodes = int(np.ceil(self.margin * (occ.shape[0] - 1) - 1e-9))   # margin in whole nodes
            # occupied node indices in a k-d tree: a Chebyshev (p = inf) query is a dilation by n nodes,
            # without building a dilated R^3 grid (slow at R = 256)
            self._tree = cKDTree(np.argwhere(occ)) if occ.any() else None

    def keep_mask(self, udf_fn, x: torch.Tensor, f: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """x (M, 3) points, f (M,) their distances -> (keep (M,) bool, {reason: dropped count})."""
        keep = torch.ones(len(x), dtype=torch.bool, device=x.device)
        dropped = {"outside_occupancy": 0, "flat": 0}
        if self.occupancy is not None and len(x):
            if self._tree is None:       # an empty input grid: nothing can be near it
                inside = torch.zeros(len(x), dtype=torch.bool, device=x.device)
            else:
                idx = frame.nearest_node_index(x.detach().cpu().numpy(), self._resolution)
                d, _ = self._tree.query(idx, k=1, p=np.inf, distance_upper_bound=self._nodes + 0.5)
                inside = torch.from_numpy(np.isfinite(d)).to(x.device)
            dropped["outside_occupancy"] = int((~inside).sum())
            keep &= inside
        if self.min_slope > 0 and bool(keep.any()):
            xs = x[keep]
            offsets = torch.eye(3, device=x.device, dtype=x.dtype).repeat_interleave(2, 0) * self.probe
            offsets[1::2] *= -1                                                       # (6, 3): +-probe per axis
            with torch.no_grad():
                probes = udf_fn((xs[:, None, :] + offsets).reshape(-1, 3)).float().reshape(-1, 6)
            rise = probes.max(dim=1).values - f[keep]
            flat = rise < self.min_slope * self.probe
            dropped["flat"] = int(flat.sum())
            sub = keep.clone()
            sub[keep] = ~flat
            keep = sub
        return keep, dropped


def _guarded(guard, udf_fn, x: torch.Tensor, f: torch.Tensor, good: torch.Tensor, dropped: dict) -> torch.Tensor:
    """``good`` (M,) bool narrowed by the guard's checks of the good points (None: unchanged); the drops are
    added to ``dropped`` per reason."""
    if guard is None or not bool(good.any()):
        return good
    ok, why = guard.keep_mask(udf_fn, x[good], f[good])
    for key, v in why.items():
        dropped[key] += v
    narrowed = good.clone()
    narrowed[good] = ok
    return narrowed


def _descend(udf_fn, x: torch.Tensor, steps: int, clamp: float, step_scale: float,
             f_before_last_move: bool = False, level: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Move (M, 3) points down the UDF gradient -> (x moved, f (M,) clamped): f at the final points, or with
    ``f_before_last_move`` the f computed before the last move (NDF's filter; saves one evaluation). Each
    step moves by f - ``level`` (the field's value on its surface; 0 for a true UDF)."""
    f = None
    for _ in range(steps):
        x.requires_grad_(True)
        with torch.enable_grad():
            f = udf_fn(x).float().clamp(max=clamp)
            (grad,) = torch.autograd.grad(f.sum(), x)
        with torch.no_grad():
            move = (f.detach() - level).clamp(min=0.0)[:, None] * step_scale
            x = x.detach() - torch.nn.functional.normalize(grad, dim=-1) * move
    if not f_before_last_move or f is None:
        with torch.no_grad():
            f = udf_fn(x).float().clamp(max=clamp)
    return x.detach(), f.detach()


def _to_valley(udf_fn, x: torch.Tensor, clamp: float, samples: int, refine: int, reach: float,
               batch_size: int, fraction: float = 1.0,
               slopes: tuple[float, float] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Move (M, 3) points toward the first minimum of f along their descent line -> (x moved, f (M,) there).

    The line is x - t n (n the normalised gradient), t in [0, T], T = 1.5 f / |grad f| capped at ``reach``
    (frame units): for a field rising with slope s from a minimum m >= 0 the minimum lies at (f - m) / s <= T.
    f is read at ``samples`` evenly spaced t; the first sample after which f rises brackets the minimum (the
    first, not the lowest: a lower f farther along the line is another part). ``refine`` halvings of the
    bracket (2 new samples each) and a parabola through the last three place it; the point then moves
    ``fraction`` of the way there. ``slopes`` (s0, s1): by the point's slope |grad f|, below s0 it takes one
    unit-slope step instead (by f minus the parabola's minimum value, at most all the way), from s1 up it
    moves ``fraction`` of the way, linear in between. Why: a trained field is soft (slope well below 1 near
    thin parts), so a unit-slope step stops short of its minimum and leaves the points spread across a slab
    around the surface, while the minimum itself is one sheet; where it is softest (a decoded thin interior
    part), its minimum can lie beside the true faces (docs/extraction.md, "Decoded fields: the valley
    projection")."""
    x = x.detach().requires_grad_(True)
    with torch.enable_grad():
        f = udf_fn(x).float().clamp(max=clamp)
        (grad,) = torch.autograd.grad(f.sum(), x)
    x = x.detach()
    with torch.no_grad():
        norm = grad.norm(dim=-1)
        n = grad / norm.clamp(min=1e-12)[:, None]
        far = (1.5 * f.detach().clamp(min=0.0) / norm.clamp(min=1e-6)).clamp(max=reach)    # (M,) T per point

        def f_at(t):                                                                        # t (M, S) -> (M, S)
            line = (x[:, None, :] - t[..., None] * n[:, None, :]).reshape(-1, 3)
            return _evaluate(udf_fn, line, batch_size).clamp(max=clamp).reshape(t.shape)

        t = far[:, None] * torch.linspace(0.0, 1.0, samples, device=x.device)[None, :]
        fl = torch.cat([f.detach()[:, None], f_at(t[:, 1:])], dim=1)                       # t = 0 is x itself
        rising = torch.cat([fl[:, 1:] > fl[:, :-1], torch.ones_like(fl[:, :1], dtype=torch.bool)], dim=1)
        j = rising.float().argmax(dim=1).clamp(1, samples - 2)[:, None]                     # (M, 1)
        around = torch.tensor([-1, 0, 1], device=x.device)
        tri_t, tri_f = t.gather(1, j + around), fl.gather(1, j + around)                    # (M, 3) bracket
        for _ in range(refine):
            mid_t = 0.5 * (tri_t[:, 1:] + tri_t[:, :-1])                                    # (M, 2) midpoints
            mid_f = f_at(mid_t)
            five_t = torch.stack([tri_t[:, 0], mid_t[:, 0], tri_t[:, 1], mid_t[:, 1], tri_t[:, 2]], dim=1)
            five_f = torch.stack([tri_f[:, 0], mid_f[:, 0], tri_f[:, 1], mid_f[:, 1], tri_f[:, 2]], dim=1)
            k = five_f[:, 1:4].argmin(dim=1, keepdim=True) + 1                               # centre 1..3
            tri_t, tri_f = five_t.gather(1, k + around), five_f.gather(1, k + around)
        f0, f1, f2 = tri_f.unbind(dim=1)
        curv = f0 - 2 * f1 + f2
        shift = torch.where(curv > 1e-12, 0.5 * (f0 - f2) / curv.clamp(min=1e-12), torch.zeros_like(f1))
        step = tri_t[:, 2] - tri_t[:, 1]
        shift = shift.clamp(-1.0, 1.0)
        t_min = (tri_t[:, 1] + shift * step).clamp(min=0.0)
        t_move = fraction * t_min
        if slopes is not None:
            f_min = f1 + 0.5 * (f2 - f0) * shift + 0.5 * curv.clamp(min=0.0) * shift ** 2   # the parabola there
            t_step = torch.minimum((f.detach() - f_min).clamp(min=0.0), t_min)
            weight = ((norm - slopes[0]) / (slopes[1] - slopes[0])).clamp(0.0, 1.0)
            t_move = t_step + weight * (t_move - t_step)
        x_new = x - t_move[:, None] * n
        f_new = _evaluate(udf_fn, x_new, batch_size).clamp(max=clamp)
    return x_new, f_new


def _evaluate(udf_fn, x: torch.Tensor, batch_size: int) -> torch.Tensor:
    """f at (M, 3) points, without gradients, in chunks -> (M,) float32."""
    with torch.no_grad():
        return torch.cat([udf_fn(x[i:i + batch_size]).float() for i in range(0, len(x), batch_size)]) \
            if len(x) else torch.zeros(0, device=x.device)


def candidate_cells(udf_fn, levels=EVEN_LEVELS, band: float = EVEN_BAND, slack: float = EVEN_SLACK,
                    box_half_extent: float = frame.FRAME_HALF_EXTENT, batch_size: int = 50_000,
                    device="cpu", start: torch.Tensor | None = None) -> torch.Tensor:
    """The cells of ``levels[-1]^3`` that may hold points with f < ``band`` -> (C, 3) long cell indices:
    coarse-to-fine over ``levels`` (cells per axis, each twice the last) from ``start`` (cell indices at
    ``levels[0]``; default all), a cell kept while f at its centre < band + slack * half-diagonal (module
    docstring, step 1). Cell (i, j, k) of a level with g cells spans ``cell_corner(idx, g)`` + [0, 2h/g]^3."""
    device = torch.device(device)
    for a, b in zip(levels, levels[1:]):
        if b != 2 * a:
            raise ValueError(f"extraction levels must double, got {list(levels)}")
    if start is None:
        axis = torch.arange(int(levels[0]), device=device)
        start = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    idx = start
    children = torch.stack(torch.meshgrid(*([torch.arange(2, device=device)] * 3), indexing="ij"), -1).reshape(-1, 3)
    for level, g in enumerate(levels):
        if level:
            idx = (idx[:, None, :] * 2 + children[None]).reshape(-1, 3)
        edge = 2 * box_half_extent / g
        f = _evaluate(udf_fn, cell_corner(idx, g, box_half_extent) + 0.5 * edge, batch_size)
        idx = idx[f < band + slack * edge * 0.5 * np.sqrt(3.0)]
    return idx


def cell_corner(idx: torch.Tensor, cells_per_axis: int, box_half_extent: float = frame.FRAME_HALF_EXTENT):
    """(C, 3) cell indices of a grid of ``cells_per_axis``^3 cells over the box -> (C, 3) lower corners."""
    return idx.float() * (2 * box_half_extent / cells_per_axis) - box_half_extent


def _uniform_in_cells(idx, cells_per_axis, n, gen, box_half_extent):
    """n points uniform in the union of the cells ``idx`` (all of one size)."""
    edge = 2 * box_half_extent / cells_per_axis
    pick = torch.randint(len(idx), (n,), generator=gen, device=idx.device)
    return cell_corner(idx[pick], cells_per_axis, box_half_extent) + \
        torch.rand(n, 3, generator=gen, device=idx.device) * edge


def _surface_level(udf_fn, seeds, f_seeds, band, keep_below, clamp, batch_size, n_pilot: int = 4096) -> float:
    """The field's value on its surface (frame units): the median, over up to ``n_pilot`` of the lowest
    seeds, of the smallest f along each one's descent line (f at x - t f(x) grad, t in 0..1.5), over those
    whose minimum is < keep_below (0 when none is). Why: a trained decoder's minima sit a little above 0, so
    a fixed band f < band would hold fewer seeds (or none) around its surface, and full steps would
    overshoot its surface by that much."""
    low = torch.argsort(f_seeds)[:n_pilot]
    low = low[f_seeds[low] < keep_below + band]
    if len(low) == 0:
        return 0.0
    x = seeds[low].clone().requires_grad_(True)
    with torch.enable_grad():
        f = udf_fn(x).float().clamp(max=clamp)
        (grad,) = torch.autograd.grad(f.sum(), x)
    step = torch.nn.functional.normalize(grad, dim=-1) * f.detach()[:, None]
    ts = torch.linspace(0.0, 1.5, 13, device=x.device)
    line = (x.detach()[:, None, :] - ts[None, :, None] * step[:, None, :]).reshape(-1, 3)
    f_min = _evaluate(udf_fn, line, batch_size).reshape(len(low), len(ts)).min(dim=1).values
    f_min = f_min[f_min < keep_below]
    return float(f_min.median()) if len(f_min) else 0.0


def thin_evenly(points: np.ndarray, n: int, rng: np.random.Generator, k: int = EVEN_THIN_K) -> np.ndarray:
    """Indices of ``n`` of ``points`` (M, 3), drawn without replacement with weights proportional to each
    point's share of the surface (squared distance to its k-th neighbour; a pile of points on an edge or in a
    clump shares little area), capped at 10x the median so a stray point cannot dominate -> (n,) int64,
    sorted. Weighted draw by exponential keys (Efraimidis-Spirakis)."""
    m = len(points)
    if n >= m:
        return np.arange(m)
    kk = min(k, m - 1)
    dist, _ = cKDTree(points).query(points, k=kk + 1, workers=-1)
    w = np.square(dist[:, kk]).astype(np.float64)
    med = float(np.median(w))
    w = np.clip(w, med * 1e-3 + 1e-30, med * 10 + 1e-30)
    keys = np.log(rng.random(m)) / w                  # the n largest keys are a weighted draw
    return np.sort(np.argpartition(-keys, n - 1)[:n])


def even_point_cloud(udf_fn: Callable[[torch.Tensor], torch.Tensor], n_points: int = 100_000,
                     batch_size: int = 50_000, seed: int = 0, device="cpu", band: float = EVEN_BAND,
                     levels=EVEN_LEVELS, slack: float = EVEN_SLACK, project_steps: int = EVEN_PROJECT_STEPS,
                     keep_below: float = NDF_KEEP_BELOW, clamp: float = NDF_CLAMP,
                     oversample: float = EVEN_OVERSAMPLE, thin_k: int = EVEN_THIN_K, max_rounds: int = 50,
                     box_half_extent: float = frame.FRAME_HALF_EXTENT, guard: "ExtractionGuard | None" = None,
                     floor: float | None = None, project: str = "step", valley_samples: int = 5,
                     valley_refine: int = 1, valley_reach: float = 0.05, valley_fraction: float = 1.0,
                     valley_slopes: tuple[float, float] | None = None, stats: dict | None = None) -> np.ndarray:
    """Points spread evenly over the zero level set of ``udf_fn`` (module docstring) -> (P, 3) float32,
    P == n_points unless the field has too little surface within ``max_rounds`` rounds (then a warning).

    udf_fn: (M, 3) float tensor on ``device`` (frame units) -> (M,) distances (frame units), differentiable.
    band: width of the seed band above the field's surface level (frame units); floor: that level (None:
    measured, :func:`_surface_level`; a true UDF has 0, a trained decoder stays a little above 0 on its
    surface); levels: candidate-cell refinement (cells per axis); project_steps: descent steps from the band
    to the surface (``project="step"``); project: ``"step"`` (unit-slope steps, exact on a true UDF) or
    ``"valley"`` (:func:`_to_valley`: ``valley_fraction`` of the way to the first minimum of each point's
    descent line, read at ``valley_samples`` points over at most ``valley_reach`` frame units and refined
    ``valley_refine`` times; for soft, trained fields; ``valley_slopes`` (s0, s1): points whose slope is below
    s0 take a unit-slope step instead, blended linearly up to s1); oversample: points made per point returned
    (>= 1; the excess is thinned, :func:`thin_evenly`). Seeded: the same seed gives the same cloud."""
    if oversample < 1:
        raise ValueError(f"oversample must be >= 1, got {oversample}")
    if project not in PROJECTIONS:
        raise ValueError(f"project must be one of {PROJECTIONS}, got {project!r}")
    if project == "valley" and not (valley_samples >= 3 and valley_refine >= 0 and valley_reach > 0
                                    and 0 < valley_fraction <= 1):
        raise ValueError(f"valley projection: need valley_samples >= 3, valley_refine >= 0, valley_reach > 0 and "
                         f"0 < valley_fraction <= 1, got {valley_samples}, {valley_refine}, {valley_reach}, "
                         f"{valley_fraction}")
    if valley_slopes is not None:
        valley_slopes = tuple(float(v) for v in valley_slopes)
        if not (len(valley_slopes) == 2 and 0 <= valley_slopes[0] < valley_slopes[1]):
            raise ValueError(f"valley_slopes must be (s0, s1) with 0 <= s0 < s1, got {valley_slopes}")
    device = torch.device(device)
    gen = torch.Generator(device=device).manual_seed(int(seed))
    # the coarse levels with a band wide enough for any surface level, then the level, then the fine levels
    coarse = candidate_cells(udf_fn, levels[:2], keep_below + band, slack, box_half_extent, batch_size, device)
    level = floor              # the field's value on its surface: 0 for a true UDF, measured when None
    if level is None:
        pilot = _uniform_in_cells(coarse, levels[1], 8192, gen, box_half_extent) if len(coarse) else coarse.float()
        level = _surface_level(udf_fn, pilot, _evaluate(udf_fn, pilot, batch_size), band, keep_below, clamp,
                               batch_size)
    cells = candidate_cells(udf_fn, levels[1:], level + band, slack, box_half_extent, batch_size, device,
                            start=coarse) if len(coarse) else coarse
    edge = 2 * box_half_extent / levels[-1]
    want = int(np.ceil(oversample * n_points))
    kept: list[torch.Tensor] = []
    n_kept, n_evaluated, rnd = 0, 0, -1
    dropped = {"outside_occupancy": 0, "flat": 0}
    yield_rate = 0.25          # kept points per seed: a first guess, then measured
    for rnd in range(max_rounds if len(cells) else 0):
        n_seeds = int(min(max((want - n_kept) / max(yield_rate, 0.01) * 1.1, 4096), 4 * max(want, 4096)))
        seeds = _uniform_in_cells(cells, levels[-1], n_seeds, gen, box_half_extent)
        got, used = 0, 0
        # chunk by chunk, stopping once the cloud is full: the seeds are i.i.d., so a prefix of them is as
        # uniform as all of them, and a first guess of the yield below the field's makes no excess
        for i in range(0, n_seeds, batch_size):
            chunk = seeds[i:i + batch_size]
            in_band = chunk[_evaluate(udf_fn, chunk, batch_size) < level + band]
            used += len(chunk)
            if len(in_band):
                if project == "valley":
                    x, f = _to_valley(udf_fn, in_band, clamp, valley_samples, valley_refine, valley_reach,
                                      batch_size, valley_fraction, valley_slopes)
                else:
                    x, f = _descend(udf_fn, in_band.clone(), project_steps, clamp, 1.0, level=level)
                good = _guarded(guard, udf_fn, x, f, f < keep_below, dropped)
                kept.append(x[good])
                got += int(good.sum())
            if n_kept + got >= want:
                break
        n_evaluated += used
        n_kept += got
        yield_rate = max(got / used, 0.5 * yield_rate)
        logger.debug("even extraction round %d: %d / %d points", rnd, n_kept, want)
        if n_kept >= want:
            break
        if got == 0 and rnd >= 2:
            break              # three rounds without a point: the field has no surface below keep_below
        if rnd >= 3 and n_kept / (rnd + 1) * max_rounds < want:
            break              # at this rate the rounds cannot fill the cloud: the resample top-up does (below)
    points = torch.cat(kept).cpu().numpy().astype(np.float32) if kept else np.zeros((0, 3), np.float32)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 17])
    if len(points) > n_points:   # thin the made excess to even density; a last round's overshoot: at random
        points = points[thin_evenly(points, n_points, rng, thin_k) if oversample > 1 else
                        np.sort(rng.choice(len(points), n_points, replace=False))]
    topped_up = 0
    if len(points) < n_points and len(cells):
        # A field whose surface is a few small dips (an undertrained decoder) yields too few band seeds for
        # the rounds: the rest comes from the resample procedure, which re-seeds around the points it finds
        # (uneven, but a cloud; recorded in stats as topped_up_by_resample). No candidate cell: no surface.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            extra = resample_point_cloud(udf_fn, n_points - len(points), batch_size, int(seed) + 1, device,
                                         clamp=clamp, keep_below=keep_below, max_rounds=max_rounds,
                                         box_half_extent=box_half_extent, guard=guard)
        topped_up = len(extra)
        points = np.concatenate([points, extra]) if topped_up else points
    if stats is not None:
        stats.update({"method": "even", "rounds": rnd + 1, "kept": int(len(points)), "dropped": dropped,
                      "candidate_cells": int(len(cells)), "surface_level": level, "cell_edge": edge,
                      "seeds_evaluated": n_evaluated, "topped_up_by_resample": int(topped_up),
                      "oversample": float(oversample), "thin_k": int(thin_k), "project": project,
                      **({"valley_fraction": float(valley_fraction), "valley_slopes": valley_slopes}
                         if project == "valley" else {}),
                      "guard": _guard_stats(guard)})
    if len(points) == 0:
        warnings.warn(f"dense_point_cloud: no point reached f < {keep_below} (the field may have no surface); "
                      "returning an empty cloud", RuntimeWarning, stacklevel=3)
    elif len(points) < n_points:
        warnings.warn(f"dense_point_cloud: only {len(points)} of {n_points} points after {rnd + 1} rounds",
                      RuntimeWarning, stacklevel=3)
    return points


def _guard_stats(guard) -> dict | None:
    return None if guard is None else {"occupancy": guard.occupancy is not None, "margin": guard.margin,
                                       "probe": guard.probe, "min_slope": guard.min_slope}


def dense_point_cloud(udf_fn: Callable[[torch.Tensor], torch.Tensor], n_points: int = 100_000,
                      method: str = DEFAULT_METHOD, **options) -> np.ndarray:
    """(P, 3) float32 points (frame units) on the zero level set of ``udf_fn`` by ``method`` (one of
    :data:`METHODS`; module docstring). ``options`` go to :func:`even_point_cloud`,
    :func:`resample_point_cloud` or :func:`ndf_point_cloud` (seed, device, batch_size, guard, stats, ...;
    ``ndf`` takes no guard and no tuning). An unknown option is a TypeError naming it."""
    if method not in METHODS:
        raise ValueError(f"extraction method must be one of {METHODS}, got {method!r}")
    fn = {"even": even_point_cloud, "resample": resample_point_cloud, "ndf": ndf_point_cloud}[method]
    if method == "ndf":
        options = {k: v for k, v in options.items() if k not in ("guard",) or v is not None}
    return fn(udf_fn, n_points=n_points, **options)


def resample_point_cloud(udf_fn: Callable[[torch.Tensor], torch.Tensor], n_points: int = 100_000,
                         batch_size: int = 50_000, seed: int = 0, device="cpu", n_seeds: int | None = None,
                         steps: int = NDF_STEPS, clamp: float = NDF_CLAMP, keep_below: float = NDF_KEEP_BELOW,
                         resample_below: float = NDF_RESAMPLE_BELOW, noise_std: float = NDF_NOISE_STD,
                         step_scale: float = 1.0, max_rounds: int = 50, max_empty_rounds: int = 3,
                         box_half_extent: float = frame.FRAME_HALF_EXTENT, guard: "ExtractionGuard | None" = None,
                         stats: dict | None = None) -> np.ndarray:
    """The toolkit's earlier procedure (module docstring: NDF's algorithm, full steps, rounds resampled around
    kept points, the guard) -> (P, 3) float32; kept to compare with :func:`even_point_cloud`.

    n_seeds: points per round (default max(n_points, min(batch_size, 2 n_points))); each round is evaluated in
    chunks of ``batch_size``. When a round has no point with f < ``resample_below`` the next re-seeds
    uniformly; after ``max_empty_rounds`` such rounds in a row it returns what it has.
    """
    device = torch.device(device)
    n_seeds = int(n_seeds or max(n_points, min(batch_size, 2 * n_points)))
    gen = torch.Generator(device=device).manual_seed(int(seed))
    kept: list[torch.Tensor] = []
    n_kept = 0
    dropped = {"outside_occupancy": 0, "flat": 0}
    pool = None          # points with f < resample_below from the last round (resampling source)
    empty_rounds = 0
    for rnd in range(max_rounds):
        if pool is None or len(pool) == 0:
            seeds = (torch.rand(n_seeds, 3, generator=gen, device=device) * 2 - 1) * box_half_extent
        else:
            pick = torch.randint(len(pool), (n_seeds,), generator=gen, device=device)
            seeds = pool[pick] + noise_std * torch.randn(n_seeds, 3, generator=gen, device=device)
        new_pool = []
        for i in range(0, n_seeds, batch_size):
            x, f = _descend(udf_fn, seeds[i:i + batch_size].clone(), steps, clamp, step_scale)
            good = _guarded(guard, udf_fn, x, f, f < keep_below, dropped)
            # resample only around points that survive the guard (or are still on their way down)
            pool_mask = (f < resample_below) & ~((f < keep_below) & ~good)
            if good.any():
                kept.append(x[good])
                n_kept += int(good.sum())
            new_pool.append(x[pool_mask])
        pool = torch.cat(new_pool) if new_pool else None
        if pool is None or len(pool) == 0:
            empty_rounds += 1
            logger.info("extract round %d: no point with f < %g; re-seeding uniformly", rnd, resample_below)
            if empty_rounds >= max_empty_rounds:
                break
        else:
            empty_rounds = 0
        logger.debug("extract round %d: %d / %d points", rnd, n_kept, n_points)
        if n_kept >= n_points:
            break
    if stats is not None:
        stats.update({"method": "resample", "rounds": rnd + 1, "kept": min(n_kept, n_points),
                      "dropped": dropped, "guard": _guard_stats(guard)})
    return _finish(kept, n_kept, n_points, keep_below, rnd, gen, device)


def _finish(kept, n_kept, n_points, keep_below, rnd, gen, device) -> np.ndarray:
    if n_kept == 0:
        warnings.warn(f"dense_point_cloud: no point reached f < {keep_below} (the field may have no surface); "
                      "returning an empty cloud", RuntimeWarning, stacklevel=3)
        return np.zeros((0, 3), dtype=np.float32)
    points = torch.cat(kept)
    if len(points) > n_points:
        points = points[torch.randperm(len(points), generator=gen, device=device)[:n_points]]
    elif len(points) < n_points:
        warnings.warn(f"dense_point_cloud: only {len(points)} of {n_points} points after {rnd + 1} rounds",
                      RuntimeWarning, stacklevel=3)
    return points.cpu().numpy().astype(np.float32)


def ndf_point_cloud(udf_fn: Callable[[torch.Tensor], torch.Tensor], n_points: int = 100_000,
                    batch_size: int = 50_000, seed: int = 0, device="cpu", n_seeds: int = NDF_SEEDS,
                    max_rounds: int = 50, stats: dict | None = None) -> np.ndarray:
    """NDF's ``generation.py`` extraction, exactly (module docstring), in frame units -> (P, 3) float32.

    Differences from NDF's code that do not change the result: rounds are evaluated in chunks of
    ``batch_size`` (points are independent), a seeded generator, a cap of ``max_rounds``, and a warning
    instead of a crash when a round has no point with f < 0.03 (NDF would index an empty tensor).
    """
    device = torch.device(device)
    gen = torch.Generator(device=device).manual_seed(int(seed))
    samples = (torch.rand(n_seeds, 3, generator=gen, device=device) * 2 - 1) * NDF_SEED_HALF_EXTENT
    kept: list[torch.Tensor] = []
    n_kept = 0
    rnd = 0
    for rnd in range(max_rounds):
        moved, f_before = [], []
        for i in range(0, n_seeds, batch_size):
            # NDF filters on the distance evaluated before the last move
            x, f = _descend(udf_fn, samples[i:i + batch_size].clone(), NDF_STEPS, NDF_CLAMP, NDF_STEP_SCALE,
                            f_before_last_move=True)
            moved.append(x)
            f_before.append(f)
        x, f = torch.cat(moved), torch.cat(f_before)
        if rnd > 0:                          # NDF discards the first round
            good = f < NDF_KEEP_BELOW
            kept.append(x[good])
            n_kept += int(good.sum())
        if n_kept >= n_points:
            break
        pool = x[f < NDF_RESAMPLE_BELOW]
        if len(pool) == 0:
            warnings.warn(f"ndf_point_cloud: round {rnd}: no point with f < {NDF_RESAMPLE_BELOW}; stopping",
                          RuntimeWarning, stacklevel=2)
            break
        pick = torch.randint(len(pool), (n_seeds,), generator=gen, device=device)
        samples = pool[pick] + NDF_NOISE_STD * torch.randn(n_seeds, 3, generator=gen, device=device)
    if stats is not None:
        stats.update({"method": "ndf", "rounds": rnd + 1, "kept": min(n_kept, n_points), "dropped": {},
                      "guard": None})
    return _finish(kept, n_kept, n_points, NDF_KEEP_BELOW, rnd, gen, device)


def vqudf_udf_fn(model, z_q: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
    """The UDF of one shape as a callable for :func:`dense_point_cloud`: (M, 3) -> (M,).

    model: a VQUDF in eval mode; z_q: (1, C, K, K, K) or (C, K, K, K) quantized grid on the model's device.
    """
    grid = z_q if z_q.dim() == 5 else z_q[None]
    if grid.shape[0] != 1:
        raise ValueError(f"vqudf_udf_fn needs one shape's grid, got batch {grid.shape[0]}")
    return model.decoder.field(grid)    # on CPU the first layer folded into the volume (decoder.FoldedField)
