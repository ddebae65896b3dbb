"""What the extraction and the decoder each lose: reference lines on the quality benchmark's data.

    python benchmarks/decoder.py --work runs/quality                          # lines at 4096 and 20000 points
    python benchmarks/decoder.py --work runs/quality --vqudf runs/quality/runs/vqudf --vqudf-label cpu-small
    python benchmarks/decoder.py --work runs/quality --vqudf-config cpu-small --vqudf-steps 5352 --only-decoder
    python benchmarks/decoder.py --quick                                      # a tiny smoke run

It reads ``benchmarks/quality.py``'s work folder and data (synth -> Blender filter -> split -> prep; build them
with ``python benchmarks/quality.py --until prep``), and scores, for the same 64 training cars against the 64
test cars (MMD / COV / 1-NNA-CD, JSD, interior fraction; 2048-point farthest-point subsets, as the quality
benchmark) and per shape (Chamfer, F-score at 1% of the diagonal, recall of interior parts, interior
fraction -- from the synthetic cars' exact per-face truth, :mod:`fullformer.lines`):

- ``data``: the training cars' dense surface samples (the data's own line);
- ``uniform``: ground truth at the cloud size (area-uniform samples of each mesh);
- ``extraction``: each mesh's exact UDF through the toolkit's extraction (``--extraction``: even, resample,
  ndf; several are compared in one run, with seconds per cloud);
- ``decoder``: the reconstructions of a VQUDF (``--vqudf RUN`` trained elsewhere, or ``--vqudf-config NAME``
  trained here for ``--vqudf-minutes`` / ``--vqudf-steps``), of the training cars and of the test split.

Every line is cached per shape under ``WORK/decoder/`` (re-running goes on where it stopped). The report:
``WORK/decoder/REPORT.md`` + ``decoder.json``, and the table is printed.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

if __name__ == "__main__" and sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)  # benchmarks/ must not shadow the project's packages

import numpy as np
from tqdm import tqdm

from fullformer.data.cache import entry_path, load_entry, read_splits
from fullformer.decode import DenseCloud, read_record, shape_done, write_shape
from fullformer.demo import DemoPaths
from fullformer.fileio import write_json_atomic, write_text_atomic
from fullformer.lines import decoder_cloud, extraction_cloud, score_cloud, uniform_cloud
from fullformer.metrics.evaluate import evaluate
from fullformer.provenance import provenance
from fullformer.runs import load_run
from fullformer.synth.truth import SynthTruth, synth_obj_path
from fullformer.train.vqudf_task import train_vqudf

logger = logging.getLogger("decoder")

SYNSET = "02958343"
PER_SHAPE_KEYS = ("chamfer", "f_score", "interior_recall", "interior_fraction", "interior_fraction_truth", "seconds")


def test_ids(cache: Path) -> list[str]:
    return list(read_splits(cache)["test"])


def train_ids(cache: Path, n: int, seed: int) -> list[str]:
    """``n`` training ids, the quality benchmark's draw (its data line is made of the same cars)."""
    train = sorted(read_splits(cache)["train"])
    return [train[i] for i in np.random.default_rng(seed).permutation(len(train))[:n]]


def make_line(folder: Path, ids: list[str], paths: DemoPaths, make, progress: bool = True) -> list[dict]:
    """Clouds of ``ids`` by ``make(index, entry, truth) -> DenseCloud`` into ``folder`` (shape_XXX.*, resumed
    per shape), each with its per-shape scores in its record -> the records."""
    records = []
    for i, model_id in enumerate(tqdm(ids, desc=folder.name, disable=not progress, unit="shape")):
        name = f"shape_{i:03d}"
        if not shape_done(folder, name):
            entry = load_entry(entry_path(paths.cache, model_id))
            truth = SynthTruth(synth_obj_path(paths.shapenet, SYNSET, model_id), entry.transform)
            t0 = time.perf_counter()
            cloud = make(i, entry, truth)
            seconds = time.perf_counter() - t0
            write_shape(folder, name, cloud.points, record={"id": model_id, "seconds": round(seconds, 3),
                                                            "dropped_outside_frame": cloud.dropped_outside,
                                                            **score_cloud(cloud.points, truth)})
        records.append(read_record(folder, name))
    return records


def score_line(folder: Path, ids: list[str], paths: DemoPaths, make, generation: bool, progress: bool) -> dict:
    """A line's clouds, per-shape means and (``generation``) its scores against the test split; cached in
    ``folder/line.json``."""
    done = folder / "line.json"
    if done.exists():
        return json.loads(done.read_text())
    records = make_line(folder / "clouds", ids, paths, make, progress)
    out = {"n_shapes": len(records),
           "per_shape_mean": {k: float(np.nanmean([r[k] for r in records if r.get(k) is not None]))
                              for k in PER_SHAPE_KEYS}}
    if generation:
        res = evaluate(folder / "clouds", paths.cache, folder / "report", frame="none", split="test", progress=False)
        out["generation"] = {k: float(v) for k, v in res["metrics"].items() if isinstance(v, (int, float))}
    write_json_atomic(done, out)
    return out


def ensure_vqudf(args, paths: DemoPaths, work: Path) -> tuple[str, Path] | None:
    """(label, run folder) of the decoder line's VQUDF: given, or trained here (resumable)."""
    if args.vqudf:
        return args.vqudf_label or Path(args.vqudf).name, Path(args.vqudf)
    if not args.vqudf_config:
        return None
    run = work / f"vqudf-{args.vqudf_config}"
    marker = run / "trained.json"
    if not marker.exists():
        summary = train_vqudf(args.vqudf_config, paths.cache, run, resume=(run / "checkpoints").exists(),
                              max_minutes=args.vqudf_minutes, max_steps=args.vqudf_steps,
                              overrides=list(args.set or []))
        write_json_atomic(marker, {"steps": summary.get("steps"), "seconds": summary.get("seconds")})
    return args.vqudf_label or args.vqudf_config, run


def run_decoder_benchmark(args) -> dict:
    work = Path(args.work)
    paths = DemoPaths(work)
    if not (work / "stages" / "prep.json").exists():
        raise SystemExit(f"{work}: no data yet; build it with `python benchmarks/quality.py --out {work} --until prep`"
                         + (" --quick" if args.quick else ""))
    test = test_ids(paths.cache)
    n = args.n_shapes or len(test)
    test = test[:n]
    train = train_ids(paths.cache, n, args.seed)
    out = work / "decoder"
    result = {"n_test": len(test), "n_train": len(train), "lines": {}}
    for size in args.points:
        lines = result["lines"].setdefault(str(size), {})
        if args.only_decoder:
            continue
        lines["data"] = score_line(out / f"data@{size}", train, paths,
                                   lambda i, e, t: _cached_surface(e, size), True, args.progress)
        lines["uniform"] = score_line(out / f"uniform@{size}", train, paths,
                                      lambda i, e, t: uniform_cloud(t, size, i), True, args.progress)
        for method in args.extraction:
            lines[f"extraction-{method}"] = score_line(
                out / f"extraction-{method}@{size}", train, paths,
                lambda i, e, t, m=method: extraction_cloud(t, size, args.seed, i, m), True, args.progress)
    vq = ensure_vqudf(args, paths, out)
    if vq is not None:
        label, run_dir = vq
        model = load_run(run_dir, "vqudf").model
        for size in args.points:
            lines = result["lines"][str(size)]
            for method in args.extraction[:1]:
                make = (lambda i, e, t, m=method: decoder_cloud(model, e.voxels(), size, args.seed, i, m))
                lines[f"decoder-{label}"] = score_line(out / f"decoder-{label}-{method}@{size}", train, paths, make,
                                                       True, args.progress)
                lines[f"decoder-{label}-test"] = score_line(out / f"decoder-{label}-{method}-test@{size}", test,
                                                            paths, make, False, args.progress)
    return write_report(out, result)


def collect_lines(out: Path) -> dict:
    """Every finished line under ``out`` (``<line>@<points>/line.json``, from this run or earlier ones):
    {points: {line: scores}}, in the order data, uniform, extraction-*, decoder-*."""
    order = {"data": 0, "uniform": 1, "extraction": 2, "decoder": 3}
    found: dict = {}
    for path in sorted(out.glob("*@*/line.json"), key=lambda p: (order.get(p.parent.name.split("-")[0].split("@")[0], 9),
                                                               p.parent.name)):
        name, size = path.parent.name.rsplit("@", 1)
        found.setdefault(size, {})[name] = json.loads(path.read_text())
    return dict(sorted(found.items(), key=lambda kv: int(kv[0])))


def write_report(out: Path, result: dict) -> dict:
    """decoder.json + REPORT.md with every line found under ``out`` -> the result with all lines."""
    result = {**result, "lines": collect_lines(out)}
    write_json_atomic(out / "decoder.json", provenance(None, decoder=result))
    write_text_atomic(out / "REPORT.md", format_report(result) + "\n")
    return result


def _cached_surface(entry, size: int):
    """The data line: the cache's own dense surface samples (all of them; the metrics take 2048 by FPS)."""

    return DenseCloud(np.asarray(entry.surface_points, np.float32))


def format_report(result: dict) -> str:
    """The lines as one markdown table per cloud size."""
    def pct(d, k):
        v = d.get(k)
        return "-" if v is None or not np.isfinite(v) else f"{100 * v:.1f}"

    def num(d, k, scale=1.0, digits=3):
        v = d.get(k)
        return "-" if v is None or not np.isfinite(v) else f"{v * scale:.{digits}f}"

    text = [f"# Decoder benchmark: {result['n_train']} training cars vs {result['n_test']} test cars", ""]
    for size, lines in result["lines"].items():
        text += [f"## Clouds of {size} points (scored as 2048-point farthest-point subsets)", "",
                 "| line | 1-NNA-CD % | MMD-CD x1e3 | COV-CD % | interior fraction (truth) | F@1% | interior recall "
                 "| Chamfer x1e3 | s / cloud |", "|---|---|---|---|---|---|---|---|---|"]
        for name, line in lines.items():
            g, m = line.get("generation", {}), line["per_shape_mean"]
            text.append(f"| {name} | {pct(g, '1-NNA-CD')} | {num(g, 'MMD-CD', 1e3)} | {pct(g, 'COV-CD')} | "
                        f"{num(m, 'interior_fraction')} ({num(m, 'interior_fraction_truth')}) | {num(m, 'f_score')} | "
                        f"{num(m, 'interior_recall')} | {num(m, 'chamfer', 1e3)} | {num(m, 'seconds', 1, 2)} |")
        text.append("")
    return "\n".join(text)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", default="runs/quality", help="the quality benchmark's work folder")
    ap.add_argument("--points", type=int, nargs="+", default=[4096, 20000], help="cloud sizes")
    ap.add_argument("--extraction", nargs="+", default=["even", "resample"], help="extraction methods compared")
    ap.add_argument("--n-shapes", type=int, default=0, help="shapes per side (0: the whole test split)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--vqudf", default=None, help="a trained VQUDF run for the decoder line")
    ap.add_argument("--vqudf-label", default=None)
    ap.add_argument("--vqudf-config", default=None, help="train this VQUDF preset here for the decoder line")
    ap.add_argument("--vqudf-minutes", type=float, default=None)
    ap.add_argument("--vqudf-steps", type=int, default=None)
    ap.add_argument("--set", action="append", help="override of the trained VQUDF's config (repeatable)")
    ap.add_argument("--only-decoder", action="store_true", help="only the decoder line (the others: earlier runs)")
    ap.add_argument("--report-only", action="store_true", help="only rewrite REPORT.md from the lines on disk")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run: the quick quality data, 8 shapes")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if args.quick:
        args.work = "runs/quality-quick" if args.work == "runs/quality" else args.work
        args.n_shapes, args.points = args.n_shapes or 8, [2048]
    if args.report_only:
        out = Path(args.work) / "decoder"
        cache = DemoPaths(Path(args.work)).cache
        result = write_report(out, {"n_test": len(test_ids(cache)), "n_train": len(test_ids(cache))})
    else:
        result = run_decoder_benchmark(args)
    print(format_report(result))


if __name__ == "__main__":
    main()
