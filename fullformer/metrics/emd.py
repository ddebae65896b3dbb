"""Earth mover's distance between equal-size point clouds: exact and a fast, labelled approximation.

Variant (recorded in results as ``emd_variant``): EMD(A, B) = min over bijections phi of
``mean_{a in A} cost(a, phi(a))`` with ``cost = ||a - b||`` (**Euclidean**, the PointFlow / Diffusion
convention) by default, or ``cost = ||a - b||^2`` (**squared**) with ``cost="squared"``. Units: input units
(Euclidean) or squared input units (squared). The two variants are not comparable.

* :func:`emd_exact` solves the transport problem exactly with POT's network simplex (``ot.emd``, uniform
  weights 1/N, float64 costs). With equal uniform weights an optimal plan is a permutation, so its cost is
  the optimal assignment's (the same value scipy's ``linear_sum_assignment`` finds, to ~1e-15). It is the
  faster exact solver at cloud sizes of evaluation: per pair, 2048 points ~1.5-2 s against ~3-7 s for the
  assignment, 512 points ~0.1 s for both (measured on the shared 2-core machine, ``benchmarks/metrics.py``
  ``--emd``; docs/metrics.md). :func:`pairwise_emd` runs pairs in worker processes (``workers``).
* :func:`emd_sinkhorn` is an **approximation**: batched log-domain Sinkhorn with epsilon scaling (entropic
  optimal transport, uniform weights), whose plan is rounded to an exactly feasible transport plan; its cost
  is therefore an upper bound of the exact EMD (measured at the defaults: +1% on 64-point, +6% on 256-point
  random clouds, +10% on 2048-point shape-like clouds). Batched over pairs on CPU or CUDA; meant for CUDA --
  on 2 CPU cores a 2048-point pair took ~70 s, far slower than the exact solver.
"""
from __future__ import annotations

import numpy as np
import ot
import torch
from joblib import Parallel, delayed
from scipy.spatial.distance import cdist
from tqdm import tqdm

from ..device import select_device

COSTS = ("euclidean", "squared")
METHODS = ("exact", "sinkhorn")
# Network-simplex pivots allowed per pair: 2048-point pairs take a few million; POT's default (1e5) would
# stop them early with a non-optimal plan.
EMD_MAX_ITER = 1_000_000_000
PAIRS_PER_TASK = 16  # exact pairs per worker task (amortises the hand-over to worker processes)


def emd_variant(method: str, cost: str = "euclidean", eps: float | None = None, iters: int | None = None) -> str:
    """Human-readable label stored with every EMD result."""
    base = f"{cost} cost, mean over matched points"
    if method == "exact":
        return f"exact (POT network simplex ot.emd, uniform weights), {base}"
    return (f"APPROXIMATE (upper bound): eps-scaling Sinkhorn (final eps={eps} x mean cost, {iters} iterations) "
            f"+ rounding to a feasible plan, {base}")


def cost_matrix(a: np.ndarray, b: np.ndarray, cost: str = "euclidean") -> np.ndarray:
    """(N, M) float64 matrix of ``||a_i - b_j||`` (euclidean) or its square (squared) for a (N, 3), b (M, 3)."""
    if cost not in COSTS:
        raise ValueError(f"EMD cost must be one of {COSTS}, got {cost!r}")
    return cdist(a, b, "euclidean" if cost == "euclidean" else "sqeuclidean")


def _as_cloud(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(x)):
        raise ValueError("EMD: point cloud contains NaN or infinite coordinates")
    return x


def emd_exact(a, b, cost: str = "euclidean") -> float:
    """Exact EMD of two equal-size clouds a, b (N, 3) (numpy or torch): the network simplex's optimum."""
    a, b = _as_cloud(a), _as_cloud(b)
    if len(a) != len(b) or len(a) == 0:
        raise ValueError(f"EMD needs two non-empty clouds of equal size, got {len(a)} and {len(b)}")
    c = cost_matrix(a, b, cost)
    w = np.full(len(a), 1.0 / len(a))
    _, log = ot.emd(w, w, c, numItermax=EMD_MAX_ITER, log=True)
    if log["warning"] is not None:  # not optimal: never return it as exact
        raise RuntimeError(f"exact EMD: the network simplex stopped without an optimum ({log['warning']})")
    return float(log["cost"])  # weights 1/N: the plan's total cost is the mean matched cost


def _round_to_feasible(plan: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Altschuler et al. (2017) rounding: make a (B, N, M) plan satisfy the marginals a (B, N), b (B, M)
    exactly, so its cost is an upper bound of the exact optimum."""
    plan = plan * (a / plan.sum(2).clamp_min(1e-30)).clamp(max=1.0)[:, :, None]
    plan = plan * (b / plan.sum(1).clamp_min(1e-30)).clamp(max=1.0)[:, None, :]
    err_a = (a - plan.sum(2)).clamp_min(0)
    err_b = (b - plan.sum(1)).clamp_min(0)
    norm = err_a.sum(1, keepdim=True).clamp_min(1e-30)
    return plan + err_a[:, :, None] * err_b[:, None, :] / norm[:, :, None]


def emd_sinkhorn_batch(x: torch.Tensor, y: torch.Tensor, cost: str = "euclidean", eps: float = 0.002,
                       iters: int = 100) -> torch.Tensor:
    """APPROXIMATE EMD of B pairs: x (B, N, 3), y (B, N, 3) -> (B,).

    Log-domain Sinkhorn with epsilon scaling (eps decays geometrically from 1 to ``eps``, both relative to
    each pair's mean cost, over ``iters`` iterations, potentials warm-started), then the plan is rounded to
    an exactly feasible one; the returned cost is therefore >= the exact EMD (an upper bound)."""
    if cost not in COSTS:
        raise ValueError(f"EMD cost must be one of {COSTS}, got {cost!r}")
    c = torch.cdist(x, y)
    if cost == "squared":
        c = c * c  # (B, N, M)
    B, N, M = c.shape
    scale = c.mean(dim=(1, 2), keepdim=True).clamp_min(1e-12)
    cn = c / scale
    log_a = torch.full((B, N), -float(np.log(N)), dtype=c.dtype, device=c.device)
    log_b = torch.full((B, M), -float(np.log(M)), dtype=c.dtype, device=c.device)
    f = torch.zeros_like(log_a)  # dual potentials (in units of the normalised cost)
    g = torch.zeros_like(log_b)
    for e in np.geomspace(1.0, eps, iters):
        f = -e * torch.logsumexp((g[:, None, :] - cn) / e + log_b[:, None, :], dim=2)
        g = -e * torch.logsumexp((f[:, :, None] - cn) / e + log_a[:, :, None], dim=1)
    plan = torch.exp((f[:, :, None] + g[:, None, :] - cn) / eps + log_a[:, :, None] + log_b[:, None, :])
    plan = _round_to_feasible(plan, log_a.exp(), log_b.exp())
    return (plan * c).sum(dim=(1, 2))  # rows sum to 1/N, so the sum is the mean matched cost per point


def emd_sinkhorn(a, b, cost: str = "euclidean", eps: float = 0.002, iters: int = 100) -> float:
    """APPROXIMATE EMD of one pair (see :func:`emd_sinkhorn_batch`)."""
    x = torch.as_tensor(_as_cloud(a)).reshape(1, -1, 3)
    y = torch.as_tensor(_as_cloud(b)).reshape(1, -1, 3)
    if x.shape != y.shape:
        raise ValueError(f"EMD needs equal-size clouds, got {x.shape[1]} and {y.shape[1]}")
    return float(emd_sinkhorn_batch(x, y, cost, eps, iters)[0])


def _exact_pairs(gen: np.ndarray, ref: np.ndarray, gi: np.ndarray, rj: np.ndarray, cost: str) -> np.ndarray:
    """Exact EMD of the pairs (gen[gi[k]], ref[rj[k]]) -> (len(gi),) float64 (one worker task)."""
    return np.array([emd_exact(gen[i], ref[j], cost) for i, j in zip(gi, rj)], dtype=np.float64)


def pairwise_emd(gen, ref, method: str = "sinkhorn", cost: str = "euclidean", device="cpu",
                 chunk: int | None = None, eps: float = 0.002, iters: int = 100, symmetric: bool = False,
                 progress: bool = False, workers: int = 1) -> np.ndarray:
    """(G, R) EMD matrix for gen (G, P, 3), ref (R, P, 3); ``method`` "exact" (network simplex per pair) or
    "sinkhorn" (APPROXIMATE, batched on ``device``).

    symmetric=True (gen is ref, a self block): only the upper pairs are computed; diagonal 0.
    workers: worker processes for the exact pairs (1: in this process; -1: one per CPU core)."""
    if method not in METHODS:
        raise ValueError(f"EMD method must be one of {METHODS}, got {method!r}")
    if cost not in COSTS:
        raise ValueError(f"EMD cost must be one of {COSTS}, got {cost!r}")
    gen = np.asarray(gen, dtype=np.float32)
    ref = np.asarray(ref, dtype=np.float32)
    G, R = len(gen), len(ref)
    if gen.ndim != 3 or ref.ndim != 3 or gen.shape[1] != ref.shape[1]:
        raise ValueError(f"EMD needs two (n_clouds, n_points, 3) sets with equal point counts, got shapes "
                         f"{gen.shape} and {ref.shape}")
    if symmetric:
        gi, rj = np.triu_indices(G, k=1)
    else:
        gi, rj = np.divmod(np.arange(G * R), R)
    vals = np.empty(len(gi), dtype=np.float64)
    if method == "exact":
        starts = range(0, len(gi), PAIRS_PER_TASK)
        tasks = (delayed(_exact_pairs)(gen, ref, gi[s:s + PAIRS_PER_TASK], rj[s:s + PAIRS_PER_TASK], cost)
                 for s in starts)
        results = Parallel(n_jobs=workers, return_as="generator")(tasks)
        if progress:
            results = tqdm(results, total=len(starts), desc="EMD exact", unit="task", leave=False)
        for s, part in zip(starts, results):
            vals[s:s + len(part)] = part
    else:
        dev = select_device(device or "auto")
        p = gen.shape[1]
        chunk = chunk or max(1, ((1 << 30) if dev.type == "cuda" else (16 << 20)) // (4 * 4 * p * p))
        tg = torch.as_tensor(gen, device=dev)
        tr = torch.as_tensor(ref, device=dev)
        starts = range(0, len(gi), chunk)
        if progress:
            starts = tqdm(starts, desc="EMD sinkhorn (approx.)", leave=False)
        with torch.no_grad():
            for s in starts:
                a = torch.as_tensor(gi[s:s + chunk], device=dev)
                b = torch.as_tensor(rj[s:s + chunk], device=dev)
                vals[s:s + len(a)] = emd_sinkhorn_batch(tg[a], tr[b], cost, eps, iters).double().cpu().numpy()
    if symmetric:
        out = np.zeros((G, G))
        out[gi, rj] = vals
        out[rj, gi] = vals
        return out
    return vals.reshape(G, R)
