"""Release weights: trained runs shipped in the repository, loadable by name (``--vqudf synthetic-cars``).

Layout (one folder per release, in the repository's ``weights/``)::

    weights/<name>/vqudf.pt         the VQUDF (checkpoint format of fullformer.checkpoint, model weights only)
    weights/<name>/gpt.pt           the latent transformer trained on that VQUDF's tokens
    weights/<name>/completion.pt    optional: the completion transformer
    weights/<name>/release.json     what made them: run folders, steps, configs, the data manifest, the commit,
                                    the sha256 of every file, the licence
    weights/<name>/README.md        the same for people, with the measured numbers' source

A release file is a checkpoint without the optimizer, scaler and RNG state (what only a resumed training
needs), so it is a few MB; :func:`fullformer.runs.load_run` reads it like any checkpoint.
:func:`resolve_release` turns a name into the file of a kind; anything that is a path stays a path.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import torch

from .checkpoint import CheckpointError, checkpoint_sha256, load_checkpoint, resolve_checkpoint
from .fileio import atomic_path, file_sha256, write_json_atomic, write_text_atomic
from .provenance import provenance

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
RELEASE_FILE = "release.json"
LICENCE = "MIT (the project's licence)"


def release_names(root: Path | None = None) -> list[str]:
    """The releases present (folders with a release.json) under ``root`` (default :data:`WEIGHTS_DIR`)."""
    root = Path(root or WEIGHTS_DIR)
    return sorted(p.name for p in Path(root).iterdir() if (p / RELEASE_FILE).is_file()) if Path(root).is_dir() else []


def resolve_release(ref, kind: str, root: Path | None = None):
    """``ref`` -> a path: an existing path as given; a release name -> ``weights/<name>/<kind>.pt``; otherwise
    ``ref`` unchanged (the loader reports it missing). A release without that kind is a CheckpointError."""
    root = Path(root or WEIGHTS_DIR)
    if Path(ref).exists() or str(ref) not in release_names(root):
        return ref
    path = root / str(ref) / f"{kind}.pt"
    if not path.is_file():
        have = sorted(f.stem for f in (Path(root) / str(ref)).glob("*.pt"))
        raise CheckpointError(f"release {ref!r} ({path.parent}) has no {kind} weights (it has: {', '.join(have)})")
    return path


def export_weights(run_dir, out_path, kind: str) -> Path:
    """Write the model-only release file of a run (its last checkpoint) -> the path. The checkpoint's config,
    task state, step and provenance are kept; optimizer, scaler and RNG states are dropped."""
    ckpt = load_checkpoint(run_dir, kind=kind)
    payload = {k: v for k, v in ckpt.items() if k not in ("optimizer", "scaler", "rng", "path")}
    payload.update(optimizer=None, scaler=None, rng={})
    # the runs trained on this one's tokens recorded its checkpoint's sha256: keep it, so pairings still check
    payload["task_state"] = {**(ckpt.get("task_state") or {}),
                             "released_from_sha256": checkpoint_sha256(resolve_checkpoint(run_dir))}
    payload["model"] = {k: v.detach().clone() for k, v in payload["model"].items()}
    out_path = Path(out_path)
    with atomic_path(out_path, suffix=".pt") as tmp:
        torch.save(payload, tmp)
    return out_path


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                              text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def make_release(name: str, runs: dict, manifest=None, notes: str = "", root: Path | None = None) -> Path:
    """Export ``runs`` (kind -> run folder: "vqudf", "gpt", optionally "completion") as the release ``name``
    under ``root``, with release.json and README.md -> the release folder. ``manifest``: the data manifest
    the runs were trained on (copied into release.json by path and sha256); ``notes``: README text (what the
    weights score and where that was measured)."""
    if "vqudf" not in runs:
        raise ValueError("a release needs at least the VQUDF run")
    folder = Path(root or WEIGHTS_DIR) / name
    folder.mkdir(parents=True, exist_ok=True)
    files = {}
    for kind, run in runs.items():
        path = export_weights(run, folder / f"{kind}.pt", kind)
        ckpt = load_checkpoint(path, kind=kind)
        files[kind] = {"file": path.name, "sha256": file_sha256(path), "bytes": path.stat().st_size,
                       "run": str(run), "source_checkpoint": str(resolve_checkpoint(run)), "step": ckpt.get("step"),
                       "config": ckpt.get("config"), "task_state": ckpt.get("task_state")}
    record = provenance(None, release=name, licence=LICENCE, commit=_git_commit(), files=files,
                        manifest=str(manifest) if manifest else None,
                        manifest_sha256=file_sha256(manifest) if manifest else None)
    write_json_atomic(folder / RELEASE_FILE, record)
    lines = [f"# Release weights: `{name}`", "", notes.strip(), "",
             "| file | kind | step | bytes | sha256 |", "|---|---|---|---|---|"]
    lines += [f"| `{f['file']}` | {k} | {f['step']} | {f['bytes']} | `{f['sha256'][:16]}...` |"
              for k, f in files.items()]
    lines += ["", f"Made at commit `{record['commit']}` from the runs named in `{RELEASE_FILE}` (configs, task states, "
              f"data manifest and its sha256). Licence: {LICENCE}.", "",
              f"Use: `fullformer sample --vqudf {name} --transformer {name} --n 4 --out samples` or "
              f"`fullformer reconstruct --run {name} --input car.obj --out car.ply`.", ""]
    write_text_atomic(folder / "README.md", "\n".join(lines))
    return folder
