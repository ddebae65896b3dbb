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

"No point below threshold": when a round has no point with f < ``resample_below``, the next round re-seeds
uniformly; after ``max_empty_rounds`` such rounds in a row the function returns what it has (possibly an
empty (0, 3) array) with a warning.
"""
from __future__ import annotations

import logging
import warnings
from typing import Callable

import numpy as np
import torch

from . import frame

logger = logging.getLogger(__name__)

NDF_CLAMP = 0.1                                  # f units (= frame units)
NDF_KEEP_BELOW = 0.009                           # f units
NDF_RESAMPLE_BELOW = 0.03                        # f units
NDF_NOISE_STD = frame.grid_to_frame_units(0.1 / 3.0)  # NDF: 0.1/3 grid units -> frame units
NDF_STEPS = 7


def _descend(udf_fn, x: torch.Tensor, steps: int, clamp: float, step_scale: float) -> torch.Tensor:
    """Move (M, 3) points down the UDF gradient; returns the final f (M,) (clamped) with x updated."""
    for _ in range(steps):
        x.requires_grad_(True)
        with torch.enable_grad():
            f = udf_fn(x).float().clamp(max=clamp)
            (grad,) = torch.autograd.grad(f.sum(), x)
        with torch.no_grad():
            x = x.detach() - torch.nn.functional.normalize(grad, dim=-1) * f.detach()[:, None] * step_scale
    with torch.no_grad():
        f = udf_fn(x).float().clamp(max=clamp)
    return x.detach(), f.detach()


def dense_point_cloud(udf_fn: Callable[[torch.Tensor], torch.Tensor], n_points: int = 100_000,
                      batch_size: int = 50_000, seed: int = 0, device="cpu", n_seeds: int | None = None,
                      steps: int = NDF_STEPS, clamp: float = NDF_CLAMP, keep_below: float = NDF_KEEP_BELOW,
                      resample_below: float = NDF_RESAMPLE_BELOW, noise_std: float = NDF_NOISE_STD,
                      step_scale: float = 1.0, max_rounds: int = 50, max_empty_rounds: int = 3,
                      box_half_extent: float = frame.FRAME_HALF_EXTENT) -> np.ndarray:
    """(P, 3) float32 points (frame units) on the zero level set of ``udf_fn``; P == n_points unless
    ``max_rounds`` ran out or the field has no points below ``resample_below`` (then a warning, P may be 0).

    udf_fn: (M, 3) float tensor on ``device`` (frame units) -> (M,) distances (frame units), differentiable.
    n_seeds: points per round (default max(n_points, batch_size)); each round is evaluated in chunks of
    ``batch_size``. Seeded: the same seed gives the same cloud for the same field.
    """
    device = torch.device(device)
    n_seeds = int(n_seeds or max(n_points, min(batch_size, 2 * n_points)))
    gen = torch.Generator(device=device).manual_seed(int(seed))
    kept: list[torch.Tensor] = []
    n_kept = 0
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
            if good.any():
                kept.append(x[good])
                n_kept += int(good.sum())
            new_pool.append(x[f < resample_below])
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
    if n_kept == 0:
        warnings.warn(f"dense_point_cloud: no point reached f < {keep_below} (the field may have no surface); "
                      "returning an empty cloud", RuntimeWarning, stacklevel=2)
        return np.zeros((0, 3), dtype=np.float32)
    points = torch.cat(kept)
    if len(points) > n_points:
        points = points[torch.randperm(len(points), generator=gen, device=device)[:n_points]]
    elif len(points) < n_points:
        warnings.warn(f"dense_point_cloud: only {len(points)} of {n_points} points after {rnd + 1} rounds",
                      RuntimeWarning, stacklevel=2)
    return points.cpu().numpy().astype(np.float32)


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
