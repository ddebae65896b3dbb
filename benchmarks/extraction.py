"""Dense extraction, the toolkit's default procedure (+ far-field guard) against NDF's exact one.

    python benchmarks/extraction.py --quick                       # < 60 s: the torus, 10k points
    python benchmarks/extraction.py                               # exact UDFs, 100k points
    python benchmarks/extraction.py --run runs/vqudf --cache cache/ --n-shapes 4   # + a trained VQUDF

Fields: the analytic UDF of a torus, the exact UDF (``fullformer.geometry.udf.mesh_udf_fn``) of
pymeshlab's real bunny, and, with ``--run``, a trained VQUDF on cache entries (their source meshes give the
truth). Per field and method the table prints: extracted points, the share within 0.009 of the true surface
(exact distance of every extracted point), Chamfer to the ground truth (squared, sum of means, 2048-point
farthest-point subsets, toolkit frame), points the guard dropped, rounds and seconds (single process).
"""
from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np
import torch

from fullformer.data.cache import list_entries, load_entry
from fullformer.extract import ExtractionGuard, dense_point_cloud, vqudf_udf_fn
from fullformer.frame import normalize_mesh
from fullformer.geometry.sampling import SurfaceSampler, farthest_point_sample
from fullformer.geometry.udf import MeshDistance, mesh_udf_fn
from fullformer.geometry.voxel import voxelize_points
from fullformer.meshio import load_mesh
from fullformer.metrics.chamfer import chamfer_distance
from fullformer.runs import load_run


def _fps(points: np.ndarray, k: int = 2048) -> np.ndarray:

    return points if len(points) <= k else points[farthest_point_sample(points, k, start_index=0)]


def _torus_udf(x, big=0.35, small=0.1):
    """Exact UDF of a torus around the z axis (works on torch tensors and numpy arrays)."""
    lib = torch if torch.is_tensor(x) else np
    ring = lib.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2) - big
    return lib.abs(lib.sqrt(ring ** 2 + x[:, 2] ** 2) - small)


def exact_fields(quick: bool):
    """(name, udf_fn, truth (N, 3) -> (N,), surface points, occupancy) in the toolkit frame."""


    rng = np.random.default_rng(0)
    u, w = rng.uniform(0, 2 * np.pi, (2, 20000))
    torus = np.stack([(0.35 + 0.1 * np.cos(w)) * np.cos(u), (0.35 + 0.1 * np.cos(w)) * np.sin(u), 0.1 * np.sin(w)], 1)
    yield "torus", _torus_udf, _torus_udf, torus.astype(np.float32), voxelize_points(torus[:3000], 32)
    bunny = Path(importlib.util.find_spec("pymeshlab").origin).parent / "tests" / "sample_meshes" / "bunny.obj"
    if quick or not bunny.exists():
        return
    m, _ = normalize_mesh(load_mesh(bunny))
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    surface = SurfaceSampler(v, f).sample(20000, rng).astype(np.float32)
    yield ("bunny", mesh_udf_fn(v, f, n_threads=1), MeshDistance(v, f, n_threads=1).distance, surface,
           voxelize_points(surface[:3000], 32))


def model_fields(run: str, cache: str, n_shapes: int):

    model = load_run(run, "vqudf").model
    for path in list_entries(cache)[:n_shapes]:
        entry = load_entry(path)
        m, _ = normalize_mesh(load_mesh(entry.meta["source_path"]))
        vox = torch.from_numpy(entry.voxels().astype(np.float32))[None]
        with torch.no_grad():
            z_q = model.quantize(model.encode(vox))[0]
        truth = MeshDistance(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), n_threads=1)
        yield f"vqudf:{path.stem[:8]}", vqudf_udf_fn(model, z_q), truth.distance, entry.surface_points, entry.voxels()


def measure(name, udf_fn, truth, surface, occ, method: str, n_points: int, n_seeds: int | None) -> dict:

    stats: dict = {}
    t = time.perf_counter()
    kw = {"guard": ExtractionGuard(occupancy=occ)} if method == "default" else {}
    pts = dense_point_cloud(udf_fn, n_points=n_points, batch_size=50_000, seed=0, method=method, stats=stats,
                            n_seeds=n_seeds, max_rounds=20, **kw)
    seconds = time.perf_counter() - t
    d = truth(pts.astype(np.float64)) if len(pts) else np.zeros(0)
    return {"field": name, "method": method, "points": len(pts), "within_0.009": float(np.mean(d < 0.009)) if len(d) else 0.0,
            "chamfer": chamfer_distance(_fps(pts), _fps(surface)) if len(pts) else float("nan"),
            "dropped": sum(stats.get("dropped", {}).values()), "rounds": stats.get("rounds"), "seconds": seconds}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--run", default=None, help="trained VQUDF run (adds its fields)")
    ap.add_argument("--cache", default=None, help="cache folder whose first --n-shapes entries are decoded")
    ap.add_argument("--n-shapes", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="torus only, 10k points, NDF seeds 20k")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    n_points = 10_000 if args.quick else args.points
    ndf_seeds = 20_000 if args.quick else None   # NDF's 200000 unless --quick
    fields = list(exact_fields(args.quick))
    if args.run and not args.quick:
        if not args.cache:
            raise SystemExit("--run needs --cache (entries to decode)")
        fields += list(model_fields(args.run, args.cache, args.n_shapes))
    print(f"# extraction: {n_points} points, torch threads {torch.get_num_threads()}, "
          f"NDF seeds {ndf_seeds or 200000}")
    print(f"{'field':<16} {'method':<8} {'points':>7} {'within':>7} {'chamfer':>10} {'dropped':>8} {'rounds':>6} "
          f"{'seconds':>8}")
    for field in fields:
        for method in ("default", "ndf"):
            r = measure(*field, method=method, n_points=n_points, n_seeds=ndf_seeds if method == "ndf" else None)
            print(f"{r['field']:<16} {r['method']:<8} {r['points']:>7} {r['within_0.009']:>7.2%} "
                  f"{r['chamfer']:>10.3e} {r['dropped']:>8} {r['rounds']:>6} {r['seconds']:>8.1f}")


if __name__ == "__main__":
    main()
