"""Interior scoring: accuracy of the new definition vs the old ray rule, Blender/open3d throughput, agreement.

    python benchmarks/interior.py [--quick] [--cars 8] [--faces 50000] [--points 10000] [--workers 2]

Prints three tables and a JSON summary:

1. accuracy per variant (fullformer/synth/variants.py + synthetic cars, truth by construction): per-point
   accuracy and interior_ratio vs the true ratio for the new rule (fullformer/geometry/interior.py) and the
   old rule (6 axis rays all hit AND mean hit distance >= 0.04 x bbox diagonal; re-implemented below with
   open3d for comparison only), plus the ranking AUC between models with and without interiors;
2. pymeshlab's real sample meshes (all hull-only): the ratio each scores;
3. throughput of `fullformer-curate filter` on ~50k-face synthetic cars: Blender backend (bpy in child
   processes) and the in-process ("open3d") backend, models/s and CPU seconds per model, and the agreement
   of the two backends on the very same sample points.

The machine is shared: wall-clock models/s measured under load is pessimistic; CPU seconds per model (and
the models/s that `workers` dedicated cores would give from them) are the fairer number. The load average
is printed with the results. --quick (< 60 s on 2 cores): 3 variants, 2 cars of 20k faces, 2000 points,
resolution 128 (so its numbers are a smoke test, not the documented ones).

``--clouds``: the definition applied to point clouds (``classify_cloud_points``: each point splatted as a
disk) instead of meshes, on the same shapes: every variant, synthetic cars with and without cabins and
pymeshlab's hull-only meshes, sampled area-weighted at each of ``--densities`` points (face ids give each
point's truth). Per density: per-point accuracy and interior fraction of every shape, the worst accuracy
over the shapes, the largest fraction a hull-only shape reads, the median nearest-neighbour spacing (% of
the bbox diagonal) and CPU seconds per cloud; the mesh definition on the same points is the reference line.

    python benchmarks/interior.py --clouds [--densities 4096,8192,16384,32768,65536] [--quick]
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from curation.filter import run_filter
from fullformer.fileio import read_jsonl
from fullformer.geometry.interior import (CloudSplat, InteriorParams, classify_cloud_points, classify_points,
                                          sample_surface_seeded)
from fullformer.meshio import load_mesh
from fullformer.synth import make_car, write_synthetic_shapenet
from fullformer.synth.variants import HULL_ONLY, VARIANTS, build_variant, join_parts


def old_rule_rays6(vertices, faces, points, min_cavity=0.04, eps=1e-4):
    """The rule this toolkit used before the closing rule (for comparison only): all 6 axis rays from a point hit
    geometry and their mean hit distance is >= min_cavity x bbox diagonal. (N,) bool."""

    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
    diag = float(np.linalg.norm(vertices.max(0) - vertices.min(0)))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    origins = points[:, None, :] + (eps * diag) * dirs[None]
    rays = np.concatenate([origins, np.broadcast_to(dirs, origins.shape)], axis=2).reshape(-1, 6)
    t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().reshape(len(points), 6)
    hit = np.isfinite(t)
    mean = np.where(hit, t, 0).sum(1) / np.maximum(hit.sum(1), 1)
    return hit.all(1) & (mean >= min_cavity * diag)


def _auc(pos, neg) -> float:
    return float(np.mean([1.0 if p > n else 0.5 if p == n else 0.0 for p in pos for n in neg]))


def accuracy_table(cases, n_points, params):
    """cases: [(name, vertices, faces, face_truth)] -> rows with both rules' accuracy and ratios."""
    rows = []
    for name, v, f, truth_f in cases:
        pts, face = sample_surface_seeded(v, f, n_points, 0)
        truth = truth_f[face]
        c0 = time.process_time()
        new = classify_points(v, f, pts, params)
        cpu = time.process_time() - c0
        old = old_rule_rays6(v, f, pts)
        rows.append({"variant": name, "faces": len(f), "truth": round(float(truth.mean()), 3),
                     "new_ratio": round(float(new.mean()), 3), "new_acc": round(float((new == truth).mean()), 4),
                     "old_ratio": round(float(old.mean()), 3), "old_acc": round(float((old == truth).mean()), 4),
                     "new_cpu_s": round(cpu, 2)})
    return rows


def _print_table(rows, keys):
    print(" ".join(f"{k:>16}" for k in keys))
    for r in rows:
        print(" ".join(f"{str(r[k]):>16}" for k in keys))


def _run_filter(root: Path, out: Path, **kw) -> dict:
    if out.exists():
        shutil.rmtree(out)
    t0 = time.perf_counter()
    summary = run_filter(root, out, progress=False, **kw)
    wall = time.perf_counter() - t0
    rows = read_jsonl(out / "scores.jsonl")
    cpu = float(np.mean([r.get("cpu_seconds", 0) + r.get("precheck_cpu_seconds", 0) for r in rows]))
    return {"models": summary["n_scored"], "errors": summary["n_errors"], "wall_s": round(wall, 2),
            "models_per_s": round(summary["n_scored"] / wall, 3), "cpu_s_per_model": round(cpu, 3),
            # what `workers` dedicated cores would do, from the CPU time actually spent per model
            "models_per_s_from_cpu": round(kw.get("workers", 1) / cpu, 3) if cpu else None,
            "mean_faces": int(np.mean([r["faces"] for r in rows if r.get("faces")])),
            "ratios": {r["id"]: r["interior_ratio"] for r in rows}}


def synthetic_cases(names, n_cars: int) -> list:
    """(name, vertices, faces, per-face truth) of the named variants and of ``n_cars`` synthetic cars of each
    kind (cabin / hull-only x glazed / open windows, seeded)."""
    cases = [(n, *join_parts(build_variant(n))) for n in names]
    for k in range(n_cars):
        for interior in (True, False):
            for windows in ("glazed", "open"):
                m = make_car(np.random.default_rng([0, 1, k]), has_interior=interior, windows=windows)
                tag = f"car_{'cabin' if interior else 'hull'}_{windows}_{k}"
                cases.append((tag, m.vertices, m.faces, m.interior_face_mask()))
    return cases


def cloud_cases(n_cars: int, names=None):
    """(name, vertices, faces, per-face truth) of the variants, synthetic cars and pymeshlab's real meshes."""
    cases = synthetic_cases(VARIANTS if names is None else names, n_cars)
    folder = Path(importlib.util.find_spec("pymeshlab").origin).parent / "tests" / "sample_meshes"
    for name in ("bunny.obj", "cow.obj", "airplane.obj"):
        mesh = load_mesh(folder / name, merge_vertices=False)
        cases.append((name, np.asarray(mesh.vertices), np.asarray(mesh.faces), np.zeros(len(mesh.faces), bool)))
    return cases


def cloud_table(cases, densities, params: InteriorParams, splat: CloudSplat, mesh_line: bool = True) -> list[dict]:
    """One row per (density, shape): accuracy and interior fraction of the cloud rule (and of the mesh rule on
    the same points), truth fraction, median nearest-neighbour spacing in % of the bbox diagonal, CPU s."""
    rows = []
    for n in densities:
        for name, v, f, truth_f in cases:
            pts, face = sample_surface_seeded(v, f, n, 0)
            truth = truth_f[face]
            c0 = time.process_time()
            pred = classify_cloud_points(pts, params, splat)
            cpu = time.process_time() - c0
            diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
            spacing = float(np.median(cKDTree(pts).query(pts, k=2)[0][:, 1])) / diag
            row = {"points": n, "shape": name, "truth": round(float(truth.mean()), 3),
                   "ratio": round(float(pred.mean()), 3), "acc": round(float((pred == truth).mean()), 4),
                   "spacing_pct": round(100 * spacing, 3), "cpu_s": round(cpu, 2)}
            if mesh_line:
                mesh = classify_points(v, f, pts, params)
                row.update(mesh_ratio=round(float(mesh.mean()), 3), mesh_acc=round(float((mesh == truth).mean()), 4))
            rows.append(row)
    return rows


def cloud_summary(rows) -> list[dict]:
    """Per density: worst accuracy, largest hull-only fraction, and where they occur."""
    out = []
    for n in sorted({r["points"] for r in rows}):
        at = [r for r in rows if r["points"] == n]
        worst = min(at, key=lambda r: r["acc"])
        hulls = [r for r in at if r["truth"] == 0]
        top = max(hulls, key=lambda r: r["ratio"]) if hulls else None
        cars = [r for r in at if r["shape"].startswith("car_")]
        out.append({"points": n, "min_acc": worst["acc"], "min_acc_shape": worst["shape"],
                    "mean_acc": round(float(np.mean([r["acc"] for r in at])), 4),
                    "cars_min_acc": min(r["acc"] for r in cars) if cars else None,
                    "max_hull_ratio": top["ratio"] if top else None, "max_hull_shape": top["shape"] if top else None,
                    "car_spacing_pct": round(float(np.median([r["spacing_pct"] for r in cars])), 3) if cars else None,
                    "cpu_s": round(float(np.mean([r["cpu_s"] for r in at])), 2),
                    "mesh_min_acc": min(r["mesh_acc"] for r in at) if "mesh_acc" in at[0] else None})
    return out


def run_clouds(args) -> None:
    params = InteriorParams()
    splat = CloudSplat()
    densities = [int(x) for x in args.densities.split(",")]
    names = None
    if args.quick:
        densities, names = [8192], ("cabin", "hull_arches")
    cases = cloud_cases(0 if args.quick else max(1, args.cars // 4), names)
    print(f"load average {os.getloadavg()}, {os.cpu_count()} CPUs, params {params.record()}, splat {asdict(splat)}")
    rows = cloud_table(cases, densities, params, splat, mesh_line=not args.no_mesh_line)
    print("\n1. point clouds: accuracy per shape and density (truth by construction)")
    keys = ["points", "shape", "truth", "ratio", "acc", "spacing_pct", "cpu_s"]
    _print_table(rows, keys + (["mesh_ratio", "mesh_acc"] if not args.no_mesh_line else []))
    summary = cloud_summary(rows)
    print("\n2. per density: worst accuracy over the shapes, largest hull-only fraction")
    _print_table(summary, ["points", "min_acc", "min_acc_shape", "mean_acc", "cars_min_acc", "max_hull_ratio",
                           "max_hull_shape", "car_spacing_pct", "cpu_s", "mesh_min_acc"])
    print(json.dumps({"load_avg": os.getloadavg(), "params": params.record(), "splat": asdict(splat),
                      "clouds": rows, "summary": summary}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run, < 60 s")
    parser.add_argument("--cars", type=int, default=8, help="synthetic cars per class for accuracy / throughput")
    parser.add_argument("--faces", type=int, default=50000)
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--skip-throughput", action="store_true")
    parser.add_argument("--skip-accuracy", action="store_true", help="only the throughput table")
    parser.add_argument("--clouds", action="store_true", help="the definition on point clouds, by density")
    parser.add_argument("--densities", default="2048,4096,8192,16384,32768,65536",
                        help="points per cloud for --clouds")
    parser.add_argument("--no-mesh-line", action="store_true", help="--clouds without the mesh rule's line")
    args = parser.parse_args()
    if args.clouds:
        return run_clouds(args)

    params = InteriorParams(resolution=128) if args.quick else InteriorParams()
    n_points = 2000 if args.quick else args.points
    names = ("rods", "cabin", "hull_arches") if args.quick else VARIANTS
    n_cars = 1 if args.quick else max(1, args.cars // 4)
    print(f"load average {os.getloadavg()}, {os.cpu_count()} CPUs, params {params.record()}")

    if args.skip_accuracy:
        names, n_cars = (), 0
    cases = synthetic_cases(names, n_cars)
    rows = accuracy_table(cases, n_points, params)
    print("\n1. accuracy per variant (truth by construction)")
    _print_table(rows, ["variant", "faces", "truth", "new_ratio", "new_acc", "old_ratio", "old_acc", "new_cpu_s"])
    hull_names = set(HULL_ONLY) | {r["variant"] for r in rows if r["truth"] == 0}
    auc = {}
    for rule in ("new", "old"):
        pos = [r[f"{rule}_ratio"] for r in rows if r["variant"] not in hull_names]
        neg = [r[f"{rule}_ratio"] for r in rows if r["variant"] in hull_names]
        auc[rule] = round(_auc(pos, neg), 3) if pos and neg else None
    print(f"ranking AUC (models with interiors vs hull-only): new {auc['new']}, old {auc['old']}")

    folder = Path(importlib.util.find_spec("pymeshlab").origin).parent / "tests" / "sample_meshes"
    real = []
    for name in () if args.skip_accuracy else ("bunny.obj", "cow.obj", "airplane.obj", "bone.ply"):
        mesh = load_mesh(folder / name, merge_vertices=False)
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        r = accuracy_table([(name, v, f, np.zeros(len(f), dtype=bool))], n_points, params)[0]
        real.append({"mesh": name, "faces": r["faces"], "new_ratio": r["new_ratio"], "old_ratio": r["old_ratio"]})
    print("\n2. pymeshlab sample meshes (hull-only: truth 0)")
    _print_table(real, ["mesh", "faces", "new_ratio", "old_ratio"])

    summary = {"load_avg": os.getloadavg(), "params": params.record(), "accuracy": rows, "auc": auc, "real": real}
    if not args.skip_throughput:
        tmp = Path(tempfile.mkdtemp(prefix="bench-interior-"))
        try:
            root = tmp / "shapenet"
            cars = 2 if args.quick else args.cars
            faces = 20000 if args.quick else args.faces
            write_synthetic_shapenet(root, n_cars=cars, seed=0, progress=False, car_target_faces=faces)
            common = dict(n_points=n_points, workers=args.workers, batch_size=-(-cars // args.workers),
                          interior=params)
            bl = _run_filter(root, tmp / "bl", backend="blender", points_dir=tmp / "pts", **common)
            o3 = _run_filter(root, tmp / "o3", backend="open3d", **common)
            agree = total = 0
            for model_id in bl["ratios"]:
                dump = np.load(tmp / "pts" / f"{model_id}.npz")
                mesh = load_mesh(root / "02958343" / model_id / "models" / "model_normalized.obj",
                                 merge_vertices=False)
                same = classify_points(mesh.vertices, mesh.faces, dump["points"].astype(np.float64), params)
                agree += int((same == dump["interior"]).sum())
                total += len(same)
            thr = {"blender": {k: v for k, v in bl.items() if k != "ratios"},
                   "open3d": {k: v for k, v in o3.items() if k != "ratios"},
                   "agreement_same_points": round(agree / max(total, 1), 5),
                   "full_car_synset_minutes_blender": round(3514 / bl["models_per_s"] / 60, 1),
                   "full_car_synset_minutes_blender_from_cpu": round(3514 / bl["models_per_s_from_cpu"] / 60, 1)}
            print(f"\n3. throughput, {cars} cars ~{faces} faces, {args.workers} workers (shared machine: wall is "
                  "pessimistic; CPU s/model is the fair number)")
            _print_table([{"backend": b, **thr[b]} for b in ("blender", "open3d")],
                         ["backend", "models", "errors", "wall_s", "models_per_s", "cpu_s_per_model",
                          "models_per_s_from_cpu", "mean_faces"])
            print(f"backend agreement on the same points: {thr['agreement_same_points']}")
            summary["throughput"] = thr
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    summary["load_avg_after"] = os.getloadavg()
    print(json.dumps(summary))


if __name__ == "__main__":
    sys.exit(main())
