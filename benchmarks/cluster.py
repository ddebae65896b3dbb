"""Batch-job throughput on one process vs a Dask LocalCluster, and the scaling model for N machines.

    python benchmarks/cluster.py                 # 16 synthetic cars: filter (Blender) and sample-udf (cpu-small)
    python benchmarks/cluster.py --quick         # 6 cars, open3d filter at a coarse grid, tiny sampling
    python benchmarks/cluster.py --cars 32 --workers 2 --backend blender --json runs/cluster_bench.json

Each job runs twice on the same synthetic set, into fresh output folders: on one process (joblib, the
default of the commands) and through ``--scheduler local:W`` (a LocalCluster of W worker processes that the
job starts itself, one thread per task; its start-up is in the wall time and also timed alone). The outputs
of the two runs are compared (scores, cache entries) -- a speed number for a wrong result is worth nothing.

The machine's load average is printed before and after every run: on a shared machine (other jobs on the
same cores) the speed-ups mean little, and the numbers say so.

Scaling model printed at the end (a model, not a measurement): with N machines of c cores, one worker process
per core, a job of n models takes about ``T_start + n * t_model / (N * c)`` as long as the client keeps up,
where t_model is the one-thread compute per model measured on the LocalCluster and T_start the cluster's
start-up. Two ceilings bound the throughput: the client writes every result (``1 / t_client`` models/s,
t_client measured here: writing one entry / one score row and receiving it), and the shared file system
serves every input (``bandwidth / bytes_per_model``).
"""
from __future__ import annotations

import argparse
import os
import pickle
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CAR = "02958343"
QUICK_PREP = ["n_input_points=1000", "voxel_resolution=16", "n_boundary_per_sigma=1500", "n_uniform=2000",
              "n_surface_points=3000", "n_fps=128"]


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.2f} (1 min) / {five:.2f} (5 min) on {os.cpu_count()} cores"


def _timed(fn) -> tuple[dict, float, str, str]:
    before = _load()
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, before, _load()


def cluster_startup(workers: int) -> float:
    """Seconds to start a LocalCluster of ``workers`` processes and check its workers (the jobs' own path)."""
    from curation.cluster import open_runner

    t0 = time.perf_counter()
    with open_runner(f"local:{workers}"):
        started = time.perf_counter() - t0
    return started


def client_seconds_per_entry(cache: Path, repeats: int = 5) -> float:
    """What the client spends per sample-udf result: unpickling it (as it arrives) and writing the entry."""
    from fullformer.data.cache import list_entries, load_entry, save_entry

    entry = load_entry(list_entries(cache)[0])
    blob = pickle.dumps(entry, protocol=pickle.HIGHEST_PROTOCOL)
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            t0 = time.perf_counter()
            save_entry(Path(tmp) / f"e{i}.npz", pickle.loads(blob))
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def client_seconds_per_row(curation: Path, repeats: int = 50) -> float:
    """What the client spends per filter result: appending one fsynced score row."""
    from fullformer.fileio import append_jsonl, read_jsonl

    row = read_jsonl(Path(curation) / "scores.jsonl")[0]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        for _ in range(repeats):
            append_jsonl(Path(tmp) / "s.jsonl", row)
        return (time.perf_counter() - t0) / repeats


def _mean_row_seconds(out: Path) -> float | None:
    """Mean scoring seconds per model of a filter run (the rows' own timing, without Blender's start-up)."""
    from fullformer.fileio import read_jsonl

    seconds = [r["seconds"] for r in read_jsonl(out / "scores.jsonl") if r.get("seconds")]
    return float(np.mean(seconds)) if seconds else None


def compare_caches(a: Path, b: Path) -> bool:
    from fullformer.data.cache import list_entries

    names = sorted(p.name for p in list_entries(a))
    if names != sorted(p.name for p in list_entries(b)):
        return False
    for name in names:
        with np.load(a / name) as x, np.load(b / name) as y:
            if any(not np.array_equal(x[k], y[k]) for k in x.files if k != "meta_json"):
                return False
    return True


def compare_scores(a: Path, b: Path) -> bool:
    from fullformer.fileio import read_jsonl

    def key(path):
        return {r["id"]: (r["interior_ratio"], r["n_interior"], r["error"]) for r in read_jsonl(path / "scores.jsonl")}

    return key(a) == key(b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="6 cars, open3d filter at a 64 grid, tiny sampling")
    ap.add_argument("--cars", type=int, default=None, help="synthetic cars (default 16; 6 with --quick)")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    ap.add_argument("--backend", default=None, choices=["blender", "open3d"],
                    help="filter backend (default blender; open3d with --quick)")
    ap.add_argument("--prep-preset", default="cpu-small", help="sample-udf preset (default cpu-small)")
    ap.add_argument("--jobs", nargs="*", default=["filter", "sample-udf"], choices=["filter", "sample-udf"])
    ap.add_argument("--json", default=None, help="also write the results here (atomically)")
    args = ap.parse_args(argv)
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    n_cars = args.cars or (6 if args.quick else 16)
    if n_cars < 1:
        ap.error(f"--cars must be >= 1, got {n_cars}")
    backend = args.backend or ("open3d" if args.quick else "blender")

    from curation.filter import run_filter
    from curation.prep import run_sample_udf
    from fullformer.geometry.interior import InteriorParams
    from fullformer.synth import write_synthetic_shapenet

    interior = InteriorParams(resolution=64) if args.quick else InteriorParams()
    prep_set = QUICK_PREP if args.quick else []
    scheduler = f"local:{args.workers}"
    results: dict = {"cars": n_cars, "workers": args.workers, "backend": backend, "prep_preset": args.prep_preset,
                     "quick": args.quick, "cores": os.cpu_count(), "runs": []}
    print(f"cluster benchmark: {n_cars} synthetic cars, 1 process vs {scheduler}; machine load {_load()}")
    print("note: the cores are shared with whatever else runs here; the load average shows how busy they were\n")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_synthetic_shapenet(tmp / "synth", n_cars=n_cars, seed=0, progress=False)
        files = sorted((tmp / "synth" / CAR).glob("*/models/model_normalized.obj"))
        bytes_per_model = float(np.mean([p.stat().st_size for p in files]))
        startup = cluster_startup(args.workers)
        results["cluster_startup_s"] = round(startup, 2)
        print(f"LocalCluster of {args.workers} workers: {startup:.1f} s to start and check its workers")
        per_model_1thread = {}
        for job in args.jobs:
            outs = {}
            for label, kw in (("1 process", {}), (scheduler, {"scheduler": scheduler})):
                out = tmp / f"{job}-{label.replace(' ', '_').replace(':', '')}"
                if job == "filter":
                    summary, wall, before, after = _timed(lambda: run_filter(
                        tmp / "synth", out, backend=backend, interior=interior, progress=False, **kw))
                    n = summary["n_scored"]
                    per_model = _mean_row_seconds(out)
                else:
                    summary, wall, before, after = _timed(lambda: run_sample_udf(
                        tmp / "synth", out, preset=args.prep_preset, overrides=prep_set, progress=False, **kw))
                    n, per_model = summary["done"], summary["seconds_per_model"]
                outs[label] = out
                run = {"job": job, "run": label, "models": n, "wall_s": round(wall, 2),
                       "models_per_s": round(n / wall, 3), "task_seconds_per_model": per_model,
                       "load_before": before, "load_after": after}
                results["runs"].append(run)
                if per_model is not None and "scheduler" in kw:
                    per_model_1thread[job] = per_model
                print(f"{job:10s} {label:10s}: {n} models in {wall:6.1f} s = {n / wall:6.3f} models/s"
                      + (f"; {per_model:.2f} s per model in its task" if per_model else "")
                      + f"  [load {before} -> {after}]")
            same = compare_scores(*outs.values()) if job == "filter" else compare_caches(*outs.values())
            results[f"{job}_outputs_identical"] = same
            print(f"{job:10s} outputs of the two runs identical: {same}")
            one = next(r for r in results["runs"] if r["job"] == job and r["run"] == "1 process")
            two = next(r for r in results["runs"] if r["job"] == job and r["run"] == scheduler)
            print(f"{job:10s} speed-up {scheduler} / 1 process: {two['models_per_s'] / one['models_per_s']:.2f}x "
                  f"(cluster start-up included)\n")
            if job == "filter":
                results["client_s_per_row"] = client_seconds_per_row(outs["1 process"])
            else:
                results["client_s_per_entry"] = client_seconds_per_entry(outs["1 process"])
                again, wall = _timed(lambda: run_sample_udf(tmp / "synth", outs["1 process"], preset=args.prep_preset,
                                                            overrides=prep_set, progress=False))[:2]
                results["resume_check_s_per_model"] = round(wall / max(again["skipped"], 1), 4)
                print(f"{job:10s} re-run with every entry valid: {again['skipped']} skipped in {wall:.2f} s "
                      f"({wall / max(again['skipped'], 1) * 1e3:.1f} ms per model: the client's resume check)\n")

    print("Scaling model (N machines x c cores, one worker process per core; a model, not a measurement):")
    results["model"] = {}
    for job, t_model in per_model_1thread.items():
        t_client = results["client_s_per_entry"] if job == "sample-udf" else results["client_s_per_row"]
        ceiling = 1.0 / t_client
        workers_to_ceiling = t_model / t_client
        results["model"][job] = {"t_model_s": round(t_model, 3), "t_client_s": round(t_client, 5),
                                 "client_ceiling_models_per_s": round(ceiling, 1),
                                 "workers_at_ceiling": round(workers_to_ceiling)}
        print(f"  {job:10s} t_model = {t_model:.2f} s per model on one thread, t_client = {t_client * 1e3:.2f} ms "
              f"per result -> throughput ~ N*c / {t_model:.2f} models/s, up to the client's ceiling of "
              f"{ceiling:.0f} models/s (reached near N*c = {workers_to_ceiling:.0f} workers)")
    print(f"  the shared file system serves {bytes_per_model / 1e6:.2f} MB per model (these synthetic cars; "
          "ShapeNet cars vary): its bandwidth / that is a third ceiling")
    print(f"  plus T_start ~ {results['cluster_startup_s']:.0f} s here for a LocalCluster; a SLURM cluster adds "
          "the queue wait for its worker jobs")
    results["bytes_per_model"] = bytes_per_model
    if args.json:
        from fullformer.fileio import write_json_atomic

        write_json_atomic(args.json, results)
    return 0 if all(results.get(f"{job}_outputs_identical") for job in args.jobs) else 1


if __name__ == "__main__":
    sys.exit(main())
