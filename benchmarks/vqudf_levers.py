"""Which VQUDF changes let a CPU-sized model hold a car's cabin: every variant trained for the same number of
steps on the same cache, then scored on the same test cars.

    python benchmarks/vqudf_levers.py --cache runs/quality/cache --shapenet-dir runs/quality/shapenet \\
        --out runs/levers --steps 2000 --variants base,continuous          # train + score (resumable)
    python benchmarks/vqudf_levers.py ... --speed --threads 2             # steps/s of each variant, short runs
    python benchmarks/vqudf_levers.py ... --table                          # print the table of what is done
    python benchmarks/vqudf_levers.py --list                               # the variants and their overrides
    python benchmarks/vqudf_levers.py --quick --out /tmp/levers            # 8 synthetic cars, 2 variants, ~1 min

Stages per variant (each re-run skips what is done; an interrupted training resumes from its checkpoint):

1. ``train``: ``fullformer.train.vqudf_task.train_vqudf`` of the variant's preset + overrides on the cache's
   train split to ``--steps`` steps (validation with the far-field check every ``--val-every`` steps) into
   ``OUT/<variant>-<steps>/run``; wall time of every segment in ``train.json``.
2. ``score``: each test car's cache entry -> tokens -> UDF -> ``--points`` dense points (the toolkit's
   default extraction with the input-occupancy guard, as ``fullformer.reconstruct``) -> Chamfer (2048-point
   FPS subsets, squared, the toolkit's convention), F-score at 1% of the bbox diagonal against the entry's
   ``surface_points``, recall of interior parts (the surface points on faces that are interior by
   construction: the synthetic cars' ``model_normalized.truth.json``, each point mapped to its nearest face
   of the normalised mesh), far-field false-surface rate on the entry's uniform queries. One JSON line per
   car in ``score.jsonl`` (keyed by the extraction code's hash: a changed extraction rescoring).
3. ``--speed``: steps/s of each variant in a short run (``--speed-steps`` after a warm-up) on ``--threads``
   threads, with the load average before and after (the machine may be shared: say so with the numbers).

Two reference rows on the same test cars at ``--points``, scored the same way: ``mesh-sample``, an independent
uniform sample of each test mesh (the uniform-subset line: the ceiling of F@1% and interior recall at that
cloud size), and ``extraction``, the default extraction on each mesh's exact UDF (what the extraction alone
loses, with a perfect decoder). The data line of reconstruction is the ground truth itself.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

if __name__ == "__main__" and sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)  # benchmarks/ must not shadow the project's packages

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from fullformer.data.cache import (
    SPLITS_FILE,
    entry_path,
    load_entry,
    read_splits,
    save_entry,
    write_splits,
)
from fullformer.data.preprocess import load_prep_config, preprocess_mesh
from fullformer.extract import ExtractionGuard, dense_point_cloud, vqudf_udf_fn
from fullformer.farfield import evaluate_far_field
from fullformer.fileio import (
    append_jsonl,
    read_jsonl,
    write_json_atomic,
    write_text_atomic,
)
from fullformer.geometry.sampling import EVAL_CLOUD_POINTS, fps_subset
from fullformer.geometry.udf import mesh_udf_fn
from fullformer.meshio import load_mesh
from fullformer.metrics.chamfer import chamfer_distance
from fullformer.runs import load_run
from fullformer.synth import write_synthetic_shapenet
from fullformer.synth.writer import read_face_truth
from fullformer.train.runlog import late_validation_max
from fullformer.train.vqudf_task import train_vqudf

F_SCORE_FRACTION = 0.01      # F-score threshold: this fraction of the shape's bbox diagonal
FAR_RATE_LIMIT = 0.003       # the far field's bar: false-surface rate at every validation after 10%
SAVED_CLOUDS = 4             # clouds of the first test cars kept per variant (clouds/<id>.npy)

# name -> (preset, overrides). Levers on top of cpu-small; the token layout (K = 8, 512 tokens) is kept.
VARIANTS: dict[str, tuple[str, list[str]]] = {
    "base": ("cpu-small", []),
    "continuous": ("cpu-small", ["model.quantizer.kind=none"]),
    "fsq": ("cpu-small", ["model.quantizer.kind=fsq", "model.quantizer.levels=[8,5,5,5]",
                          "model.quantizer.codebook_size=1000"]),
    "cos512": ("cpu-small", ["model.quantizer.codebook_size=512", "model.quantizer.code_dim=8",
                             "model.quantizer.l2_normalize=true", "model.quantizer.buffer_size=8192"]),
    "points": ("cpu-small", ["model.encoder.input=points"]),
    "points-both": ("cpu-small", ["model.encoder.input=both", "model.encoder.point_channels=8"]),
    "up": ("cpu-small", ["model.decoder.upsample_channels=[32]"]),
    "wide": ("cpu-small", ["model.decoder.hidden=[256,256,256]"]),
    "queries": ("cpu-small", ["data.n_points=4096"]),
    "l1": ("cpu-small", ["loss.kind=l1"]),
    # finer latent grids (not the GPT's layout today): what a sparse K = 16 layout would hold
    "k16": ("cpu-small", ["model.grid_size=16"]),
    "k16-fsq": ("cpu-small", ["model.grid_size=16", "model.quantizer.kind=fsq", "model.quantizer.levels=[8,5,5,5]",
                              "model.quantizer.codebook_size=1000"]),
    "fine": ("cpu-small", ["data.sigma_fractions=[0.01,0.29,0.7]"]),
    "points-continuous": ("cpu-small", ["model.encoder.input=points", "model.quantizer.kind=none"]),
    "up-continuous": ("cpu-small", ["model.decoder.upsample_channels=[32]", "model.quantizer.kind=none"]),
    "up-fsq": ("cpu-small", ["model.decoder.upsample_channels=[32]", "model.quantizer.kind=fsq",
                             "model.quantizer.levels=[8,5,5,5]", "model.quantizer.codebook_size=1000"]),
}


def variant_overrides(name: str, extra: list[str]) -> tuple[str, list[str]]:
    if name not in VARIANTS:
        raise SystemExit(f"--variants: unknown variant {name!r} (known: {', '.join(VARIANTS)})")
    preset, ov = VARIANTS[name]
    return preset, list(ov) + list(extra)


_FINGERPRINT: list[str] = []


def extraction_fingerprint() -> str:
    """What the extraction does, as a hash: the cloud it extracts (seeded) from a fixed field (a sphere and
    a plate inside it, as UDFs). Scores made by an extraction that behaves otherwise are redone; an edit that
    changes nothing it does keeps them."""
    if not _FINGERPRINT:
        def udf(x):
            sphere = (x.norm(dim=-1) - 0.4).abs()
            plate = torch.maximum((x[:, 2] - 0.05).abs(), (x[:, :2].abs() - 0.2).clamp_min(0).norm(dim=-1))
            return torch.minimum(sphere, plate)

        pts = dense_point_cloud(udf, n_points=2000, seed=0, device="cpu")
        _FINGERPRINT.append(hashlib.sha256(np.round(pts.astype(np.float64), 5).tobytes()).hexdigest()[:12])
    return _FINGERPRINT[0]


# --- ground truth ---------------------------------------------------------------------------------------

def interior_truth(entry, shapenet_dir: Path, truth_dir: Path) -> np.ndarray:
    """(P,) bool: is each of the entry's ``surface_points`` on a face that is interior by construction.
    Nearest face of the normalised mesh (exact distance query); cached in ``truth_dir/<id>.npy``."""
    path = truth_dir / f"{entry.model_id}.npy"
    if path.is_file():
        return np.load(path)
    obj = shapenet_dir / entry.synset / entry.model_id / "models" / "model_normalized.obj"
    mesh = load_mesh(obj, merge_vertices=False)             # keeps the OBJ's face order (the truth's)
    face_truth = read_face_truth(obj)
    if len(face_truth) != len(mesh.faces):
        raise ValueError(f"{obj}: {len(mesh.faces)} faces but its truth file lists {len(face_truth)}")
    framed = trimesh.Trimesh(entry.transform.to_frame(np.asarray(mesh.vertices)), mesh.faces, process=False)
    _, dist, face = trimesh.proximity.closest_point(framed, np.asarray(entry.surface_points, np.float64))
    if float(np.max(dist)) > 1e-4:
        raise ValueError(f"{obj}: surface points up to {float(np.max(dist)):.2e} from the mesh (wrong frame?)")
    mask = face_truth[face]
    truth_dir.mkdir(parents=True, exist_ok=True)
    np.save(path, mask)
    return mask


def framed_mesh(entry, shapenet_dir: Path) -> trimesh.Trimesh:
    """The entry's source mesh (``model_normalized.obj``) in the entry's frame, faces in the OBJ's order."""
    obj = shapenet_dir / entry.synset / entry.model_id / "models" / "model_normalized.obj"
    mesh = load_mesh(obj, merge_vertices=False)
    return trimesh.Trimesh(entry.transform.to_frame(np.asarray(mesh.vertices)), mesh.faces, process=False)


def mesh_sample(entry, shapenet_dir: Path, n: int, seed: int) -> np.ndarray:
    """The uniform-subset line: an independent area-uniform sample of the entry's mesh in its frame."""
    return trimesh.sample.sample_surface(framed_mesh(entry, shapenet_dir), n, seed=seed)[0].astype(np.float32)


def exact_extraction(entry, shapenet_dir: Path, n: int, seed: int) -> np.ndarray:
    """The extraction line: the toolkit's default extraction run on the exact UDF of the entry's mesh (what
    the extraction alone costs, with a perfect decoder)."""
    mesh = framed_mesh(entry, shapenet_dir)
    udf = mesh_udf_fn(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64))
    return dense_point_cloud(udf, n_points=n, seed=seed)


REFERENCE_LINES = {  # name -> (label in the table, cloud of one test entry)
    "mesh-sample": ("uniform points", mesh_sample),
    "extraction": ("points, exact-UDF extraction", exact_extraction),
}


def cloud_scores(pred: np.ndarray, gt: np.ndarray, interior: np.ndarray, seed: int) -> dict:
    """Chamfer (2048-point FPS subsets), F@1% (precision, recall), interior recall of ``pred`` against ``gt``."""
    diag = float(np.linalg.norm(gt.max(0) - gt.min(0)))
    tau = F_SCORE_FRACTION * diag
    if len(pred) == 0:
        return {"chamfer": float("nan"), "f_score": 0.0, "precision": 0.0, "recall": 0.0,
                "interior_recall": 0.0 if interior.any() else float("nan")}
    d_pred = cKDTree(gt).query(pred)[0]
    d_gt = cKDTree(pred).query(gt)[0]
    precision, recall = float((d_pred <= tau).mean()), float((d_gt <= tau).mean())
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    cd = chamfer_distance(fps_subset(pred, EVAL_CLOUD_POINTS, seed, pad=False),
                          fps_subset(gt, EVAL_CLOUD_POINTS, seed, pad=False))
    rec_int = float((d_gt[interior] <= tau).mean()) if interior.any() else float("nan")
    return {"chamfer": float(cd), "f_score": f, "precision": precision, "recall": recall,
            "interior_recall": rec_int, "interior_points": int(interior.sum())}


# --- decoding one cache entry (as fullformer.reconstruct does, plus the point encoder's input) ----------

def decode_entry(model, entry, n_points: int, seed: int, device) -> tuple[np.ndarray, dict]:
    """A cache entry -> (dense cloud (P, 3) frame units, info: extraction stats, far field, codes used)."""
    voxels = torch.from_numpy(entry.voxels().astype(np.float32))[None].to(device)
    points_in = (torch.from_numpy(np.asarray(entry.input_points, np.float32))[None].to(device)
                 if model.uses_input_points else None)
    with torch.no_grad():
        z_q, indices, _, _ = model.quantize(model.encode(voxels, points_in))
    stats: dict = {}
    udf_fn = vqudf_udf_fn(model, z_q)
    cloud = dense_point_cloud(udf_fn, n_points=n_points, seed=seed, device=device,
                              guard=ExtractionGuard(occupancy=entry.voxels()), stats=stats)
    far = evaluate_far_field(udf_fn, entry.uniform_points, entry.uniform_udf, device=device)
    codes = int(torch.unique(indices).numel()) if model.is_quantized else 0
    return cloud, {"extraction": stats, "far_false_rate": far["far_false_rate"], "codes_used": codes}


# --- stages ---------------------------------------------------------------------------------------------

def run_dir_of(out: Path, name: str, steps: int) -> Path:
    return out / f"{name}-{steps}"


def stage_train(name: str, args, extra: list[str]) -> dict:
    folder = run_dir_of(args.out, name, args.steps)
    run = folder / "run"
    record_path = folder / "train.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else {"segments": []}
    summary_path = run / "summary.json"
    if summary_path.is_file() and json.loads(summary_path.read_text())["steps"] >= args.steps:
        return record
    preset, ov = variant_overrides(name, extra)
    ov += [f"train.val_every={args.val_every}", f"train.checkpoint_every={args.val_every}",
           "train.log_every=50", "train.progress=false", f"train.seed={args.seed}"]
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    summary = train_vqudf(preset, args.cache, run, max_steps=args.steps, resume=True, overrides=ov)
    record["segments"].append({"to_step": summary["steps"], "wall_s": round(time.time() - t0, 1),
                               "threads": torch.get_num_threads(), "load_avg": os.getloadavg()})
    record.update(preset=preset, overrides=ov, steps=summary["steps"])
    write_json_atomic(record_path, record)
    return record


def test_ids(cache: Path, n: int) -> list[str]:
    return read_splits(cache)["test"][:n]


def stage_score(name: str, args) -> list[dict]:
    folder = run_dir_of(args.out, name, args.steps)
    score_path = folder / "score.jsonl"
    fp = extraction_fingerprint()
    done = {r["id"]: r for r in read_jsonl(score_path) if r.get("extraction_code") == fp} \
        if score_path.is_file() else {}
    loaded = load_run(folder / "run", "vqudf")
    model, sha = loaded.model, loaded.sha256
    device = torch.device("cpu")
    for i, model_id in enumerate(test_ids(args.cache, args.n_test)):
        if model_id in done:
            continue
        entry = load_entry(entry_path(args.cache, model_id))
        t0 = time.time()
        cloud, info = decode_entry(model, entry, args.points, seed=i, device=device)
        row = {"id": model_id, **cloud_scores(cloud, np.asarray(entry.surface_points),
                                              interior_truth(entry, args.shapenet_dir, args.out / "truth"), i),
               "n_points": int(len(cloud)), "far_false_rate": info["far_false_rate"],
               "codes_used": info["codes_used"], "seconds": round(time.time() - t0, 2),
               "extraction_code": fp, "checkpoint_sha256": sha}
        if i < SAVED_CLOUDS:  # a few clouds kept for looking at (pictures, error maps)
            (folder / "clouds").mkdir(exist_ok=True)
            np.save(folder / "clouds" / f"{model_id}.npy", cloud)
        append_jsonl(score_path, row)
        done[model_id] = row
        print(f"  {name} {i + 1}/{args.n_test} {model_id[:8]} F {row['f_score']:.3f} int "
              f"{row['interior_recall']:.3f} CD {row['chamfer']:.2e} ({row['seconds']} s)", flush=True)
    return list(done.values())


def stage_reference_lines(args) -> dict[str, list[dict]]:
    """Each reference line (:data:`REFERENCE_LINES`) on the test cars at ``--points``, scored like the
    variants -> line -> rows; one JSON line per car in ``OUT/<line>-<points>.jsonl`` (resumable)."""
    out = {}
    for line, (_, make) in REFERENCE_LINES.items():
        path = args.out / f"{line}-{args.points}.jsonl"
        done = {r["id"]: r for r in read_jsonl(path)} if path.is_file() else {}
        for i, model_id in enumerate(test_ids(args.cache, args.n_test)):
            if model_id in done:
                continue
            entry = load_entry(entry_path(args.cache, model_id))
            cloud = make(entry, args.shapenet_dir, args.points, 1000 + i)
            row = {"id": model_id, **cloud_scores(cloud, np.asarray(entry.surface_points),
                                                  interior_truth(entry, args.shapenet_dir, args.out / "truth"), i)}
            append_jsonl(path, row)
            done[model_id] = row
        out[line] = list(done.values())
    return out


def stage_speed(name: str, args, extra: list[str]) -> dict:
    """steps/s over ``--speed-steps`` steps after a warm-up (a fresh run each time; no validation)."""
    path = args.out / "speed.jsonl"
    preset, ov = variant_overrides(name, extra)
    ov += ["train.val_every=0", "train.checkpoint_every=0", "train.progress=false", "train.log_every=50"]
    folder = args.out / "speed" / f"{name}-t{args.threads}-{int(time.time())}"
    warm = 20
    load_before = os.getloadavg()
    train_vqudf(preset, args.cache, folder / "warm", max_steps=warm, overrides=ov)
    t0 = time.time()
    summary = train_vqudf(preset, args.cache, folder / "timed", max_steps=args.speed_steps, overrides=ov)
    wall = time.time() - t0
    row = {"variant": name, "threads": args.threads, "steps": summary["steps"],
           "steps_per_s": summary["steps_per_s"], "wall_s": round(wall, 1), "load_before": load_before,
           "load_after": os.getloadavg(), "cpus": os.cpu_count(), "time": time.strftime("%Y-%m-%d %H:%M")}
    append_jsonl(path, row)
    return row


# --- the table ------------------------------------------------------------------------------------------

def summarise(name: str, args) -> dict | None:
    folder = run_dir_of(args.out, name, args.steps)
    if not (folder / "run" / "summary.json").is_file():
        return None
    record = json.loads((folder / "train.json").read_text()) if (folder / "train.json").is_file() else {}
    fp = extraction_fingerprint()
    rows = [r for r in read_jsonl(folder / "score.jsonl") if r.get("extraction_code") == fp] \
        if (folder / "score.jsonl").is_file() else []
    far = late_validation_max(folder / "run", "far_false_rate")
    out = {"variant": name, "steps": json.loads((folder / "run" / "summary.json").read_text())["steps"],
           "train_min": round(sum(s["wall_s"] for s in record.get("segments", [])) / 60, 1),
           "n_scored": len(rows), "far_false_rate_max": far["max"]}
    for key in ("chamfer", "f_score", "interior_recall", "far_false_rate", "codes_used", "seconds"):
        vals = [r[key] for r in rows if r.get(key) is not None]
        out[key] = float(np.nanmean(vals)) if vals else float("nan")
    return out


def speed_of(args) -> dict:
    path = args.out / "speed.jsonl"
    best: dict = {}
    for r in read_jsonl(path) if path.is_file() else []:
        best.setdefault((r["variant"], r["threads"]), r)
        best[(r["variant"], r["threads"])] = r  # the latest measurement
    return best


def table(args, names) -> str:
    speed = speed_of(args)
    lines = ["| variant | steps | train min (1 thread) | Chamfer x1e3 | F@1% | interior recall | test far rate | "
             "max val far rate after 10% | codes used | steps/s (2 threads) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    results = {}
    for name in names:
        s = summarise(name, args)
        if s is None:
            continue
        results[name] = s
        sp = speed.get((name, 2))
        lines.append(f"| {name} | {s['steps']} | {s['train_min']} | {1e3 * s['chamfer']:.3f} | {s['f_score']:.3f} | "
                     f"{s['interior_recall']:.3f} | {100 * s['far_false_rate']:.3f}% | "
                     f"{100 * s['far_false_rate_max']:.3f}% | {s['codes_used']:.0f} | "
                     f"{sp['steps_per_s']:.2f} |" if sp else
                     f"| {name} | {s['steps']} | {s['train_min']} | {1e3 * s['chamfer']:.3f} | {s['f_score']:.3f} | "
                     f"{s['interior_recall']:.3f} | {100 * s['far_false_rate']:.3f}% | "
                     f"{100 * s['far_false_rate_max']:.3f}% | {s['codes_used']:.0f} | - |")
    for line, (label, _) in REFERENCE_LINES.items():
        ref = args.out / f"{line}-{args.points}.jsonl"
        if ref.is_file():
            rows = read_jsonl(ref)
            lines.append(f"| {line} ({args.points} {label}) | - | - | "
                         f"{1e3 * np.nanmean([r['chamfer'] for r in rows]):.3f} | "
                         f"{np.nanmean([r['f_score'] for r in rows]):.3f} | "
                         f"{np.nanmean([r['interior_recall'] for r in rows]):.3f} | - | - | - | - |")
    write_json_atomic(args.out / f"results-{args.steps}.json", {"steps": args.steps, "variants": results,
                                                               "speed": [v for v in speed.values()]})
    text = "\n".join(lines) + "\n"
    write_text_atomic(args.out / f"table-{args.steps}.md", text)
    return text


def quick_data(out: Path, seed: int = 0) -> tuple[Path, Path]:
    """--quick: 8 synthetic cars (seeded) preprocessed with the cpu-small prep preset into ``out/cache`` (6
    train, 2 test) -> (cache, shapenet_dir). Made once; a re-run reuses them."""
    shapenet, cache = out / "shapenet", out / "cache"
    if not (cache / SPLITS_FILE).is_file():
        write_synthetic_shapenet(shapenet, n_cars=8, seed=seed, progress=False)
        prep = load_prep_config("cpu-small")
        ids = []
        for obj in sorted(shapenet.glob("*/*/models/model_normalized.obj")):
            entry = preprocess_mesh(obj, prep, seed=seed)
            save_entry(entry_path(cache, entry.model_id), entry)
            ids.append(entry.model_id)
        write_splits(cache, {"train": ids[:6], "val": ids[6:], "test": ids[6:]})
    return cache, shapenet


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", type=Path, default=Path("runs/quality/cache"))
    ap.add_argument("--shapenet-dir", type=Path, default=Path("runs/quality/shapenet"))
    ap.add_argument("--out", type=Path, default=Path("runs/levers"))
    ap.add_argument("--variants", default="base,continuous", help="comma-separated names (--list shows them)")
    ap.add_argument("--set", action="append", default=[], dest="extra", metavar="KEY=VALUE",
                    help="an extra override for every variant (e.g. train.lr=5e-4)")
    ap.add_argument("--steps", type=int, default=2000, help="training steps of every variant")
    ap.add_argument("--val-every", type=int, default=500, help="validation (far-field check) interval, steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--points", type=int, default=20000, help="dense cloud size of the scoring")
    ap.add_argument("--n-test", type=int, default=64, help="test cars scored (the first N of the split)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (set OMP_NUM_THREADS to match)")
    ap.add_argument("--speed", action="store_true", help="measure steps/s instead of training + scoring")
    ap.add_argument("--speed-steps", type=int, default=200)
    ap.add_argument("--no-score", action="store_true", help="train only")
    ap.add_argument("--table", action="store_true", help="only print the table of what is done")
    ap.add_argument("--list", action="store_true", help="list the variants")
    ap.add_argument("--quick", action="store_true",
                    help="8 synthetic cars in OUT, base + continuous, 60 steps, 2 test cars at 4000 points")
    args = ap.parse_args(argv)
    if args.quick:
        args.cache, args.shapenet_dir = quick_data(args.out, args.seed)
        args.steps, args.val_every, args.points, args.n_test = 60, 30, 4000, 2
    if args.list:
        for name, (preset, ov) in VARIANTS.items():
            print(f"{name:20s} {preset} {' '.join(ov)}")
        return 0
    torch.set_num_threads(args.threads)
    names = [n for n in args.variants.split(",") if n]
    for n in names:
        variant_overrides(n, args.extra)  # unknown names fail before any work
    if not args.table:
        for name in names:
            if args.speed:
                print(json.dumps(stage_speed(name, args, args.extra)), flush=True)
                continue
            print(f"[{name}] train {args.steps} steps", flush=True)
            stage_train(name, args, args.extra)
            if not args.no_score:
                print(f"[{name}] score {args.n_test} test cars at {args.points} points", flush=True)
                stage_score(name, args)
        if not args.speed and not args.no_score:
            stage_reference_lines(args)
    print(table(args, list(VARIANTS) if args.table else names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
