"""Speed of the Chamfer generation metrics (MMD-CD, COV-CD, 1-NNA-CD) and of exact EMD, every candidate side by
side in one run on the same clouds.

CD: for each size (default 500 x 500 and 64 x 64 clouds of 2048 points; the 64 x 64 clouds are the first 64
of the 500) the three blocks the metrics share (gen x ref, gen x gen, ref x ref) are computed once per method,
then MMD / COV / 1-NNA from them. Methods:

* ``faiss``   -- faiss-cpu's exact k = 1 search (fused distance + min kernel), the library's choice on CPU;
* ``kdtree``  -- scipy cKDTree, all workers, float64 (the previous choice on CPU, the exact reference);
* ``torch``   -- the library's batched-GEMM backend (its choice on CUDA) run on this device;
* ``tiled``   -- a chunked GEMM-plus-min in torch written here (row tiles of ~1 MB, never a full (P, Q)
  block; both directions from each tile), a candidate that lost on CPU;
* ``cdist``   -- torch.cdist (float32) one pair at a time, the naive line;
* ``numpy``   -- numpy broadcasting one pair at a time.

Every method is first timed on a ``--subset`` x ``--subset`` corner; one whose full run would take longer than
``--max-seconds`` (and is not in ``--always-full``, default faiss) is EXTRAPOLATED from that corner to the size's
pair count (``cdist`` and ``numpy`` always are, from ``--dense-pairs`` random pairs); every row says how it was
measured. Wall and process CPU seconds are both printed (CPU time counts all threads: on a loaded
machine it is the fairer number). Each method's blocks are checked against float64 (kdtree) on an 8 x 8
corner: the maximum relative error is printed.

EMD (``--emd``): per-pair seconds of the exact solvers at 2048 and 512 points on shape-like pairs: POT's network
simplex (the library's) against scipy's linear_sum_assignment (the previous one), with the values compared,
and the time EMD metrics take on a 64 x 64 split from those per-pair numbers.

    python benchmarks/metrics.py                          # 500 x 500 and 64 x 64 x 2048 (long on 2 cores)
    python benchmarks/metrics.py --sizes 64x64            # one size
    python benchmarks/metrics.py --quick                  # 16 x 16 x 1024, < 60 s
    python benchmarks/metrics.py --emd                    # exact EMD solvers, 2048 and 512 points
    python benchmarks/metrics.py --device cuda            # GPU (faiss / kdtree still run on CPU)
"""
from __future__ import annotations

import argparse
import json
import os
import time

import faiss
import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from fullformer.device import select_device
from fullformer.metrics.chamfer import chamfer_blocks
from fullformer.metrics.emd import cost_matrix, emd_exact
from fullformer.metrics.generation import coverage, mmd, one_nna


def shape_like_clouds(n: int, p: int, seed: int) -> np.ndarray:
    """(n, p, 3) float32 surface samples of random ellipsoids with bumps, inside [-0.5, 0.5]^3."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, p, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    axes = rng.uniform(0.15, 0.45, (n, 1, 3))
    bumps = 1 + 0.1 * np.sin(rng.uniform(2, 6, (n, 1, 1)) * v[..., :1] * np.pi)
    return (v * axes * bumps).astype(np.float32)


def n_pairs_needed(g: int, r: int) -> int:
    """Unique pairs the CD metrics need: gen x ref, plus the two symmetric self blocks."""
    return g * r + g * (g - 1) // 2 + r * (r - 1) // 2


# --- the candidate written here: chunked GEMM + min in torch ------------------------------------------------

def _augment(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    sq = (x * x).sum(-1, keepdim=True)
    one = torch.ones_like(sq)
    return torch.cat([x, sq, one], -1), torch.cat([-2.0 * x, one, sq], -1)


def _tiled_row(x: torch.Tensor, ys: torch.Tensor, tile_bytes: int = 1 << 20) -> torch.Tensor:
    """CD of one cloud x (P, 3) against each of ys (m, Q, 3) -> (m,) float64, from row tiles of the
    (P, m * Q) squared-distance block of ~tile_bytes each (both directions from every tile)."""
    c = x.mean(0)
    left, _ = _augment(x - c)  # (P, 5)
    m, q, _ = ys.shape
    _, right = _augment(ys - c)  # (m, Q, 5)
    right = right.reshape(-1, 5).T.contiguous()  # (5, m * Q)
    rows = max(1, tile_bytes // (4 * m * q))
    row_sum = torch.zeros(m, dtype=torch.float64, device=x.device)
    col_min = torch.full((m, q), float("inf"), device=x.device)
    for r0 in range(0, len(left), rows):
        d = (left[r0:r0 + rows] @ right).view(-1, m, q)  # (T, m, Q)
        row_sum += d.amin(2).clamp_min_(0).sum(0).double()
        torch.minimum(col_min, d.amin(0), out=col_min)
    return row_sum / len(left) + col_min.clamp_min_(0).double().mean(1)


def tiled_blocks(gen, ref, device) -> dict:
    """The three blocks with :func:`_tiled_row` (ref clouds in chunks so a tile row stays ~1 MB)."""
    tg, tr = torch.as_tensor(gen, device=device), torch.as_tensor(ref, device=device)
    per = max(1, (1 << 18) // tr.shape[1])  # clouds per chunk: m * Q <= 256k columns

    def block(a, b, upper: bool):
        out = np.zeros((len(a), len(b)))
        with torch.no_grad():
            for i in range(len(a)):
                start = i + 1 if upper else 0
                for j0 in range(start, len(b), per):
                    out[i, j0:j0 + per] = _tiled_row(a[i], b[j0:j0 + per]).cpu().numpy()
        if upper:
            out = out + out.T
        return out

    return {"gr": block(tg, tr, False), "gg": block(tg, tg, True), "rr": block(tr, tr, True)}


# --- timing ---------------------------------------------------------------------------------------------------

def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_metrics(method: str, gen, ref, device) -> tuple[dict, float, float]:
    """-> (blocks, wall s, CPU s) of the three blocks by ``method`` and MMD / COV / 1-NNA from them."""
    _sync(device)
    w0, c0 = time.perf_counter(), time.process_time()
    if method == "tiled":
        blocks = tiled_blocks(gen, ref, device)
    else:
        dev = device if method == "torch" else torch.device("cpu")
        blocks = chamfer_blocks(gen, ref, device=dev, backend=method)
    _ = mmd(blocks["gr"]), coverage(blocks["gr"]), one_nna(blocks["gg"], blocks["rr"], blocks["gr"])
    _sync(device)
    return blocks, time.perf_counter() - w0, time.process_time() - c0


def per_pair_dense(gen, ref, n_pairs: int, method: str, device) -> tuple[float, float]:
    """(wall, CPU) seconds per pair of one-pair-at-a-time CD by torch.cdist or numpy on random pairs."""
    rng = np.random.default_rng(0)
    pairs = [(int(rng.integers(len(gen))), int(rng.integers(len(ref)))) for _ in range(n_pairs)]
    _sync(device)
    w0, c0 = time.perf_counter(), time.process_time()
    for i, j in pairs:
        if method == "cdist":
            d = torch.cdist(torch.as_tensor(gen[i], device=device), torch.as_tensor(ref[j], device=device)).pow(2)
            float(d.min(1).values.mean() + d.min(0).values.mean())
        else:
            a, b = gen[i].astype(np.float64), ref[j].astype(np.float64)
            d = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
            float(d.min(1).mean() + d.min(0).mean())
    _sync(device)
    return (time.perf_counter() - w0) / n_pairs, (time.process_time() - c0) / n_pairs


def max_rel_error(blocks: dict, exact: dict, n: int) -> float:
    """Largest relative difference to the float64 blocks over their n x n corners (off-diagonal of self blocks)."""
    worst = 0.0
    for k in ("gr", "gg", "rr"):
        a, b = blocks[k][:n, :n], exact[k][:n, :n]
        keep = b > 0
        worst = max(worst, float(np.max(np.abs(a[keep] - b[keep]) / b[keep])))
    return worst


LABELS = {"faiss": "faiss exact k=1 search (fused)", "kdtree": "scipy cKDTree, all workers, float64",
          "torch": "torch batched GEMM (library torch backend)", "tiled": "torch chunked GEMM + min (tiles ~1 MB)",
          "cdist": "torch.cdist one pair at a time (naive)", "numpy": "numpy one pair at a time"}


def run_size(gen_all, ref_all, g: int, r: int, args, device) -> dict:
    gen, ref = gen_all[:g], ref_all[:r]
    pairs = n_pairs_needed(g, r)
    check = min(8, g, r)
    exact_corner = chamfer_blocks(gen[:check], ref[:check], backend="kdtree")
    rows = {}
    for method in args.methods:
        if method in ("cdist", "numpy"):
            n = args.dense_pairs if method == "cdist" else max(1, args.dense_pairs // 4)
            wall, cpu = per_pair_dense(gen, ref, n, method, device)
            rows[method] = {"how": f"EXTRAPOLATED from {n} pairs", "wall_s": wall * pairs, "cpu_s": cpu * pairs,
                            "max_rel_err": None}
            continue
        corner_blocks, _, _ = time_metrics(method, gen[:check], ref[:check], device)
        err = max_rel_error(corner_blocks, exact_corner, check)
        # a probe on a corner decides whether the full size is affordable for this method
        s = min(args.subset, g, r)
        _, wall, cpu = time_metrics(method, gen[:s], ref[:s], device)
        scale = pairs / n_pairs_needed(s, s)
        if (s, s) == (g, r):
            how = "measured"
        elif method in args.always_full or wall * scale <= args.max_seconds:
            _, wall, cpu = time_metrics(method, gen, ref, device)
            how = "measured"
        else:
            wall, cpu = wall * scale, cpu * scale
            how = f"EXTRAPOLATED from {s} x {s}"
        rows[method] = {"how": how, "wall_s": wall, "cpu_s": cpu, "max_rel_err": err}
    naive = rows.get("cdist")
    print(f"\nCD metrics (MMD, COV, 1-NNA) for {g} generated x {r} reference clouds of {gen.shape[1]} points; "
          f"{pairs} unique pairs; device {device}, {args.threads} threads")
    print(f"  {'method':44s} {'total wall s':>12s} {'ms/pair':>8s} {'CPU ms/pair':>11s} {'vs cdist':>8s} "
          f"{'rel err':>8s}  how")
    for method, row in rows.items():
        speed = f"{naive['wall_s'] / row['wall_s']:7.1f}x" if naive else "       -"
        err = f"{row['max_rel_err']:8.1e}" if row["max_rel_err"] is not None else "       -"
        print(f"  {LABELS[method]:44s} {row['wall_s']:12.1f} {row['wall_s'] / pairs * 1e3:8.3f} "
              f"{row['cpu_s'] / pairs * 1e3:11.3f} {speed} {err}  [{row['how']}]")
    fast = min((m for m in rows if m not in ("cdist", "numpy")), key=lambda m: rows[m]["wall_s"])
    out = {"gen": g, "ref": r, "points": int(gen.shape[1]), "pairs": pairs, "rows": rows, "fastest": fast,
           "fast_s": rows[fast]["wall_s"], "fast_label": rows[fast]["how"]}
    # summary lines (the fastest method against the per-pair lines)
    print(f"  fast path (backend {fast}):        {rows[fast]['wall_s']:10.1f} s   [{rows[fast]['how']}]")
    for method, name in (("cdist", "torch.cdist"), ("numpy", "numpy")):
        if method in rows:
            print(f"  dense, one pair at a time ({name}): {rows[method]['wall_s']:10.1f} s   "
                  f"[{rows[method]['how']}, {rows[method]['wall_s'] / pairs * 1e3:.1f} ms/pair]")
            out[f"dense_{'torch' if method == 'cdist' else 'numpy'}_s"] = rows[method]["wall_s"]
    if "cdist" in rows and "numpy" in rows:
        print(f"  speed-up vs torch.cdist per pair: {rows['cdist']['wall_s'] / rows[fast]['wall_s']:.1f}x; "
              f"vs numpy per pair: {rows['numpy']['wall_s'] / rows[fast]['wall_s']:.1f}x")
    return out


def run_emd(points_list, n_pairs: int, workers: int) -> dict:
    """Per-pair seconds of POT's network simplex and scipy's assignment on the same shape-like pairs."""
    out = {}
    print(f"\nexact EMD (Euclidean cost) per pair, shape-like clouds; load average {os.getloadavg()[0]:.1f}")
    print(f"  {'points':>6s} {'pairs':>5s} {'POT ot.emd s':>12s} {'scipy LSA s':>12s} {'speed-up':>8s} "
          f"{'max rel diff':>12s}  64 x 64 split (8128 pairs, {workers} workers): POT / scipy")
    for p in points_list:
        k = n_pairs if p >= 1024 else 4 * n_pairs
        a, b = shape_like_clouds(k, p, 11), shape_like_clouds(k, p, 12)
        t_pot = t_lsa = 0.0
        diff = 0.0
        for i in range(k):
            c0 = time.perf_counter()
            v_pot = emd_exact(a[i], b[i])
            t_pot += time.perf_counter() - c0
            c0 = time.perf_counter()
            c = cost_matrix(a[i].astype(np.float64), b[i].astype(np.float64))
            rr, cc = linear_sum_assignment(c)
            v_lsa = float(c[rr, cc].mean())
            t_lsa += time.perf_counter() - c0
            diff = max(diff, abs(v_pot - v_lsa) / v_lsa)
        t_pot, t_lsa = t_pot / k, t_lsa / k
        split = n_pairs_needed(64, 64)
        print(f"  {p:6d} {k:5d} {t_pot:12.3f} {t_lsa:12.3f} {t_lsa / t_pot:7.2f}x {diff:12.1e}  "
              f"{split * t_pot / workers / 60:.1f} min / {split * t_lsa / workers / 60:.1f} min")
        out[p] = {"pairs": k, "pot_s": t_pot, "scipy_s": t_lsa, "speedup": t_lsa / t_pot, "max_rel_diff": diff}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="500x500,64x64", help="comma-separated GxR sizes")
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--methods", default="faiss,kdtree,torch,tiled,cdist,numpy")
    ap.add_argument("--threads", type=int, default=2, help="torch / faiss threads on CPU")
    ap.add_argument("--dense-pairs", type=int, default=8, help="pairs to time the one-pair-at-a-time lines on")
    ap.add_argument("--subset", type=int, default=32, help="corner size a method is probed (or extrapolated) on")
    ap.add_argument("--max-seconds", type=float, default=600.0,
                    help="a method whose probe predicts a longer full run is extrapolated instead")
    ap.add_argument("--always-full", default="faiss", help="methods always run at the full size")
    ap.add_argument("--emd", action="store_true", help="also the exact EMD solvers")
    ap.add_argument("--emd-only", action="store_true", help="only the exact EMD solvers")
    ap.add_argument("--emd-pairs", type=int, default=4)
    ap.add_argument("--json", default=None, help="also write the numbers to this file")
    ap.add_argument("--quick", action="store_true", help="16 x 16 clouds of 1024 points, 2 dense pairs")
    args = ap.parse_args()
    if args.quick:
        args.sizes, args.points, args.dense_pairs, args.subset, args.emd_pairs = "16x16", 1024, 2, 16, 1
    args.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    args.always_full = [m.strip() for m in args.always_full.split(",") if m.strip()]
    unknown = set(args.methods) - set(LABELS)
    if unknown:
        ap.error(f"--methods: unknown {sorted(unknown)}; choose from {sorted(LABELS)}")
    sizes = []
    for s in args.sizes.split(","):
        try:
            g, r = (int(x) for x in s.lower().split("x"))
        except ValueError:
            ap.error(f"--sizes: {s!r} is not GxR")
        sizes.append((g, r))

    torch.set_num_threads(args.threads)
    faiss.omp_set_num_threads(args.threads)
    device = select_device(args.device)
    print(f"load average {os.getloadavg()}, {os.cpu_count()} CPUs, torch {torch.__version__}, faiss "
          f"{faiss.__version__}")
    result = {"args": vars(args), "runs": []}
    if not args.emd_only:
        g_max, r_max = max(g for g, _ in sizes), max(r for _, r in sizes)
        gen_all = shape_like_clouds(g_max, args.points, 1)
        ref_all = shape_like_clouds(r_max, args.points, 2)
        for g, r in sizes:
            result["runs"].append(run_size(gen_all, ref_all, g, r, args, device))
        result.update({k: result["runs"][0][k] for k in ("pairs", "fast_s", "fast_label")})
    if args.emd or args.emd_only:
        result["emd"] = run_emd((512,) if args.quick else (2048, 512), args.emd_pairs, args.threads)
    result["load_avg_after"] = os.getloadavg()
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)


if __name__ == "__main__":
    main()
