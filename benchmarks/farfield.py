"""VQUDF's far field: false-surface rate during training and reconstruction Chamfer on test cars.

    python benchmarks/farfield.py --quick                      # < 60 s (idle 2 cores): 20 cars, 30 steps, two candidates
    python benchmarks/farfield.py --cars 480 --steps 21000     # the acceptance run (hours on 2 cores)
    python benchmarks/farfield.py --cars 480 --steps 42000 --judge-at 21000 --candidates uniform10  # + its 2x
    python benchmarks/farfield.py --cars 40 --steps 3000 --candidates ndf,uniform10 --out runs/farfield/c40

Pipeline: ``--cars`` synthetic cars -> the cars with an interior (the synthetic ground-truth label stands in
for the Blender filter, which the curation benchmarks measure) -> seeded 70/20/10 split
(``curation.split.split_ids``) -> ``cpu-small`` preprocessing (cache reused when valid) -> one VQUDF run per
candidate (``cpu-small`` preset + the candidate's overrides, a step budget, validation every ``--val-every``
steps logging ``far_false_rate`` / ``far_false_share``) -> reconstruction of ``--test-cars`` test cars.

Printed table, one row per candidate: the largest far_false_rate at any validation after the first 10% of
the steps (acceptance: <= 0.3%), the last one, the last far_false_share, and the median / max
reconstruction Chamfer (toolkit frame, squared, 2048 points; acceptance <= 1.5e-3) with the reconstructions'
far-field stats and the extraction guard's drops. ``--json`` writes the rows.
"""
from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import statistics
import sys
import time
from pathlib import Path

import torch

from curation.split import split_ids
from fullformer.checkpoint import step_checkpoint_path
from fullformer.data.cache import entry_path, entry_status, save_entry, write_splits
from fullformer.data.preprocess import load_prep_config, preprocess_mesh, preset_tag
from fullformer.meshio import file_sha256
from fullformer.reconstruct import reconstruct
from fullformer.synth import write_synthetic_shapenet
from fullformer.train.vqudf_task import train_vqudf

# Run as a script, this folder is sys.path[0], and benchmarks/curation.py would shadow the curation package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

# candidate -> VQUDF overrides on top of the preset (the suspected causes of far-field swings)
CANDIDATES = {
    "ndf": ["data.uniform_fraction=0.0", "data.sigma_fractions=[0.01,0.49,0.5]"],  # the paper's sampling
    "uniform10": ["data.uniform_fraction=0.1"],                      # 10% of queries uniform in the box
    "sigma08x20": ["data.uniform_fraction=0.0", "data.sigma_fractions=[0.2,0.4,0.4]"],  # more wide-sigma
    "nopass": ["data.uniform_fraction=0.0", "data.sigma_fractions=[0.01,0.49,0.5]",
               "model.decoder.relu_passthrough_grad=false"],        # plain ReLU gradient at the output
    "noclamp": ["data.uniform_fraction=0.0", "data.sigma_fractions=[0.01,0.49,0.5]", "loss.clamp=0"],
    "uniform10_noclamp": ["data.uniform_fraction=0.1", "loss.clamp=0"],
    "uniform10_norestart": ["data.uniform_fraction=0.1", "model.quantizer.restart_dead=false"],  # no code restarts
    "uniform10_lr3e-4": ["data.uniform_fraction=0.1", "train.lr=3.0e-4"],                    # a smaller step
    "uniform25": ["data.uniform_fraction=0.25"],                                             # more far queries
}
QUICK_PREP = ["n_boundary_per_sigma=2000", "n_uniform=4000", "n_surface_points=4000"]  # --quick: lighter prep
FAR_LIMIT = 0.003     # acceptance: false-surface rate of far queries after the first 10% of training
CD_LIMIT = 1.5e-3     # acceptance: reconstruction Chamfer on test cars (frame units^2)


def build_cache(root: Path, n_cars: int, seed: int, progress: bool, reuse: bool = False,
                prep_overrides=None) -> dict:
    """Synthetic cars -> interior cars -> split -> cpu-small cache under ``root``; returns the split ids."""

    shapes = root / "shapenet"
    labels = shapes / "synth_labels.csv"
    if not labels.exists() or len(labels.read_text().splitlines()) - 1 != n_cars:
        write_synthetic_shapenet(shapes, n_cars=n_cars, seed=seed, progress=progress)
    with open(labels) as fh:
        rows = [r for r in csv.DictReader(fh) if r["family"] == "car" and r["has_interior"] == "1"]
    paths = {r["id"]: shapes / r["synset"] / r["id"] / "models" / "model_normalized.obj" for r in rows}
    missing = sorted(i for i, path in paths.items() if not path.is_file())
    if missing:  # a label row without its mesh: say so and go on with the others
        print(f"warning: {len(missing)} labelled cars have no mesh file under {shapes}: {missing[:3]}...",
              file=sys.stderr)
        paths = {i: path for i, path in paths.items() if i not in missing}
    splits = split_ids(sorted(paths), seed=seed)
    cache = root / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    prep = load_prep_config("cpu-small", overrides=prep_overrides)
    tag = preset_tag(prep)
    t0 = time.time()
    made = 0
    for mid, path in sorted(paths.items()):
        target = entry_path(cache, mid)
        if reuse and target.exists():   # --no-train: the entries the runs were trained on, whatever preset tag
            continue
        if entry_status(target, file_sha256(path), tag, seed) != "valid":
            save_entry(target, preprocess_mesh(path, prep, seed=seed, model_id=mid, n_threads=1))
            made += 1
    write_splits(cache, splits)
    return {"cache": cache, "splits": splits, "n_curated": len(paths), "prep_new": made,
            "prep_s": round(time.time() - t0, 1)}


def far_series(run_dir: Path) -> list[tuple[int, float, float]]:
    """(step, far_false_rate, far_false_share) of every validation in ``RUN/log.csv``."""
    out = []
    with open(run_dir / "log.csv") as fh:
        for row in csv.DictReader(fh):
            if row.get("split") == "val" and row.get("far_false_rate") not in (None, ""):
                out.append((int(row["step"]), float(row["far_false_rate"]), float(row["far_false_share"])))
    return out


def run_candidate(name: str, cache: Path, out: Path, steps: int, val_every: int, test_ids: list[str],
                  recon_points: int, extract_rounds: int, extra: list[str], no_train: bool = False,
                  judge_at: tuple[int, ...] = ()) -> list[dict]:
    """Train one candidate to ``steps`` and judge it at ``steps`` and at every step of ``judge_at`` (kept
    checkpoints of the same run: the learning rate is constant, so the first half of a 2x run *is* the 1x
    run) -> one row per judged step."""

    run_dir = out / "runs" / name
    judge = sorted({int(s) for s in judge_at if 0 < int(s) < steps} | {steps})
    keep = math.gcd(*judge) if len(judge) > 1 else 0   # kept copies at every judged step
    every = math.gcd(max(val_every, 100), keep) if keep else max(val_every, 100)  # copies are made at saves
    overrides = CANDIDATES[name] + [f"train.val_every={val_every}", "train.progress=false",
                                    f"train.checkpoint_every={every}", f"train.keep_checkpoint_every={keep}",
                                    "train.num_workers=0", "train.device=cpu"] + list(extra)
    t0 = time.time()
    resume = (run_dir / "checkpoints" / "last.pt").exists()
    if no_train:  # evaluate the run as it stands (e.g. stopped early by the time budget)
        from fullformer.checkpoint import load_checkpoint

        done = int(load_checkpoint(run_dir, kind="vqudf")["step"])
        judge = [s for s in judge if s < done] + [done]
    else:
        train_vqudf("cpu-small", cache, run_dir, max_steps=steps, resume=resume, overrides=overrides)
    train_s = time.time() - t0
    series = far_series(run_dir)
    rows = []
    for at in judge:
        ckpt = run_dir if at == judge[-1] else step_checkpoint_path(run_dir, at)
        after = [r for s, r, _ in series if 0.1 * at < s <= at]
        upto = [x for x in series if x[0] <= at]
        recon = []
        for mid in test_ids:
            recon.append(reconstruct(ckpt, cache / f"{mid}.npz", out / "recon" / f"{name}@{at}" / f"{mid}.ply",
                                     n_points=recon_points, device="cpu", max_rounds=extract_rounds))
        cds = [r["chamfer"] for r in recon if r["chamfer"] == r["chamfer"]]
        ff = [r["far_field"] for r in recon if r.get("far_field")]
        dropped = [sum((r.get("extraction") or {}).get("dropped", {}).values()) for r in recon]
        rows.append({
            "candidate": name, "steps": at, "train_s": round(train_s * at / judge[-1], 1),
            "far_max_after_10pct": max(after) if after else None, "far_last": upto[-1][1] if upto else None,
            "far_share_last": upto[-1][2] if upto else None, "far_series": upto,
            "cd_median": statistics.median(cds) if cds else None, "cd_max": max(cds) if cds else None,
            "recon_far_rate_max": max(f["far_false_rate"] for f in ff) if ff else None,
            "recon_guard_dropped": sum(dropped), "n_test": len(recon),
            "pass": bool(after and max(after) <= FAR_LIMIT and cds and max(cds) <= CD_LIMIT),
        })
    return rows


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def print_table(rows: list[dict], header: dict) -> None:
    print(f"# far field: {header}")
    print(f"{'candidate':<18} {'steps':>6} {'train_s':>8} {'far_max>10%':>11} {'far_last':>9} {'far_share':>9} "
          f"{'CD_median':>10} {'CD_max':>10} {'rec_far':>8} {'dropped':>8} {'pass':>5}")
    for r in rows:
        print(f"{r['candidate']:<18} {r['steps']:>6} {r['train_s']:>8.1f} {_fmt(r['far_max_after_10pct'], '11.4%')} "
              f"{_fmt(r['far_last'], '9.4%')} {_fmt(r['far_share_last'], '9.2%')} {_fmt(r['cd_median'], '10.2e')} "
              f"{_fmt(r['cd_max'], '10.2e')} {_fmt(r['recon_far_rate_max'], '8.3%')} {r['recon_guard_dropped']:>8} "
              f"{r['pass']!s:>5}")
    for r in rows:
        print(f"{r['candidate']}: far_false_rate per validation: " +
              ", ".join(f"{s}:{x:.3%}" for s, x, _ in r["far_series"]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cars", type=int, default=480, help="synthetic cars generated (about half are curated)")
    ap.add_argument("--steps", type=int, default=21000, help="VQUDF step budget per candidate")
    ap.add_argument("--val-every", type=int, default=None, help="steps between validations (default steps/20)")
    ap.add_argument("--candidates", default="ndf,uniform10", help=f"comma list of {', '.join(CANDIDATES)}")
    ap.add_argument("--test-cars", type=int, default=24, help="test cars reconstructed per candidate")
    ap.add_argument("--recon-points", type=int, default=20000)
    ap.add_argument("--extract-rounds", type=int, default=20)
    ap.add_argument("--out", default="runs/farfield")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", dest="extra", action="append", default=[], metavar="KEY=VALUE",
                    help="extra VQUDF override for every candidate")
    ap.add_argument("--json", default=None, help="write the rows to this JSON file")
    ap.add_argument("--judge-at", default="", metavar="STEPS",
                    help="also judge the run at these steps (comma list; kept checkpoints), e.g. --steps 42000 "
                         "--judge-at 21000 gives the acceptance run and its 2x in one training")
    ap.add_argument("--no-train", action="store_true",
                    help="no training: evaluate the candidates' existing runs at their last checkpoint")
    ap.add_argument("--quick", action="store_true", help="20 cars, 30 steps, 1 car reconstructed (< 60 s on idle cores)")
    args = ap.parse_args()
    if args.quick:
        args.cars, args.steps, args.test_cars, args.recon_points, args.extract_rounds = 20, 30, 1, 4000, 4
        args.extra = args.extra + ["data.val_far_points=4000", "train.batch_size=2"]
        if args.out == "runs/farfield":
            args.out = "runs/farfield/quick"

    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("fullformer").setLevel(logging.WARNING)  # the loop logs every epoch at INFO
    out = Path(args.out)
    data = build_cache(out, args.cars, args.seed, progress=False, reuse=args.no_train,
                       prep_overrides=QUICK_PREP if args.quick else None)
    val_every = args.val_every or max(args.steps // 20, 10)
    # tiny sets (--quick) may have an empty test split: reconstruct val cars then (the header says which)
    recon_split = "test" if data["splits"]["test"] else "val"
    test_ids = data["splits"][recon_split][:args.test_cars]
    rows = []
    for name in args.candidates.split(","):
        if name not in CANDIDATES:
            raise SystemExit(f"unknown candidate {name!r} (known: {', '.join(CANDIDATES)})")
        rows += run_candidate(name, data["cache"], out, args.steps, val_every, test_ids, args.recon_points,
                              args.extract_rounds, args.extra, no_train=args.no_train,
                              judge_at=tuple(int(x) for x in args.judge_at.split(",") if x))
    header = {"cars": args.cars, "curated": data["n_curated"],
              **{k: len(v) for k, v in data["splits"].items()}, "steps": args.steps, "val_every": val_every,
              "reconstructed": f"{len(test_ids)} {recon_split}", "threads": args.threads, "prep_s": data["prep_s"]}
    print_table(rows, header)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"header": header, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
