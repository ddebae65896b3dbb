"""Curation throughput: Blender vs open3d backend on ~50k-face synthetic cars.

    python benchmarks/curation.py [--cars 12] [--faces 50000] [--points 10000] [--workers 2]

Prints models/s for the Blender backend (with and without the load_mesh pre-check) and the open3d backend
(cold workers, then warm),
their ratio, the mean per-model seconds reported by the scorer, and the machine's load average (numbers
taken on a shared machine are only comparable at similar load).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# This file is named like the `curation` package: keep its folder off the import path.
sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


def _run(root: Path, out: Path, **kw) -> dict:
    from curation.filter import run_filter
    from fullformer.fileio import read_jsonl

    if out.exists():
        shutil.rmtree(out)
    t0 = time.perf_counter()
    summary = run_filter(root, out, progress=False, **kw)
    wall = time.perf_counter() - t0
    rows = read_jsonl(out / "scores.jsonl")
    per_model = [r["seconds"] for r in rows if r.get("seconds") is not None]
    cpu = [r.get("cpu_seconds", 0) + r.get("precheck_cpu_seconds", 0) for r in rows]
    cpu_per_model = float(np.mean(cpu))
    return {"models": summary["n_scored"], "errors": summary["n_errors"], "wall_s": round(wall, 2),
            "models_per_s": round(summary["n_scored"] / wall, 3),
            "scorer_s_per_model": round(float(np.mean(per_model)), 3) if per_model else None,
            "cpu_s_per_model": round(cpu_per_model, 3),
            # what `workers` dedicated cores would do, from the CPU time actually spent per model
            "models_per_s_from_cpu": round(kw.get("workers", 1) / cpu_per_model, 3) if cpu_per_model else None,
            "mean_faces": int(np.mean([r["faces"] for r in rows if r.get("faces")])),
            "mean_ratio": round(float(np.mean([r["interior_ratio"] for r in rows if r.get("error") is None])), 4)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cars", type=int, default=12)
    parser.add_argument("--faces", type=int, default=50000)
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--keep", default=None, help="folder to keep the generated cars in")
    args = parser.parse_args()

    from fullformer.synth import write_synthetic_shapenet

    tmp = Path(args.keep or tempfile.mkdtemp(prefix="bench-curation-"))
    root = tmp / "shapenet"
    if not root.exists():
        t0 = time.perf_counter()
        write_synthetic_shapenet(root, n_cars=args.cars, seed=0, progress=False, car_target_faces=args.faces)
        print(f"generated {args.cars} cars (~{args.faces} faces) in {time.perf_counter() - t0:.1f} s")
    # One batch per worker, as in a full-synset run (batches of up to 32 models): Blender's start-up is then
    # paid once per worker, not once per model as the default batch size for 8 models would do.
    common = dict(n_points=args.points, workers=args.workers, batch_size=-(-args.cars // args.workers))
    results = {
        "load_avg_before": os.getloadavg(),
        "blender": _run(root, tmp / "bl", backend="blender", **common),
        "blender_no_precheck": _run(root, tmp / "bl_np", backend="blender", precheck=False, **common),
        # first open3d run pays `import open3d` in each fresh worker; the second shows steady state
        "open3d_cold_workers": _run(root, tmp / "o3d", backend="open3d", **common),
        "open3d": _run(root, tmp / "o3d", backend="open3d", **common),
        "load_avg_after": os.getloadavg(),
        "cpu_count": os.cpu_count(),
    }
    results["open3d_over_blender"] = round(results["open3d"]["models_per_s"] / results["blender"]["models_per_s"], 2)
    results["open3d_over_blender_from_cpu"] = round(results["open3d"]["models_per_s_from_cpu"]
                                                    / results["blender"]["models_per_s_from_cpu"], 2)
    results["full_car_synset_minutes_blender"] = round(3514 / results["blender"]["models_per_s"] / 60, 1)
    print(json.dumps(results, indent=2))
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
