"""Chamfer distance, one pair or a whole (generated x reference) matrix.

Convention (PointFlow-compatible, REFERENCE.md section 5), recorded in results as ``CD_VARIANT``:

    CD(A, B) = mean_{a in A} min_{b in B} ||a - b||^2  +  mean_{b in B} min_{a in A} ||a - b||^2

i.e. *squared* Euclidean distances, *sum* of the two means. Units: squared units of the input frame
(so scaling both clouds by s scales CD by s^2).

The pairwise matrix is computed in chunks of cloud pairs with batched torch matrix products
(``||x||^2 + ||y||^2 - 2 x.y``, clamped at 0 because rounding can make it slightly negative) -- never a
Python loop over pairs -- on CPU or CUDA.
"""
from __future__ import annotations

import logging

import numpy as np
import torch

logger = logging.getLogger(__name__)

CD_VARIANT = "squared, sum of means"


def _as_tensor(x, device=None, dtype=torch.float32) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(device=device or x.device, dtype=dtype)
    return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)


def _sq_dists(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(..., N, 3), (..., M, 3) -> (..., N, M) squared Euclidean distances, clamped at 0."""
    xx = (x * x).sum(-1, keepdim=True)  # (..., N, 1)
    yy = (y * y).sum(-1).unsqueeze(-2)  # (..., 1, M)
    d = xx + yy - 2.0 * (x @ y.transpose(-1, -2))
    return d.clamp_min_(0.0)


def chamfer_distance(a, b) -> float:
    """Chamfer distance of two clouds a (N, 3) and b (M, 3) (numpy arrays or torch tensors).

    Squared distances, sum of the two means (``CD_VARIANT``). Computed in float64 for an exact reference.
    """
    ta = _as_tensor(a, device="cpu", dtype=torch.float64).reshape(-1, 3)
    tb = _as_tensor(b, device="cpu", dtype=torch.float64).reshape(-1, 3)
    if len(ta) == 0 or len(tb) == 0:
        raise ValueError("chamfer_distance needs two non-empty clouds")
    d = torch.cdist(ta, tb).pow_(2)  # (N, M); cdist in float64 is exact enough and avoids cancellation
    return float(d.min(dim=1).values.mean() + d.min(dim=0).values.mean())


def pairwise_chamfer(gen, ref, device="cpu", chunk: int | None = None, progress: bool = False,
                     dtype=torch.float32) -> np.ndarray:
    """(G, R) matrix of Chamfer distances between every generated and every reference cloud.

    gen: (G, P, 3), ref: (R, Q, 3) -- numpy or torch; clouds inside one set share a point count.
    device: "cpu", "cuda", a torch.device, or "auto".
    chunk: how many (gen, ref) pairs are processed in one batched matmul; ``None`` picks one that keeps the
        (chunk, P, Q) distance block near 64 MB (float32) on CPU / 1 GB on CUDA.
    Returns float64 numpy array (G, R) with ``out[i, j] = CD(gen[i], ref[j])``.
    """
    if device == "auto":
        from ..device import select_device

        device = select_device("auto")
    device = torch.device(device)
    tg = _as_tensor(gen, device=device, dtype=dtype)
    tr = _as_tensor(ref, device=device, dtype=dtype)
    if tg.ndim != 3 or tr.ndim != 3 or tg.shape[-1] != 3 or tr.shape[-1] != 3:
        raise ValueError(f"pairwise_chamfer expects (G, P, 3) and (R, Q, 3), got {tuple(tg.shape)} and "
                         f"{tuple(tr.shape)}")
    G, P, _ = tg.shape
    R, Q, _ = tr.shape
    if chunk is None:
        budget = (1 << 30) if device.type == "cuda" else (64 << 20)
        chunk = max(1, budget // (4 * P * Q))
    out = torch.empty(G * R, dtype=torch.float64)
    # Flatten the pair grid; each chunk gathers its gen and ref clouds and does one batched matmul.
    # Precompute squared norms once per cloud.
    g_sq = (tg * tg).sum(-1)  # (G, P)
    r_sq = (tr * tr).sum(-1)  # (R, Q)
    n_pairs = G * R
    starts = range(0, n_pairs, chunk)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="chamfer", unit="chunk")
    with torch.no_grad():
        for s in starts:
            idx = torch.arange(s, min(s + chunk, n_pairs), device=device)
            gi, ri = idx // R, idx % R
            x, y = tg[gi], tr[ri]  # (C, P, 3), (C, Q, 3)
            d = g_sq[gi].unsqueeze(-1) + r_sq[ri].unsqueeze(-2) - 2.0 * torch.bmm(x, y.transpose(1, 2))
            d.clamp_min_(0.0)  # (C, P, Q)
            cd = d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)
            out[s:s + len(idx)] = cd.to("cpu", torch.float64)
    return out.reshape(G, R).numpy()
