"""Benchmark: does `fullformer complete` keep the hull and make an interior that belongs in it?

    python benchmarks/completion.py --quick                        # < 1 min: the pipeline, tiny sizes
    python benchmarks/completion.py --cars 40 --vqudf-minutes 10 --gpt-minutes 5 --work runs/bench_completion

Pipeline (real components throughout, on CPU unless ``--device cuda``): ``--cars`` synthetic cars, all with
cabins (:mod:`fullformer.synth`, the demo's schedule of body styles / glazed or open windows, interior forced
on) -> real preprocessing (cpu-small preset) -> hull inputs by THE interior definition
(:func:`fullformer.data.hulls.add_hull_inputs`) -> VQUDF (cpu-small, ``--vqudf-minutes``) -> tokens + hull
tokens -> the completion transformer and, as a reference, the unconditional GPT (cpu-small,
``--gpt-minutes`` each) on the same tokens. Split: 70 / 10 / 20 (train / val / test) by car index.

On the test cars (hulls whose interiors are known), with ``--completions`` completions per hull; every cloud
is a 2048-point farthest-point subset split into exterior / interior points. A decoded cloud is split by THE
interior definition applied to its dense cloud (``--points``, :func:`fullformer.metrics.interior.interior_mask`
with ``dense=``; right from ~32k points over a car, docs/metrics.md); a true car's points take the exact
per-face truth of the synthetic model (``model_normalized.truth.json``), or THE definition on its mesh where
there is no truth file. Chamfer: squared, sum of means, frame units^2, shown x 10^3.

* **hull kept**: CD(exterior part of a completion, the input hull's surface samples) next to CD(VQUDF's own
  reconstruction of the hull, the hull) -- goal: within 1.5x -- and CD(exterior of an unconditional sample,
  the hull) (what ignoring the hull gives).
* **interior made**: interior fraction of the completions vs the true cars'; interior MMD-CD / COV-CD of
  the completions' interiors (first completion per hull) against the true interiors, next to the interiors
  of unconditional samples and of the other test cars (leave-one-out) -- goal: MMD below both lines; and
  the paired CD (completion of hull t vs car t's interior) next to the same for a random other car and an
  unconditional sample. The **decoder limit** (each true car's own tokens decoded, with the same guard) is
  what a perfect completion transformer would reach through this frozen VQUDF.
* **diversity**: mean pairwise CD between the completions of one hull (whole clouds and interiors).

``--vqudf RUN --cache CACHE`` judges a VQUDF trained elsewhere (frozen; e.g. the far-field acceptance run of
``benchmarks/farfield.py``) on the cache it was trained on: the cache is linked into ``WORK/cache`` (entries
that get a hull input become new files, the original cache is not touched), its own split is kept (the test
hulls are cars the VQUDF never saw), and only the two transformers are trained.

    python benchmarks/completion.py --vqudf runs/farfield/accept/runs/uniform10 \
        --cache runs/farfield/accept/cache --gpt-minutes 20 --work runs/bench_completion_accept

Writes ``WORK/results.json`` and prints a markdown table. Stages resume when re-run with the same ``--work``;
``--only-decoder-limit`` adds just the decoder-limit line to an earlier evaluation (no transformer is loaded).
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from fullformer.checkpoint import load_checkpoint
from fullformer.complete import hull_box_test, hull_input
from fullformer.data.cache import entry_path, entry_status, list_entries, load_entry, save_entry, write_splits
from fullformer.data.hulls import add_hull_inputs, hull_tokens_dir, interior_faces_fn
from fullformer.data.preprocess import load_prep_config, preprocess_mesh, preset_tag
from fullformer.data.tokens import load_tokens
from fullformer.decode import decoded_field_options, dense_cloud, udf_of_codes
from fullformer.device import select_device
from fullformer.encode import encode_cache
from fullformer.fileio import write_json_atomic
from fullformer.generate import generate
from fullformer.geometry.interior import InteriorParams, interior_face_mask
from fullformer.geometry.sampling import EVAL_CLOUD_POINTS, SurfaceSampler, fps_subset, resample_cloud
from fullformer.geometry.udf import MeshDistance
from fullformer.meshio import file_sha256, load_mesh
from fullformer.metrics.chamfer import chamfer_distance, pairwise_chamfer, self_pairwise_chamfer
from fullformer.metrics.generation import coverage, mmd
from fullformer.metrics.interior import interior_mask
from fullformer.runs import load_run
from fullformer.synth import car_schedule, make_car, model_id
from fullformer.synth.truth import SynthTruth
from fullformer.synth.writer import write_model
from fullformer.train.completion_task import train_completion
from fullformer.train.transformer_task import train_transformer
from fullformer.train.vqudf_task import train_vqudf

SYNSET = "02958343"
EMPTY_CLOUDS: list = []  # (what, index) of decoded fields without an extractable surface (stand-in point used)


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def make_cars(root: Path, n: int, seed: int) -> list[str]:
    """``n`` synthetic cars with cabins written ShapeNet-style under ``root``; returns their ids."""

    ids = []
    for i in range(n):
        mid = model_id(seed, "car", i)
        if not (root / SYNSET / mid / "models" / "model_normalized.obj").is_file():
            o = dict(car_schedule(seed, i), has_interior=True)
            write_model(root, SYNSET, mid, make_car(np.random.default_rng([int(seed), 1, i]), **o))
        ids.append(mid)
    return ids


def prep_cars(root: Path, cache: Path, ids: list[str], overrides: list[str], seed: int) -> None:

    cfg = load_prep_config("cpu-small", overrides)
    for mid in ids:
        path = root / SYNSET / mid / "models" / "model_normalized.obj"
        if entry_status(entry_path(cache, mid), file_sha256(path), preset_tag(cfg), seed) != "valid":
            save_entry(entry_path(cache, mid), preprocess_mesh(path, cfg, seed=seed, model_id=mid, n_threads=0))
    n = len(ids)
    n_test, n_val = max(1, round(0.2 * n)), max(1, round(0.1 * n))
    write_splits(cache, {"train": ids[:n - n_test - n_val], "val": ids[n - n_test - n_val:n - n_test],
                         "test": ids[n - n_test:]})


def link_cache(src: Path, dst: Path) -> list[str]:
    """Hard-link (copy where linking fails) the ``.npz`` entries and ``splits.json`` of ``src`` into ``dst``
    -> the entry ids. Entries are rewritten by temp file + rename, so a rewrite in ``dst`` never reaches ``src``."""


    if not src.is_dir():
        raise SystemExit(f"--cache {src}: not a folder")
    dst.mkdir(parents=True, exist_ok=True)
    for path in sorted(src.iterdir()):
        if path.suffix in (".npz", ".json") and not path.name.startswith(".") and not (dst / path.name).exists():
            try:
                os.link(path, dst / path.name)
            except OSError:
                shutil.copy2(path, dst / path.name)
    return [p.stem for p in list_entries(dst)]


def _cloud(vqudf, codes, n_points: int, seed: int, i: int, dev, extract: dict | None = None, inside=None,
           split: bool = True):
    """(K^3,) codes -> (2048-point FPS subset (2048, 3) of the decoded dense cloud, its interior mask (2048,)
    bool by THE interior definition on the dense cloud). Decoded as `sample` and `complete` decode
    (:mod:`fullformer.decode`); ``inside``: the hull-box test of :func:`fullformer.complete.hull_box_test`, as
    `fullformer complete` applies it; None: the frame. ``split=False``: the subset alone (no mask needed)."""

    extract = dict(extract or {})
    attempts = extract.pop("attempts", 4)
    method = extract.pop("method", "even")
    points = dense_cloud(udf_of_codes(vqudf, np.asarray(codes), dev), n_points, seed, i, dev, method,
                         decoded_field_options(method, extract), inside=inside, attempts=attempts).points
    if len(points) == 0:  # an untrained field can have no surface: a single point at the centre stands in
        EMPTY_CLOUDS.append(i)
        points = np.zeros((1, 3), np.float32)
    fps = fps_subset(points, EVAL_CLOUD_POINTS).astype(np.float32)
    return (fps, interior_mask(fps, dense=points)) if split else fps


TRUTH_LABELS: dict = {}  # how the true cars' points were labelled: "per-face truth" / "mesh rule" -> count


def _true_clouds(cache: Path, mid: str, seed: int, interior_params):
    """-> ((true car 2048 FPS (frame), its interior mask: exact per-face truth, else THE definition on the
    mesh), hull surface samples 2048 (frame)) of one test car."""

    entry = load_entry(entry_path(cache, mid))
    mesh = load_mesh(entry.meta["source_path"])
    v = entry.transform.to_frame(mesh.vertices)
    f = np.asarray(mesh.faces)
    interior = interior_face_mask(v, f, interior_params)
    hull = SurfaceSampler(v, f[~interior]).sample(2048, np.random.default_rng([seed, 3])).astype(np.float32)
    car = np.asarray(entry.surface_fps, np.float32)
    try:
        mask, how = SynthTruth(entry.meta["source_path"], entry.transform).nearest_face_interior(car), "per-face truth"
    except (OSError, ValueError):  # not a synthetic model: THE definition on its faces, nearest face per point
        mask, how = interior[MeshDistance(v, f, n_threads=1).closest_triangle(car.astype(np.float64))], "mesh rule"
    TRUTH_LABELS[how] = TRUTH_LABELS.get(how, 0) + 1
    return (car, mask), hull


def _fixed(points, n, seed):

    return resample_cloud(points, n, np.random.default_rng(seed)) if len(points) else np.zeros((n, 3), np.float32)


def evaluate(work: Path, n_completions: int, n_points: int, seed: int, dev, interior_params, n_interior: int = 512,
             extract: dict | None = None, max_hulls: int = 0, vqudf_run: Path | None = None,
             only_decoder_limit: bool = False, gpt_run: Path | None = None) -> dict:
    """Decode, split and score everything on the test hulls (see :func:`score`); ``only_decoder_limit``: only
    the true cars' own tokens decoded -> :func:`decoder_limit_scores` (no transformer is loaded)."""


    vqudf = load_run(vqudf_run or work / "vqudf", "vqudf", dev).model
    if not only_decoder_limit:
        comp = load_run(work / "completion", "completion", dev).model
        gpt = load_run(gpt_run or work / "gpt", "gpt", dev).model
    full = load_tokens(work / "tokens", splits=("test",))["test"]
    hull = load_tokens(hull_tokens_dir(work / "tokens"), splits=("test",))["test"]
    ids = [m for m in hull.ids if m in full.ids][:max_hulls or None]
    T = len(ids)
    _log(f"decoding the true tokens of {T} test cars (the decoder limit)" if only_decoder_limit else
         f"evaluating {T} test hulls x {n_completions} completions, {T} unconditional samples")
    truth, hulls, recon, comps, unc, full_recon = [], [], [], [], [], []
    for t, mid in enumerate(ids):
        car, h = _true_clouds(work / "cache", mid, seed, interior_params)
        truth.append(car)
        hulls.append(h)
        hcodes = torch.as_tensor(hull.sequences[hull.ids.index(mid)]).reshape(1, -1)
        # what knows the hull is kept inside its box, as `fullformer complete` does; unconditional samples are not
        in_box = hull_box_test(hull_input(entry_path(work / "cache", mid), int(vqudf.input_resolution), 0)[0])
        # the decoder's limit: the true car's own tokens decoded (what a perfect completion would give)
        fcodes = torch.as_tensor(full.sequences[full.ids.index(mid)])
        full_recon.append(_cloud(vqudf, fcodes, n_points, seed, 30_000 + t, dev, extract, inside=in_box))
        if only_decoder_limit:
            continue
        recon.append(_cloud(vqudf, hcodes[0], n_points, seed, 10_000 + t, dev, extract, inside=in_box, split=False))
        codes = generate(comp.bind(hcodes.to(dev)), n_completions, seed=seed + t)
        comps.append([_cloud(vqudf, codes[j], n_points, seed, 100 * t + j, dev, extract, inside=in_box)
                      for j in range(n_completions)])
        _log(f"  hull {t + 1}/{T} done")
    if only_decoder_limit:
        # 2048-point clouds and their interior masks, to re-score without decoding
        np.savez_compressed(work / "decoder_limit_clouds.npz", ids=np.array(ids),
                            truth=np.stack([c for c, _ in truth]), truth_interior=np.stack([m for _, m in truth]),
                            decoded=np.stack([c for c, _ in full_recon]),
                            decoded_interior=np.stack([m for _, m in full_recon]))
        return {"n_test_hulls": T, **decoder_limit_scores(truth, full_recon, n_interior)}
    ucodes = generate(gpt, T, seed=seed + 999)
    unc = [_cloud(vqudf, ucodes[j], n_points, seed, 20_000 + j, dev, extract) for j in range(T)]
    return score(truth, hulls, recon, comps, unc, n_interior, full_recon=full_recon)


def _split_parts(cloud):
    """(points (P, 3), interior mask (P,) bool) -> (exterior points, interior points, interior fraction).
    The masks come from where each cloud was made (:func:`_cloud`, :func:`_true_clouds`): a 2048-point
    subset is too sparse to be split on its own (docs/metrics.md)."""

    points, m = cloud
    m = np.asarray(m, bool)
    return points[~m] if (~m).any() else points, points[m], float(m.mean())



def decoder_limit_scores(truth, full_recon, n_interior: int = 512) -> dict:
    """What the frozen decoder allows (no completion can beat its own reconstruction of the true car): the
    interior MMD / COV / paired CD / fraction of ``full_recon`` (T clouds decoded from the true cars' tokens)
    against the true interiors, resampled exactly as :func:`score` resamples them."""

    true_int = np.stack([_fixed(_split_parts(c)[1], n_interior, t) for t, c in enumerate(truth)])
    fr_split = [_split_parts(c) for c in full_recon]
    fr_int = np.stack([_fixed(s[1], n_interior, t) for t, s in enumerate(fr_split)])
    d_fr = pairwise_chamfer(fr_int, true_int)
    r = {"interior_mmd_vqudf_recon_full": mmd(d_fr), "interior_cov_vqudf_recon_full": coverage(d_fr),
         "interior_paired_cd_vqudf_recon_full": float(np.mean(np.diag(d_fr))),
         "interior_fraction_vqudf_recon_full": float(np.mean([s[2] for s in fr_split]))}
    # the "other test cars" line through the same decoder (like for like with completions): every true
    # interior against the nearest OTHER car's decoded interior
    if len(truth) > 1:
        loo = d_fr.copy()
        np.fill_diagonal(loo, np.inf)
        r["interior_mmd_other_cars_decoded"] = float(loo.min(axis=0).mean())
    return r


def score(truth, hulls, recon, comps, unc, n_interior: int = 512, full_recon=None) -> dict:
    """The metrics from clouds: truth / unc: T (points (P, 3), interior mask (P,)) pairs; hulls / recon: T
    clouds (P, 3); comps: T lists of pairs; full_recon (optional): T pairs decoded from
    the true cars' own tokens (the decoder's limit line)."""

    T, n_completions = len(truth), len(comps[0])
    split = _split_parts
    tr_split = [split(c) for c in truth]
    co_split = [[split(c) for c in cs] for cs in comps]
    un_split = [split(c) for c in unc]
    r = {"n_test_hulls": T, "n_completions": n_completions}
    # hull kept
    r["hull_cd_completion"] = float(np.mean([chamfer_distance(s[0], hulls[t]) for t in range(T) for s in co_split[t]]))
    r["hull_cd_vqudf_recon"] = float(np.mean([chamfer_distance(recon[t], hulls[t]) for t in range(T)]))
    r["hull_cd_unconditional"] = float(np.mean([chamfer_distance(un_split[t][0], hulls[t]) for t in range(T)]))
    r["hull_cd_true_car_exterior"] = float(np.mean([chamfer_distance(tr_split[t][0], hulls[t]) for t in range(T)]))
    r["hull_ratio_vs_vqudf"] = r["hull_cd_completion"] / r["hull_cd_vqudf_recon"]
    # interior made
    r["interior_fraction_completion"] = float(np.mean([s[2] for cs in co_split for s in cs]))
    r["interior_fraction_true"] = float(np.mean([s[2] for s in tr_split]))
    r["interior_fraction_unconditional"] = float(np.mean([s[2] for s in un_split]))
    r["interior_fraction_abs_error"] = float(np.mean([abs(np.mean([s[2] for s in co_split[t]]) - tr_split[t][2])
                                                      for t in range(T)]))
    true_int = np.stack([_fixed(s[1], n_interior, t) for t, s in enumerate(tr_split)])
    comp_int = np.stack([_fixed(co_split[t][0][1], n_interior, t) for t in range(T)])
    unc_int = np.stack([_fixed(s[1], n_interior, t) for t, s in enumerate(un_split)])
    d_cr, d_ur = pairwise_chamfer(comp_int, true_int), pairwise_chamfer(unc_int, true_int)
    d_rr = self_pairwise_chamfer(true_int)
    np.fill_diagonal(d_rr, np.inf)  # other test cars: leave the car itself out
    r["interior_mmd_completion"], r["interior_cov_completion"] = mmd(d_cr), coverage(d_cr)
    r["interior_mmd_unconditional"], r["interior_cov_unconditional"] = mmd(d_ur), coverage(d_ur)
    r["interior_mmd_other_cars"] = float(d_rr.min(axis=0).mean()) if T > 1 else float("nan")
    r["interior_cov_other_cars"] = float(len(np.unique(d_rr.argmin(axis=1))) / T) if T > 1 else float("nan")
    other = np.roll(np.arange(T), 1)  # a fixed derangement: car t is compared with car t-1
    r["interior_paired_cd_completion"] = float(np.mean(np.diag(d_cr)))
    r["interior_paired_cd_other_car"] = float(np.mean([d_rr[other[t], t] for t in range(T)])) if T > 1 else float("nan")
    r["interior_paired_cd_unconditional"] = float(np.mean(np.diag(d_ur)))
    if full_recon is not None:
        r.update(decoder_limit_scores(truth, full_recon, n_interior))
    # diversity
    if n_completions > 1:
        r["diversity_cd_whole"] = float(np.mean([
            self_pairwise_chamfer(np.stack([c for c, _ in cs]))[np.triu_indices(len(cs), 1)].mean()
            for cs in comps]))
        r["diversity_cd_interior"] = float(np.mean([
            self_pairwise_chamfer(np.stack([_fixed(s[1], n_interior, j) for j, s in enumerate(ss)]))[
                np.triu_indices(len(ss), 1)].mean() for ss in co_split]))
    r["goal_hull_within_1.5x"] = bool(r["hull_ratio_vs_vqudf"] <= 1.5)
    r["goal_interior_mmd_below_both_lines"] = bool(r["interior_mmd_completion"] < min(
        r["interior_mmd_unconditional"], r["interior_mmd_other_cars"]))
    return r


def format_table(r: dict) -> str:
    s = 1e3

    def f(k, scale=s, d=2):
        v = r.get(k)
        return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v * scale:.{d}f}"

    rows = [
        "| measure | completion | reference lines |",
        "|---|---|---|",
        f"| hull CD x1e3 (exterior part vs input hull) | {f('hull_cd_completion')} | VQUDF recon of the hull "
        f"{f('hull_cd_vqudf_recon')} (ratio {r['hull_ratio_vs_vqudf']:.2f}, goal <= 1.5); unconditional "
        f"{f('hull_cd_unconditional')}; true car {f('hull_cd_true_car_exterior')} |",
        f"| interior fraction | {f('interior_fraction_completion', 1, 3)} (abs err per hull "
        f"{f('interior_fraction_abs_error', 1, 3)}) | true cars {f('interior_fraction_true', 1, 3)}; "
        f"unconditional {f('interior_fraction_unconditional', 1, 3)}; decoder limit "
        f"{f('interior_fraction_vqudf_recon_full', 1, 3)} |",
        f"| interior MMD-CD x1e3 | {f('interior_mmd_completion')} | unconditional "
        f"{f('interior_mmd_unconditional')}; other test cars {f('interior_mmd_other_cars')} (decoded: "
        f"{f('interior_mmd_other_cars_decoded')}); decoder limit (true car's tokens decoded) "
        f"{f('interior_mmd_vqudf_recon_full')} |",
        f"| interior COV-CD | {f('interior_cov_completion', 1, 2)} | unconditional "
        f"{f('interior_cov_unconditional', 1, 2)}; other test cars {f('interior_cov_other_cars', 1, 2)}; "
        f"decoder limit {f('interior_cov_vqudf_recon_full', 1, 2)} |",
        f"| paired interior CD x1e3 (hull t -> car t) | {f('interior_paired_cd_completion')} | other car "
        f"{f('interior_paired_cd_other_car')}; unconditional {f('interior_paired_cd_unconditional')}; decoder "
        f"limit {f('interior_paired_cd_vqudf_recon_full')} |",
        f"| diversity CD x1e3 (pairs of completions of one hull) | whole {f('diversity_cd_whole')}, interior "
        f"{f('diversity_cd_interior')} | |",
    ]
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes: the pipeline in < 1 min")
    ap.add_argument("--cars", type=int, default=40)
    ap.add_argument("--vqudf-minutes", type=float, default=10.0)
    ap.add_argument("--gpt-minutes", type=float, default=5.0, help="each: completion and unconditional GPT")
    ap.add_argument("--completions", type=int, default=4, help="per test hull")
    ap.add_argument("--points", type=int, default=32_768,
                    help="dense cloud size: split by THE interior definition, then cut to the 2048 FPS subset")
    ap.add_argument("--work", type=Path, default=None, help="work folder (default: a temp dir); stages resume")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--interior-resolution", type=int, default=None,
                    help="THE interior definition's grid (hull inputs and the test hulls; default: its own)")
    ap.add_argument("--prep-queries", type=int, default=20000, help="UDF queries per sigma (cpu-small: 20000)")
    ap.add_argument("--max-rounds", type=int, default=10, help="cap on extraction rounds per cloud")
    ap.add_argument("--test-hulls", type=int, default=0, help="evaluate only the first N test hulls (0: all)")
    ap.add_argument("--attempts", type=int, default=2, help="extraction attempts per cloud (top-ups after frame drops)")
    ap.add_argument("--vqudf", type=Path, default=None, metavar="RUN",
                    help="a trained VQUDF run (or .pt) to use frozen instead of synthetic cars + a new VQUDF; needs --cache")
    ap.add_argument("--cache", type=Path, default=None, help="with --vqudf: the cache that VQUDF was trained on")
    ap.add_argument("--gpt", type=Path, default=None, metavar="RUN",
                    help="with --vqudf: an unconditional transformer trained on that VQUDF's tokens (not retrained)")
    ap.add_argument("--only-decoder-limit", action="store_true",
                    help="add only the decoder-limit line (true cars' tokens decoded) to WORK/results.json")
    a = ap.parse_args(argv)
    if a.gpt is not None and a.vqudf is None:
        ap.error("--gpt needs --vqudf (the transformer was trained on that VQUDF's tokens)")
    if (a.vqudf is None) != (a.cache is None):
        ap.error("--vqudf and --cache go together (the VQUDF run and the cache it was trained on)")
    if a.only_decoder_limit and not (a.work and (a.work / "results.json").is_file()):
        ap.error("--only-decoder-limit adds to an earlier evaluation: give its --work (WORK/results.json)")


    logging.basicConfig(level=logging.WARNING)
    t0 = time.time()
    quiet = ["train.progress=false", f"train.device={a.device}"]
    if a.quick:
        n_cars, prep_over = 8, ["n_boundary_per_sigma=2000", "n_uniform=600", "n_surface_points=4096"]
        # a slim VQUDF overfitting the few cars, so its field has a surface to extract after 30 steps
        vq = dict(max_steps=30, overrides=quiet + [
            "train.val_every=0", "train.checkpoint_every=0", "data.n_points=512", "data.val_far_points=500",
            "train.batch_size=4", "train.lr=3e-3", "model.encoder.channels=[4,8,8,8,8,8]", "model.decoder.hidden=[64,64]"])
        small = ["model.n_layer=1", "model.n_embd=32", "model.n_head=2", "train.batch_size=2", "train.val_every=0",
                 "train.checkpoint_every=0"]
        gp = dict(max_steps=4, overrides=quiet + small)
        cp = dict(max_steps=4, overrides=quiet + small + ["model.n_encoder_layer=1"])
        n_comp, n_points, iparams = 2, 1000, InteriorParams(resolution=64)
        extract = {"max_rounds": 2, "attempts": 1}
    else:
        n_cars, prep_over = a.cars, [f"n_boundary_per_sigma={a.prep_queries}"]
        vq = dict(max_minutes=a.vqudf_minutes, overrides=quiet + ["train.max_steps=100000"])
        gp = dict(max_minutes=a.gpt_minutes, overrides=quiet + ["train.max_steps=100000"])
        cp = dict(gp)
        n_comp, n_points, iparams = a.completions, a.points, InteriorParams(**({} if a.interior_resolution is None else {"resolution": a.interior_resolution}))
        extract = {"max_rounds": a.max_rounds, "attempts": a.attempts}
    tmp = None
    if a.work is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_completion_")
        a.work = Path(tmp.name)
    work = a.work
    work.mkdir(parents=True, exist_ok=True)
    dev = select_device(a.device)
    timings = {}

    def stage(name, done: bool, fn):
        t = time.time()
        if done:
            _log(f"{name}: done before, kept")
        else:
            _log(f"{name} ...")
            fn()
        timings[name] = round(time.time() - t, 1)

    ids = []
    if a.vqudf is not None:  # a VQUDF trained elsewhere, on its own cache and split
        stage("link cache", False, lambda: ids.extend(link_cache(a.cache, work / "cache")))
        n_cars = len(ids)
    else:
        stage("synth cars", False, lambda: ids.extend(make_cars(work / "synth", n_cars, a.seed)))
        stage("preprocess", False, lambda: prep_cars(work / "synth", work / "cache", ids, prep_over, a.seed))
    vq_run = a.vqudf if a.vqudf is not None else work / "vqudf"
    hs = {}
    stage("hull inputs", False, lambda: hs.update(add_hull_inputs(work / "cache", mask_fn=interior_faces_fn(iparams),
                                                                  progress=False)))
    _log(f"  hulls: {len(hs.get('added', [])) + len(hs.get('kept', []))} pairs, "
         f"{len(hs.get('no_interior', []))} without interior, {len(hs.get('failures', []))} failures")
    stage("train vqudf", a.vqudf is not None or (work / "vqudf" / "checkpoints" / "last.pt").is_file(),
          lambda: train_vqudf("cpu-small", work / "cache", work / "vqudf", **vq))
    stage("encode", False, lambda: encode_cache(vq_run, work / "cache", work / "tokens", device=a.device,
                                                progress=False))
    stage("train completion", (work / "completion" / "checkpoints" / "last.pt").is_file(),
          lambda: train_completion("cpu-small", work / "tokens", work / "completion", vqudf_run=vq_run, **cp))
    gpt_run = a.gpt if a.gpt is not None else work / "gpt"
    stage("train gpt", a.gpt is not None or (work / "gpt" / "checkpoints" / "last.pt").is_file(),
          lambda: train_transformer("cpu-small", work / "tokens", work / "gpt", **gp))
    if a.only_decoder_limit:  # add the decoder-limit line to an evaluation made before it existed
        res = json.loads((work / "results.json").read_text())
        stage("decoder limit", False, lambda: res.update(evaluate(
            work, n_comp, n_points, a.seed, dev, iparams, extract=extract, max_hulls=a.test_hulls, vqudf_run=vq_run,
            only_decoder_limit=True)))
        res.setdefault("seconds", {})["decoder limit"] = timings["decoder limit"]
        write_json_atomic(work / "results.json", res)
        print(format_table(res))
        return 0
    res = {}
    stage("evaluate", False, lambda: res.update(evaluate(work, n_comp, n_points, a.seed, dev, iparams, extract=extract,
                                                             max_hulls=a.test_hulls, vqudf_run=vq_run,
                                                             gpt_run=gpt_run)))
    res.update(empty_clouds=len(EMPTY_CLOUDS), cars=n_cars, quick=a.quick, seconds=timings, total_seconds=round(time.time() - t0, 1),
               work=str(work), device=str(dev), truth_labels=dict(TRUTH_LABELS), points=n_points)

    res["vqudf_run"], res["vqudf_step"] = str(vq_run), int(load_checkpoint(vq_run, kind="vqudf")["step"])
    for run, folder in (("vqudf", Path(vq_run)), ("completion", work / "completion"), ("gpt", Path(gpt_run))):
        p = (folder if folder.is_dir() else folder.parent.parent) / "summary.json"
        if p.is_file():
            s = json.loads(p.read_text())
            res[f"{run}_training"] = {k: s.get(k) for k in ("steps", "final_train_loss", "final_val_loss", "wall_s")}
    write_json_atomic(work / "results.json", res)
    print(f"\ncompletion benchmark: {n_cars} synthetic cars with cabins, {res['n_test_hulls']} test hulls x "
          f"{n_comp} completions, device {dev}, {res['total_seconds']} s\n")
    print(format_table(res))
    print("\ntraining: " + "; ".join(f"{k}: {v}" for k, v in res.items() if k.endswith("_training")))
    print(f"stage seconds: {timings}")
    print(f"goals: hull CD within 1.5x VQUDF's: {res['goal_hull_within_1.5x']}; interior MMD below both lines: "
          f"{res['goal_interior_mmd_below_both_lines']}")
    if EMPTY_CLOUDS:
        print(f"WARNING: {len(EMPTY_CLOUDS)} decoded clouds had no extractable surface (a stand-in point was used): "
              "the VQUDF / transformers are too little trained for these numbers to mean anything")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
