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
- **Kill safety**: local worker processes end when the batch process dies (even by SIGKILL) and write
  nothing after its death (:func:`fullformer.fileio.stop_with_parent`); a re-run finishes the rest.
- **Splits**: with a manifest, ``OUT/splits.json`` records each processed model's split, merged with the
  file already there (running ``--split train`` then ``--split val`` keeps both). Without a manifest, new
  models go to ``train`` unless splits.json already places them.
- **Parallel**: joblib processes (``workers``); each worker gives open3d ``cores / workers`` threads.

Running on a cluster (Dask or Ray)
----------------------------------
The per-model tasks go through ``joblib.Parallel``, so any joblib backend can run them; the function itself
does not change. Every worker needs this package installed and must see the same paths (shared file
system) for the ShapeNet folder and ``OUT``::

    # Dask: pip install "dask[distributed]"; start a scheduler + workers (dask-scheduler / dask-worker,
    # dask-jobqueue for SLURM/PBS, dask-kubernetes, ...)
    import joblib
    from dask.distributed import Client
    client = Client("tcp://scheduler:8786")
    with joblib.parallel_config(backend="dask"):
        run_sample_udf(shapenet_dir, out_dir, preset="full-cars", workers=-1)

    # Ray: pip install "ray[default]"; `ray start --head` on one node, `ray start --address=...` on others
    import joblib, ray
    from ray.util.joblib import register_ray
    ray.init(address="auto")
    register_ray()
    with joblib.parallel_config(backend="ray"):
        run_sample_udf(shapenet_dir, out_dir, preset="full-cars", workers=-1)

``workers=-1`` lets the backend use every worker of the cluster. Only the main process writes
``errors.jsonl`` and ``splits.json``; workers write their own ``.npz`` entries atomically, so a crashed
cluster job resumes like a local one.
"""
from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import time
from pathlib import Path

from fullformer.config import config_to_dict
from fullformer.data.cache import (SPLITS_FILE, SPLIT_NAMES, entry_path, entry_status, remove_stale_temp_files,
                                   save_entry, write_splits)
from fullformer.data.preprocess import (PrepConfig, load_prep_config, preprocess_mesh, preset_tag,
                                        shapenet_ids_from_path)
from fullformer.fileio import append_jsonl, read_jsonl, stop_with_parent, write_json_atomic, write_text_atomic
from fullformer.meshio import file_sha256, load_mesh
from fullformer.provenance import provenance

logger = logging.getLogger(__name__)

ERRORS_FILE = "errors.jsonl"
SUMMARY_FILE = "prep_summary.json"


def run_sample_udf(shapenet_dir, out_dir, preset="full-cars", manifest=None, split: str = "all",
                   workers: int = 1, seed: int = 0, progress: bool = True, model_paths=None,
                   overrides=None, synset: str | None = None, input_dir=None, allow_changed: bool = False) -> dict:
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
    Returns {"done", "skipped", "failed", "total", "seconds", "seconds_per_model", "preset", "out_dir", ...};
    ``seconds_per_model`` is the mean wall time of the models actually processed.
    """
    t_start = time.perf_counter()
    check_workers(workers)
    check_seed(seed)
    cfg = preset if isinstance(preset, PrepConfig) else load_prep_config(preset, overrides=overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if remove_stale_temp_files(out_dir):  # left by a killed run: never read as entries, cleaned up here
        logger.info("%s: removed temp files of an interrupted run", out_dir)
    jobs, source = _collect_jobs(shapenet_dir, cfg, manifest, split, model_paths, synset, input_dir, out_dir)
    tag = preset_tag(cfg)
    # open3d threads per worker: all cores for one worker, else an equal share (no oversubscription).
    cores = os.cpu_count() or 1
    n_workers = workers if workers > 0 else max(1, cores + 1 + workers)  # joblib: -1 = all cores
    n_threads = 0 if n_workers == 1 else max(1, cores // n_workers)
    logger.info("sample-udf: %d models, preset %s, seed %d, %d worker(s) -> %s", len(jobs), tag, seed, workers,
                out_dir)

    from joblib import Parallel, delayed
    from tqdm import tqdm

    counts = {"done": 0, "skipped": 0, "failed": 0, "changed": 0}
    processed_seconds = []
    in_cache: dict[str, str | None] = {}  # model id -> split, for the models whose entry now exists
    run_id = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    owner = os.getpid()  # local workers stop when this process dies (fileio.stop_with_parent)
    tasks = (delayed(_prep_one)(job, cfg, str(out_dir), seed, n_threads, owner, allow_changed) for job in jobs)
    results = Parallel(n_jobs=workers, return_as="generator_unordered")(tasks)
    bar = tqdm(total=len(jobs), desc=f"sample-udf {cfg.name}", unit="model", disable=not progress)
    try:
        for result in results:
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
        "manifest": str(manifest) if manifest else None, "out_dir": str(out_dir), "source": source,
        "errors_file": str(out_dir / ERRORS_FILE) if counts["failed"] else None,
    }
    write_json_atomic(out_dir / SUMMARY_FILE, {**summary, "config": config_to_dict(cfg),
                                               "provenance": provenance(config_to_dict(cfg), seed=seed)})
    logger.info("sample-udf: %(done)d done, %(skipped)d skipped, %(failed)d failed in %(seconds).1f s", summary)
    return summary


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


def _prep_one(job: dict, cfg: PrepConfig, out_dir: str, seed: int, n_threads: int, owner_pid: int | None = None,
              allow_changed: bool = False) -> dict:
    """Worker task: skip a valid entry, else preprocess and save. Never raises for a bad model.

    owner_pid: the batch process; a worker process it started stops when it dies (and writes nothing after).
    """
    if owner_pid is not None:
        stop_with_parent(owner_pid)
    t = time.perf_counter()
    result = {"id": job["id"], "path": job["path"], "split": job["split"]}
    path = Path(job["path"])
    try:
        if not path.is_file():
            load_mesh(path)  # raises MeshError naming the problem (missing, a directory, a pipe, ...)
        sha = file_sha256(path)
        expected = job.get("sha256")
        if expected and sha != expected:
            problem = (f"{path}: file changed since the manifest was published (sha256 {sha[:12]}..., manifest "
                       f"{expected[:12]}...)")
            if not allow_changed:
                raise ManifestMismatch(problem + "; refused (pass --allow-changed to process it anyway)")
            logging.getLogger(__name__).warning("%s; processing it anyway (--allow-changed)", problem)
            result["changed"] = True
        target = entry_path(out_dir, job["id"])
        status = entry_status(target, sha, preset_tag(cfg), seed)
        if status == "valid":
            return {**result, "status": "skipped"}
        if status != "missing":
            logging.getLogger(__name__).info("redoing %s: %s", job["id"], status)
        entry = preprocess_mesh(path, cfg, seed=seed, model_id=job["id"], synset=job["synset"],
                                n_threads=n_threads, source_sha256=sha)
        save_entry(target, entry)
    except Exception as exc:  # noqa: BLE001 -- any per-model failure is recorded, the batch goes on
        message = str(exc) if str(path) in str(exc) else f"{path}: {exc}"  # every row names its file
        return {**result, "status": "failed", "error": f"{type(exc).__name__}: {message}"}
    return {**result, "status": "done", "seconds": time.perf_counter() - t}


class ManifestMismatch(ValueError):
    """A model file's bytes differ from the sha256 its manifest records."""


def check_workers(workers) -> int:
    """``workers`` as joblib gets it: >= 1 processes, or -1 for one per core. Raises ValueError otherwise."""
    if isinstance(workers, bool) or not isinstance(workers, int) or not (workers >= 1 or workers == -1):
        raise ValueError(f"workers must be >= 1, or -1 for one per CPU core, got {workers!r}")
    return workers


def check_seed(seed) -> int:
    """Sampling seeds are >= 0 (numpy's SeedSequence refuses negative ones). Raises ValueError otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return seed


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
