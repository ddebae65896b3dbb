"""Seconds per Blender figure (Cycles on the CPU) for a synthetic car with an interior: a point cloud (100k points
by default) in the iso and cut-away views, and its mesh shaded smooth, at 1024 x 768.

Wall seconds are the whole call (Blender start-up, scene, render, denoise, PNG); CPU seconds are the child
process's user + system time (on a shared machine wall time depends on the load, CPU time much less; on an
idle box with T threads, wall ~ CPU / T). ``render`` is Blender's own render phase of each view.

    python benchmarks/render.py                       # 100k points, 1024 x 768, 2 threads
    python benchmarks/render.py --quick               # 20k points, 320 x 240 (< 60 s)
    python benchmarks/render.py --samples 16 --threads 4
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fullformer.geometry.sampling import sample_surface
from fullformer.render_blender import render_blender
from fullformer.synth.car import make_car

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def car(n_points: int, seed: int = 0):
    """(points (n, 3), vertices, faces) of one synthetic car with seats, ShapeNet frame."""

    model = make_car(np.random.default_rng(seed), has_interior=True, windows="open")
    pts = sample_surface(model.vertices, model.faces, n_points, np.random.default_rng(seed + 1))
    return np.asarray(pts, np.float32), model.vertices, model.faces


def child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20k points at 320 x 240 (< 60 s on 2 cores)")
    ap.add_argument("--points", type=int, default=None)
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="keep the PNGs here (default: a temporary folder)")
    args = ap.parse_args(argv)

    n = args.points or (20_000 if args.quick else 100_000)
    w = args.width or (320 if args.quick else 1024)
    h = args.height or (240 if args.quick else 768)
    pts, verts, faces = car(n)
    out = Path(args.out or tempfile.mkdtemp(prefix="bench-render-"))
    out.mkdir(parents=True, exist_ok=True)
    cases = [("cloud", {"points": pts}, ("iso",)), ("cloud", {"points": pts}, ("cutaway",)),
             ("mesh", {"vertices": verts, "faces": faces}, ("iso",))]
    rows = []
    for kind, geom, views in cases:
        c0, t0 = child_cpu(), time.perf_counter()
        res = render_blender(geom, out / f"{kind}_{views[0]}.png", views=views, resolution=(w, h),
                             samples=args.samples, threads=args.threads)
        rows.append((kind, views[0], len(pts) if kind == "cloud" else len(faces), time.perf_counter() - t0,
                     child_cpu() - c0, sum(res["seconds"]["render_per_view"])))
    load = os.getloadavg()[0]
    print(f"Blender {res['blender_version']} {res['engine']}, {w} x {h}, {args.samples} samples (denoised), "
          f"{args.threads} threads, {os.cpu_count()} cores, load average {load:.1f}; PNGs in {out}")
    print(f"{'input':<6} {'view':<8} {'points/faces':>12} {'wall s':>8} {'CPU s':>8} {'render s':>9}")
    for kind, view, count, wall, cpu, rend in rows:
        print(f"{kind:<6} {view:<8} {count:>12d} {wall:>8.2f} {cpu:>8.2f} {rend:>9.2f}")
    print("goal: <= 15 s per 1024 x 768 image of a 100k-point cloud on 2 cores (idle machine: wall ~ CPU / 2)")


if __name__ == "__main__":
    main()
