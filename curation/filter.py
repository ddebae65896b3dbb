"""Score every model of a ShapeNet-style synset by its interior ratio and select the ones with interiors.

``run_filter(shapenet_dir, out_dir, ...)`` writes

- ``OUT/scores.jsonl``: one row per model, appended as batches finish: ``id, synset, backend,
  interior_ratio, n_points, n_interior, faces, parts, bbox, seconds, blender_version, error`` (``error`` is
  null or the reason: a MeshError text from the pre-check, a Blender-side failure, a timeout or a crash);
- ``OUT/selected.txt``: the selected ids, one per line, sorted;
- ``OUT/curation.json``: the scoring parameters, the selection rule, counts and provenance.

Re-running resumes: ids that already have a row in ``scores.jsonl`` are skipped (error rows too, unless
``rescore_errors``), rows a killed run left in ``OUT/.work/`` are recovered first, and the selection is
recomputed from all rows (so a new threshold needs no rescoring). Scoring parameters are fixed per OUT:
resuming with different ones raises ValueError.

interior_ratio = n_interior / n_points, the fraction of N seeded area-weighted surface samples that are
interior by THE definition, :mod:`fullformer.geometry.interior` (not on the outer shell: a closing of the
free space with a ball of radius ``closing_radius`` x bbox diagonal, flood-filled from outside). Every score
row carries ``method`` and ``interior_params`` (the definition's parameters), and so does curation.json.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from pathlib import Path

from tqdm import tqdm

from fullformer import limits
from fullformer.config import settings_changes
from fullformer.fileio import append_jsonl, check_writable_space, read_jsonl, write_json_atomic, write_text_atomic
from fullformer.geometry.interior import InteriorParams
from fullformer.provenance import provenance

from .cluster import TaskLost, open_runner, parse_scheduler
from .shapenet import CAR_SYNSET, model_source, write_id_map

logger = logging.getLogger(__name__)
INTERIOR_KEYS = tuple(f.name for f in dataclasses.fields(InteriorParams))

# Default threshold (data_manifests/README.md, "Choosing the parameters"): with the geometric definition,
# hull-only cars score 0.00-0.015 (benchmarks/interior.py) and cars with a closed cabin 0.099 and up, so 0.03
# sits in the empty gap without depending on how detailed a cabin is.
DEFAULT_MIN_INTERIOR_RATIO = 0.03
BACKENDS = ("blender", "open3d")  # the first is the default


@dataclasses.dataclass(frozen=True)
class FilterConfig:
    """The defaults of :func:`run_filter` and of `fullformer-curate filter` (one place; the CLI reads them).

    synset: ShapeNet synset scored; backend: one of BACKENDS; n_points: surface samples per model; seed:
    sampling seed; workers: parallel batches; timeout_s: per model (Blender backend); min_interior_ratio:
    the keep-threshold when no target count is given; interior: the definition's parameters.
    """

    synset: str = CAR_SYNSET
    backend: str = BACKENDS[0]
    n_points: int = 10000
    seed: int = 0
    workers: int = 1
    timeout_s: float = 120.0
    min_interior_ratio: float = DEFAULT_MIN_INTERIOR_RATIO
    interior: InteriorParams = dataclasses.field(default_factory=InteriorParams)

# Parameters that change the scores: a resumed run must use the same ones.
SCORING_KEYS = ("synset", "backend", "n_points", "seed", "method", *INTERIOR_KEYS, "precheck")


def _score_batch(batch: list[dict], cfg: dict) -> list[dict]:
    """Score one batch of {"id", "path"} in this (worker) process -> rows in batch order."""
    from fullformer.meshio import MeshError, validate_mesh_file

    rows: dict[str, dict] = {}
    interior = {k: cfg[k] for k in INTERIOR_KEYS}
    if cfg["backend"] == "open3d":
        from .interior_open3d import score_model_open3d

        for m in batch:
            rows[m["id"]] = score_model_open3d(m, cfg["n_points"], cfg["seed"], InteriorParams(**interior))
    else:
        from .blender import error_row, run_script_batch

        to_blender, precheck_cpu = [], {}
        for m in batch:
            if cfg["precheck"]:
                # Blender's importer skips broken lines silently; the toolkit's loader names the problem.
                c0 = time.process_time()
                try:
                    validate_mesh_file(m["path"])  # the one verdict filter and prep share
                except MeshError as exc:
                    rows[m["id"]] = error_row(m, str(exc))
                    continue
                except Exception as exc:  # noqa: BLE001 -- a loader bug must cost one row, not the batch
                    rows[m["id"]] = error_row(m, f"{m['path']}: {type(exc).__name__}: {exc}")
                    continue
                finally:
                    precheck_cpu[m["id"]] = round(time.process_time() - c0, 4)
            to_blender.append(m)
        params = {"n_points": cfg["n_points"], "seed": cfg["seed"], **interior}
        params["points_dir"] = cfg.get("points_dir")
        params["fault_injection"] = cfg.get("fault_injection")
        for row in run_script_batch(to_blender, params, timeout_s=cfg["timeout_s"], work_dir=cfg["work_dir"]):
            rows[row["id"]] = row
        for model_id, cpu in precheck_cpu.items():
            rows[model_id]["precheck_cpu_seconds"] = cpu
    out = []
    for m in batch:
        row = {"id": m["id"], "synset": cfg["synset"], **{k: v for k, v in rows[m["id"]].items() if k != "id"}}
        row["method"] = cfg["method"]  # error rows too: every row says how it was (or was to be) scored
        row["interior_params"] = dict(interior)
        out.append(row)
    return out


def select_ids(rows: list[dict], min_interior_ratio: float | None = None,
               target_count: int | None = None) -> tuple[list[str], dict]:
    """Selected ids (sorted) and the rule used. Error rows are never selected.

    ``target_count``: the N highest interior ratios, ties broken by id (ascending). Otherwise a threshold
    ``interior_ratio >= min_interior_ratio`` (default DEFAULT_MIN_INTERIOR_RATIO).
    """
    if min_interior_ratio is not None and target_count is not None:
        raise ValueError("give either min_interior_ratio or target_count, not both")
    ok = [r for r in rows if r.get("error") is None and r.get("interior_ratio") is not None]
    if target_count is not None:
        if target_count < 0:
            raise ValueError(f"target_count must be >= 0, got {target_count}")
        ranked = sorted(ok, key=lambda r: (-r["interior_ratio"], r["id"]))
        chosen = ranked[:target_count]
        if len(chosen) < target_count:
            logger.warning("target_count=%d but only %d models scored without error", target_count, len(ok))
        rule = {"rule": "target_count", "target_count": int(target_count),
                "min_selected_ratio": chosen[-1]["interior_ratio"] if chosen else None}
    else:
        threshold = DEFAULT_MIN_INTERIOR_RATIO if min_interior_ratio is None else float(min_interior_ratio)
        chosen = [r for r in ok if r["interior_ratio"] >= threshold]
        rule = {"rule": "min_interior_ratio", "min_interior_ratio": threshold}
    return sorted(r["id"] for r in chosen), rule


def _recover_work_rows(work_dir: Path, synset: str, known: set[str]) -> list[dict]:
    """Result rows a killed run left in OUT/.work/*.results.jsonl that scores.jsonl lacks."""
    recovered = []
    for path in sorted(work_dir.glob("*.results.jsonl")):
        for ev in read_jsonl(path):
            if ev.get("event") == "result" and ev["id"] not in known:
                row = {"id": ev["id"], "synset": synset, **{k: v for k, v in ev.items() if k not in ("id", "event")}}
                recovered.append(row)
                known.add(ev["id"])
        path.unlink()
    for path in list(work_dir.glob("*.job.json")) + list(work_dir.glob("*.log")):
        path.unlink(missing_ok=True)
    return recovered


def _drop_torn_tail(path: Path) -> None:
    """Cut a half-written last line (a run killed mid-append) so new rows start on a line of their own."""
    if not path.exists() or path.stat().st_size == 0:
        return
    data = path.read_bytes()
    if not data.endswith(b"\n"):
        logger.warning("%s: dropping a torn last line left by a killed run", path)
        with open(path, "r+b") as fh:
            fh.truncate(data.rfind(b"\n") + 1)


def run_filter(shapenet_dir, out_dir, synset: str = FilterConfig.synset, backend: str = FilterConfig.backend,
               n_points: int = FilterConfig.n_points, workers: int = FilterConfig.workers,
               min_interior_ratio: float | None = None, target_count: int | None = None,
               interior: InteriorParams | None = None, seed: int = FilterConfig.seed,
               timeout_s: float = FilterConfig.timeout_s,
               batch_size: int | None = None, precheck: bool = True,
               rescore_errors: bool = False, progress: bool = True, points_dir=None,
               fault_injection: dict | None = None, input_dir=None, scheduler: str | None = None) -> dict:
    """Score ``shapenet_dir/<synset>/*`` into ``out_dir/scores.jsonl`` (resumable) and select ids.

    backend: "blender" (blender_scripts/score_interior.py in child processes) or "open3d" (in-process).
    n_points: surface samples per model; interior: the definition's parameters
    (:class:`fullformer.geometry.interior.InteriorParams`, defaults when None); seed: sampling seed;
    timeout_s: per model (Blender backend); workers: parallel batches
    (joblib); precheck: validate each file with fullformer.meshio.load_mesh before Blender sees it;
    points_dir / fault_injection: passed to the Blender script (per-point dumps; test-only crash/hang hooks).

    input_dir: any tree of mesh files instead of ``shapenet_dir`` (pass ``shapenet_dir=None``; ids from relative
    paths, map in ``out_dir/input_ids.json``; see :mod:`curation.shapenet`).

    scheduler: None (joblib, ``workers``), ``"local:N"`` or a Dask scheduler address (:mod:`curation.cluster`).
    On Dask the workers read the meshes at the client's absolute paths and each Blender child works in a
    temporary folder of its worker (not ``OUT/.work``); a batch lost with its workers leaves its models
    without a row (``n_lost``, ``lost_ids``), so a re-run scores them; a lost scheduler raises ClusterError
    after the rows that arrived are appended.

    Returns a summary dict (counts, selection rule, paths, seconds, models_per_s, source).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    interior = interior or InteriorParams()
    # Bounds before any work: seeds, workers, and sizes that fit in memory (else every model fails alike).
    limits.check_seed(seed, "seed")
    limits.check_workers(workers, "workers")
    limits.check_count(n_points, "n_points", limits.BYTES_PER_PREP_SAMPLE, "points")
    limits.check_grid_resolution(interior.resolution, "resolution", limits.BYTES_PER_INTERIOR_VOXEL, minimum=32)
    spec = parse_scheduler(scheduler)
    if spec.kind != "joblib":  # workers elsewhere open the meshes by the client's absolute paths
        shapenet_dir = str(Path(shapenet_dir).resolve()) if shapenet_dir is not None else None
        input_dir = str(Path(input_dir).resolve()) if input_dir is not None else None
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    check_writable_space(out_dir)  # a full disk fails now, not at the first row
    scores_path, selected_path = out_dir / "scores.jsonl", out_dir / "selected.txt"
    meta_path = out_dir / "curation.json"
    work_dir = out_dir / ".work"
    work_dir.mkdir(exist_ok=True)

    scoring = {"synset": synset, "backend": backend, "n_points": int(n_points), "seed": int(seed),
               **interior.record(), "precheck": bool(precheck)}
    _drop_torn_tail(scores_path)
    previous = read_jsonl(scores_path)
    if meta_path.exists() and previous:
        old = json.loads(meta_path.read_text()).get("scoring", {})
        diff = settings_changes({k: old.get(k) for k in SCORING_KEYS}, {k: scoring[k] for k in SCORING_KEYS})
        if diff:
            raise ValueError(f"{out_dir} was scored with other parameters ({'; '.join(diff)}); "
                             "use a new --out or the same parameters")
    if backend == "blender":
        from .blender import blender_version, find_blender

        find_blender()  # fail early with a clear message when Blender is missing
        scoring_version = blender_version()
    else:
        scoring_version = None

    source = model_source(shapenet_dir, input_dir, synset)
    models = source.discover()
    write_id_map(out_dir, source, models)
    known = {r["id"] for r in previous}
    recovered = _recover_work_rows(work_dir, synset, known)
    for row in recovered:
        append_jsonl(scores_path, row)
        previous.append(row)
    if rescore_errors:
        done = {r["id"] for r in previous if r.get("error") is None}
    else:
        done = {r["id"] for r in previous}
    todo = [m.as_job() for m in models if m.id not in done]
    logger.info("%d models in %s/%s, %d already scored, %d to score with %s", len(models), shapenet_dir, synset,
                len(models) - len(todo), len(todo), backend)

    cfg = dict(scoring, timeout_s=float(timeout_s), work_dir=str(work_dir) if spec.kind == "joblib" else None,
               points_dir=str(points_dir) if points_dir else None, fault_injection=fault_injection)
    new_rows: list[dict] = []
    lost: list[str] = []
    if todo:
        root = shapenet_dir if shapenet_dir is not None else input_dir
        inputs = [str(root), str(todo[0]["path"])]  # the folder, and a file in it (not an empty mount)
        with open_runner(scheduler, workers, inputs=inputs, blender=backend == "blender") as runner:
            if batch_size is None:
                batch_size = max(1, min(32, math.ceil(len(todo) / (4 * runner.n_workers))))
            batches = [todo[i:i + batch_size] for i in range(0, len(todo), batch_size)]
            bar = tqdm(total=len(todo), desc=f"interior ({backend})", unit="model", disable=not progress)
            try:
                for batch, batch_rows in runner.map_unordered(_score_batch, batches, cfg):
                    if isinstance(batch_rows, TaskLost):  # no row: a re-run scores these models
                        lost.extend(m["id"] for m in batch)
                        logger.warning("%d models lost (%s): %s", len(batch), batch_rows.reason,
                                       ", ".join(m["id"] for m in batch))
                        bar.update(len(batch))
                        continue
                    for row in batch_rows:
                        append_jsonl(scores_path, row)  # fsynced: a killed run keeps every finished batch
                        if row.get("error"):
                            logger.warning("%s: %s", row["id"], row["error"])
                    new_rows.extend(batch_rows)
                    bar.update(len(batch_rows))
            finally:
                bar.close()
    scoring_seconds = time.perf_counter() - t0

    # Latest row per id wins (a rescored error row replaces the old one); only models present now count.
    latest = {r["id"]: r for r in read_jsonl(scores_path)}
    present = [latest[m.id] for m in models if m.id in latest]
    selected, rule = select_ids(present, min_interior_ratio, target_count)
    write_text_atomic(selected_path, "".join(f"{i}\n" for i in selected))
    n_errors = sum(1 for r in present if r.get("error"))
    summary = {
        "shapenet_dir": str(shapenet_dir) if shapenet_dir is not None else None, "source": source.record(),
        "synset": synset, "backend": backend,
        "n_models": len(models), "n_scored": len(new_rows), "n_skipped": len(models) - len(todo),
        "n_recovered": len(recovered),
        "n_errors": n_errors, "n_new_errors": sum(1 for r in new_rows if r.get("error")),
        "n_selected": len(selected), "selection": rule,
        "scores": str(scores_path), "selected": str(selected_path),
        "seconds": round(time.perf_counter() - t0, 3),
        "models_per_s": round(len(new_rows) / scoring_seconds, 3) if new_rows else None,
        "workers": int(workers), "scheduler": spec.describe(),
        "n_lost": len(lost), "lost_ids": sorted(lost),
    }
    write_json_atomic(meta_path, provenance(None, scoring=scoring, source=source.record(),
                                            blender_version=scoring_version,
                                            selection=rule, counts={k: summary[k] for k in (
                                                "n_models", "n_errors", "n_selected")}))
    logger.debug("filter summary: %s", summary)  # the CLI prints it; at INFO it would show twice
    return summary
