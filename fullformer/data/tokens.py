"""Token sequences: the one grid <-> sequence order, the token-set file format, and ``encode_cache``.

**Order.** VQUDF quantizes a shape into a ``(K, K, K)`` grid of code indices laid out ``[ix, iy, iz]`` (the
layout of :mod:`fullformer.frame`). The sequence is that grid flattened **row-major over (ix, iy, iz)**:
``position = (ix * K + iy) * K + iz`` -- x varies slowest, z fastest: the order of
``fullformer.frame.cell_centers(K)`` (and of ``grid_node_coords(K)`` meshed ``indexing="ij"``).
:func:`grid_to_sequence`, :func:`sequence_to_grid`, :func:`token_cell` and :func:`cell_position` are the only
places that know this. Where a code sits in space depends on how VQUDF resamples its features: the current
VQUDF (trilinear, ``align_corners=True``) places grid index ``(ix, iy, iz)`` at the *node*
``grid_node_coords(K)[[ix, iy, iz]]``; ``cell_centers(K)[position]`` is the same index read as a cell.

**Token set.** ``TOKENS/<split>.npz`` for each split in ``train/val/test`` (empty splits are written too),
plus ``TOKENS/tokens.json`` (a readable summary). Keys of each ``.npz``:

=================  =========  ==========  ==========================================================
key                dtype      shape       meaning
=================  =========  ==========  ==========================================================
format_version     int32      ()          :data:`FORMAT_VERSION`
split              str        ()          ``train`` / ``val`` / ``test``
ids                str        (N,)        cache model ids, in the order of ``sequences``
sequences          int32      (N, K^3)    code indices in ``[0, codebook_size)``, order above
codebook_size      int32      ()          V: number of VQUDF codes (GPT vocab = V + 2 specials)
grid_size          int32      ()          K
vqudf_sha256       str        ()          sha256 of the VQUDF checkpoint that made the tokens
vqudf_checkpoint   str        ()          path of that checkpoint (absolute, at encode time)
meta_json          str        ()          JSON: provenance (versions, config, time), failures
=================  =========  ==========  ==========================================================

A token set whose ``vqudf_sha256`` differs from the VQUDF checkpoint in use is *stale* (the codebook it
indexes no longer exists); :func:`check_fresh` turns that into a :class:`TokenError`.
"""
from __future__ import annotations

import json
import logging
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..fileio import atomic_path, write_json_atomic

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
SPLIT_NAMES = ("train", "val", "test")
SUMMARY_FILE = "tokens.json"
_KEYS = ("format_version", "split", "ids", "sequences", "codebook_size", "grid_size", "vqudf_sha256",
         "vqudf_checkpoint", "meta_json")


class TokenError(ValueError):
    """A token set is unreadable, malformed, stale, or does not fit a model; the message names the file."""


# --- the order ---------------------------------------------------------------------------------------------

def grid_to_sequence(indices):
    """(B, K, K, K) code grid laid out [ix, iy, iz] -> (B, K^3) sequence, row-major (x slowest, z fastest).

    Works for numpy arrays and torch tensors (returns the same kind)."""
    if indices.ndim != 4 or not (indices.shape[1] == indices.shape[2] == indices.shape[3]):
        raise ValueError(f"expected a (B, K, K, K) code grid, got shape {tuple(indices.shape)}")
    return indices.reshape(indices.shape[0], -1)


def sequence_to_grid(sequences, grid_size: int):
    """(B, K^3) sequence -> (B, K, K, K) code grid laid out [ix, iy, iz]; inverse of :func:`grid_to_sequence`."""
    k = int(grid_size)
    if sequences.ndim != 2 or sequences.shape[1] != k ** 3:
        raise ValueError(f"expected a (B, {k ** 3}) sequence for K={k}, got shape {tuple(sequences.shape)}")
    return sequences.reshape(sequences.shape[0], k, k, k)


def token_cell(position: int, grid_size: int) -> tuple[int, int, int]:
    """Sequence position -> the (ix, iy, iz) grid cell it codes; its centre is ``cell_centers(K)[position]``."""
    k = int(grid_size)
    if not 0 <= position < k ** 3:
        raise ValueError(f"position {position} outside a sequence of {k ** 3} tokens")
    ix, rest = divmod(int(position), k * k)
    iy, iz = divmod(rest, k)
    return ix, iy, iz


def cell_position(ix: int, iy: int, iz: int, grid_size: int) -> int:
    """(ix, iy, iz) -> sequence position; inverse of :func:`token_cell`."""
    k = int(grid_size)
    return (int(ix) * k + int(iy)) * k + int(iz)


# --- the file format -----------------------------------------------------------------------------------------

@dataclass
class TokenSet:
    """One split of a token set (see the module docstring)."""

    split: str
    ids: list
    sequences: np.ndarray  # (N, K^3) int32
    codebook_size: int
    grid_size: int
    vqudf_sha256: str
    vqudf_checkpoint: str = ""
    meta: dict = field(default_factory=dict)
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def sequence_length(self) -> int:
        return self.grid_size ** 3


def split_path(tokens_dir, split: str) -> Path:
    return Path(tokens_dir) / f"{split}.npz"


def save_token_set(path, ts: TokenSet) -> None:
    """Write one split atomically."""
    seq = np.asarray(ts.sequences, dtype=np.int32).reshape(len(ts.ids), ts.grid_size ** 3)
    arrays = dict(
        format_version=np.array(FORMAT_VERSION, dtype=np.int32), split=np.array(ts.split),
        ids=np.array([str(i) for i in ts.ids], dtype=str).reshape(-1), sequences=seq,
        codebook_size=np.array(ts.codebook_size, dtype=np.int32), grid_size=np.array(ts.grid_size, dtype=np.int32),
        vqudf_sha256=np.array(ts.vqudf_sha256), vqudf_checkpoint=np.array(str(ts.vqudf_checkpoint)),
        meta_json=np.array(json.dumps(ts.meta, default=str)),
    )
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def load_token_set(path) -> TokenSet:
    """Load and validate one split file; any problem is a :class:`TokenError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise TokenError(f"{path}: token file not found (run `fullformer encode` first)")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _KEYS if k not in data.files]
            if missing:
                raise TokenError(f"{path}: not a token file, missing keys {missing}")
            raw = {k: data[k] for k in _KEYS}
    except TokenError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise TokenError(f"{path}: unreadable token file ({type(exc).__name__}: {exc})") from exc
    version = int(raw["format_version"])
    if version != FORMAT_VERSION:
        raise TokenError(f"{path}: token format version {version}, expected {FORMAT_VERSION}; re-run encode")
    v, k = int(raw["codebook_size"]), int(raw["grid_size"])
    seq, ids = raw["sequences"], raw["ids"]
    if v < 1 or k < 1:
        raise TokenError(f"{path}: bad codebook_size {v} or grid_size {k}")
    if seq.ndim != 2 or seq.shape[1] != k ** 3 or ids.ndim != 1 or len(ids) != seq.shape[0]:
        raise TokenError(f"{path}: sequences {seq.shape} / ids {ids.shape} do not fit K={k} (need (N, {k ** 3}))")
    if not np.issubdtype(seq.dtype, np.integer):
        raise TokenError(f"{path}: sequences have dtype {seq.dtype}, expected integers")
    if seq.size and (seq.min() < 0 or seq.max() >= v):
        raise TokenError(f"{path}: code indices outside [0, {v}) (min {seq.min()}, max {seq.max()})")
    try:
        meta = json.loads(str(raw["meta_json"]))
    except json.JSONDecodeError as exc:
        raise TokenError(f"{path}: meta_json is not JSON ({exc})") from exc
    return TokenSet(split=str(raw["split"]), ids=[str(i) for i in ids], sequences=seq.astype(np.int64),
                    codebook_size=v, grid_size=k, vqudf_sha256=str(raw["vqudf_sha256"]),
                    vqudf_checkpoint=str(raw["vqudf_checkpoint"]), meta=meta, path=path)


def load_tokens(tokens_dir, splits=SPLIT_NAMES) -> dict[str, TokenSet]:
    """Load the given splits of ``TOKENS`` and check they agree on vocabulary, K and VQUDF checkpoint."""
    tokens_dir = Path(tokens_dir)
    if not tokens_dir.is_dir():
        raise TokenError(f"{tokens_dir}: token directory not found (run `fullformer encode` first)")
    sets = {s: load_token_set(split_path(tokens_dir, s)) for s in splits}
    first = next(iter(sets.values()))
    for s, ts in sets.items():
        if (ts.codebook_size, ts.grid_size, ts.vqudf_sha256) != (first.codebook_size, first.grid_size,
                                                                  first.vqudf_sha256):
            raise TokenError(f"{ts.path}: split {s!r} was encoded with another VQUDF (codebook {ts.codebook_size},"
                             f" K={ts.grid_size}, sha {ts.vqudf_sha256[:12]}) than {first.path}")
    return sets


def check_fresh(ts: TokenSet, current_vqudf_sha256: str, what: str = "the VQUDF checkpoint") -> None:
    """Raise :class:`TokenError` when ``ts`` was made by another VQUDF checkpoint than ``current_vqudf_sha256``."""
    if ts.vqudf_sha256 != current_vqudf_sha256:
        raise TokenError(f"{ts.path}: stale token set: encoded with VQUDF sha256 {ts.vqudf_sha256[:16]}..., but "
                         f"{what} has sha256 {current_vqudf_sha256[:16]}...; re-run `fullformer encode`")


def check_recorded_checkpoint(ts: TokenSet) -> None:
    """If the VQUDF checkpoint file recorded in ``ts`` still exists, check it is the one that made ``ts``."""
    from ..train.checkpoint import checkpoint_sha256

    ckpt = Path(ts.vqudf_checkpoint) if ts.vqudf_checkpoint else None
    if ckpt is None or not ckpt.is_file():
        logger.warning("%s: recorded VQUDF checkpoint %s not found; cannot check the token set is fresh",
                       ts.path, ts.vqudf_checkpoint or "(none)")
        return
    check_fresh(ts, checkpoint_sha256(ckpt), what=f"{ckpt} (now)")


# --- encoding a cache ---------------------------------------------------------------------------------------

def encode_cache(vqudf_run, cache_dir, out_dir, device: str = "auto", batch_size: int = 8,
                 progress: bool = True) -> dict:
    """Encode every cached shape of every split with the frozen VQUDF of ``vqudf_run`` into ``out_dir``.

    A split already encoded by the same checkpoint from the same ids is kept (resume). Entries that fail to
    load are recorded in the summary and ``meta_json`` and skipped. Returns the summary (also written to
    ``out_dir/tokens.json``).
    """
    import torch
    from tqdm import tqdm

    from ..data.cache import CacheError, entry_path, load_entry, read_splits, unpack_voxels
    from ..device import select_device
    from ..models.vqudf import load_vqudf
    from ..provenance import provenance

    dev = select_device(device)
    model, cfg, sha = load_vqudf(vqudf_run, dev)
    model.eval()
    ckpt_path = _vqudf_checkpoint_path(vqudf_run, sha)
    v, k, r = int(model.codebook_size), int(model.grid_size), int(model.input_resolution)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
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
                    raw = load_entry(entry_path(cache_dir, mid), keys=("voxels_packed", "voxel_resolution"))
                    res = int(raw["voxel_resolution"])
                    if res != r:
                        raise CacheError(f"{entry_path(cache_dir, mid)}: voxel resolution {res}, VQUDF expects {r}")
                    vox.append(unpack_voxels(raw["voxels_packed"], res))
                    batch_ids.append(mid)
                except CacheError as exc:
                    logger.error("skipping %s: %s", mid, exc)
                    failures.append({"id": mid, "split": split, "error": str(exc)})
            if vox:
                x = torch.from_numpy(np.stack(vox).astype(np.float32)).to(dev)
                with torch.no_grad():
                    _, indices, _, _ = model.quantize(model.encode(x))
                seqs.append(grid_to_sequence(indices).cpu().numpy().astype(np.int32))
                done_ids += batch_ids
            bar.update(len(ids[start:start + batch_size]))
        bar.close()
        sequences = np.concatenate(seqs) if seqs else np.zeros((0, k ** 3), dtype=np.int32)
        meta = provenance(None, vqudf_config=_as_dict(cfg), vqudf_run=str(vqudf_run), cache_dir=str(cache_dir),
                          failures=failures, failed_ids=[f["id"] for f in failures])
        save_token_set(path, TokenSet(split=split, ids=done_ids, sequences=sequences, codebook_size=v, grid_size=k,
                                      vqudf_sha256=sha, vqudf_checkpoint=ckpt_path, meta=meta))
        summary["splits"][split] = {"n": len(done_ids), "skipped": False}
        summary["failures"] += failures
        logger.info("%s: %d sequences of %d tokens (%d failures)", path, len(done_ids), k ** 3, len(failures))
    write_json_atomic(out_dir / SUMMARY_FILE, summary)
    return summary


def _as_dict(cfg):
    import dataclasses

    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else cfg


def _vqudf_checkpoint_path(vqudf_run, sha: str) -> str:
    """The checkpoint file of ``vqudf_run`` (absolute path), recorded so a later check can re-hash it."""
    from ..train.checkpoint import checkpoint_sha256, resolve_checkpoint

    path = resolve_checkpoint(vqudf_run).resolve()
    if checkpoint_sha256(path) != sha:  # the run moved on while we were loading it
        raise TokenError(f"{path}: checkpoint changed while encoding (sha256 mismatch); re-run encode")
    return str(path)
