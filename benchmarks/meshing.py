"""Meshing quality and speed: direct UDF meshing (fullformer.mesh.mesh_from_udf) against ball pivoting and
screened Poisson (pymeshlab) on synthetic cars with interiors (seats, dashboard, steering wheel).

    python benchmarks/meshing.py                       # 3 cars; exact UDF at 128^3 + 256^3; tiny VQUDF trained here
    python benchmarks/meshing.py --quick               # 1 car, exact UDF at 64^3, 30k-point clouds (< 60 s)
    python benchmarks/meshing.py --vqudf runs/vqudf     # the pipeline setting with a trained run instead

Settings:
* ``exact``: the exact UDF of the ground-truth mesh (fullformer.geometry.udf.mesh_udf_fn) -- judges the mesher
  alone; bpa / poisson get an ideal cloud (``--cloud`` area-uniform samples of the ground truth).
* ``vqudf``: a trained VQUDF's decoded field (judges the pipeline); bpa / poisson mesh its NDF dense cloud.
  Without ``--vqudf`` a cpu-small model is trained on the benchmark cars for ``--steps`` steps first.

Columns (fullformer.metrics.mesh_quality; 100k samples each side, frame units): Chamfer-L2 (squared, sum of
means, sample-to-surface), normal consistency, F-score at 0.5% / 1% of the bbox diagonal, interior recall
(ground-truth samples on seats / dashboard / steering within 1% of the diagonal of the mesh), non-manifold
edges, components, seconds per shape (wall, and CPU seconds of this process summed over its threads -- the
number to trust on a shared machine; bpa / poisson exclude making the cloud) and the peak of traced (numpy/python) memory of the meshing call
(tracemalloc; torch's own allocator and pymeshlab's C++ heap are not traced). "res" is grid nodes per axis for
udf, the octree depth for poisson (7 ~ 128^3, 8 ~ 256^3), "-" for bpa.
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import torch
import trimesh

from fullformer.checkpoint import load_checkpoint
from fullformer.data.cache import entry_path, save_entry, write_splits
from fullformer.data.preprocess import load_prep_config, preprocess_mesh
from fullformer.device import select_device
from fullformer.extract import dense_point_cloud, vqudf_udf_fn
from fullformer.frame import normalize_mesh
from fullformer.geometry.sampling import sample_surface
from fullformer.geometry.udf import mesh_udf_fn
from fullformer.mesh import NoSurfaceError, estimate_udf_offset, mesh_from_cloud, mesh_from_udf
from fullformer.metrics.mesh_quality import mesh_quality
from fullformer.runs import load_run
from fullformer.synth import make_car


def _cars(n: int, target_faces: int, work: Path):
    """n synthetic cars with interiors -> [(obj path, SynthModel)]."""


    out = []
    for i in range(n):
        model = make_car(np.random.default_rng(100 + i), target_faces=target_faces, has_interior=True,
                         soup=False, defects=False)
        path = work / f"car_{i}.obj"
        trimesh.Trimesh(model.vertices, model.faces, process=False).export(path)
        out.append((path, model))
    return out


def _timed(fn):
    tracemalloc.start()
    t, c = time.perf_counter(), time.process_time()
    result = fn()
    seconds = (time.perf_counter() - t, time.process_time() - c)
    peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    return result, seconds, peak


def _row(setting, car, method, res, mesh, gt, labels, seconds, peak, n_samples):

    q = mesh_quality(mesh, gt, n_samples, gt_face_labels=labels)
    return {"setting": setting, "car": car, "method": method, "res": res, "cd": q["chamfer_l2"],
            "nc": q["normal_consistency"], "f05": q["fscore@0.005"], "f1": q["fscore@0.01"],
            "int": q["labelled_recall"], "nm": q["non_manifold_edges"], "comp": q["components"],
            "faces": len(mesh.faces), "s": seconds[0], "cpu": seconds[1], "mb": peak}


def _failed(setting, car, method, res, exc, seconds):
    print(f"  {setting} car {car} {method} {res}: {exc}")
    return {"setting": setting, "car": car, "method": method, "res": res, "cd": math.nan, "nc": math.nan,
            "f05": 0.0, "f1": 0.0, "int": 0.0, "nm": 0, "comp": 0, "faces": 0, "s": seconds, "cpu": math.nan,
            "mb": math.nan}


def bench_setting(setting, shapes, resolutions, depths, cloud_fn, udf_fn_of, n_samples, udf_kwargs_of,
                  methods=("udf", "bpa", "poisson")):

    rows = []
    for c, (gt, labels, key) in enumerate(shapes):
        udf_fn = udf_fn_of(key)
        for r in resolutions if "udf" in methods else []:
            t = time.perf_counter()
            try:
                mesh, s, mb = _timed(lambda: mesh_from_udf(udf_fn, r, **udf_kwargs_of(key, r)))
                rows.append(_row(setting, c, "udf", r, mesh, gt, labels, s, mb, n_samples))
            except NoSurfaceError as exc:
                rows.append(_failed(setting, c, "udf", r, exc, time.perf_counter() - t))
        cloud, cloud_s = cloud_fn(key)
        for method, params in [(m, [None] if m == "bpa" else depths) for m in methods if m != "udf"]:
            for d in params:
                t = time.perf_counter()
                try:
                    kw = {} if d is None else {"poisson_depth": d}
                    mesh, s, mb = _timed(lambda: mesh_from_cloud(cloud, method, **kw))
                    rows.append(_row(setting, c, method, "-" if d is None else d, mesh, gt, labels,
                                     s, mb, n_samples))
                except NoSurfaceError as exc:
                    rows.append(_failed(setting, c, method, d, exc, time.perf_counter() - t))
        print(f"  {setting}: car {c} done", flush=True)
    return rows


def summarise(rows):
    """Mean over cars per (setting, method, res) -> printed table."""
    keys = []
    for r in rows:
        k = (r["setting"], r["method"], r["res"])
        if k not in keys:
            keys.append(k)
    head = (f"{'setting':7} {'method':8} {'res':>4} {'chamfer-L2':>11} {'normal-c':>8} {'F@0.5%':>7} {'F@1%':>6} "
            f"{'interior':>8} {'non-man':>7} {'comps':>6} {'faces':>7} {'s/shape':>8} {'cpu-s':>7} {'peak MB':>8}")
    print(head)
    print("-" * len(head))
    for k in keys:
        g = [r for r in rows if (r["setting"], r["method"], r["res"]) == k]
        m = {f: float(np.nanmean([r[f] for r in g])) if any(np.isfinite(r[f]) for r in g) else math.nan
             for f in ("cd", "nc", "f05", "f1", "int", "nm", "comp", "faces", "s", "cpu", "mb")}
        print(f"{k[0]:7} {k[1]:8} {str(k[2]):>4} {m['cd']:11.3e} {m['nc']:8.4f} {m['f05']:7.4f} {m['f1']:6.4f} "
              f"{m['int']:8.4f} {m['nm']:7.1f} {m['comp']:6.1f} {m['faces']:7.0f} {m['s']:8.2f} {m['cpu']:7.2f} "
              f"{m['mb']:8.1f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cars", type=int, default=3)
    ap.add_argument("--faces", type=int, default=20_000, help="target faces per synthetic car")
    ap.add_argument("--resolutions", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--depths", type=int, nargs="+", default=[7, 8], help="Poisson octree depths")
    ap.add_argument("--cloud", type=int, default=100_000, help="points of the clouds bpa / poisson mesh")
    ap.add_argument("--samples", type=int, default=100_000, help="metric samples per mesh side")
    ap.add_argument("--vqudf", default=None, help="trained VQUDF run for the pipeline setting")
    ap.add_argument("--steps", type=int, default=300, help="training steps of the VQUDF trained here")
    ap.add_argument("--no-pipeline", action="store_true", help="skip the VQUDF setting")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--methods", nargs="+", default=["udf", "bpa", "poisson"], choices=["udf", "bpa", "poisson"])
    args = ap.parse_args()
    if args.quick:
        args.cars, args.faces, args.resolutions, args.depths = 1, 8000, [64], [6]
        args.cloud, args.samples = 30_000, 20_000
        args.no_pipeline = args.no_pipeline or args.vqudf is None


    torch.set_grad_enabled(True)
    print(f"meshing benchmark: {args.cars} car(s), torch threads {torch.get_num_threads()}, "
          f"udf resolutions {args.resolutions}, poisson depths {args.depths}, clouds {args.cloud} pts, "
          f"metrics {args.samples} samples/side", flush=True)
    work = Path(tempfile.mkdtemp(prefix="bench_meshing_"))
    cars = _cars(args.cars, args.faces, work)

    # --- exact UDF ---------------------------------------------------------------------------------------

    shapes = []
    for path, model in cars:
        gt, _ = normalize_mesh(trimesh.Trimesh(model.vertices, model.faces, process=False))
        shapes.append((gt, model.interior_face_mask(), gt))

    def exact_cloud(gt):
        t = time.perf_counter()
        return sample_surface(gt.vertices, gt.faces, args.cloud, np.random.default_rng(1)), time.perf_counter() - t

    rows = bench_setting("exact", shapes, args.resolutions, args.depths, exact_cloud,
                         lambda gt: mesh_udf_fn(gt.vertices, gt.faces), args.samples, lambda key, r: {},
                         args.methods)

    # --- trained VQUDF -----------------------------------------------------------------------------------
    if not args.no_pipeline:
        rows += bench_pipeline(args, cars, work)
    print()
    summarise(rows)


def bench_pipeline(args, cars, work: Path):


    run = args.vqudf
    prep = None
    if run is None:
        prep = load_prep_config("cpu_small")
        cache = work / "cache"
        ids = []
        for path, _ in cars:
            entry = preprocess_mesh(path, prep, seed=0)
            save_entry(entry_path(cache, entry.model_id), entry)
            ids.append(entry.model_id)
        write_splits(cache, {"train": ids, "val": ids[:1]})
        from fullformer.train.vqudf_task import train_vqudf

        t = time.perf_counter()
        train_vqudf("cpu-small", cache, work / "vqudf", max_steps=args.steps,
                    overrides=["train.progress=false", "train.val_every=0", "train.log_every=50"])
        run = work / "vqudf"
        print(f"  trained cpu-small VQUDF for {args.steps} steps in {time.perf_counter() - t:.0f} s", flush=True)

    dev = select_device(args.device)
    model = load_run(run, "vqudf", dev).model
    if prep is None:
        from fullformer.config import load_config
        from fullformer.data.preprocess import PrepConfig

        prep = load_config(PrepConfig, load_checkpoint(run, kind="vqudf")["task_state"]["prep_config"])
    shapes, fields = [], {}
    for i, (path, m) in enumerate(cars):
        entry = preprocess_mesh(path, prep, seed=0)
        gt = trimesh.Trimesh(entry.transform.to_frame(m.vertices), m.faces, process=False)
        vox = torch.from_numpy(entry.voxels().astype(np.float32))[None].to(dev)
        with torch.no_grad():
            z_q = model.quantize(model.encode(vox))[0]
        fn = vqudf_udf_fn(model, z_q)
        t = time.perf_counter()
        cloud = dense_point_cloud(fn, n_points=args.cloud, device=dev)
        fields[i] = (fn, cloud, time.perf_counter() - t, estimate_udf_offset(fn, cloud, device=dev))
        print(f"  vqudf car {i}: cloud {len(cloud)} pts, surface level {fields[i][3]:.4f}", flush=True)
        shapes.append((gt, m.interior_face_mask(), i))
    return bench_setting("vqudf", shapes, args.resolutions, args.depths, lambda i: (fields[i][1], fields[i][2]),
                         lambda i: fields[i][0], args.samples,
                         lambda i, r: {"udf_offset": fields[i][3], "device": dev}, args.methods)


if __name__ == "__main__":
    main()
