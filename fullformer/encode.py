"""Encoding a cache: the frozen VQUDF of a run turns every cached shape (and every hull input of the completion
pairs, :func:`encode_hulls`) into its token sequence.

Sits beside :mod:`fullformer.reconstruct` (both run a trained VQUDF over data); the token-set format and
the grid <-> sequence order it writes are those of :mod:`fullformer.data.tokens`.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .config import config_to_dict
from .data.cache import (CacheError, entry_path, load_entry, packed_length, read_splits, remove_stale_temp_files,
                         unpack_voxels)
from .data.hulls import HULL_KEY, entries_with_hull, hull_tokens_dir
from .data.tokens import (SPLIT_NAMES, SUMMARY_FILE, TokenError, TokenSet, grid_to_sequence, load_token_set,
                          save_token_set, split_path)
from .fileio import write_json_atomic
from .provenance import provenance
from .runlock import run_lock

logger = logging.getLogger(__name__)


def encode_cache(vqudf_run, cache_dir, out_dir, device: str = "auto", batch_size: int = 8,
                 progress: bool = True) -> dict:
    """Encode every cached shape of every split with the frozen VQUDF of ``vqudf_run`` into ``out_dir``.

    A split already encoded by the same checkpoint from the same ids is kept (resume). Entries that fail to
    load (missing, torn by a killed writer, another voxel resolution) are recorded in the summary and
    ``meta_json`` and skipped. ``out_dir`` has one writer: it is locked while encoding (a second encode into
    it raises :class:`fullformer.runlock.RunLockedError`). Kill-safe: each split's token set is written
    atomically when it is complete and ``tokens.json`` last, so a re-run after a kill keeps the finished
    splits and ends with the same files as an uninterrupted run. Returns the summary (also written to
    ``out_dir/tokens.json``).
    """
    from .device import select_device
    from .runs import load_run

    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"--batch-size={batch_size!r} is out of range (allowed: an integer >= 1)")
    dev = select_device(device)
    run = load_run(vqudf_run, "vqudf", dev)
    model, cfg, sha = run.model, run.config, run.sha256
    ckpt_path = _vqudf_checkpoint_path(vqudf_run, sha)
    out_dir = Path(out_dir)
    with run_lock(out_dir, "fullformer encode"):
        removed = remove_stale_temp_files(out_dir) + remove_stale_temp_files(hull_tokens_dir(out_dir))
        if removed:
            logger.info("%s: removed %d temp files of an interrupted run", out_dir, removed)
        summary = _encode_splits(model, cfg, sha, ckpt_path, vqudf_run, cache_dir, out_dir, dev, batch_size, progress)
        # completion pairs: hull tokens by the same frozen VQUDF (TOKENS/hull/)
        summary["hull"] = encode_hulls(model, sha, ckpt_path, cache_dir, out_dir, batch_size=batch_size,
                                       progress=progress)
        write_json_atomic(out_dir / SUMMARY_FILE, summary)
    return summary


def _encode_splits(model, cfg, sha: str, ckpt_path: str, vqudf_run, cache_dir, out_dir: Path, dev, batch_size: int,
                   progress: bool) -> dict:
    v, k = int(model.codebook_size), int(model.grid_size)
    splits = read_splits(cache_dir)
    summary = {"vqudf_run": str(vqudf_run), "vqudf_sha256": sha, "vqudf_checkpoint": ckpt_path,
               "cache_dir": str(cache_dir), "codebook_size": v, "grid_size": k, "splits": {}, "failures": []}
    for split in SPLIT_NAMES:
        ids = list(splits.get(split, []))
        path = split_path(out_dir, split)
        if path.exists():
            try:
                old = load_token_set(path)
                if old.vqudf_sha256 == sha and set(old.ids) | set(old.meta.get("failed_ids", [])) == set(ids):
                    logger.info("%s: up to date (%d sequences), skipped", path, len(old))
                    summary["splits"][split] = {"n": len(old), "skipped": True}
                    summary["failures"] += old.meta.get("failures", [])
                    continue
            except TokenError as exc:
                logger.warning("re-encoding %s: %s", path, exc)
        done_ids, seqs, failures = [], [], []
        bar = tqdm(total=len(ids), desc=f"encode {split}", disable=not progress, unit="shape")
        for start in range(0, len(ids), batch_size):
            batch_ids, vox = [], []
            for mid in ids[start:start + batch_size]:
                try:
                    vox.append(_load_voxels(cache_dir, mid, "voxels_packed", int(model.input_resolution)))
                    batch_ids.append(mid)
                except CacheError as exc:
                    logger.error("skipping %s: %s", mid, exc)
                    failures.append({"id": mid, "split": split, "error": str(exc)})
            if vox:
                seqs.append(encode_voxels(model, vox, dev))
                done_ids += batch_ids
            bar.update(len(ids[start:start + batch_size]))
        bar.close()
        sequences = np.concatenate(seqs) if seqs else np.zeros((0, k ** 3), dtype=np.int32)
        meta = provenance(None, vqudf_config=config_to_dict(cfg), vqudf_run=str(vqudf_run), cache_dir=str(cache_dir),
                          failures=failures, failed_ids=[f["id"] for f in failures])
        save_token_set(path, TokenSet(split=split, ids=done_ids, sequences=sequences, codebook_size=v, grid_size=k,
                                      vqudf_sha256=sha, vqudf_checkpoint=ckpt_path, meta=meta))
        summary["splits"][split] = {"n": len(done_ids), "skipped": False}
        summary["failures"] += failures
        logger.info("%s: %d sequences of %d tokens (%d failures)", path, len(done_ids), k ** 3, len(failures))
    return summary


def _load_voxels(cache_dir, model_id: str, key: str, resolution: int) -> np.ndarray:
    """One entry's packed grid ``key`` -> (R, R, R) bool; CacheError when the entry is missing, torn, of
    another resolution than the VQUDF's, or its grid has the wrong number of bytes."""
    path = entry_path(cache_dir, model_id)
    raw = load_entry(path, keys=(key, "voxel_resolution"))
    res = int(raw["voxel_resolution"])
    if res != resolution:
        raise CacheError(f"{path}: voxel resolution {res}, VQUDF expects {resolution}")
    packed = np.asarray(raw[key])
    if packed.shape != (packed_length(res),):
        raise CacheError(f"{path}: {key} has shape {packed.shape}, expected ({packed_length(res)},) for R={res} "
                         "(a damaged entry; re-run prep)")
    return unpack_voxels(packed, res)


def encode_voxels(model, voxels, device):
    """A list of (R, R, R) occupancy grids -> (N, K^3) int32 token sequences of the frozen VQUDF ``model``
    (order: :func:`fullformer.data.tokens.grid_to_sequence`)."""
    import torch

    x = torch.from_numpy(np.stack(voxels).astype(np.float32)).to(device)
    with torch.no_grad():
        _, indices, _, _ = model.quantize(model.encode(x))
    return grid_to_sequence(indices).cpu().numpy().astype(np.int32)


def encode_hulls(model, vqudf_sha256: str, vqudf_checkpoint: str, cache_dir, tokens_dir, batch_size: int = 8,
                 progress: bool = True) -> dict:
    """Hull tokens of every entry with a hull input (:mod:`fullformer.data.hulls`), per split, into
    ``TOKENS/hull/<split>.npz``.

    model: the frozen VQUDF (eval mode, on its device) that made ``TOKENS``; sha256 / checkpoint path are
    recorded as in the full shapes' token set. Nothing is written when no entry has a hull. A split already
    encoded by the same checkpoint from the same ids is kept. Returns {"n": {split: count}, "failures": [...]}.
    """
    splits = read_splits(cache_dir)
    ids = {s: entries_with_hull(cache_dir, splits.get(s, [])) for s in SPLIT_NAMES}
    summary = {"n": {s: 0 for s in SPLIT_NAMES}, "failures": [], "dir": str(hull_tokens_dir(tokens_dir))}
    if not any(ids.values()):
        return summary
    dev = next(model.parameters()).device
    v, k, r = int(model.codebook_size), int(model.grid_size), int(model.input_resolution)
    for split in SPLIT_NAMES:
        path = split_path(hull_tokens_dir(tokens_dir), split)
        if path.exists():
            try:
                old = load_token_set(path)
                if old.vqudf_sha256 == vqudf_sha256 and set(old.ids) | set(old.meta.get("failed_ids", [])) == set(ids[split]):
                    summary["n"][split] = len(old)
                    continue
            except TokenError as exc:
                logger.warning("re-encoding %s: %s", path, exc)
        done, seqs, failures = [], [], []
        for start in range(0, len(ids[split]), batch_size):
            batch, vox = [], []
            for mid in ids[split][start:start + batch_size]:
                try:
                    vox.append(_load_voxels(cache_dir, mid, HULL_KEY, r))
                    batch.append(mid)
                except CacheError as exc:
                    failures.append({"id": mid, "split": split, "error": str(exc)})
            if vox:
                seqs.append(encode_voxels(model, vox, dev))
                done += batch
        meta = provenance(None, cache_dir=str(cache_dir), what="hull tokens (completion pairs)", failures=failures,
                          failed_ids=[f["id"] for f in failures])
        save_token_set(path, TokenSet(split=split, ids=done, sequences=np.concatenate(seqs) if seqs else
                                      np.zeros((0, k ** 3), np.int32), codebook_size=v, grid_size=k,
                                      vqudf_sha256=vqudf_sha256, vqudf_checkpoint=vqudf_checkpoint, meta=meta))
        summary["n"][split] = len(done)
        summary["failures"] += failures
    logger.info("%s: hull tokens %s", hull_tokens_dir(tokens_dir), summary["n"])
    return summary


def _vqudf_checkpoint_path(vqudf_run, sha: str) -> str:
    """The checkpoint file of ``vqudf_run`` (absolute path), recorded so a later check can re-hash it."""
    from .checkpoint import checkpoint_sha256, resolve_checkpoint

    path = resolve_checkpoint(vqudf_run).resolve()
    if checkpoint_sha256(path) != sha:  # the run moved on while we were loading it
        raise TokenError(f"{path}: checkpoint changed while encoding (sha256 mismatch); re-run encode")
    return str(path)
