"""Benchmark: per-model preprocessing cost, fullformer vs a reference written the NDF way.

    python benchmarks/prep.py [--faces 50000] [--preset full-cars] [--ref-queries 3000] [--repeats 2]
    python benchmarks/prep.py --quick          # 5k faces, cpu_small, 300 reference queries, 1 repeat (< 60 s)

One ~50k-face synthetic car (``fullformer.synth.make_car``) is written to OBJ; then, each in its own child
process (so peak memory is per method and includes library imports):

- **fullformer**: ``preprocess_mesh`` with the preset (open3d closest triangle + float64 point-triangle
  distance, blocked FPS), 1 open3d thread, OMP/MKL threads 1 -> "per core" numbers;
- **reference (NDF way)**: trimesh load, ``trimesh.sample.sample_surface`` for the input and boundary samples,
  ``trimesh.proximity.closest_point`` in chunks of 1000 for the distances. It is far too slow for 3 x 100k
  queries, so it runs ``--ref-queries`` queries per sigma and the distance time is extrapolated linearly to
  the preset's count (labelled ``extrapolated``). It does no FPS / evaluation points (NDF did not), so the
  comparison favours the reference.

Reported: wall seconds, CPU seconds (user + sys of the child; the honest per-core figure on a busy machine),
peak RSS (``ru_maxrss``) and the UDF-query share. Targets: <= 2 s per model per core with
full-cars, >= 20x faster than the reference, < 2 GB peak memory per worker.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from fullformer.synth import make_car
from fullformer.synth.writer import obj_text

# Run as a script, benchmarks/ is sys.path[0]: drop it so no file here can shadow a project package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

CHILD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}

OURS = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from fullformer.data.preprocess import load_prep_config, preprocess_mesh
path, preset, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
cfg = load_prep_config(preset)
import_s = time.perf_counter() - t0
runs = []
for r in range(repeats):
    ru0 = resource.getrusage(resource.RUSAGE_SELF); t = time.perf_counter()
    entry = preprocess_mesh(path, cfg, seed=r, n_threads=1)
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    runs.append({"wall": time.perf_counter() - t,
                 "cpu": (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
                 "stages": entry.meta["seconds"], "cpu_stages": entry.meta["cpu_seconds"]})
best = min(runs, key=lambda r: r["cpu"])
print(json.dumps({"runs": runs, "best": best, "import_s": import_s, "n_queries": int(entry.boundary_udf.size),
                  "n_faces": entry.meta["n_faces"],
                  "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

REFERENCE = r"""
import json, resource, sys, time
import numpy as np, trimesh
from fullformer.data.preprocess import load_prep_config
path, preset, n_ref = sys.argv[1], sys.argv[2], int(sys.argv[3])
cfg = load_prep_config(preset)
np.random.seed(0)  # NDF used the global numpy RNG; seeded here so runs are comparable
ru = lambda: (lambda u: u.ru_utime + u.ru_stime)(resource.getrusage(resource.RUSAGE_SELF))
c0, t0 = ru(), time.perf_counter()
mesh = trimesh.load(path, force="mesh", process=False)
lo, hi = mesh.bounds
mesh.apply_translation(-(lo + hi) / 2); mesh.apply_scale(1.0 / (hi - lo).max())
pts, _ = trimesh.sample.sample_surface(mesh, cfg.n_input_points, seed=1)
idx = np.clip(np.rint((pts + 0.5) * (cfg.voxel_resolution - 1)), 0, cfg.voxel_resolution - 1).astype(int)
vox = np.zeros((cfg.voxel_resolution,) * 3, bool); vox[idx[:, 0], idx[:, 1], idx[:, 2]] = True
boundary = []
for s in cfg.sigmas:
    p, _ = trimesh.sample.sample_surface(mesh, cfg.n_boundary_per_sigma, seed=int(s * 1000))
    boundary.append(p + np.random.normal(0, s, p.shape))
fixed_cpu, fixed_wall = ru() - c0, time.perf_counter() - t0
c1, t1 = ru(), time.perf_counter()
for b in boundary:
    q = b[:n_ref]
    for s in range(0, len(q), 1000):
        trimesh.proximity.closest_point(mesh, q[s:s + 1000])
udf_cpu, udf_wall = ru() - c1, time.perf_counter() - t1
scale = cfg.n_boundary_per_sigma / n_ref
print(json.dumps({"fixed_cpu": fixed_cpu, "fixed_wall": fixed_wall, "udf_cpu_measured": udf_cpu,
                  "udf_wall_measured": udf_wall, "scale": scale, "n_measured": n_ref * len(cfg.sigmas),
                  "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _run_child(code: str, *args) -> dict:
    env = {**os.environ, **CHILD_ENV}
    res = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"benchmark child failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def write_benchmark_car(path: Path, faces: int, seed: int = 0) -> int:


    model = make_car(np.random.default_rng(seed), target_faces=faces)
    path.write_text(obj_text(model))
    return len(model.faces)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", type=int, default=50000, help="target face count of the synthetic car")
    ap.add_argument("--preset", default="full-cars")
    ap.add_argument("--ref-queries", type=int, default=3000, help="reference queries per sigma (extrapolated)")
    ap.add_argument("--repeats", type=int, default=2, help="fullformer runs (best CPU time reported)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    ap.add_argument("--quick", action="store_true", help="5k faces, cpu_small, 300 ref queries, 1 repeat")
    args = ap.parse_args(argv)
    if args.quick:
        args.faces, args.preset, args.ref_queries, args.repeats = 5000, "cpu_small", 300, 1

    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "model_normalized.obj"
        n_faces = write_benchmark_car(obj, args.faces)
        ours = _run_child(OURS, obj, args.preset, args.repeats)
        ref = _run_child(REFERENCE, obj, args.preset, args.ref_queries)

    best = ours["best"]
    ref_udf_cpu = ref["udf_cpu_measured"] * ref["scale"]
    ref_udf_wall = ref["udf_wall_measured"] * ref["scale"]
    ref_cpu = ref["fixed_cpu"] + ref_udf_cpu
    ref_wall = ref["fixed_wall"] + ref_udf_wall
    rows = [
        ("fullformer preprocess_mesh", best["wall"], best["cpu"], best["stages"]["udf"], ours["maxrss_mb"],
         f"measured, {ours['n_queries']} UDF queries, 1 thread"),
        ("reference (NDF way, trimesh)", ref_wall, ref_cpu, ref_udf_wall, ref["maxrss_mb"],
         f"UDF extrapolated x{ref['scale']:.0f} from {ref['n_measured']} queries"),
    ]
    print(f"\nmodel: synthetic car, {n_faces} faces; preset {args.preset}; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall times suffer on a busy machine; CPU = "
          f"user+sys of the child process)\n")
    header = f"{'method':32s} {'wall s':>9s} {'CPU s':>9s} {'UDF wall s':>11s} {'peak RSS MB':>12s}  notes"
    print(header)
    print("-" * len(header))
    for name, wall, cpu, udf, rss, note in rows:
        print(f"{name:32s} {wall:9.2f} {cpu:9.2f} {udf:11.2f} {rss:12.0f}  {note}")
    print(f"\nspeed-up (CPU, whole model): {ref_cpu / best['cpu']:.0f}x; UDF queries only (wall): "
          f"{ref_udf_wall / best['stages']['udf']:.0f}x")
    print(f"fullformer stages, wall s: {json.dumps(best['stages'])}")
    print(f"fullformer stages, CPU s:  {json.dumps(best['cpu_stages'])}")
    print(f"targets: <= 2 s CPU per model per core -> {'OK' if best['cpu'] <= 2 else 'MISSED'}; >= 20x -> "
          f"{'OK' if ref_cpu / best['cpu'] >= 20 else 'MISSED'}; peak < 2048 MB -> "
          f"{'OK' if ours['maxrss_mb'] < 2048 else 'MISSED'}")
    result = {"n_faces": n_faces, "preset": args.preset, "fullformer": ours, "reference": ref,
              "reference_extrapolated": {"cpu": ref_cpu, "wall": ref_wall, "udf_cpu": ref_udf_cpu}}
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
