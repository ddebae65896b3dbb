"""The one checkpoint format of the toolkit (VQUDF and transformer runs alike) and the run-folder layout.

Run folder (written by :func:`fullformer.train.loop.run_training`, rank 0 only)::

    RUN/config.yaml              the full config of the run (model + train sections)
    RUN/checkpoints/last.pt      the latest checkpoint (always the one ``--resume`` continues from)
    RUN/checkpoints/step-N.pt    optional kept copies (``train.keep_checkpoint_every``)
    RUN/log.csv                  one row per logged step / validation / epoch end (union of metric columns)
    RUN/curves.png               loss (train + val) and task curves (e.g. codebook usage) vs step
    RUN/train.log                the python log of the run
    RUN/summary.json             the summary dict returned by ``run_training``

Checkpoint = one ``torch.save`` dict (``format_version`` :data:`FORMAT_VERSION`)::

    format          "fullformer-checkpoint"
    format_version  int
    kind            task kind, e.g. "vqudf" or "gpt" (loaders check it)
    model           model.state_dict() (unwrapped: no DDP "module." prefix)
    optimizer       optimizer.state_dict()
    scaler          GradScaler state (fp16) or None
    step            optimizer steps done
    epoch           current epoch (0-based)
    batch_in_epoch  batches of ``epoch`` already consumed (resume skips them; data order depends on (seed, epoch))
    rng             {"python", "numpy", "torch", "cuda"} generator states (lists and tensors: the file loads
                    with ``torch.load(weights_only=True)``, so a shared checkpoint cannot run code)
    config          the plain config dict (``fullformer.config.config_to_dict``)
    task_state      task-specific extras (``TrainTask.state_dict()``)
    provenance      ``fullformer.provenance.provenance(...)`` (versions, host, time)

Saving is atomic (temp file + rename), so a killed run leaves the previous ``last.pt`` intact.
:func:`checkpoint_sha256` is the identity other outputs record (e.g. token sets) to detect staleness.
"""
from __future__ import annotations

import pickle
import random
import re
from pathlib import Path

import numpy as np
import torch

from .fileio import atomic_path, file_sha256

FORMAT = "fullformer-checkpoint"
FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"
LAST = "last.pt"


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, of the wrong kind or incompatible; the message names the file."""


# --- run folder layout -------------------------------------------------------------------------------------

def checkpoint_dir(run_dir) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR


def last_checkpoint_path(run_dir) -> Path:
    return checkpoint_dir(run_dir) / LAST


def step_checkpoint_path(run_dir, step: int) -> Path:
    return checkpoint_dir(run_dir) / f"step-{step}.pt"


def resolve_checkpoint(run_dir_or_ckpt) -> Path:
    """A run folder -> its ``checkpoints/last.pt``; a ``.pt`` path -> itself. Raises CheckpointError if absent."""
    p = Path(run_dir_or_ckpt)
    path = last_checkpoint_path(p) if p.is_dir() else p
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found"
                              + (" (is this a training run folder?)" if p.is_dir() else ""))
    return path


# --- RNG state -----------------------------------------------------------------------------------------

def rng_state() -> dict:
    """Generator states of python, numpy, torch (CPU) and every CUDA device, as plain lists and tensors only,
    so a checkpoint loads with ``torch.load(weights_only=True)`` (no pickled objects)."""
    py_version, py_internal, py_gauss = random.getstate()
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    return {
        "python": [int(py_version), [int(x) for x in py_internal], py_gauss],
        "numpy": [str(np_name), np.asarray(np_keys).astype(np.int64).tolist(), int(np_pos), int(np_has_gauss),
                  float(np_gauss)],
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    }


def set_rng_state(state: dict) -> None:
    """Restore :func:`rng_state` (lists) or the tuple form of format-1 files written before it."""
    py_version, py_internal, py_gauss = state["python"]
    random.setstate((int(py_version), tuple(int(x) for x in py_internal), py_gauss))
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = state["numpy"]
    np.random.set_state((str(np_name), np.asarray(np_keys, dtype=np.uint32), int(np_pos), int(np_has_gauss),
                         float(np_gauss)))
    torch.set_rng_state(state["torch"])
    if state.get("cuda") is not None and torch.cuda.is_available():
        cuda_states = state["cuda"]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda_states)


# --- save / load ---------------------------------------------------------------------------------------

def save_checkpoint(path, *, kind: str, model, optimizer=None, scaler=None, step: int = 0, epoch: int = 0,
                    batch_in_epoch: int = 0, config: dict | None = None, task_state: dict | None = None,
                    provenance: dict | None = None, rng: dict | None = None) -> Path:
    """Write a checkpoint atomically to ``path`` and return the path.

    model: an nn.Module (a DDP wrapper is unwrapped); rng: defaults to the current :func:`rng_state`.
    """
    model = getattr(model, "module", model)
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scaler": scaler.state_dict() if scaler is not None and scaler.is_enabled() else None,
        "step": int(step),
        "epoch": int(epoch),
        "batch_in_epoch": int(batch_in_epoch),
        "rng": rng if rng is not None else rng_state(),
        "config": config or {},
        "task_state": task_state or {},
        "provenance": provenance or {},
    }
    path = Path(path)
    with atomic_path(path, suffix=".pt") as tmp:
        torch.save(payload, tmp)
    return path


_NUMPY_RNG_TYPES = [np.core.multiarray._reconstruct, np.ndarray, np.dtype, type(np.dtype(np.uint32))]


def load_checkpoint(path, map_location="cpu", kind: str | None = None) -> dict:
    """Read and check a checkpoint (a ``.pt`` path or a run folder). ``kind`` (e.g. "vqudf") is enforced."""
    path = resolve_checkpoint(path)
    try:
        # weights_only=True: shared runs are loaded too, and a full unpickle would run any code a .pt holds.
        # Our payload is tensors, numbers, strings, lists and dicts only (see rng_state), which it accepts.
        # Format-1 files written before RNG states became lists hold numpy's state as an array: allow-list
        # exactly the numpy types that rebuilds (data only, no callable with side effects).
        with torch.serialization.safe_globals(_NUMPY_RNG_TYPES):
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL (\S+)", str(exc))
        what = f" ({found.group(1)})" if found else ""
        raise CheckpointError(f"{path}: refused to load: the checkpoint holds a pickled object{what} besides "
                              "tensors and plain data, and unpickling it could run arbitrary code; fullformer "
                              "checkpoints never contain one (a tampered or foreign file)") from exc
    except Exception as exc:  # torch raises many types for torn/corrupt files
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a fullformer checkpoint")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format v{ckpt.get('format_version')}, expected v{FORMAT_VERSION}")
    if kind is not None and ckpt.get("kind") != kind:
        raise CheckpointError(f"{path}: checkpoint of a {ckpt.get('kind')!r} run, expected {kind!r}")
    ckpt["path"] = str(path)
    return ckpt


def checkpoint_sha256(path) -> str:
    """sha256 of the checkpoint file's bytes (a run folder means its ``last.pt``)."""
    return file_sha256(resolve_checkpoint(path))
