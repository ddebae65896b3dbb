"""Generation quality you can measure without a GPU, with reference lines measured in the same run.

    python benchmarks/quality.py --out runs/quality                 # 1280 synthetic cars, ~75 min (cpu-fsq-up-long)
    python benchmarks/quality.py --out runs/quality --minutes 180   # scale the training budget
    python benchmarks/quality.py --out runs/quality --device cuda   # the same on a GPU
    python benchmarks/quality.py --quick                            # a tiny smoke run (minutes; numbers mean little)

What it does (every stage resumes like the demo: re-run the same command after an interruption):

1. the demo's pipeline on a larger synthetic Full-Cars-like set: synth (cabins of many kinds) -> Blender filter
   -> split -> publish -> prep -> train VQUDF -> encode;
2. transformer training in ``--curve-points`` segments; after each, ``n_test`` samples are drawn and scored
   (the learning curve: 1-NNA-CD and COV-CD against the test split);
3. samples for 3 seeds (``n_test`` each), scored against the test split: MMD-CD, COV-CD, 1-NNA-CD, JSD
   (+ exact EMD on the first seed's samples, all 64 x 64 shapes at 512 points), mean and std over seeds;
   interior fraction of samples vs the data's;
4. VQUDF reconstruction of the test split: Chamfer, F-score at 1% of the bbox diagonal, recall of interior parts;
5. reference lines, scored the same way against the same test split:
   - ``data``: training shapes as if generated (what a perfect generator reaches),
   - ``reconstructions``: VQUDF reconstructions of training shapes (what the decoder allows),
   - ``unigram``: a floor -- every token drawn independently from its position's code frequencies in the
     training tokens (the average shape, no correlations), decoded like a sample;
6. ``OUT/quality/REPORT.md`` + ``quality.json`` + pictures (learning curve, ``samples.png``: samples next to
   training shapes). Samples get no per-shape previews (hundreds of them); `fullformer sample` makes those.

The data is fixed by ``--cars``/``--seed``; it is not tuned to the model. Numbers on synthetic data with CPU-sized
models show whether the pipeline learns a distribution, not the paper's quality.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

if __name__ == "__main__" and sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)  # benchmarks/ must not shadow the project's packages

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from fullformer.config import load_config
from fullformer.data.cache import entry_path, load_entry, read_splits
from fullformer.data.tokens import load_tokens
from fullformer.decode import decode_codes, read_record, shape_done, write_shape
from fullformer.demo import DemoConfig, DemoPaths, pipeline_stages, run_stages
from fullformer.fileio import atomic_path, write_json_atomic, write_text_atomic
from fullformer.lines import decoder_cloud, extraction_cloud, score_cloud, uniform_cloud, unigram_sequences
from fullformer.meshio import read_points
from fullformer.metrics.cloudsets import load_cloud_set
from fullformer.metrics.evaluate import evaluate
from fullformer.provenance import provenance
from fullformer.render import render_side_by_side
from fullformer.runs import GPTConfig, VQUDFConfig, load_run
from fullformer.sample import sample_shapes
from fullformer.synth.truth import SynthTruth, synth_obj_path
from fullformer.train.runlog import late_validation_max
from fullformer.train.transformer_task import train_transformer
from fullformer.weights import make_release

logger = logging.getLogger("quality")

SYNSET = "02958343"
# reconstructions are scored per shape at 20000 points: 4096 cap even a perfect sample at F@1% 0.73 (20000: 0.98)
DENSE_POINTS = 20_000
SAMPLE_POINTS = 32_768   # the dense cloud of each sample (and decoded line), see quality_config
# Clouds read by the CD metrics alone (the learning curve's earlier segments, the unigram floor) are extracted
# at CD_POINTS: the metrics read a 2048-point farthest-point subset, and only the interior split needs 32768
CD_POINTS = 8192
SAMPLING_SEEDS = (0, 1, 2)
# Exact EMD (POT's network simplex) on all 64 x 64 shapes at 512 points: 8128 pairs of ~0.02 s, 1.4 min on
# 2 cores; at 2048 points ~0.5 s a pair, 34 min (docs/metrics.md, "EMD")
EMD_SHAPES, EMD_POINTS = 64, 512
QUALITY_VQUDF = "cpu-fsq-up-long"   # the default VQUDF preset (--vqudf-config picks another)


def quality_config(minutes: float, cars: int, seed: int, quick: bool):
    """The demo config sized for the benchmark (about ``minutes`` of training on 2 cores, 2/3 VQUDF)."""

    cfg = load_config(DemoConfig, "default")
    # Samples of SAMPLE_POINTS: the interior split of a cloud (THE interior definition on a disk splat) is
    # right from about 32k points over a car and not below 16k (docs/metrics.md), and every sample is split
    # on its own dense cloud. The report decodes ~450 clouds (3 curve points + 2 more seeds + 64
    # reconstructions + 2 decoded lines); `even` extraction: ~0.9 s fixed + ~38 us per point on 2 idle cores.
    # the VQUDF: cpu-small + FSQ + the decoder upsampler (the lever runs' choice, docs/vqudf_levers.md)
    cfg = replace(cfg, seed=seed, n_cars=cars, vqudf_minutes=minutes * 2 / 3, gpt_minutes=minutes / 3,
                  vqudf_preset=QUALITY_VQUDF,
                  n_reconstructions=0, n_samples=0, sample_points=SAMPLE_POINTS, extract_max_rounds=20)
    if quick:
        cfg = replace(cfg, filter_points=3000, vqudf_max_steps=60, gpt_max_steps=60, sample_points=3000,
                      extract_max_rounds=6)
    return cfg


# --- helpers ------------------------------------------------------------------------------------------------

def _write_clouds(folder: Path, clouds: list[np.ndarray]) -> None:
    """Write each cloud as ``shape_XXX`` (:func:`fullformer.decode.write_shape`: points, points_2048) -- the
    layout `evaluate` reads; empty clouds are left out."""
    for i, pts in enumerate(clouds):
        if len(pts):
            write_shape(folder, f"shape_{i:03d}", pts, record={"index": i})


def _score(generated: Path, cache: Path, out: Path, n_points: int, interior: bool = True) -> dict:
    """`evaluate` of one generated set against the test split. Every set of one run shares one metric cache
    (``quality/.metric_cache``: the test split's interior split and reference-reference block are computed
    once per run, not once per set); ``interior=False`` skips the interior metrics."""
    res = evaluate(generated, cache, out, frame="none", n_points=n_points, split="test", progress=False,
                   interior=interior, cache_dir=_metric_cache(out))
    return {k: float(v) for k, v in res["metrics"].items() if isinstance(v, (int, float))}


def _metric_cache(out: Path) -> Path:
    """``OUT/quality/.metric_cache`` for any report folder under ``OUT/quality``."""
    out = Path(out).resolve()
    q = next((p for p in (out, *out.parents) if p.name == "quality"), out.parent)
    return q / ".metric_cache"


def score_emd_subset(generated: Path, reference: Path, out: Path, split: str | None = "test",
                     n_shapes: int = EMD_SHAPES, n_points: int = EMD_POINTS) -> dict:
    """MMD / COV / 1-NNA with the exact EMD on the first ``n_shapes`` generated clouds against the first
    ``n_shapes`` reference shapes (of ``split`` when ``reference`` is a cache), each resampled to ``n_points``
    -> {"MMD-EMD", ...} + the sizes."""

    out.mkdir(parents=True, exist_ok=True)
    sets, sizes = {}, {}
    for name, src, src_split in (("generated", generated, None), ("reference", reference, split)):
        clouds = load_cloud_set(src, n_points=n_points, seed=0, split=src_split)["clouds"][:n_shapes]
        sets[name], sizes[name] = out / f"{name}_subset.npy", len(clouds)
        np.save(sets[name], np.asarray(clouds, np.float32))
    res = evaluate(sets["generated"], sets["reference"], out, frame="none", n_points=n_points, emd=True,
                   emd_method="exact", interior=False, cache_dir=False, progress=False)
    scores = {k: float(v) for k, v in res["metrics"].items() if "EMD" in k and isinstance(v, (int, float))}
    return {**scores, "emd_shapes": sizes["generated"], "emd_points": n_points}


# --- stages -------------------------------------------------------------------------------------------------

def _test_ids(cache: Path) -> list[str]:

    return read_splits(cache)["test"]


def _train_ids(cache: Path, n: int, seed: int) -> list[str]:

    train = sorted(read_splits(cache)["train"])
    return [train[i] for i in np.random.default_rng(seed).permutation(len(train))[:n]]


def stage_curve(cfg, paths, q: Path, segments: int, n_points_eval: int) -> dict:
    """Transformer training in segments, sampling + scoring after each (the learning curve)."""

    n_test = len(_test_ids(paths.cache))
    rows = []
    steps_cap = cfg.gpt_max_steps
    for k in range(1, segments + 1):
        seg = q / "curve" / f"segment_{k}"
        marker, trained = seg / "scores.json", seg / "trained.json"
        if marker.exists():
            rows.append(json.loads(marker.read_text()))
            continue
        t_train = time.time()
        if trained.exists():  # interrupted while sampling: this segment's minutes were spent, do not train again
            summary = json.loads(trained.read_text())
        else:
            summary = train_transformer(cfg.gpt_preset, paths.tokens, paths.gpt, resume=True,
                                        max_minutes=cfg.gpt_minutes / segments, overrides=cfg.gpt_overrides,
                                        max_steps=min(steps_cap, (steps_cap // segments) * k)
                                        if steps_cap < 100_000 else None)
            summary = dict(summary, train_seconds=round(time.time() - t_train, 2))
            write_json_atomic(trained, summary)
        t_eval = time.time()
        # the curve reads CD metrics only: earlier segments are extracted at CD_POINTS; the last segment's
        # samples are the generation stage's seed 0 (full size), whose full scores (interior metrics too) are
        # kept here and reused there
        last = k == segments
        n_points = cfg.sample_points if last else min(CD_POINTS, cfg.sample_points)
        sample_shapes(paths.vqudf, paths.gpt, n_test, seg / "samples", seed=0, n_points=n_points,
                      progress=False, extract_options={"max_rounds": cfg.extract_max_rounds},
                      preview_engine="none")  # hundreds of samples: one grid picture in the report instead
        scores = _score(seg / "samples", paths.cache, seg / "report", n_points_eval, interior=last)
        row = {"segment": k, "step": int(summary.get("steps", 0)), "points": n_points,
               "1-NNA-CD": scores.get("1-NNA-CD"),
               "COV-CD": scores.get("COV-CD"), "MMD-CD": scores.get("MMD-CD"),
               "train_seconds": summary.get("train_seconds"), "eval_seconds": round(time.time() - t_eval, 2),
               **({"scores": scores} if last else {})}
        write_json_atomic(marker, row)
        rows.append(row)
    return {"curve": rows}


def stage_generation(cfg, paths, q: Path, n_points_eval: int, seed0_samples: Path | None = None) -> dict:
    """Samples for 3 seeds, each scored against the test split. ``seed0_samples``: the last curve segment's
    samples (the final checkpoint, seed 0: the same shapes this stage would draw), reused instead of redrawn."""

    n_test = len(_test_ids(paths.cache))
    per_seed, folders = {}, {}
    for s in SAMPLING_SEEDS:
        folder = q / "generation" / f"seed_{s}"
        samples = seed0_samples if (s == 0 and seed0_samples is not None) else folder / "samples"
        sample_shapes(paths.vqudf, paths.gpt, n_test, samples, seed=s, n_points=cfg.sample_points,
                      progress=False, extract_options={"max_rounds": cfg.extract_max_rounds},
                      preview_engine="none")  # hundreds of samples: one grid picture in the report instead
        folders[str(s)] = str(samples)
        # seed 0's samples are the last curve segment's, with the same settings: its scores are these scores
        curve_marker = samples.parent / "scores.json"
        reused = json.loads(curve_marker.read_text()).get("scores") if samples is seed0_samples and \
            curve_marker.is_file() else None
        per_seed[s] = dict(reused) if reused else _score(samples, paths.cache, folder / "report", n_points_eval)
        if s == SAMPLING_SEEDS[0]:
            per_seed[s].update(score_emd_subset(samples, paths.cache, folder / "emd_subset"))
    keys = sorted(set.intersection(*(set(v) for v in per_seed.values())))
    mean = {k: float(np.mean([per_seed[s][k] for s in per_seed])) for k in keys}
    std = {k: float(np.std([per_seed[s][k] for s in per_seed])) for k in keys}
    return {"per_seed": {str(k): v for k, v in per_seed.items()}, "mean": mean, "std": std, "folders": folders}


def stage_reconstruction(cfg, paths, q: Path) -> dict:
    """VQUDF reconstruction of the test split at :data:`DENSE_POINTS` (:func:`fullformer.lines.decoder_cloud`,
    the reconstruction's guard) scored against each car's exact ground truth (:func:`fullformer.lines.score_cloud`:
    Chamfer, F-score at 1% of the diagonal, recall of interior parts, interior fraction from the per-face truth),
    beside two reference lines on the same cars at the same size: ``uniform`` (area-uniform samples of each mesh,
    the ceiling) and ``extraction`` (the default extraction on each mesh's exact UDF: what extraction loses)."""
    model = load_run(paths.vqudf, "vqudf").model
    options = {"max_rounds": cfg.extract_max_rounds}
    makers = {"vqudf": lambda i, entry, truth: decoder_cloud(model, entry.voxels(), DENSE_POINTS, cfg.seed, i,
                                                             options=options),
              "uniform": lambda i, entry, truth: uniform_cloud(truth, DENSE_POINTS, i),
              "extraction": lambda i, entry, truth: extraction_cloud(truth, DENSE_POINTS, cfg.seed, i,
                                                                     options=options)}
    rows = {line: [] for line in makers}
    for i, model_id in enumerate(_test_ids(paths.cache)):
        name, entry, truth = f"shape_{i:03d}", None, None
        for line, make in makers.items():
            folder = q / "reconstruction" if line == "vqudf" else q / "reconstruction_lines" / line
            if not shape_done(folder, name):
                if truth is None:
                    entry = load_entry(entry_path(paths.cache, model_id))
                    # one car at a time: its exact distance queries get all cores
                    truth = SynthTruth(synth_obj_path(paths.shapenet, SYNSET, model_id), entry.transform, n_threads=0)
                points = make(i, entry, truth).points
                write_shape(folder, name, points, record={"id": model_id, **score_cloud(points, truth)})
            rows[line].append(read_record(folder, name))
    keys = ("chamfer", "f_score", "interior_recall", "interior_fraction", "interior_fraction_truth")
    agg = {line: {k: float(np.nanmean([r[k] for r in rs])) for k in keys} for line, rs in rows.items()}
    return {"per_shape": rows["vqudf"], "mean": agg["vqudf"],
            "lines": {k: v for k, v in agg.items() if k != "vqudf"}}


def stage_reference_lines(cfg, paths, q: Path, n_points_eval: int) -> dict:
    """Data line, reconstruction line and the unigram floor, each scored against the test split."""
    n_test = len(_test_ids(paths.cache))
    ids = _train_ids(paths.cache, n_test, cfg.seed)
    model = load_run(paths.vqudf, "vqudf").model
    options = {"max_rounds": cfg.extract_max_rounds}
    lines = {}
    # data: training shapes (their dense surface samples) as if generated
    _write_clouds(q / "lines" / "data" / "clouds",
                  [load_entry(entry_path(paths.cache, i)).surface_points for i in ids])
    lines["data"] = _score(q / "lines" / "data" / "clouds", paths.cache, q / "lines" / "data" / "report",
                           n_points_eval)
    # reconstructions of the same training shapes (what the decoder allows)
    folder = q / "lines" / "reconstructions" / "clouds"
    for i, model_id in enumerate(ids):
        if not shape_done(folder, f"shape_{i:03d}"):
            cloud = decoder_cloud(model, load_entry(entry_path(paths.cache, model_id)).voxels(), cfg.sample_points,
                                  cfg.seed, i, options=options)
            write_shape(folder, f"shape_{i:03d}", cloud.points, record={"id": model_id})
    lines["reconstructions"] = _score(folder, paths.cache, q / "lines" / "reconstructions" / "report", n_points_eval)
    # unigram floor: per-position code frequencies of the training tokens, decoded exactly like samples
    train = load_tokens(paths.tokens, splits=("train",))["train"].sequences
    unigram = unigram_sequences(train, n_test, np.random.default_rng(cfg.seed + 7))
    # (a floor for the CD metrics: extracted at CD_POINTS, not split into interior and hull)
    clouds = [c.points for c in decode_codes(model, unigram, min(CD_POINTS, cfg.sample_points), cfg.seed,
                                             options=options)]
    _write_clouds(q / "lines" / "unigram" / "clouds", clouds)
    lines["unigram"] = _score(q / "lines" / "unigram" / "clouds", paths.cache, q / "lines" / "unigram" / "report",
                              n_points_eval, interior=False)
    return {"lines": lines, "n_shapes": n_test}


# --- report -------------------------------------------------------------------------------------------------

def write_quality_report(q: Path, summaries: dict, cfg, seconds: float) -> Path:
    """quality.json + REPORT.md + learning-curve PNG under ``q``."""

    matplotlib.use("Agg")


    gen = summaries.get("generation", {})
    lines = summaries.get("reference_lines", {}).get("lines", {})
    rec = summaries.get("reconstruction", {}).get("mean", {})
    rec_lines = summaries.get("reconstruction", {}).get("lines", {})
    curve = summaries.get("curve", {}).get("curve", [])
    write_json_atomic(q / "quality.json", provenance(None, summaries=summaries, seconds=round(seconds, 1)))

    def fmt(d, k, scale=1.0, digits=2):
        v = d.get(k)
        return "-" if v is None or not np.isfinite(v) else f"{v * scale:.{digits}f}"

    rows = ["| set | MMD-CD (x10^3) | COV-CD (%) | 1-NNA-CD (%) | JSD (x10^2) | interior fraction |",
            "|---|---|---|---|---|---|"]
    m, s = gen.get("mean", {}), gen.get("std", {})
    if m:
        rows.append(f"| FullFormer samples (3 seeds) | {fmt(m, 'MMD-CD', 1e3, 3)} ± {fmt(s, 'MMD-CD', 1e3, 3)} | "
                    f"{fmt(m, 'COV-CD', 100, 1)} ± {fmt(s, 'COV-CD', 100, 1)} | "
                    f"{fmt(m, '1-NNA-CD', 100, 1)} ± {fmt(s, '1-NNA-CD', 100, 1)} | "
                    f"{fmt(m, 'JSD', 100, 2)} ± {fmt(s, 'JSD', 100, 2)} | {fmt(m, 'interior_fraction_generated', 1, 3)} |")
    names = {"data": "data line: training shapes", "reconstructions": "VQUDF reconstructions of training shapes",
             "unigram": "floor: unigram tokens"}
    for key, title in names.items():
        d = lines.get(key)
        if d:
            rows.append(f"| {title} | {fmt(d, 'MMD-CD', 1e3, 3)} | {fmt(d, 'COV-CD', 100, 1)} | "
                        f"{fmt(d, '1-NNA-CD', 100, 1)} | {fmt(d, 'JSD', 100, 2)} | "
                        f"{fmt(d, 'interior_fraction_generated', 1, 3)} |")
    ref_frac = m.get("interior_fraction_reference") if m else None
    goals = quality_goals(m, lines.get("data", {}))
    e = gen.get("per_seed", {}).get(str(SAMPLING_SEEDS[0]), {})
    emd_line = (f"EMD (seed {SAMPLING_SEEDS[0]}, the first {e.get('emd_shapes')} samples vs the first "
                f"{e.get('emd_shapes')} test shapes, {e.get('emd_points')} points, exact, POT): MMD-EMD "
                f"{fmt(e, 'MMD-EMD', 1e2, 3)} x10^-2, COV-EMD {fmt(e, 'COV-EMD', 100, 1)} %, 1-NNA-EMD "
                f"{fmt(e, '1-NNA-EMD', 100, 1)} %." if "MMD-EMD" in e else "EMD: not measured.")
    seed0 = gen.get("folders", {}).get(str(SAMPLING_SEEDS[0]))
    grid = write_sample_grid(q, Path(seed0) if seed0 else q / "generation" / "seed_0" / "samples")
    png = None
    if curve:
        png = q / "learning_curve.png"
        fig, ax = plt.subplots(figsize=(5, 3.2))
        steps = [r["step"] for r in curve]
        ax.plot(steps, [100 * (r["1-NNA-CD"] or np.nan) for r in curve], "o-", label="1-NNA-CD %")
        ax.plot(steps, [100 * (r["COV-CD"] or np.nan) for r in curve], "s-", label="COV-CD %")
        if lines.get("data"):
            ax.axhline(100 * lines["data"]["1-NNA-CD"], ls="--", c="C0", lw=0.8, label="1-NNA data line")
        ax.set_xlabel("transformer step"), ax.legend(fontsize=7), ax.grid(alpha=0.3)
        fig.tight_layout(), fig.savefig(png, dpi=120), plt.close(fig)
    text = ["# Generation quality on CPU (synthetic Full-Cars-like set)", "",
            f"{cfg.n_cars} synthetic cars, seed {cfg.seed}; training budget {cfg.vqudf_minutes:.0f} min VQUDF + "
            f"{cfg.gpt_minutes:.0f} min transformer; {summaries.get('reference_lines', {}).get('n_shapes', '?')} "
            f"test shapes; total wall time {seconds / 60:.1f} min.", "",
            "## Generation against the test split (reference lines measured in the same run)", "", *rows, "",
            f"Interior fraction of the test data: {fmt({'x': ref_frac}, 'x', 1, 3) if ref_frac is not None else '-'}.",
            "", emd_line, "", *goals,
            "", "## VQUDF reconstruction of the test split", "",
            f"Chamfer (squared, frame units) {fmt(rec, 'chamfer', 1e3, 3)} x10^-3; F-score at 1% of the diagonal "
            f"{fmt(rec, 'f_score', 1, 3)}; recall of interior parts {fmt(rec, 'interior_recall', 1, 3)}.", "",
            *[f"Reference line on the same test cars at {DENSE_POINTS} points, {title}: Chamfer "
              f"{fmt(d, 'chamfer', 1e3, 3)} x10^-3; F@1% {fmt(d, 'f_score', 1, 3)}; recall of interior parts "
              f"{fmt(d, 'interior_recall', 1, 3)}; interior fraction {fmt(d, 'interior_fraction', 1, 3)} "
              f"(truth {fmt(d, 'interior_fraction_truth', 1, 3)})."
              for key, title in (("uniform", "area-uniform samples of each mesh (the ceiling)"),
                                 ("extraction", "the default extraction on each mesh's exact UDF"))
              if (d := rec_lines.get(key))], "",
            *decoder_goals(lines.get("reconstructions", {}), lines.get("data", {}), ref_frac, rec,
                           late_validation_max(DemoPaths(q.parent).vqudf, "far_false_rate")
                           if (DemoPaths(q.parent).vqudf / "log.csv").is_file() else {}), ""]
    text += ["## Time (this machine)", "", *time_rows(summaries), ""]
    if grid is not None:
        text += ["## Samples next to training shapes", "", f"![samples]({grid.name})", ""]
    if curve:
        text += ["## Learning curve", "", "| segment | step | extracted points | 1-NNA-CD (%) | COV-CD (%) |",
                 "|---|---|---|---|---|"]
        text += [f"| {r['segment']} | {r['step']} | {r.get('points', '-')} | {fmt(r, '1-NNA-CD', 100, 1)} | "
                 f"{fmt(r, 'COV-CD', 100, 1)} |" for r in curve]
        text += ["", f"![learning curve]({png.name})", ""]
    path = q / "REPORT.md"
    write_text_atomic(path, "\n".join(text) + "\n")
    return path


EVAL_STAGES = ("generation", "reconstruction", "reference_lines")  # evaluation only (the curve is split below)
EVAL_GOAL_MINUTES = 20.0


def time_rows(summaries: dict) -> list[str]:
    """The report's time table: training (VQUDF, transformer segments) apart from evaluation (the curve's
    sampling + scoring, the generation, reconstruction and reference-line stages), and the evaluation goal."""
    curve = summaries.get("curve", {}).get("curve", [])
    curve_train = sum(float(r.get("train_seconds") or 0.0) for r in curve)
    curve_eval = sum(float(r.get("eval_seconds") or 0.0) for r in curve)
    rows = ["| part | minutes |", "|---|---|"]
    for name in ("prep", "train_vqudf", "encode"):
        if name in summaries:
            rows.append(f"| {name} | {float(summaries[name].get('seconds') or 0) / 60:.1f} |")
    timed = all(r.get("eval_seconds") is not None for r in curve)
    if curve and timed:
        rows += [f"| transformer training ({len(curve)} segments) | {curve_train / 60:.1f} |",
                 f"| learning curve: sampling + scoring | {curve_eval / 60:.1f} |"]
    evaluation = curve_eval
    for name in EVAL_STAGES:
        if name in summaries:
            sec = float(summaries[name].get("seconds") or 0.0)
            evaluation += sec
            rows.append(f"| {name} | {sec / 60:.1f} |")
    if not (curve and timed and all(n in summaries for n in EVAL_STAGES)):
        return rows
    met = "met" if evaluation / 60 <= EVAL_GOAL_MINUTES else "not met"
    return rows + ["", f"Evaluation (curve sampling + scoring and the three evaluation stages): {evaluation / 60:.1f} "
                       f"min; goal <= {EVAL_GOAL_MINUTES:.0f} min: **{met}**."]


# The decoder's acceptance bar (docs/vqudf_levers.md): its line against the data line, the test split's
# reconstruction at DENSE_POINTS, and the far field over training
DECODER_GOALS = {"1-NNA-CD": 12.0, "interior_fraction": 0.10, "f_score": 0.85, "interior_recall": 0.75,
                 "far_false_rate": 0.003, "val_gap": 500}


def decoder_goals(recon_line: dict, data_line: dict, reference_fraction, rec: dict, far: dict) -> list[str]:
    """The VQUDF's acceptance as report lines: the reconstruction line's 1-NNA-CD within 12 points of the data
    line and its interior fraction within 10% of the test data's (by the cloud split), the test reconstructions'
    interior fraction within 10% of the truth's (exact per-face truth); the test split's F@1% >= 0.85 and interior
    recall >= 0.75; ``far_false_rate`` <= 0.3% at every validation after the first 10% of training, with
    validations at most 500 steps apart (``far``: :func:`fullformer.train.runlog.late_validation_max`)."""
    g, out = DECODER_GOALS, []

    def line(text, ok):
        out.append(f"Decoder goal, {text}: **{'met' if ok else 'not met'}**.")

    if recon_line.get("1-NNA-CD") is not None and data_line.get("1-NNA-CD") is not None:
        gap = 100 * (recon_line["1-NNA-CD"] - data_line["1-NNA-CD"])
        line(f"1-NNA-CD of the reconstruction line within {g['1-NNA-CD']:.0f} points of the data line: "
             f"{100 * recon_line['1-NNA-CD']:.1f}% vs {100 * data_line['1-NNA-CD']:.1f}% ({gap:+.1f})",
             abs(gap) <= g["1-NNA-CD"])
    frac = recon_line.get("interior_fraction_generated")
    if frac is not None and reference_fraction:
        rel = (frac - reference_fraction) / reference_fraction
        line(f"interior fraction of the reconstruction line within 10% of the data's (both by the cloud split; "
             f"docs/extraction.md, \"Decoded fields: the valley projection\"): {frac:.3f} vs "
             f"{reference_fraction:.3f} ({100 * rel:+.1f}%)", abs(rel) <= g["interior_fraction"])
    if rec.get("interior_fraction") is not None and rec.get("interior_fraction_truth"):
        exact, truth = rec["interior_fraction"], rec["interior_fraction_truth"]
        rel = (exact - truth) / truth
        line(f"interior fraction of the test reconstructions within 10% of the truth's, both by the exact "
             f"per-face truth: {exact:.3f} vs {truth:.3f} ({100 * rel:+.1f}%)", abs(rel) <= g["interior_fraction"])
    for key, label in (("f_score", "test-split F@1%"), ("interior_recall", "test-split interior recall")):
        if rec.get(key) is not None:
            line(f"{label} >= {g[key]:.2f} at {DENSE_POINTS} points: {rec[key]:.3f}", rec[key] >= g[key])
    if far.get("rows"):
        gap = far.get("max_gap")
        line(f"far_false_rate <= {100 * g['far_false_rate']:.1f}% at every validation after the first 10% of "
             f"training: at most {100 * far['max']:.3f}% (step {far['at_step']}); validations at most "
             f"{gap} steps apart (bar {g['val_gap']})",
             far["max"] <= g["far_false_rate"] and gap is not None and gap <= g["val_gap"])
    return out


QUALITY_GOALS = {"1-NNA-CD": 15.0, "COV-CD": 10.0}   # points from the data line
INTERIOR_GOAL = 0.10                                # relative distance of the interior fraction from the data's


def quality_goals(generated: dict, data_line: dict) -> list[str]:
    """The goals as report lines: 1-NNA-CD within 15 points of the data line, COV-CD within 10 points of it,
    and the samples' interior fraction within 10% (relative) of the test data's. Inputs: metric dicts
    (fractions, not %)."""
    out = []
    for key, points in QUALITY_GOALS.items():
        v, v_data = generated.get(key), data_line.get(key)
        if v is not None and v_data is not None:
            gap = 100 * (v - v_data)
            out.append(f"Goal, {key} within {points:.0f} points of the data line: {100 * v:.1f}% vs "
                       f"{100 * v_data:.1f}% ({gap:+.1f} points): **{'met' if abs(gap) <= points else 'not met'}**.")
    frac, frac_ref = generated.get("interior_fraction_generated"), generated.get("interior_fraction_reference")
    if frac is not None and frac_ref:
        rel = (frac - frac_ref) / frac_ref
        out.append(f"Goal, interior fraction within {100 * INTERIOR_GOAL:.0f}% of the data's: {frac:.3f} vs "
                   f"{frac_ref:.3f} ({100 * rel:+.1f}%): **{'met' if abs(rel) <= INTERIOR_GOAL else 'not met'}**.")
    return out


def write_sample_grid(q: Path, samples_dir: Path, n_samples: int = 4, n_data: int = 2) -> Path | None:
    """``q/samples.png``: the first samples of ``samples_dir`` and training shapes (the data line's clouds), one
    row each, iso / side / cut-away (the interior) -> the path, or None before any sample exists."""

    samples = sorted(Path(samples_dir).glob("sample_[0-9][0-9][0-9].ply"))[:n_samples]
    data = sorted((q / "lines" / "data" / "clouds").glob("shape_*.npz"))[:n_data]
    rows = {f"sample {i}": read_points(p) for i, p in enumerate(samples)}
    rows.update({f"training shape {i}": np.load(p)["points"] for i, p in enumerate(data)})
    if not rows:
        return None
    return render_side_by_side(rows, q / "samples.png", views=("iso", "side", "cutaway"), max_points=30_000,
                               title="FullFormer samples (seed 0) and training shapes")


# --- release weights ----------------------------------------------------------------------------------------

REFERENCE_SAMPLE = "reference_sample.npz"   # in the release folder: a fixed-seed sample the release test redraws
REFERENCE_SEED, REFERENCE_POINTS = 0, 2048


def make_quality_release(name: str, paths, q: Path, manifest: Path | None = None, root: Path | None = None) -> Path:
    """Export this run's VQUDF and transformer as the release ``name`` (:func:`fullformer.weights.make_release`)
    with the report's headline numbers as its notes, plus :data:`REFERENCE_SAMPLE`: the release's own sample at
    seed :data:`REFERENCE_SEED` and :data:`REFERENCE_POINTS` points (points (P, 3) float32 frame units, codes
    (K^3,)), which ``tests/test_release.py`` draws again and compares -> the release folder."""
    report = q / "REPORT.md"
    head = report.read_text().split("## Samples next to training shapes")[0] if report.is_file() else ""
    notes = ("Trained by `benchmarks/quality.py` on its synthetic Full-Cars-like set (1280 procedural cars, "
             f"Blender filter; the data manifest, split included: `{manifest}`). Numbers measured in that run:\n\n"
             + head.replace("# Generation quality on CPU", "## Generation quality on CPU"))
    folder = make_release(name, {"vqudf": paths.vqudf, "gpt": paths.gpt}, manifest=manifest, notes=notes,
                          root=root)
    write_reference_sample(folder)
    return folder


def write_reference_sample(folder: Path) -> Path:
    """Draw a release folder's :data:`REFERENCE_SAMPLE` from its own ``vqudf.pt`` / ``gpt.pt`` (so it is what a
    fresh clone draws; re-run it when the decoding changes, the tokens stay the same) -> its path."""
    folder = Path(folder)
    with tempfile.TemporaryDirectory() as tmp:
        res = sample_shapes(folder / "vqudf.pt", folder / "gpt.pt", 1, Path(tmp) / "s", seed=REFERENCE_SEED,
                            n_points=REFERENCE_POINTS, device="cpu", progress=False, preview_engine="none")
        with np.load(Path(tmp) / "s" / "sample_000.npz") as z:
            points, codes = z["points"].astype(np.float32), z["tokens"]
    path = folder / REFERENCE_SAMPLE
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, points=points, tokens=codes, seed=REFERENCE_SEED, n_points=REFERENCE_POINTS,
                            settings=json.dumps(res.get("settings", {})))
    return path


DATA_STAGES = ("synth", "filter", "split", "publish", "prep")
DATA_FOLDERS = ("shapenet", "curation", "manifests", "cache")


def link_data(out: Path, data: Path) -> None:
    """Use the data stages of the work folder ``data`` in ``out`` (symbolic links: nothing is copied or
    rewritten), so several model configs are compared on the same data."""
    for stage in DATA_STAGES:
        if not (data / "stages" / f"{stage}.json").exists():
            raise SystemExit(f"{data}: its data stage {stage!r} has not finished (run it with --until prep)")
    (out / "stages").mkdir(parents=True, exist_ok=True)
    for name in DATA_FOLDERS:
        if not (out / name).exists():
            (out / name).symlink_to((data / name).resolve(), target_is_directory=True)
    for stage in DATA_STAGES:
        if not (out / "stages" / f"{stage}.json").exists():
            (out / "stages" / f"{stage}.json").symlink_to((data / "stages" / f"{stage}.json").resolve())


def _scheduled_steps(config_cls, preset: str, default: int) -> int:
    """The step cap of a model: ``default``, or for a preset with a decaying learning rate at most its own
    ``train.max_steps`` (the schedule runs over the cap; the benchmark's large default cap would leave the rate
    high; ``--quick``'s small one stays)."""
    train = load_config(config_cls, preset).train
    if train.lr_schedule == "constant" or default <= train.max_steps:
        return default
    logger.info("%s: lr schedule %s over its own %d steps", preset, train.lr_schedule, train.max_steps)
    return int(train.max_steps)


def run_quality(out, minutes: float = 90.0, cars: int = 1280, seed: int = 0, segments: int = 3,
                quick: bool = False, device: str = "auto", progress: bool = True, until: str | None = None,
                vqudf_config: str | None = None, gpt_config: str | None = None, vqudf_steps: int | None = None,
                gpt_steps: int | None = None, data: Path | None = None) -> Path | None:
    """Run (or resume) every stage; ``until``: stop after that stage (e.g. ``prep`` builds the data on a CPU
    box and leaves training for later) -> the report's path, or None when stopped early. vqudf_config /
    gpt_config: the presets trained (default :data:`QUALITY_VQUDF` and the demo's cpu-small transformer);
    vqudf_steps / gpt_steps: step caps (the minutes stay a cap too); data: another work folder whose data
    stages are used (:func:`link_data`)."""

    t0 = time.time()
    out = Path(out)
    if data is not None:
        link_data(out, Path(data))
    cfg = quality_config(minutes, cars, seed, quick)
    cfg = replace(cfg, vqudf_preset=vqudf_config or cfg.vqudf_preset, gpt_preset=gpt_config or cfg.gpt_preset)
    cfg = replace(cfg, vqudf_max_steps=vqudf_steps or _scheduled_steps(VQUDFConfig, cfg.vqudf_preset,
                                                                       cfg.vqudf_max_steps),
                  gpt_max_steps=gpt_steps or _scheduled_steps(GPTConfig, cfg.gpt_preset, cfg.gpt_max_steps))
    if device != "auto":
        cfg = replace(cfg, vqudf_overrides=[*cfg.vqudf_overrides, f"train.device={device}"],
                      gpt_overrides=[*cfg.gpt_overrides, f"train.device={device}"])
    paths = DemoPaths(out)
    q = out / "quality"
    n_eval = 2048
    base = [s for s in pipeline_stages(cfg, paths, progress) if s[0] in
            ("synth", "filter", "split", "publish", "prep", "train_vqudf", "encode")]
    stages = base + [
        ("curve", lambda: stage_curve(cfg, paths, q, segments, n_eval)),
        ("generation", lambda: stage_generation(cfg, paths, q, n_eval,
                                                seed0_samples=q / "curve" / f"segment_{segments}" / "samples")),
        ("reconstruction", lambda: stage_reconstruction(cfg, paths, q)),
        ("reference_lines", lambda: stage_reference_lines(cfg, paths, q, n_eval)),
    ]
    names = [name for name, _ in stages]
    if until is not None:
        if until not in names:
            raise ValueError(f"--until {until!r}: not a stage; the stages are {', '.join(names)}")
        stages = stages[:names.index(until) + 1]
    summaries = run_stages(out, stages, progress)
    if until is not None and until != names[-1]:
        logger.info("stopped after stage %r as asked (%s); re-run without --until to go on", until, out)
        return None
    # the stages' own times add up across resumed invocations (this one alone may have run only the last)
    staged = sum(float(v.get("seconds") or 0.0) for v in summaries.values() if isinstance(v, dict))
    return write_quality_report(q, summaries, cfg, max(staged, time.time() - t0))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/quality")
    ap.add_argument("--minutes", type=float, default=90.0,
                    help="training budget (2/3 VQUDF, 1/3 transformer; the default preset's 15000 steps take ~58 min)")
    ap.add_argument("--cars", type=int, default=1280, help="synthetic cars (about half have interiors)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--segments", type=int, default=3, help="points of the learning curve")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--vqudf-config", default=None, help=f"VQUDF preset or YAML (default: {QUALITY_VQUDF})")
    ap.add_argument("--gpt-config", default=None, help="transformer preset or YAML (default: cpu-small)")
    ap.add_argument("--vqudf-steps", type=int, default=None, help="VQUDF step cap (the minutes stay a cap)")
    ap.add_argument("--gpt-steps", type=int, default=None, help="transformer step cap")
    ap.add_argument("--data", default=None, help="use the data stages of this work folder (linked, not copied)")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run: 40 cars, 60 steps per model")
    ap.add_argument("--release", default=None, metavar="NAME",
                    help="after the report, export the two models as weights/NAME (fullformer.weights)")
    ap.add_argument("--manifest", default=None, type=Path,
                    help="with --release: the published data manifest to record (default: the run's own)")
    ap.add_argument("--until", default=None, metavar="STAGE",
                    help="stop after this stage (synth, filter, split, publish, prep, train_vqudf, encode, curve, "
                         "generation, reconstruction); re-run without it to go on")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if args.quick:
        args.cars, args.minutes, args.segments = 40, 2.0, 2
        if args.out == "runs/quality":
            args.out = "runs/quality-quick"
    report = run_quality(args.out, args.minutes, args.cars, args.seed, args.segments, args.quick, args.device,
                         until=args.until, vqudf_config=args.vqudf_config, gpt_config=args.gpt_config,
                         vqudf_steps=args.vqudf_steps, gpt_steps=args.gpt_steps, data=args.data)
    if report is not None:
        print(Path(report).read_text())
        if args.release:
            paths = DemoPaths(Path(args.out))
            folder = make_quality_release(args.release, paths, Path(args.out) / "quality",
                                          manifest=args.manifest or paths.manifest)
            print(f"release weights: {folder}")


if __name__ == "__main__":
    main()
