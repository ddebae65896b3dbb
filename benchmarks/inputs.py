"""Reconstruction Chamfer from point-cloud inputs next to the mesh-input figure, on synthetic test cars.

A tiny cpu-small VQUDF is trained on synthetic cars (or ``--vqudf RUN`` is used); held-out test cars are then
reconstructed by `fullformer reconstruct` from

- the mesh (preprocessed like training: the reference figure),
- a 10k-point cloud of the mesh surface in the mesh's own units (``--cloud-frame bbox``: normalised by its bbox),
- a 3k-point partial cloud: the 10k cloud with one side of the car (x above the mid-plane: one door side)
  removed, then 3k points kept, given in the toolkit frame (``--cloud-frame toolkit``: its placement is known)
  and, for comparison, normalised by its own (narrower) bbox.

Chamfer (squared, sum of the two means, toolkit frame of the *mesh*, 2048-point FPS subsets) is measured
against the full ground-truth surface samples of each test car, so the partial rows show what the missing
side costs. Mean over test cars.

    python benchmarks/inputs.py                    # 12 cars (2 test), 300 VQUDF steps (~10 min on 2 cores)
    python benchmarks/inputs.py --quick            # 3 cars (1 test), 8 steps: a smoke run, numbers meaningless
    python benchmarks/inputs.py --vqudf runs/vqudf --cars 6
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from curation.prep import run_sample_udf
from fullformer.data.cache import entry_path, load_entry, write_splits
from fullformer.geometry.sampling import fps_subset, sample_surface
from fullformer.meshio import load_mesh, read_points
from fullformer.metrics.chamfer import chamfer_distance
from fullformer.reconstruct import reconstruct
from fullformer.synth import write_synthetic_shapenet
from fullformer.train.vqudf_task import train_vqudf

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cars", type=int, default=None)
    ap.add_argument("--test", type=int, default=None, help="held-out test cars")
    ap.add_argument("--steps", type=int, default=None, help="VQUDF training steps")
    ap.add_argument("--vqudf", default=None, help="use this trained run instead of training one")
    ap.add_argument("--points", type=int, default=None, help="points extracted per reconstruction")
    ap.add_argument("--work", default=None, help="work folder (default: temporary)")
    args = ap.parse_args(argv)
    n_cars = args.cars or (3 if args.quick else 12)
    n_test = args.test or (1 if args.quick else 2)
    steps = args.steps or (8 if args.quick else 300)
    n_extract = args.points or (2000 if args.quick else 20000)


    torch.set_num_threads(2)

    t0 = time.perf_counter()
    work = Path(args.work or tempfile.mkdtemp(prefix="bench-inputs-"))
    shapenet, cache = work / "shapenet", work / "cache"
    write_synthetic_shapenet(shapenet, n_cars=n_cars, seed=11, progress=False)
    overrides = ["n_uniform=2000", "n_boundary_per_sigma=5000"] if args.quick else None
    summary = run_sample_udf(shapenet, cache, preset="cpu-small", workers=1, progress=False, overrides=overrides)
    ids = sorted(p.stem for p in cache.glob("*.npz"))
    test_ids, train_ids = ids[:n_test], ids[n_test:]
    write_splits(cache, {"train": train_ids, "val": [], "test": test_ids})
    t_prep = time.perf_counter() - t0
    run = args.vqudf
    if run is None:
        run = work / "vqudf"
        # Validation needs a val split: the test cars stand in (only the loss curve sees them).
        write_splits(cache, {"train": train_ids, "val": test_ids, "test": test_ids})
        train_vqudf("cpu-small", cache, run, max_steps=steps)
    t_train = time.perf_counter() - t0 - t_prep

    rows: dict[str, list[float]] = {}
    for model_id in test_ids:
        entry = load_entry(entry_path(cache, model_id))
        mesh_path = Path(entry.meta["source_path"])
        gt = fps_subset(entry.surface_points, 2048, 0, pad=False)
        mesh = load_mesh(mesh_path)
        rng = np.random.default_rng(5)
        dense_src = sample_surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), 10_000, rng).astype(np.float32)
        dense_frame = entry.transform.to_frame(dense_src)
        axis_mid = 0.5 * (dense_frame[:, 0].max() + dense_frame[:, 0].min())
        partial = dense_frame[dense_frame[:, 0] <= axis_mid]  # one side of the car removed
        partial = partial[np.sort(rng.choice(len(partial), min(3000, len(partial)), replace=False))]
        np.save(work / f"{model_id}_10k.npy", dense_src)
        np.save(work / f"{model_id}_partial.npy", partial.astype(np.float32))
        cases = [("mesh (preprocessed like training)", mesh_path, "bbox", entry.transform.to_frame),
                 ("10k cloud, own bbox", work / f"{model_id}_10k.npy", "bbox", entry.transform.to_frame),
                 ("3k partial cloud, toolkit frame", work / f"{model_id}_partial.npy", "toolkit", None),
                 ("3k partial cloud, own bbox", work / f"{model_id}_partial.npy", "bbox", None)]
        for case, (label, path, cloud_frame, to_frame) in enumerate(cases):
            out = work / f"{model_id}_case{case}.ply"
            # --quick: an undertrained field may have no surface; a few extraction rounds say so quickly.
            extra = {"max_rounds": 3} if args.quick else {}
            res = reconstruct(run, path, out, n_points=n_extract, cloud_frame=cloud_frame, device="cpu", **extra)
            pts = read_points(out) if res["n_points"] else np.zeros((0, 3), np.float32)
            if to_frame is not None:
                # Output is in the input's units (mesh / 10k cloud: source units): back to the mesh's frame.
                # The partial clouds are given in that frame already, so their output is in it too.
                pts = to_frame(pts)
            cd = chamfer_distance(fps_subset(np.asarray(pts, np.float32), 2048, 0, pad=False), gt) if len(pts) else float("nan")
            rows.setdefault(label, []).append(cd)
    seconds = time.perf_counter() - t0
    if args.vqudf:  # the given run's own step count; its training cars are not these
        from fullformer.checkpoint import load_checkpoint

        what = f"given run {args.vqudf} at step {int(load_checkpoint(args.vqudf, kind='vqudf')['step'])}"
    else:
        what = f"{steps} steps on {len(train_ids)} cars, trained here"
    print(f"VQUDF cpu-small, {what};"
          f" {len(test_ids)} held-out test cars; {n_extract} extracted points; prep {t_prep:.0f} s, "
          f"train {t_train:.0f} s, total {seconds:.0f} s; prep failures {summary['failed']}")
    print(f"{'input':<36} {'Chamfer x10^3 (mean)':>21} {'per car':>30}")
    for label, vals in rows.items():
        ok = [v for v in vals if np.isfinite(v)]
        mean = f"{np.mean(ok) * 1e3:.3f}" if ok else "no surface"
        per_car = " ".join(f"{v * 1e3:.3f}" if np.isfinite(v) else "empty" for v in vals)
        print(f"{label:<36} {mean:>21} {per_car:>30}")
    print("Chamfer: squared, sum of means, toolkit frame of the mesh, vs the full ground-truth surface (2048 FPS).")


if __name__ == "__main__":
    main()
