"""Earth mover's distance between equal-size point clouds: exact and a fast, labelled approximation.

Variant (recorded in results as ``emd_variant``): EMD(A, B) = min over bijections phi of
``mean_{a in A} cost(a, phi(a))`` with ``cost = ||a - b||`` (**Euclidean**, the PointFlow / Diffusion
convention) by default, or ``cost = ||a - b||^2`` (**squared**) with ``cost="squared"``. Units: input units
(Euclidean) or squared input units (squared). The two variants are not comparable.

* :func:`emd_exact` solves the assignment problem exactly (scipy's ``linear_sum_assignment``, O(N^3)): for
  tests and CPU runs (a 2048-point pair took ~8 s on a loaded 2-core machine).
* :func:`emd_sinkhorn` is an **approximation**: batched log-domain Sinkhorn with epsilon scaling (entropic
  optimal transport, uniform weights), whose plan is rounded to an exactly feasible transport plan; its cost
  is therefore an upper bound of the exact EMD (measured at the defaults: +1% on 64-point, +6% on 256-point
  random clouds, +10% on 2048-point shape-like clouds). Batched over pairs on CPU or CUDA; meant for CUDA --
  on 2 CPU cores a 2048-point pair took ~70 s, slower than the exact assignment.
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

COSTS = ("euclidean", "squared")


def emd_variant(method: str, cost: str = "euclidean", eps: float | None = None, iters: int | None = None) -> str:
    """Human-readable label stored with every EMD result."""
    base = f"{cost} cost, mean over matched points"
    if method == "exact":
        return f"exact assignment (scipy linear_sum_assignment), {base}"
    return (f"APPROXIMATE (upper bound): eps-scaling Sinkhorn (final eps={eps} x mean cost, {iters} iterations) "
            f"+ rounding to a feasible plan, {base}")


def _cost_matrix(a: np.ndarray, b: np.ndarray, cost: str) -> np.ndarray:
    if cost not in COSTS:
        raise ValueError(f"cost must be one of {COSTS}, got {cost!r}")
    d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    return np.sqrt(d2) if cost == "euclidean" else d2


def emd_exact(a, b, cost: str = "euclidean") -> float:
    """Exact EMD of two equal-size clouds a, b (N, 3) (numpy or torch)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if len(a) != len(b) or len(a) == 0:
        raise ValueError(f"EMD needs two non-empty clouds of equal size, got {len(a)} and {len(b)}")
    c = _cost_matrix(a, b, cost)
    rows, cols = linear_sum_assignment(c)
    return float(c[rows, cols].mean())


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
        raise ValueError(f"cost must be one of {COSTS}, got {cost!r}")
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
    x = torch.as_tensor(np.asarray(a), dtype=torch.float64).reshape(1, -1, 3)
    y = torch.as_tensor(np.asarray(b), dtype=torch.float64).reshape(1, -1, 3)
    if x.shape != y.shape:
        raise ValueError(f"EMD needs equal-size clouds, got {x.shape[1]} and {y.shape[1]}")
    return float(emd_sinkhorn_batch(x, y, cost, eps, iters)[0])


def pairwise_emd(gen, ref, method: str = "sinkhorn", cost: str = "euclidean", device="cpu",
                 chunk: int | None = None, eps: float = 0.002, iters: int = 100, symmetric: bool = False,
                 progress: bool = False) -> np.ndarray:
    """(G, R) EMD matrix; ``method`` "exact" (assignment per pair, slow) or "sinkhorn" (APPROXIMATE, batched).

    symmetric=True (gen is ref, a self block): only the upper pairs are computed; diagonal 0."""
    gen = np.asarray(gen, dtype=np.float32)
    ref = np.asarray(ref, dtype=np.float32)
    G, R = len(gen), len(ref)
    if gen.shape[1] != ref.shape[1]:
        raise ValueError(f"EMD needs equal point counts, got {gen.shape[1]} and {ref.shape[1]}")
    if symmetric:
        iu = np.triu_indices(G, k=1)
        gi, rj = iu
    else:
        gi, rj = np.divmod(np.arange(G * R), R)
    vals = np.empty(len(gi), dtype=np.float64)
    it = range(0, len(gi), 1)
    if method == "exact":
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc="EMD exact", leave=False)
        for k in it:
            vals[k] = emd_exact(gen[gi[k]], ref[rj[k]], cost)
    elif method == "sinkhorn":
        from ..device import select_device

        dev = select_device(device or "auto")
        p = gen.shape[1]
        chunk = chunk or max(1, ((1 << 30) if dev.type == "cuda" else (16 << 20)) // (4 * 4 * p * p))
        tg = torch.as_tensor(gen, device=dev)
        tr = torch.as_tensor(ref, device=dev)
        starts = range(0, len(gi), chunk)
        if progress:
            from tqdm import tqdm

            starts = tqdm(starts, desc="EMD sinkhorn (approx.)", leave=False)
        with torch.no_grad():
            for s in starts:
                a = torch.as_tensor(gi[s:s + chunk], device=dev)
                b = torch.as_tensor(rj[s:s + chunk], device=dev)
                vals[s:s + len(a)] = emd_sinkhorn_batch(tg[a], tr[b], cost, eps, iters).double().cpu().numpy()
    else:
        raise ValueError(f"method must be 'exact' or 'sinkhorn', got {method!r}")
    if symmetric:
        out = np.zeros((G, G))
        out[gi, rj] = vals
        out[rj, gi] = vals
        return out
    return vals.reshape(G, R)
