"""Wall time of all Chamfer-based generation metrics (MMD-CD, COV-CD, 1-NNA-CD) for G generated x R reference
clouds, next to a one-pair-at-a-time dense reference measured in the same run.

The fast path computes the three blocks the metrics need (gen x ref, gen x gen, ref x ref) with
:mod:`fullformer.metrics.chamfer` and then the metrics. The dense reference computes one pair at a time the
full (P, Q) squared-distance matrix (torch.cdist per pair, and numpy broadcasting per pair); it is timed on
``--dense-pairs`` pairs and EXTRAPOLATED to the number of pairs the metrics need (printed as such). With
``--fast-subset N`` the fast path is also timed on an N x N problem and extrapolated (for machines where the
full size takes too long); the full-size run is the default.

    python benchmarks/metrics.py                                  # 500 x 500 x 2048 on CPU (2 threads)
    python benchmarks/metrics.py --fast-subset 64                 # quick, extrapolated
    python benchmarks/metrics.py --quick                          # 16 x 16 x 1024, 2 dense pairs (< 60 s)
    python benchmarks/metrics.py --device cuda                    # GPU (torch backend)
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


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


def run_fast(gen, ref, device, backend):
    from fullformer.metrics import coverage, mmd, one_nna, pairwise_chamfer, self_pairwise_chamfer

    t0 = time.perf_counter()
    d_gr = pairwise_chamfer(gen, ref, device=device, backend=backend)
    d_gg = self_pairwise_chamfer(gen, device=device, backend=backend)
    d_rr = self_pairwise_chamfer(ref, device=device, backend=backend)
    _ = mmd(d_gr), coverage(d_gr), one_nna(d_gg, d_rr, d_gr)
    if device.startswith("cuda"):
        import torch

        torch.cuda.synchronize()
    return time.perf_counter() - t0


def dense_pair_seconds(gen, ref, n_pairs: int, device: str) -> dict:
    """Seconds per pair of the one-pair-at-a-time dense references."""
    import torch

    rng = np.random.default_rng(0)
    pairs = [(int(rng.integers(len(gen))), int(rng.integers(len(ref)))) for _ in range(n_pairs)]
    from fullformer.device import select_device

    dev = select_device(device)
    t0 = time.perf_counter()
    for i, j in pairs:
        d = torch.cdist(torch.as_tensor(gen[i], device=dev), torch.as_tensor(ref[j], device=dev)).pow(2)
        float(d.min(1).values.mean() + d.min(0).values.mean())
    torch_cdist = (time.perf_counter() - t0) / n_pairs
    k = max(1, n_pairs // 4)  # numpy is slow: fewer pairs
    t0 = time.perf_counter()
    for i, j in pairs[:k]:
        a, b = gen[i].astype(np.float64), ref[j].astype(np.float64)
        d = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
        float(d.min(1).mean() + d.min(0).mean())
    numpy_dense = (time.perf_counter() - t0) / k
    return {"torch_cdist_per_pair_s": torch_cdist, "numpy_dense_per_pair_s": numpy_dense,
            "timed_pairs": {"torch": n_pairs, "numpy": k}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gen", type=int, default=500)
    ap.add_argument("--ref", type=int, default=500)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--backend", default="auto", choices=["auto", "torch", "kdtree"])
    ap.add_argument("--threads", type=int, default=2, help="torch / scipy threads on CPU")
    ap.add_argument("--dense-pairs", type=int, default=8, help="pairs to time the dense reference on")
    ap.add_argument("--fast-subset", type=int, default=None,
                    help="time the fast path on N x N and extrapolate (labelled) instead of the full size")
    ap.add_argument("--json", default=None, help="also write the numbers to this file")
    ap.add_argument("--quick", action="store_true", help="16 x 16 clouds of 1024 points, 2 dense pairs")
    args = ap.parse_args()
    if args.quick:
        args.gen, args.ref, args.points, args.dense_pairs = 16, 16, 1024, 2

    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    import torch

    torch.set_num_threads(args.threads)
    gen = shape_like_clouds(args.gen, args.points, 1)
    ref = shape_like_clouds(args.ref, args.points, 2)
    total_pairs = n_pairs_needed(args.gen, args.ref)

    if args.fast_subset:
        n = args.fast_subset
        fast_s = run_fast(gen[:n], ref[:n], args.device, args.backend)
        fast_total = fast_s * total_pairs / n_pairs_needed(n, n)
        fast_label = f"EXTRAPOLATED from {n} x {n} ({fast_s:.2f} s measured)"
    else:
        fast_total = run_fast(gen, ref, args.device, args.backend)
        fast_label = "measured"
    dense = dense_pair_seconds(gen, ref, args.dense_pairs, args.device)
    torch_total = dense["torch_cdist_per_pair_s"] * total_pairs
    numpy_total = dense["numpy_dense_per_pair_s"] * total_pairs

    backend = args.backend if args.backend != "auto" else ("torch" if args.device.startswith("cuda") else "kdtree")
    print(f"CD metrics (MMD, COV, 1-NNA) for {args.gen} generated x {args.ref} reference clouds of {args.points} "
          f"points; {total_pairs} unique pairs; device {args.device}, {args.threads} threads")
    print(f"  fast path (backend {backend}):        {fast_total:10.1f} s   [{fast_label}]")
    print(f"  dense, one pair at a time (torch.cdist): {torch_total:10.1f} s   [EXTRAPOLATED from "
          f"{dense['timed_pairs']['torch']} pairs, {dense['torch_cdist_per_pair_s'] * 1e3:.1f} ms/pair]")
    print(f"  dense, one pair at a time (numpy):       {numpy_total:10.1f} s   [EXTRAPOLATED from "
          f"{dense['timed_pairs']['numpy']} pairs, {dense['numpy_dense_per_pair_s'] * 1e3:.1f} ms/pair]")
    print(f"  speed-up vs torch.cdist per pair: {torch_total / fast_total:.1f}x; vs numpy per pair: "
          f"{numpy_total / fast_total:.1f}x")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "pairs": total_pairs, "fast_s": fast_total, "fast_label": fast_label,
                       "dense_torch_s": torch_total, "dense_numpy_s": numpy_total, **dense}, fh, indent=2)


if __name__ == "__main__":
    main()
