"""Dense point clouds from any unsigned distance field, with NDF's gradient algorithm (REFERENCE.md section 3).

Algorithm (one round): draw ``n_seeds`` points -- uniform in the frame box in the first round, afterwards
resampled from the previous round's points with f < ``resample_below`` plus Gaussian noise -- then move every
point ``steps`` times by ``x <- x - normalize(grad f(x)) * min(f(x), clamp)``; keep the points with
f < ``keep_below``. Rounds repeat until ``n_points`` are collected (then a random subset of exactly that size
is returned).

Units -- the one place where NDF's numbers are converted into the toolkit frame (:mod:`fullformer.frame`):
NDF's distance values f are in mesh units, which *are* frame units, so its thresholds on f carry over
unchanged (clamp 0.1, keep 0.009, resample 0.03). NDF's *coordinates* are grid units (2x frame units), so its
resampling noise N(0, (0.1/3)^2) becomes ``grid_to_frame_units(0.1/3)`` = 0.0167 frame units here, and
because our points live in the same units as f, one descent step moves the full predicted distance
(``step_scale=1``); NDF's own code effectively moved half of it (set ``step_scale=0.5`` to mimic that).

Two procedures (``method``): ``"default"`` is the toolkit's version above; ``"ndf"`` is NDF's
``generation.py`` procedure as released, its parameters converted to frame units (:func:`ndf_point_cloud`):
200000 seeds uniform in NDF's box [-1.5, 1.5] grid units (= [-0.75, 0.75] frame units, larger than the
shape box), 7 steps of half the predicted distance (NDF moves grid coordinates by mesh-unit distances), the
first round's points discarded, a point kept when the distance evaluated *before* its last move is < 0.009,
every later round resampled from the previous round's f < 0.03 points + N(0, 0.0167^2) noise, rounds until
``n_points`` are collected (then a random subset of that size, as the default does).

Extraction guard (default procedure only; :class:`ExtractionGuard`): a decoder trained only near the
surface can predict small distances far from the shape (a *false far field*, issue 19) and extraction keeps
them. Each round's kept points pass two checks, and the drops are counted per reason (``stats``):

- ``outside_occupancy``: with an input occupancy grid (reconstruction), a point whose nearest grid node is
  more than ``margin`` frame units (Chebyshev, rounded up to whole nodes) from every occupied node is
  dropped -- the input has no surface there (the margin covers the gaps between sparse input points);
- ``flat``: the true UDF rises with slope 1 away from a surface, so along one of the 6 axis directions the
  rise over ``probe`` frame units is >= probe / sqrt(3); a point where the largest of the 6 rises is below
  ``min_slope * probe`` sits on a flat low plateau, not a surface, and is dropped. Opt-in
  (``ExtractionGuard(min_slope=0.3)``): on a trained cpu-small VQUDF it also dropped true surface (27k points
  of one 20k-point reconstruction, whose Chamfer rose from under 3.5e-3 to 6.4e-3), because a decoder's
  minima are soft.

"No point below threshold": when a round has no point with f < ``resample_below``, the next round re-seeds
uniformly; after ``max_empty_rounds`` such rounds in a row the function returns what it has (possibly an
empty (0, 3) array) with a warning.
"""
from __future__ import annotations

import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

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
METHODS = ("default", "ndf")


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
            from scipy.spatial import cKDTree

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


def _descend(udf_fn, x: torch.Tensor, steps: int, clamp: float, step_scale: float,
             f_before_last_move: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Move (M, 3) points down the UDF gradient -> (x moved, f (M,) clamped): f at the final points, or with
    ``f_before_last_move`` the f computed before the last move (NDF's filter; saves one evaluation)."""
    f = None
    for _ in range(steps):
        x.requires_grad_(True)
        with torch.enable_grad():
            f = udf_fn(x).float().clamp(max=clamp)
            (grad,) = torch.autograd.grad(f.sum(), x)
        with torch.no_grad():
            x = x.detach() - torch.nn.functional.normalize(grad, dim=-1) * f.detach()[:, None] * step_scale
    if not f_before_last_move or f is None:
        with torch.no_grad():
            f = udf_fn(x).float().clamp(max=clamp)
    return x.detach(), f.detach()


_DEFAULT_GUARD = object()  # sentinel: "the slope check only" (no occupancy grid known)


def dense_point_cloud(udf_fn: Callable[[torch.Tensor], torch.Tensor], n_points: int = 100_000,
                      batch_size: int = 50_000, seed: int = 0, device="cpu", n_seeds: int | None = None,
                      steps: int = NDF_STEPS, clamp: float = NDF_CLAMP, keep_below: float = NDF_KEEP_BELOW,
                      resample_below: float = NDF_RESAMPLE_BELOW, noise_std: float = NDF_NOISE_STD,
                      step_scale: float = 1.0, max_rounds: int = 50, max_empty_rounds: int = 3,
                      box_half_extent: float = frame.FRAME_HALF_EXTENT, method: str = "default",
                      guard=_DEFAULT_GUARD, stats: dict | None = None) -> np.ndarray:
    """(P, 3) float32 points (frame units) on the zero level set of ``udf_fn``; P == n_points unless
    ``max_rounds`` ran out or the field has no points below ``resample_below`` (then a warning, P may be 0).

    udf_fn: (M, 3) float tensor on ``device`` (frame units) -> (M,) distances (frame units), differentiable.
    n_seeds: points per round (default max(n_points, batch_size)); each round is evaluated in chunks of
    ``batch_size``. Seeded: the same seed gives the same cloud for the same field.
    method: "default" (this procedure) or "ndf" (:func:`ndf_point_cloud`: n_seeds defaults to NDF's 200000;
    the other tuning arguments and the guard are then not used). guard: an :class:`ExtractionGuard`, None (off), or by default the slope
    check alone. stats: a dict to fill with {method, rounds, kept, dropped: {reason: count}, guard}.
    """
    if method not in METHODS:
        raise ValueError(f"extraction method must be one of {METHODS}, got {method!r}")
    if method == "ndf":
        return ndf_point_cloud(udf_fn, n_points=n_points, batch_size=batch_size, seed=seed, device=device,
                               n_seeds=n_seeds or NDF_SEEDS, max_rounds=max_rounds, stats=stats)
    if guard is _DEFAULT_GUARD:
        guard = ExtractionGuard()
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
            good = f < keep_below
            if guard is not None and bool(good.any()):
                ok, why = guard.keep_mask(udf_fn, x[good], f[good])
                for k, v in why.items():
                    dropped[k] += v
                sub = good.clone()
                sub[good] = ok
                good = sub
                # resample only around points that survive the guard (or are still on their way down)
                pool_mask = (f < resample_below) & ~((f < keep_below) & ~good)
            else:
                pool_mask = f < resample_below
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
        stats.update({"method": "default", "rounds": rnd + 1, "kept": min(n_kept, n_points),
                      "dropped": dropped, "guard": None if guard is None else {
                          "occupancy": guard.occupancy is not None, "margin": guard.margin,
                          "probe": guard.probe, "min_slope": guard.min_slope}})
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
    grid = grid.detach()

    def udf_fn(points: torch.Tensor) -> torch.Tensor:
        return model.udf(grid, points[None])[0]

    return udf_fn
