"""Token sequences: the one grid <-> sequence order and the token-set file format.

(Making a token set, which runs a VQUDF over a cache, lives above the data layer: :mod:`fullformer.encode`.)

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..checkpoint import checkpoint_sha256
from .npzfile import read_npz, write_npz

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
    write_npz(path, arrays)


def load_token_set(path) -> TokenSet:
    """Load and validate one split file; any problem is a :class:`TokenError` naming the file."""
    path = Path(path)
    raw = read_npz(path, _KEYS, TokenError, "token file", not_found=" (run `fullformer encode` first)")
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
    ckpt = Path(ts.vqudf_checkpoint) if ts.vqudf_checkpoint else None
    if ckpt is None or not ckpt.is_file():
        logger.warning("%s: recorded VQUDF checkpoint %s not found; cannot check the token set is fresh",
                       ts.path, ts.vqudf_checkpoint or "(none)")
        return
    check_fresh(ts, checkpoint_sha256(ckpt), what=f"{ckpt} (now)")
