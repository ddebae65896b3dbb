"""The batch job behind ``fullformer-prep sample-udf``: every model of a dataset -> ``OUT/<model_id>.npz``.

Per model it calls :func:`fullformer.data.preprocess.preprocess_mesh` (load, normalise, voxel input, exact
near-surface UDF, evaluation points) and writes the entry atomically (:func:`fullformer.data.cache.save_entry`).

- **Resume**: an entry that is valid for the same source checksum, preset parameters and seed is skipped; a
  stale one (source file changed, preset edited or overridden, other seed, unreadable file) is redone. A run
  killed midway loses only the models in flight.
- **Failures**: a model that cannot be processed is appended to ``OUT/errors.jsonl`` (model id, path, error)
  and the batch goes on. The file holds one row per failed model: a re-run replaces a model's row, and a
  model that succeeds later loses it. With a manifest, a file whose sha256 differs from the manifest's fails
  (``allow_changed`` processes it with a warning).
- **Kill safety**: workers compute, only the batch process (the client) writes entries, each once, as its
  result arrives. Local worker processes end when the batch process dies (even by SIGKILL,
  :func:`fullformer.fileio.stop_with_parent`); a re-run finishes the rest.
- **Splits**: with a manifest, ``OUT/splits.json`` records each processed model's split, merged with the
  file already there (running ``--split train`` then ``--split val`` keeps both). Without a manifest, new
  models go to ``train`` unless splits.json already places them.
- **Where it runs** (:mod:`curation.cluster`): joblib processes on this machine (``workers``; each gives
  open3d ``cores / workers`` threads), or a Dask cluster (``scheduler="local:N"`` or ``"tcp://host:8786"``,
  one thread per task). On a cluster the workers read the meshes at the same absolute path as the client
  (a shared file system) and never touch ``OUT``; a model whose task was lost with its workers gets an
  ``errors.jsonl`` row and a re-run does it; a lost scheduler raises ClusterError after saving what
  arrived. Resume is decided by the client before any task is sent (it reads each existing entry's head
  and its source file's sha256). Recipes (SLURM through dask-jobqueue): docs/cluster.md.

``fullformer-prep hulls`` (:func:`run_hulls`) runs :func:`fullformer.data.hulls.add_hull_inputs` the same
way: the interior definition per entry on the workers (they read the cache and the source meshes), the
client stores each hull input.
"""
from __future__ import annotations

import datetime as _dt
import json
import logging
import time
from pathlib import Path

from tqdm import tqdm

from fullformer import limits
from fullformer.config import config_to_dict
from fullformer.data.cache import (SPLITS_FILE, SPLIT_NAMES, entry_path, entry_status, remove_stale_temp_files,
                                   save_entry, write_splits)
from fullformer.data.hulls import add_hull_inputs, interior_faces_fn
from fullformer.data.preprocess import (PrepConfig, load_prep_config, preprocess_mesh, preset_tag,
                                        shapenet_ids_from_path)
from fullformer.fileio import (append_jsonl, check_writable_space, read_jsonl, stop_with_parent, write_json_atomic,
                              write_text_atomic)
from fullformer.meshio import SUPPORTED_SUFFIXES, check_mesh_content, file_sha256, load_mesh
from fullformer.provenance import provenance

from .cluster import TaskLost, open_runner, parse_scheduler

logger = logging.getLogger(__name__)

ERRORS_FILE = "errors.jsonl"
SUMMARY_FILE = "prep_summary.json"


def run_sample_udf(shapenet_dir, out_dir, preset="full-cars", manifest=None, split: str = "all",
                   workers: int = 1, seed: int = 0, progress: bool = True, model_paths=None,
                   overrides=None, synset: str | None = None, input_dir=None, allow_changed: bool = False,
                   scheduler: str | None = None) -> dict:
    """Preprocess a dataset into ``out_dir`` (one ``.npz`` per model). Returns the run summary.

    shapenet_dir: ShapeNetCore v2 layout ``DIR/<synset>/<id>/models/model_normalized.obj``.
    preset: a preset name (``full-cars``, ``shapenet-cars``, ``planes``, ``chairs``, ``cpu-small``), a YAML
        path, a dict or a :class:`PrepConfig`; ``overrides``: ``["n_boundary_per_sigma=50000", ...]``.
    manifest: a published ``manifest.json`` (or its folder); its ``split`` ids are processed (``all``: every
        split). Without a manifest every model of the synset (``synset`` or the preset's) under
        ``shapenet_dir`` is processed.
    model_paths: explicit mesh paths instead of discovery (ids from the ShapeNet layout or the file stem).
    input_dir: any tree of mesh files instead of ``shapenet_dir`` (pass ``shapenet_dir=None``; ids from relative
        paths, map in ``out_dir/input_ids.json``; :mod:`curation.shapenet`).
    allow_changed: with a manifest, a model whose file no longer matches the manifest's sha256 fails (its
        errors.jsonl row says so); ``allow_changed=True`` processes it with a warning (counted as ``changed``).
    workers: >= 1 processes, or -1 for one per core; seed: >= 0. Bad values raise ValueError before any work.
    scheduler: None (joblib, ``workers``), ``"local:N"`` or a Dask scheduler address (:mod:`curation.cluster`;
    raises ClusterError when it cannot be reached, a worker cannot run the job, or it goes away mid-batch).
    Returns {"done", "skipped", "failed", "total", "seconds", "seconds_per_model", "preset", "out_dir", ...};
    ``seconds_per_model`` is the mean wall time of the models actually processed.
    """
    t_start = time.perf_counter()
    check_workers(workers)
    check_seed(seed)
    cfg = preset if isinstance(preset, PrepConfig) else load_prep_config(preset, overrides=overrides)
    check_prep_sizes(cfg)
    spec = parse_scheduler(scheduler)
    if spec.kind != "joblib":  # workers elsewhere open the meshes by the client's absolute paths
        shapenet_dir, input_dir = _absolute(shapenet_dir), _absolute(input_dir)
        model_paths = [_absolute(p) for p in model_paths] if model_paths is not None else None
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    check_writable_space(out_dir)  # a full disk fails now, not as a row per model
    if remove_stale_temp_files(out_dir):  # left by a killed run: never read as entries, cleaned up here
        logger.info("%s: removed temp files of an interrupted run", out_dir)
    jobs, source = _collect_jobs(shapenet_dir, cfg, manifest, split, model_paths, synset, input_dir, out_dir)
    tag = preset_tag(cfg)
    logger.info("sample-udf: %d models, preset %s, seed %d, %s -> %s", len(jobs), tag, seed,
                spec.describe() if spec.kind != "joblib" else f"{workers} worker(s)", out_dir)

    counts = {"done": 0, "skipped": 0, "failed": 0, "changed": 0}
    processed_seconds = []
    in_cache: dict[str, str | None] = {}  # model id -> split, for the models whose entry now exists
    run_id = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    bar = tqdm(total=len(jobs), desc=f"sample-udf {cfg.name}", unit="model", disable=not progress)

    def record(result: dict) -> None:
        counts[result["status"]] += 1
        counts["changed"] += bool(result.get("changed"))
        if result["status"] == "failed":
            # appended (fsynced) as it happens; compacted to one row per model when the batch ends
            append_jsonl(out_dir / ERRORS_FILE, {
                "model_id": result["id"], "path": result["path"], "error": result["error"],
                "preset": tag, "seed": seed, "run_utc": run_id})
            logger.warning("failed %s (%s): %s", result["id"], result["path"], result["error"])
        else:
            in_cache[result["id"]] = result["split"]
            if result["status"] == "done":
                processed_seconds.append(result["seconds"])
        bar.update(1)
        bar.set_postfix(done=counts["done"], skipped=counts["skipped"], failed=counts["failed"])

    try:
        todo = []
        for job in jobs:  # resume is decided here, by the only writer, before any task is sent
            skipped = _skip_result(job, out_dir, tag, seed, allow_changed)
            if skipped is None:
                todo.append(job)
            else:
                record(skipped)
        if todo:
            with open_runner(scheduler, workers, inputs=_input_roots(shapenet_dir, input_dir, todo)) as runner:
                tasks = runner.map_unordered(_prep_one, todo, cfg, seed, runner.threads_per_task, runner.owner_pid,
                                             allow_changed)
                for job, result in tasks:
                    if isinstance(result, TaskLost):
                        result = {"id": job["id"], "path": job["path"], "split": job["split"], "status": "failed",
                                  "error": f"TaskLost: {job['path']}: {result.reason}"}  # no entry: a re-run does it
                    elif result["status"] == "done":
                        save_entry(entry_path(out_dir, job["id"]), result.pop("entry"))
                    record(result)
    finally:
        bar.close()
        # Also after an interrupt: the entries written so far get their splits.
        _merge_splits(out_dir, in_cache)
        _compact_errors(out_dir / ERRORS_FILE, succeeded=set(in_cache))

    seconds = time.perf_counter() - t_start
    summary = {
        **counts, "total": len(jobs), "seconds": round(seconds, 3),
        "seconds_per_model": round(sum(processed_seconds) / len(processed_seconds), 4) if processed_seconds else None,
        "preset": cfg.name, "preset_tag": tag, "seed": seed, "workers": workers, "split": split,
        "scheduler": spec.describe(),
        "manifest": str(manifest) if manifest else None, "out_dir": str(out_dir), "source": source,
        "errors_file": str(out_dir / ERRORS_FILE) if counts["failed"] else None,
    }
    write_json_atomic(out_dir / SUMMARY_FILE, {**summary, "config": config_to_dict(cfg),
                                               "provenance": provenance(config_to_dict(cfg), seed=seed)})
    logger.info("sample-udf: %(done)d done, %(skipped)d skipped, %(failed)d failed in %(seconds).1f s", summary)
    return summary


def run_hulls(cache_dir, interior=None, overwrite: bool = False, workers: int = 1, scheduler: str | None = None,
              progress: bool = True) -> dict:
    """``fullformer-prep hulls``: :func:`fullformer.data.hulls.add_hull_inputs` over ``cache_dir`` with THE
    interior definition (``interior``: InteriorParams, defaults when None), the per-entry work on joblib
    processes (``workers``) or a Dask cluster (``scheduler``, as in :func:`run_sample_udf`); only this process
    writes. A lost task becomes a failure (a re-run does it). Returns add_hull_inputs' dict."""
    check_workers(workers)
    spec = parse_scheduler(scheduler)
    cache_dir = Path(_absolute(cache_dir)) if spec.kind != "joblib" else Path(cache_dir)
    mask_fn = interior_faces_fn(interior)
    with open_runner(scheduler, workers, inputs=[str(cache_dir)]) as runner:
        def on_runner(fn, paths, *args):
            for path, result in runner.map_unordered(fn, paths, *args):
                if isinstance(result, TaskLost):
                    yield path, None, result.reason
                else:
                    yield path, result, None

        return add_hull_inputs(cache_dir, mask_fn=mask_fn, overwrite=overwrite, progress=progress,
                               map_unordered=on_runner)


def format_summary(summary: dict) -> str:
    """One line for the CLI."""
    spm = summary["seconds_per_model"]
    per = f"{spm:.2f} s/model" if spm is not None else "no model processed"
    line = (f"{summary['done']} done, {summary['skipped']} skipped, {summary['failed']} failed "
            f"of {summary['total']} in {summary['seconds']:.1f} s ({per}) -> {summary['out_dir']}")
    if summary["failed"]:
        line += f"; errors: {summary['errors_file']}"
    return line


# ----------------------------------------------------------------------------- jobs
def _collect_jobs(shapenet_dir, cfg: PrepConfig, manifest, split: str, model_paths, synset, input_dir=None,
                  out_dir=None) -> tuple[list[dict], dict | None]:
    """([{"id", "synset", "path", "split"}] sorted by id (split None without a manifest), source record)."""
    if split not in SPLIT_NAMES + ("all",):
        raise ValueError(f"split must be one of {SPLIT_NAMES + ('all',)}, got {split!r}")
    if model_paths is not None:
        jobs = []
        for p in model_paths:
            model_id, path_synset = shapenet_ids_from_path(p)
            jobs.append({"id": model_id, "synset": path_synset or synset or cfg.synset, "path": str(p),
                         "split": None})
        return sorted(jobs, key=lambda j: j["id"]), {"kind": "model_paths"}

    from .shapenet import model_source, write_id_map

    if manifest is None:
        if split != "all":
            raise ValueError(f"--split {split} needs a manifest (without one every model is processed)")
        source = model_source(shapenet_dir, input_dir, synset or cfg.synset)
        refs = source.discover()
        if out_dir is not None:
            write_id_map(out_dir, source, refs)
        return [{"id": r.id, "synset": r.synset, "path": str(r.path), "split": None} for r in refs], source.record()

    from .manifest import check_synset, load_manifest, manifest_split_ids

    loaded = load_manifest(manifest)  # validates the synset and every id before any path is built
    source_synset = synset or loaded.get("source", {}).get("synset") or cfg.synset
    check_synset(source_synset, manifest)
    expected_sha = {m["id"]: m.get("sha256") for m in loaded["models"]}
    source = model_source(shapenet_dir, input_dir, source_synset)
    path_of = source.resolver()
    wanted = SPLIT_NAMES if split == "all" else (split,)
    jobs = []
    for name in wanted:
        for model_id in manifest_split_ids(manifest, name):
            jobs.append({"id": model_id, "synset": source_synset, "split": name,
                         "path": str(path_of(model_id)), "sha256": expected_sha.get(model_id) or None})
    return sorted(jobs, key=lambda j: j["id"]), source.record()


def _absolute(path):
    return None if path is None else str(Path(path).resolve())


def _input_roots(shapenet_dir, input_dir, jobs) -> list[str]:
    """What every worker must see: the dataset folder (or the folders of explicit model paths) and the first
    model file (an empty mount at the folder's path is not the data)."""
    root = shapenet_dir if shapenet_dir is not None else input_dir
    roots = [str(root)] if root is not None else sorted({str(Path(job["path"]).parent) for job in jobs})
    return roots + [str(jobs[0]["path"])] if jobs else roots


def _skip_result(job: dict, out_dir: Path, tag: str, seed: int, allow_changed: bool) -> dict | None:
    """The client's resume check: a "skipped" result when ``job``'s entry is valid for its source file as it is
    now (and, with a manifest, that file matches it or ``allow_changed``), else None (the job goes to a
    worker, which reports any problem with the file)."""
    target = entry_path(out_dir, job["id"])
    path = Path(job["path"])
    if not target.exists() or not path.is_file():
        return None
    sha = file_sha256(path)
    expected = job.get("sha256")
    changed = bool(expected and sha != expected)
    if changed and not allow_changed:
        return None
    status = entry_status(target, sha, tag, seed)
    if status != "valid":
        if status != "missing":
            logger.info("redoing %s: %s", job["id"], status)
        return None
    return {"id": job["id"], "path": job["path"], "split": job["split"], "status": "skipped", "changed": changed}


def _prep_one(job: dict, cfg: PrepConfig, seed: int, n_threads: int, owner_pid: int | None = None,
              allow_changed: bool = False) -> dict:
    """Worker task: preprocess one model -> {"id", "path", "split", "status": "done", "entry": CacheEntry,
    "seconds"} or {..., "status": "failed", "error"}. Writes nothing (the client saves the entry). Never
    raises for a bad model.

    owner_pid: the batch process; a local worker process it started stops when it dies.
    """
    if owner_pid is not None:
        stop_with_parent(owner_pid)
    t = time.perf_counter()
    result = {"id": job["id"], "path": job["path"], "split": job["split"]}
    path = Path(job["path"])
    try:
        if not path.is_file():
            load_mesh(path)  # raises MeshError naming the problem (missing, a directory, a pipe, ...)
        size = path.stat().st_size
        if size and path.suffix.lower() in SUPPORTED_SUFFIXES:  # a padded file: refused before it is hashed
            check_mesh_content(path, path.suffix.lower(), size)  # (load_mesh's own first check, same message)
        sha = file_sha256(path)
        expected = job.get("sha256")
        if expected and sha != expected:
            problem = (f"{path}: file changed since the manifest was published (sha256 {sha[:12]}..., manifest "
                       f"{expected[:12]}...)")
            if not allow_changed:
                raise ManifestMismatch(problem + "; refused (pass --allow-changed to process it anyway)")
            logging.getLogger(__name__).warning("%s; processing it anyway (--allow-changed)", problem)
            result["changed"] = True
        entry = preprocess_mesh(path, cfg, seed=seed, model_id=job["id"], synset=job["synset"],
                                n_threads=n_threads, source_sha256=sha)
    except Exception as exc:  # noqa: BLE001 -- any per-model failure is recorded, the batch goes on
        message = str(exc) if str(path) in str(exc) else f"{path}: {exc}"  # every row names its file
        return {**result, "status": "failed", "error": f"{type(exc).__name__}: {message}"}
    return {**result, "status": "done", "entry": entry, "seconds": time.perf_counter() - t}


class ManifestMismatch(ValueError):
    """A model file's bytes differ from the sha256 its manifest records."""


def check_workers(workers) -> int:
    """``workers`` as joblib gets it: 1 .. 4 x the cores, or -1 for one per core (:mod:`fullformer.limits`)."""
    return limits.check_workers(workers, "workers")


def check_seed(seed) -> int:
    """Sampling seeds are in [0, 2^32) (:mod:`fullformer.limits`). Raises ValueError otherwise."""
    return limits.check_seed(seed, "seed")


def check_prep_sizes(cfg: PrepConfig) -> None:
    """Refuse a preprocessing config whose per-model arrays cannot fit in memory, before any model is read
    (otherwise every model fails with its own MemoryError row). ValueError names the key and the limit."""
    per = limits.BYTES_PER_PREP_SAMPLE
    for key in ("n_input_points", "n_surface_points", "n_fps", "n_uniform", "n_boundary_per_sigma"):
        n, copies = getattr(cfg, key), len(cfg.sigmas) if key == "n_boundary_per_sigma" else 1
        limits.check_memory(key, n, n * copies * per, f"{per} B per sample" + (f", x {copies} sigmas" if copies > 1
                                                                               else ""))
    limits.check_grid_resolution(cfg.voxel_resolution, "voxel_resolution")


def _compact_errors(path: Path, succeeded: set) -> None:
    """errors.jsonl -> one row per failed model (its latest failure); models that now have a valid entry lose
    their old rows. Rewritten atomically; a run killed before this keeps its appended rows, and the next
    run compacts them."""
    if not path.exists():
        return
    latest: dict[str, dict] = {}
    for row in read_jsonl(path):
        latest.pop(row.get("model_id"), None)  # re-insert: file order follows the latest failure
        latest[row.get("model_id")] = row
    rows = [r for i, r in latest.items() if i not in succeeded]
    if not rows:
        path.unlink()
        return
    write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))


def _merge_splits(out_dir: Path, in_cache: dict) -> None:
    """Merge {id: split or None} into OUT/splits.json (manifest splits win; None keeps an existing place)."""
    if not in_cache and (out_dir / SPLITS_FILE).exists():
        return
    existing = {}
    if (out_dir / SPLITS_FILE).exists():
        try:
            existing = json.loads((out_dir / SPLITS_FILE).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            logger.warning("%s unreadable (%s); rewriting it", out_dir / SPLITS_FILE, exc)
    splits = {name: set(existing.get(name, [])) for name in SPLIT_NAMES}
    placed = set().union(*splits.values())
    for model_id, name in in_cache.items():
        if name is None:
            if model_id not in placed:
                splits["train"].add(model_id)
            continue
        for other in SPLIT_NAMES:
            splits[other].discard(model_id)
        splits[name].add(model_id)
    write_splits(out_dir, {k: sorted(v) for k, v in splits.items()})
