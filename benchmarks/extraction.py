"""Dense extraction: the even procedure (the default), the earlier resample procedure and NDF's exact one.

    python benchmarks/extraction.py --quick                       # < 60 s: the torus, 10k points
    python benchmarks/extraction.py                               # exact UDFs, 100k points
    python benchmarks/extraction.py --run runs/vqudf --cache cache/ --n-shapes 4   # + a trained VQUDF
    python benchmarks/extraction.py --run runs/vqudf --cache cache/ --decoder-paths   # its two query paths

Fields: the analytic UDF of a torus, the exact UDF (``fullformer.geometry.udf.mesh_udf_fn``) of
pymeshlab's real bunny, and, with ``--run``, a trained VQUDF on cache entries (their source meshes give the
truth). Per field and method the table prints: extracted points, the share within 0.009 of the true surface
(exact distance of every extracted point), Chamfer to the ground truth (squared, sum of means, 2048-point
farthest-point subsets, toolkit frame), Chamfer to the resample procedure's cloud of the same field (the
same surface, found another way), points the guard dropped, rounds and seconds (one process, ``--threads``
torch threads).

``--decoder-paths`` times a trained VQUDF's two query paths in one run, the even extraction with the guard:
``grid_sample`` (the eval-mode forward) and ``folded`` (the CPU default, ``decoder.FoldedField``), both
without thinning, ``folded+thin`` (with the decoded-field thinning alone) and ``decoded`` (a decoded field's
default, ``decode.DECODED_FIELD_OPTIONS``: the thinning and the valley projection); per car the seconds,
Chamfer to the truth and Chamfer to the ``grid_sample`` cloud.
"""
from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np
import torch

from fullformer.data.cache import entry_path, list_entries, load_entry, read_splits
from fullformer.decode import DECODED_FIELD_OPTIONS, udf_of_voxels
from fullformer.extract import METHODS, NDF_SEEDS, ExtractionGuard, dense_point_cloud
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
    """(name, udf_fn, truth, surface points, occupancy) of the first ``n_shapes`` test entries decoded by a
    trained VQUDF (truth: the exact distance to the entry's source mesh)."""
    model = load_run(run, "vqudf").model
    ids = (read_splits(cache).get("test") or [p.stem for p in list_entries(cache)])[:n_shapes]
    for model_id in ids:
        entry = load_entry(entry_path(cache, model_id))
        m, _ = normalize_mesh(load_mesh(entry.meta["source_path"]))
        udf_fn, _ = udf_of_voxels(model, entry.voxels())
        truth = MeshDistance(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), n_threads=1)
        yield f"vqudf:{model_id[:8]}", udf_fn, truth.distance, entry.surface_points, entry.voxels()


def measure(name, udf_fn, truth, surface, occ, method: str, n_points: int, n_seeds: int | None) -> dict:
    """One extraction, timed -> its row (and the cloud, for comparisons between methods)."""
    stats: dict = {}
    kw = {"guard": ExtractionGuard(occupancy=occ)} if method != "ndf" else {"n_seeds": n_seeds}
    t = time.perf_counter()
    pts = dense_point_cloud(udf_fn, n_points=n_points, batch_size=50_000, seed=0, method=method, stats=stats,
                            max_rounds=20, **kw)
    seconds = time.perf_counter() - t
    d = truth(pts.astype(np.float64)) if len(pts) else np.zeros(0)
    return {"field": name, "method": method, "points": len(pts), "within_0.009": float(np.mean(d < 0.009)) if len(d) else 0.0,
            "chamfer": chamfer_distance(_fps(pts), _fps(surface)) if len(pts) else float("nan"),
            "dropped": sum(stats.get("dropped", {}).values()), "rounds": stats.get("rounds"), "seconds": seconds,
            "cloud": pts}


DECODER_PATHS = (("grid_sample", False, {}), ("folded", True, {}),
                 ("folded+thin", True, {"oversample": DECODED_FIELD_OPTIONS["oversample"],
                                        "thin_k": DECODED_FIELD_OPTIONS["thin_k"]}),
                 ("decoded", True, DECODED_FIELD_OPTIONS))


def decoder_path_rows(model, voxels: np.ndarray, surface: np.ndarray, n_points: int) -> list[dict]:
    """One input grid through a VQUDF's query paths (:data:`DECODER_PATHS`), the even extraction with the
    input's guard -> one row each: path, points, seconds, Chamfer to ``surface`` and to the grid_sample cloud."""
    _, indices = udf_of_voxels(model, voxels)
    with torch.no_grad():
        z_q = model.decode_indices(indices[None])
    guard = ExtractionGuard(occupancy=voxels)
    rows, reference = [], None
    for path, folded, extra in DECODER_PATHS:
        field = model.decoder.field(z_q, folded=folded)
        t = time.perf_counter()
        pts = dense_point_cloud(field, n_points=n_points, seed=0, guard=guard, max_rounds=20, **extra)
        seconds = time.perf_counter() - t
        reference = pts if reference is None else reference
        rows.append({"path": path, "points": len(pts), "seconds": seconds,
                     "to_truth": chamfer_distance(_fps(pts), _fps(surface)),
                     "to_grid_sample": chamfer_distance(_fps(pts), _fps(reference))})
    return rows


def compare_decoder_paths(run: str, cache: str, n_shapes: int, n_points: int) -> None:
    """The ``--decoder-paths`` table (module docstring) on the first ``n_shapes`` test entries of ``cache``."""
    model = load_run(run, "vqudf").model
    ids = (read_splits(cache).get("test") or [p.stem for p in list_entries(cache)])[:n_shapes]
    print(f"# decoder query paths: {n_points} points, even extraction with the guard, torch threads "
          f"{torch.get_num_threads()}; chamfer: squared, 2048-point farthest-point subsets, frame units")
    print(f"{'car':<10} {'path':<14} {'points':>7} {'seconds':>8} {'to truth':>10} {'to grid_sample':>14}")
    for model_id in ids:
        entry = load_entry(entry_path(cache, model_id))
        for r in decoder_path_rows(model, entry.voxels(), entry.surface_points, n_points):
            print(f"{model_id[:8]:<10} {r['path']:<14} {r['points']:>7} {r['seconds']:>8.2f} "
                  f"{r['to_truth']:>10.3e} {r['to_grid_sample']:>14.3e}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--run", default=None, help="trained VQUDF run (adds its fields)")
    ap.add_argument("--cache", default=None, help="cache folder whose first --n-shapes test entries are decoded")
    ap.add_argument("--n-shapes", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--quick", action="store_true", help="torus only, 10k points, NDF seeds 20k")
    ap.add_argument("--decoder-paths", action="store_true", help="with --run: time the VQUDF's query paths only")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.decoder_paths:
        if not (args.run and args.cache):
            raise SystemExit("--decoder-paths needs --run and --cache")
        compare_decoder_paths(args.run, args.cache, args.n_shapes, args.points)
        return
    n_points = 10_000 if args.quick else args.points
    ndf_seeds = 20_000 if args.quick else NDF_SEEDS
    fields = list(exact_fields(args.quick))
    if args.run and not args.quick:
        if not args.cache:
            raise SystemExit("--run needs --cache (entries to decode)")
        fields += list(model_fields(args.run, args.cache, args.n_shapes))
    print(f"# extraction: {n_points} points, torch threads {torch.get_num_threads()}, NDF seeds {ndf_seeds}; "
          "chamfer: to the ground truth; vs resample: Chamfer to the resample procedure's cloud of the same field "
          "(2048-point farthest-point subsets, squared, frame units)")
    print(f"{'field':<16} {'method':<9} {'points':>7} {'within':>7} {'chamfer':>10} {'vs resample':>11} {'dropped':>8} "
          f"{'rounds':>6} {'seconds':>8}")
    for field in fields:
        rows = [measure(*field, method=m, n_points=n_points, n_seeds=ndf_seeds) for m in args.methods]
        ref = next((r["cloud"] for r in rows if r["method"] == "resample" and len(r["cloud"])), None)
        for r in rows:
            vs = chamfer_distance(_fps(r["cloud"]), _fps(ref)) if ref is not None and len(r["cloud"]) else float("nan")
            print(f"{r['field']:<16} {r['method']:<9} {r['points']:>7} {r['within_0.009']:>7.2%} "
                  f"{r['chamfer']:>10.3e} {vs:>11.3e} {r['dropped']:>8} {r['rounds']:>6} {r['seconds']:>8.2f}")


if __name__ == "__main__":
    main()
