"""Chamfer distance, one pair or a whole (generated x reference) matrix.

Convention (PointFlow-compatible, REFERENCE.md section 5), recorded in results as ``CD_VARIANT``:

    CD(A, B) = mean_{a in A} min_{b in B} ||a - b||^2  +  mean_{b in B} min_{a in A} ||a - b||^2

i.e. *squared* Euclidean distances, *sum* of the two means. Units: squared units of the input frame
(so scaling both clouds by s scales CD by s^2).

Pairwise matrices -- never a Python loop over pairs -- come from one of two backends:

* ``torch``: chunks of cloud pairs through batched matrix products (``||x||^2 + ||y||^2 - 2 x.y`` as one GEMM
  of 5-vectors, clamped at 0 because float32 rounding can make it slightly negative), then ``amin`` along
  both axes. The choice on CUDA (dense work is what a GPU is good at).
* ``kdtree``: one scipy cKDTree per cloud; each tree answers the nearest-neighbour queries of *all* clouds of
  the other set in one call (a loop over clouds, not pairs), float64 and exact. The choice on CPU, where it
  is several times faster than the dense products (measured in benchmarks/metrics.py).

``backend="auto"`` picks kdtree on CPU and torch on CUDA.
"""
from __future__ import annotations

import logging

import numpy as np
import torch

from ..device import select_device

logger = logging.getLogger(__name__)

CD_VARIANT = "squared, sum of means"


def _as_tensor(x, device=None, dtype=torch.float32) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(device=device or x.device, dtype=dtype)
    return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)


def chamfer_distance(a, b) -> float:
    """Chamfer distance of two clouds a (N, 3) and b (M, 3) (numpy arrays or torch tensors).

    Squared distances, sum of the two means (``CD_VARIANT``). Computed in float64 for an exact reference.
    """
    ta = _as_tensor(a, device="cpu", dtype=torch.float64).reshape(-1, 3)
    tb = _as_tensor(b, device="cpu", dtype=torch.float64).reshape(-1, 3)
    if len(ta) == 0 or len(tb) == 0:
        raise ValueError("chamfer_distance needs two non-empty clouds")
    d = torch.cdist(ta, tb).pow_(2)  # (N, M); cdist in float64 is exact enough and avoids cancellation
    return float(d.amin(dim=1).mean() + d.amin(dim=0).mean())


def _augment(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., N, 3) -> left (..., N, 5) and right (..., N, 5) factors with
    ``left(x) @ right(y)^T = ||x||^2 + ||y||^2 - 2 x.y`` -- the whole squared-distance block in one GEMM."""
    sq = (x * x).sum(-1, keepdim=True)
    one = torch.ones_like(sq)
    return torch.cat([x, sq, one], -1), torch.cat([-2.0 * x, one, sq], -1)


def _check_sets(*sets):
    for t in sets:
        if len(t.shape) != 3 or t.shape[-1] != 3 or t.shape[0] == 0 or t.shape[1] == 0:
            raise ValueError(f"expected a non-empty (n_clouds, n_points, 3) array, got shape {tuple(t.shape)}")


def _default_chunk(device: torch.device, p: int, q: int) -> int:
    # Keep one (chunk, P, Q) float32 block near 32 MB on CPU (cache/memory friendly), 1 GB on CUDA.
    budget = (1 << 30) if device.type == "cuda" else (32 << 20)
    return max(1, budget // (4 * p * q))


def _chamfer_of_pairs(xs: torch.Tensor, ys: torch.Tensor, gi: torch.Tensor, rj: torch.Tensor,
                      chunk: int, progress: bool, desc: str) -> torch.Tensor:
    """CD of the pairs (xs[gi[k]], ys[rj[k]]) for clouds xs (n, P, 3), ys (m, Q, 3) -> (len(gi),) float64."""
    n_pairs = len(gi)
    out = torch.empty(n_pairs, dtype=torch.float64)
    cx, cy = xs.mean(dim=1), ys.mean(dim=1)  # (n, 3), (m, 3) centroids
    starts = range(0, n_pairs, chunk)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc=desc, unit="chunk", leave=False)
    with torch.no_grad():
        for s in starts:
            a, b = gi[s:s + chunk], rj[s:s + chunk]
            # Centre each pair on the midpoint of its centroids: CD is translation invariant, and small norms
            # keep the float32 expansion ||x||^2 + ||y||^2 - 2 x.y from cancelling (clouds far from the origin).
            c = 0.5 * (cx[a] + cy[b])[:, None, :]
            left, _ = _augment(xs[a] - c)
            _, right = _augment(ys[b] - c)
            d = torch.bmm(left, right.transpose(1, 2))  # (C, P, Q) squared distances
            # amin (no indices) is far faster than min(dim) on CPU; clamp after the reduction (monotone).
            cd = d.amin(dim=2).clamp_min_(0.0).mean(dim=1) + d.amin(dim=1).clamp_min_(0.0).mean(dim=1)
            out[s:s + len(a)] = cd.to("cpu", torch.float64)
    return out


def pick_backend(backend: str, device: torch.device) -> str:
    """The backend ``backend`` names on ``device``: "auto" is kdtree on CPU, torch on CUDA."""
    if backend == "auto":
        return "torch" if device.type == "cuda" else "kdtree"
    if backend not in ("torch", "kdtree"):
        raise ValueError(f"backend must be 'auto', 'torch' or 'kdtree', got {backend!r}")
    return backend


def _one_sided_kdtree(a: np.ndarray, b: np.ndarray, progress: bool, desc: str, workers: int = -1) -> np.ndarray:
    """(n, m) matrix of mean_{x in a_i} min_{y in b_j} ||x - y||^2 for a (n, P, 3), b (m, Q, 3), float64.

    One tree per cloud of ``b``; each tree is queried with all n * P points of ``a`` at once."""
    from scipy.spatial import cKDTree

    n, p, _ = a.shape
    flat = np.ascontiguousarray(a.reshape(-1, 3), dtype=np.float64)
    out = np.empty((n, len(b)), dtype=np.float64)
    it = range(len(b))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=desc, unit="cloud", leave=False)
    for j in it:
        d, _ = cKDTree(np.asarray(b[j], dtype=np.float64)).query(flat, k=1, workers=workers)
        out[:, j] = (d * d).reshape(n, p).mean(axis=1)
    return out


def _as_numpy_set(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float64)
    _check_sets(x)
    return x


def pairwise_chamfer(gen, ref, device="cpu", chunk: int | None = None, progress: bool = False,
                     backend: str = "auto") -> np.ndarray:
    """(G, R) matrix of Chamfer distances between every generated and every reference cloud.

    gen: (G, P, 3), ref: (R, Q, 3) -- numpy or torch; clouds inside one set share a point count.
    device: "cpu", "cuda", a torch.device, or "auto". chunk: how many (gen, ref) pairs go through one batched
    matmul (None: a (chunk, P, Q) float32 block of ~32 MB on CPU, ~1 GB on CUDA).
    backend: "auto" (kdtree on CPU, torch on CUDA), "torch" or "kdtree" (see the module docstring).
    Returns a float64 numpy array with ``out[i, j] = CD(gen[i], ref[j])`` (``CD_VARIANT``); the torch backend
    computes in float32, the kdtree backend in float64.
    """
    device = select_device(device or "auto")
    if pick_backend(backend, device) == "kdtree":
        g, r = _as_numpy_set(gen), _as_numpy_set(ref)
        return _one_sided_kdtree(g, r, progress, "chamfer gen->ref") + \
            _one_sided_kdtree(r, g, progress, "chamfer ref->gen").T
    tg = _as_tensor(gen, device=device)
    tr = _as_tensor(ref, device=device)
    _check_sets(tg, tr)
    G, P, _ = tg.shape
    R, Q, _ = tr.shape
    chunk = chunk or _default_chunk(device, P, Q)
    idx = torch.arange(G * R, device=device)
    out = _chamfer_of_pairs(tg, tr, idx // R, idx % R, chunk, progress, "chamfer")
    return out.reshape(G, R).numpy()


def self_pairwise_chamfer(clouds, device="cpu", chunk: int | None = None, progress: bool = False,
                          backend: str = "auto") -> np.ndarray:
    """(N, N) symmetric Chamfer matrix of one set (N, P, 3) with a zero diagonal (CD(x, x) = 0 exactly);
    the torch backend computes only the N(N-1)/2 upper pairs."""
    device = select_device(device or "auto")
    if pick_backend(backend, device) == "kdtree":
        c = _as_numpy_set(clouds)
        one = _one_sided_kdtree(c, c, progress, "chamfer (self)")
        out = one + one.T
        np.fill_diagonal(out, 0.0)
        return out
    t = _as_tensor(clouds, device=device)
    _check_sets(t)
    n, p, _ = t.shape
    chunk = chunk or _default_chunk(device, p, p)
    iu = torch.triu_indices(n, n, offset=1, device=device)
    vals = _chamfer_of_pairs(t, t, iu[0], iu[1], chunk, progress, "chamfer (self)")
    out = np.zeros((n, n), dtype=np.float64)
    iu_np = iu.cpu().numpy()
    out[iu_np[0], iu_np[1]] = vals.numpy()
    out[iu_np[1], iu_np[0]] = vals.numpy()
    return out
