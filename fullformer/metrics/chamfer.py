"""Chamfer distance, one pair or a whole (generated x reference) matrix.

Convention (PointFlow-compatible), recorded in results as ``CD_VARIANT``:

    CD(A, B) = mean_{a in A} min_{b in B} ||a - b||^2  +  mean_{b in B} min_{a in A} ||a - b||^2

i.e. *squared* Euclidean distances, *sum* of the two means. Units: squared units of the input frame
(so scaling both clouds by s scales CD by s^2).

Pairwise matrices -- never a Python loop over pairs -- come from one of three backends, all exact
(exhaustive or tree search, no approximation):

* ``faiss``: faiss-cpu's exact nearest-neighbour search (``faiss.knn``, k = 1), whose fused kernel computes
  distances tile by tile and keeps only the running minimum, so no (P, Q) block is ever stored. One call per
  cloud of one set answers the queries of *all* clouds of the other set; both directions are two such
  passes. float32 arithmetic (``||x||^2 + ||y||^2 - 2 x.y``) after centring each database cloud on its
  centroid, which keeps the expansion from cancelling for clouds far from the origin; the result agrees
  with float64 to ~1e-6 relative. The choice on CPU.
* ``kdtree``: one scipy cKDTree per cloud, queried with all points of the other set at once (all cores),
  float64: the exact reference (several times slower than faiss).
* ``torch``: chunks of cloud pairs through batched matrix products (the same expansion as one GEMM of
  5-vectors, each pair centred on the midpoint of its centroids, clamped at 0), then ``amin`` along both
  axes. The choice on CUDA, where dense products are what the hardware is good at.

``backend="auto"`` picks torch when the device is CUDA, else faiss. Speeds measured
side by side, with the naive per-pair ``torch.cdist`` line, by ``benchmarks/metrics.py`` (docs/metrics.md).
"""
from __future__ import annotations

import logging

import faiss
import numpy as np
import torch
from scipy.spatial import cKDTree
from tqdm import tqdm

from ..device import select_device

logger = logging.getLogger(__name__)

CD_VARIANT = "squared, sum of means"
BACKENDS = ("auto", "faiss", "kdtree", "torch")


def _progress(it, progress: bool, desc: str, unit: str = "cloud"):
    return tqdm(it, desc=desc, unit=unit, leave=False) if progress else it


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
    starts = _progress(range(0, n_pairs, chunk), progress, desc, unit="chunk")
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
    """The backend ``backend`` names on ``device``: "auto" is torch on CUDA, faiss otherwise."""
    if backend not in BACKENDS:
        raise ValueError(f"Chamfer backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "torch" if device.type == "cuda" else "faiss"
    return backend


def _one_sided_kdtree(a: np.ndarray, b: np.ndarray, progress: bool, desc: str, workers: int = -1) -> np.ndarray:
    """(n, m) matrix of mean_{x in a_i} min_{y in b_j} ||x - y||^2 for a (n, P, 3), b (m, Q, 3), float64.

    One tree per cloud of ``b``; each tree is queried with all n * P points of ``a`` at once."""
    n, p, _ = a.shape
    flat = np.ascontiguousarray(a.reshape(-1, 3), dtype=np.float64)
    out = np.empty((n, len(b)), dtype=np.float64)
    for j in _progress(range(len(b)), progress, desc):
        d, _ = cKDTree(np.asarray(b[j], dtype=np.float64)).query(flat, k=1, workers=workers)
        out[:, j] = (d * d).reshape(n, p).mean(axis=1)
    return out


# Query points per faiss call: bounds the query copy and faiss's (distance, index) output to ~40 MB.
FAISS_QUERY_POINTS = 1 << 20


class _faiss_fused_search:
    """Context: faiss takes its exhaustive-search branch (whose k = 1 case is the fused tile kernel) for
    every query count. Its default switches to a per-query loop below 128000 / d query coordinates, which is
    ~20x slower for 3-D points (measured in benchmarks/metrics.py); the old value is restored on exit."""

    def __enter__(self):
        self._cvar = faiss.cvar
        self._old = self._cvar.distance_compute_blas_threshold
        self._cvar.distance_compute_blas_threshold = 0
        return self

    def __exit__(self, *exc):
        self._cvar.distance_compute_blas_threshold = self._old
        return False


def _one_sided_faiss(a: np.ndarray, b: np.ndarray, progress: bool, desc: str) -> np.ndarray:
    """(n, m) float64 matrix of mean_{x in a_i} min_{y in b_j} ||x - y||^2 for a (n, P, 3), b (m, Q, 3).

    One exact k = 1 faiss search per cloud of ``b`` (the database, centred on its centroid) with the points
    of all clouds of ``a`` as queries (shifted by the same centroid), in blocks of FAISS_QUERY_POINTS."""
    n, p, _ = a.shape
    flat = np.ascontiguousarray(a.reshape(-1, 3), dtype=np.float32)
    per_block = max(1, FAISS_QUERY_POINTS // p)  # whole clouds per query block
    out = np.empty((n, len(b)), dtype=np.float64)
    with _faiss_fused_search():
        for j in _progress(range(len(b)), progress, desc):
            db = np.asarray(b[j], dtype=np.float64)
            centre = db.mean(axis=0).astype(np.float32)
            db = np.ascontiguousarray(db.astype(np.float32) - centre)
            for s in range(0, n, per_block):
                e = min(n, s + per_block)
                d, _ = faiss.knn(flat[s * p:e * p] - centre, db, 1)
                # rounding can make the expansion slightly negative for coincident points
                out[s:e, j] = np.maximum(d[:, 0], 0.0).reshape(e - s, p).mean(axis=1, dtype=np.float64)
    return out


def _one_sided(backend: str, a: np.ndarray, b: np.ndarray, progress: bool, desc: str) -> np.ndarray:
    if backend == "faiss":
        return _one_sided_faiss(a, b, progress, desc)
    return _one_sided_kdtree(a, b, progress, desc)


def _as_numpy_set(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    _check_sets(x)
    if not np.all(np.isfinite(x)):
        raise ValueError("point clouds contain NaN or infinite coordinates")
    return x


def pairwise_chamfer(gen, ref, device="cpu", chunk: int | None = None, progress: bool = False,
                     backend: str = "auto") -> np.ndarray:
    """(G, R) matrix of Chamfer distances between every generated and every reference cloud.

    gen: (G, P, 3), ref: (R, Q, 3) -- numpy or torch; clouds inside one set share a point count.
    device: "cpu", "cuda", a torch.device, or "auto". chunk: how many (gen, ref) pairs go through one batched
    matmul of the torch backend (None: a (chunk, P, Q) float32 block of ~32 MB on CPU, ~1 GB on CUDA).
    backend: "auto" (torch on CUDA, faiss otherwise), "faiss", "kdtree" or "torch" (see the module
    docstring). Returns a float64 numpy array with ``out[i, j] = CD(gen[i], ref[j])``
    (``CD_VARIANT``); faiss and torch compute in float32, kdtree in float64.
    """
    device = select_device(device or "auto")
    which = pick_backend(backend, device)
    if which != "torch":
        g, r = _as_numpy_set(gen), _as_numpy_set(ref)
        return _one_sided(which, g, r, progress, "chamfer gen->ref") + \
            _one_sided(which, r, g, progress, "chamfer ref->gen").T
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
    the torch backend computes only the N(N-1)/2 upper pairs, faiss and kdtree the N^2 one-sided means
    (each pair needs both directions, so that is the same work)."""
    device = select_device(device or "auto")
    which = pick_backend(backend, device)
    if which != "torch":
        c = _as_numpy_set(clouds)
        one = _one_sided(which, c, c, progress, "chamfer (self)")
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


def chamfer_blocks(gen, ref, device="cpu", chunk: int | None = None, progress: bool = False,
                   backend: str = "auto") -> dict:
    """The three Chamfer blocks the generation metrics share, each computed once:
    {"gr": (G, R), "gg": (G, G), "rr": (R, R)} float64 (arguments as :func:`pairwise_chamfer`)."""
    kw = dict(device=device, chunk=chunk, progress=progress, backend=backend)
    return {"gr": pairwise_chamfer(gen, ref, **kw), "gg": self_pairwise_chamfer(gen, **kw),
            "rr": self_pairwise_chamfer(ref, **kw)}
